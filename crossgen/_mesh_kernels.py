"""_mesh_kernels.py: numba loops behind crossgen.mesh (kept apart so importing mesh stays light)."""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def propagate_flips(order, pred, indptr, indices, same, flip):
    """Visit faces in BFS ``order``: ``flip[g] = flip[pred[g]] xor same(pred[g], g)``."""
    for g in order:
        f = pred[g]
        if f < 0:
            continue
        s = False
        for k in range(indptr[g], indptr[g + 1]):
            if indices[k] == f:
                s = same[k]
                break
        flip[g] = flip[f] != s


@numba.njit(cache=True)
def angle_vertex_normals(V, F, fn):
    """Unit vertex normals ``(n, 3)``: the face normals ``fn (f, 3)`` summed with corner-angle
    weights and normalised (zero where the sum is zero), in one pass over the faces."""
    # numpy's orders on the build it was written on: np.linalg.norm over a row sums
    # (x0 + x1) + x2, einsum's row dot (p0 + p2) + p1; np.bincount adds in input order (face
    # by face, corner by corner). numpy's SIMD dispatch depends on the CPU, so on another
    # machine the numpy expression can differ from this kernel in the last bit
    out = np.zeros((len(V), 3))
    for f in range(len(F)):
        for k in range(3):
            i = F[f, k]
            j = F[f, (k + 1) % 3]
            m = F[f, (k + 2) % 3]
            a0, a1, a2 = V[j, 0] - V[i, 0], V[j, 1] - V[i, 1], V[j, 2] - V[i, 2]
            b0, b1, b2 = V[m, 0] - V[i, 0], V[m, 1] - V[i, 1], V[m, 2] - V[i, 2]
            c0 = a1 * b2 - a2 * b1
            c1 = a2 * b0 - a0 * b2
            c2 = a0 * b1 - a1 * b0
            w = np.arctan2(np.sqrt((c0 * c0 + c1 * c1) + c2 * c2), (a0 * b0 + a2 * b2) + a1 * b1)
            for c in range(3):
                out[i, c] += w * fn[f, c]
    for v in range(len(V)):
        x, y, z = out[v, 0], out[v, 1], out[v, 2]
        length = np.sqrt((x * x + y * y) + z * z)
        if length > 0:
            out[v, 0] = x / length
            out[v, 1] = y / length
            out[v, 2] = z / length
        else:
            out[v, 0] = 0.0
            out[v, 1] = 0.0
            out[v, 2] = 0.0
    return out
