"""edges.py: the edge table of a triangle mesh in one linear pass (numba).

The same edges, face-edge map and edge faces as :func:`crossgen.mesh.unique_edges` and
:func:`crossgen.mesh.edge_faces`, without their sorts: half-edges are bucketed by their lower
vertex and each bucket (a vertex's few higher neighbours) is sorted in place, which gives the
edges in the same lexicographic order. The quad pipeline builds this table several times per
call (each refinement pass, the feature edges, the conformal scale); the hierarchy's links and
CSR rows use the same two passes (:func:`unique_pairs`, :func:`sorted_pairs`). The output
quads' edges, which the three smoothing steps share, are :func:`quad_edges`.
"""

from __future__ import annotations

import numba
import numpy as np

from crossgen.mesh import undirected_edges


@numba.njit(cache=True, nogil=True)
def bucket_order(key, n):
    """Stable order of ``key (h,)`` (values in ``[0, n)``) and the bucket offsets ``(n + 1,)``."""
    ptr = np.zeros(n + 1, dtype=np.int64)
    for h in range(len(key)):
        ptr[key[h] + 1] += 1
    for v in range(n):
        ptr[v + 1] += ptr[v]
    fill = ptr[:-1].copy()
    order = np.zeros(len(key), dtype=np.int64)
    for h in range(len(key)):
        order[fill[key[h]]] = h
        fill[key[h]] += 1
    return order, ptr


@numba.njit(cache=True, nogil=True)
def sorted_pairs(src, dst, n):
    """The stable order of the pairs ``(src, dst)`` sorted by ``src`` then ``dst`` (``src`` in
    ``[0, n)``): ``np.argsort(src * n + dst, kind="stable")`` for non-negative ``dst``, by a
    bucket pass on ``src`` and an insertion sort of each bucket."""
    order, ptr = bucket_order(src, n)
    for v in range(n):
        for t in range(ptr[v] + 1, ptr[v + 1]):
            h = order[t]
            x = dst[h]
            p = t
            while p > ptr[v] and dst[order[p - 1]] > x:
                order[p] = order[p - 1]
                p -= 1
            order[p] = h
    return order


@numba.njit(cache=True, nogil=True)
def unique_pairs(lo, hi, n):
    """Distinct pairs ``(lo, hi)`` (``lo`` in ``[0, n)``) in lexicographic order and the index of
    each input pair among them: ``np.unique(lo * m + hi, return_inverse=True)`` for any ``m``
    above ``hi``."""
    order = sorted_pairs(lo, hi, n)
    ends = np.zeros((len(lo), 2), dtype=np.int64)
    inverse = np.zeros(len(lo), dtype=np.int64)
    ne = -1
    for t in range(len(order)):
        h = order[t]
        if ne < 0 or lo[h] != ends[ne, 0] or hi[h] != ends[ne, 1]:
            ne += 1
            ends[ne, 0] = lo[h]
            ends[ne, 1] = hi[h]
        inverse[h] = ne
    return ends[: ne + 1].copy(), inverse


@numba.njit(cache=True, nogil=True)
def _edge_table(F, n):
    nf = len(F)
    lo = np.zeros(3 * nf, dtype=np.int64)
    hi = np.zeros(3 * nf, dtype=np.int64)
    for f in range(nf):
        for k in range(3):
            a = F[f, k]
            b = F[f, (k + 1) % 3]
            lo[3 * f + k] = min(a, b)
            hi[3 * f + k] = max(a, b)
    ends, eid = unique_pairs(lo, hi, n)
    ne = len(ends)
    count = np.zeros(ne, dtype=np.int64)
    for h in range(3 * nf):
        count[eid[h]] += 1
    # faces of each edge: forward half-edges (lower -> higher) first, then by half-edge index
    ef = np.full((ne, 2), -1, dtype=np.int64)
    seen = np.zeros(ne, dtype=np.int64)
    for backward in range(2):
        for h in range(3 * nf):
            f = h // 3
            k = h - 3 * f
            if (F[f, k] > F[f, (k + 1) % 3]) != (backward == 1):
                continue
            e = eid[h]
            if seen[e] < 2:
                ef[e, seen[e]] = f
            seen[e] += 1
    return ends, eid.reshape(nf, 3), ef, count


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


def quad_edges(Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Edges of the quads ``Q (q, 4)`` and the quads on each.

    ``quad_mesh`` builds them once for :func:`crossgen.quad.smooth.smooth_and_project`,
    :func:`~crossgen.quad.smooth.relax_tangential` and :func:`~crossgen.quad.smooth.chord_offset`
    (their ``edges`` argument). The corners are taken as four distinct vertices (the output of
    :func:`crossgen.quad.cleanup.split_to_quads`); a repeated corner gives an edge ``(v, v)``,
    which :func:`crossgen.preview.polygon_edges` drops.

    Returns
    -------
    edges : (e, 2) int64
        Each edge once, ``edges[:, 0] <= edges[:, 1]``, sorted lexicographically.
    count : (e,) int64
        Quads on each edge: 1 on a boundary, 2 inside a manifold mesh.
    """
    edges, _, count = undirected_edges(Q, np.roll(Q, -1, axis=1))
    return edges, count
