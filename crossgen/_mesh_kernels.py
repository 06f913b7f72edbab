"""_mesh_kernels.py: numba loops behind crossgen.mesh (kept apart so importing mesh stays light)."""

from __future__ import annotations

import numba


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
