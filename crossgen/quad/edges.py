"""edges.py: the edge table of a triangle mesh in one linear pass (numba).

The same edges, face-edge map and edge faces as :func:`crossgen.mesh.unique_edges` and
:func:`crossgen.mesh.edge_faces`, without their sorts: half-edges are bucketed by their lower
vertex and each bucket (a vertex's few higher neighbours) is sorted in place, which gives the
edges in the same lexicographic order. The quad pipeline builds this table several times per
call (each refinement pass, the feature edges, the conformal scale).
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def _edge_table(F, n):
    nf = len(F)
    nh = 3 * nf
    lo = np.zeros(nh, dtype=np.int64)
    hi = np.zeros(nh, dtype=np.int64)
    ptr = np.zeros(n + 1, dtype=np.int64)
    for f in range(nf):
        for k in range(3):
            a = F[f, k]
            b = F[f, (k + 1) % 3]
            h = 3 * f + k
            lo[h] = min(a, b)
            hi[h] = max(a, b)
            ptr[lo[h] + 1] += 1
    for v in range(n):
        ptr[v + 1] += ptr[v]
    # half-edges bucketed by their lower vertex, in input order within a bucket
    fill = ptr[:-1].copy()
    bucket = np.zeros(nh, dtype=np.int64)
    for h in range(nh):
        bucket[fill[lo[h]]] = h
        fill[lo[h]] += 1
    eid = np.zeros(nh, dtype=np.int64)
    ends = np.zeros((nh, 2), dtype=np.int64)
    keys = np.zeros(nh, dtype=np.int64)  # scratch: sorted distinct higher ends of a bucket
    ne = 0
    for v in range(n):
        s, e = ptr[v], ptr[v + 1]
        m = 0
        for t in range(s, e):
            x = hi[bucket[t]]
            p = m
            while p > 0 and keys[s + p - 1] > x:
                p -= 1
            if p > 0 and keys[s + p - 1] == x:
                continue
            for r in range(m, p, -1):
                keys[s + r] = keys[s + r - 1]
            keys[s + p] = x
            m += 1
        for r in range(m):
            ends[ne + r, 0] = v
            ends[ne + r, 1] = keys[s + r]
        for t in range(s, e):
            h = bucket[t]
            r = 0
            while keys[s + r] != hi[h]:
                r += 1
            eid[h] = ne + r
        ne += m
    count = np.zeros(ne, dtype=np.int64)
    for h in range(nh):
        count[eid[h]] += 1
    # faces of each edge: forward half-edges (lower -> higher) first, then by half-edge index
    ef = np.full((ne, 2), -1, dtype=np.int64)
    seen = np.zeros(ne, dtype=np.int64)
    for backward in range(2):
        for h in range(nh):
            f = h // 3
            k = h - 3 * f
            if (F[f, k] > F[f, (k + 1) % 3]) != (backward == 1):
                continue
            e = eid[h]
            if seen[e] < 2:
                ef[e, seen[e]] = f
            seen[e] += 1
    return ends[:ne].copy(), eid.reshape(nf, 3), ef, count


def edge_table(F: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Edges, face edges, edge faces and face counts of the triangles ``F (f, 3)``.

    Returns
    -------
    edges : (e, 2) int64
        Each edge once, ``edges[:, 0] <= edges[:, 1]``, sorted lexicographically.
    face_edge : (f, 3) int64
        Edge between corners ``k`` and ``(k + 1) % 3`` of each face.
    ef : (e, 2) int64
        The first two faces of each edge, ``-1`` where missing: faces where the edge runs from
        its lower to its higher vertex first, each group in face order.
    count : (e,) int64
        Faces on each edge.
    """
    F = np.ascontiguousarray(F, dtype=np.int64)
    if F.ndim != 2 or F.shape[1] != 3:
        raise ValueError(f"faces must be (f, 3), got shape {F.shape}")
    if len(F) and F.min() < 0:
        raise ValueError("faces contain negative vertex indices")
    n = int(F.max()) + 1 if len(F) else 0
    return _edge_table(F, n)
