"""mesh.py: per-face and topological quantities of triangle meshes.

``V, F`` is the standard argument pair: ``V (n, 3) float`` vertex positions,
``F (f, 3) int`` triangle indices into ``V``.
"""

from __future__ import annotations

import numpy as np


def face_geometry(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals ``(f, 3) float64`` and areas ``(f,) float64`` per face, from one cross
    product each; a degenerate face gets the zero normal."""
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    normals = np.divide(n, length, out=np.zeros_like(n, dtype=np.float64), where=length > 0)
    return normals, 0.5 * length[:, 0]


def face_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Unit normals per face, ``(f, 3) float64`` (:func:`face_geometry`)."""
    return face_geometry(V, F)[0]


def face_areas(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Area per face, ``(f,) float64`` (:func:`face_geometry`)."""
    return face_geometry(V, F)[1]


# ---------------------------------------------------------------------------
# Topology helpers (edges, adjacency, boundaries, angles). Shared by the
# classical field, quad extraction and the training-data builder.
# ---------------------------------------------------------------------------


def check_mesh(V: np.ndarray, F: np.ndarray, kind: str = "mesh") -> tuple[np.ndarray, np.ndarray]:
    """Validated ``(V (n, 3) float64, F (f, 3) int64)`` of a non-empty triangle mesh.

    Raises ``ValueError`` (via :mod:`crossgen.validate`) naming the problem: wrong
    shapes, NaN/inf coordinates, non-integer or out-of-range indices, no faces.
    """
    from crossgen.validate import validate_faces, validate_points

    V = validate_points(V, kind)
    F = validate_faces(F, len(V), kind)
    if len(F) == 0:
        raise ValueError(f"{kind}: faces must be a non-empty (f, 3) array")
    return V, F


def weld_vertices(V: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertices merged on a grid of spacing ``tol`` (coordinates rounded to ``V / tol``).

    ``np.unique(np.round(V / tol).astype(np.int64), axis=0, return_index=True,
    return_inverse=True)`` by one lexsort, at a fraction of its cost.

    Parameters
    ----------
    V : (n, 3) float
    tol : float

    Returns
    -------
    first : (m,) int64
        The first vertex of each grid point, the grid points in lexicographic order.
    inverse : (n,) int64
        The grid point of each vertex.
    """
    key = np.round(V / tol).astype(np.int64)
    order = np.lexsort(key.T[::-1])
    ks = key[order]
    new = np.ones(len(key), dtype=bool)
    new[1:] = (ks[1:] != ks[:-1]).any(axis=1)
    inverse = np.zeros(len(key), dtype=np.int64)
    inverse[order] = np.cumsum(new) - 1
    return order[new], inverse


def _check_faces(F: np.ndarray) -> np.ndarray:
    F = np.asarray(F)
    if F.ndim != 2 or F.shape[1] != 3:
        raise ValueError(f"faces must be (f, 3), got shape {F.shape}")
    if len(F) and F.min() < 0:
        raise ValueError("faces contain negative vertex indices")
    return F.astype(np.int64, copy=False)


def unique_edges(F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unique undirected edges of a triangle mesh.

    Parameters
    ----------
    F : (f, 3) int
        Triangles.

    Returns
    -------
    edges : (e, 2) int64
        Each edge once, ``edges[:, 0] < edges[:, 1]``, sorted lexicographically.
    face_edge : (f, 3) int64
        ``face_edge[i, k]`` is the edge between corners ``k`` and ``(k + 1) % 3`` of face ``i``.
    """
    F = _check_faces(F)
    he = F[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)  # (3f, 2) half-edges k -> k+1
    edges, inverse, _ = undirected_edges(he[:, 0], he[:, 1])
    return edges, inverse.reshape(-1, 3)


def undirected_edges(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unique undirected edges of the half-edges ``a -> b``.

    Integer keys ``min * n + max`` sorted in one 1-d ``np.unique``: the lexicographic order of
    ``np.unique(np.sort(pairs, axis=1), axis=0)`` at a fraction of its cost.

    Parameters
    ----------
    a, b : (h,) int
        Vertex indices (>= 0) of each half-edge's ends.

    Returns
    -------
    edges : (e, 2) int64
        Each edge once, ``edges[:, 0] <= edges[:, 1]``, sorted lexicographically.
    inverse : (h,) int64
        Edge of each half-edge.
    count : (e,) int64
        Half-edges per edge.
    """
    a, b = np.asarray(a, dtype=np.int64).ravel(), np.asarray(b, dtype=np.int64).ravel()
    n = max(int(a.max()), int(b.max())) + 1 if a.size else 1
    key, inverse, count = np.unique(
        np.minimum(a, b) * n + np.maximum(a, b), return_inverse=True, return_counts=True
    )
    edges = np.stack([key // n, key % n], axis=1).astype(np.int64)
    return edges, inverse.reshape(-1).astype(np.int64), count.astype(np.int64)


def edge_faces(F: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Faces on each side of every unique edge.

    Returns
    -------
    edges : (e, 2) int64
        As :func:`unique_edges`.
    ef : (e, 2) int64
        The (first) two faces of each edge, ``-1`` where missing (boundary). For a
        consistently oriented manifold edge, ``ef[e, 0]`` is the face in which the
        edge runs ``edges[e, 0] -> edges[e, 1]`` and ``ef[e, 1]`` the other one.
    count : (e,) int64
        Number of faces on each edge (1 boundary, 2 manifold, >2 non-manifold).
    """
    edges, face_edge = unique_edges(F)
    F = _check_faces(F)
    he = F[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    eid = face_edge.reshape(-1)
    backward = (he[:, 0] > he[:, 1]).astype(np.int64)
    order = np.lexsort((backward, eid))  # by edge, forward half-edge first
    eid_sorted = eid[order]
    count = np.bincount(eid, minlength=len(edges)).astype(np.int64)
    start = np.concatenate([[0], np.cumsum(count)[:-1]])
    rank = np.arange(len(order)) - start[eid_sorted]
    ef = np.full((len(edges), 2), -1, dtype=np.int64)
    keep = rank < 2
    ef[eid_sorted[keep], rank[keep]] = order[keep] // 3
    return edges, ef, count


def face_adjacency(F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pairs of faces sharing a manifold edge.

    Returns
    -------
    pairs : (k, 2) int64
        Face pairs ``(f, g)``; ``f`` is the face where the shared edge runs low -> high index.
    edge : (k,) int64
        Index of the shared edge in :func:`unique_edges`.
    """
    _, ef, count = edge_faces(F)
    inner = np.flatnonzero(count == 2)
    return ef[inner], inner


def boundary_edges(F: np.ndarray) -> np.ndarray:
    """Edges with exactly one adjacent face, ``(b, 2) int64``, oriented as in their face."""
    F = _check_faces(F)
    edges, ef, count = edge_faces(F)
    b = np.flatnonzero(count == 1)
    out = edges[b].copy()
    # orient as the half-edge appears in its face
    faces = F[ef[b, 0]]
    for k in range(3):
        flip = (faces[:, k] == out[:, 1]) & (faces[:, (k + 1) % 3] == out[:, 0])
        out[flip] = out[flip][:, ::-1]
    return out


def boundary_loops(F: np.ndarray) -> list[np.ndarray]:
    """Boundary loops as vertex sequences, each ``(m,) int64`` in face orientation.

    Assumes manifold boundary vertices (one outgoing boundary edge per vertex);
    at a non-manifold boundary vertex one continuation is chosen.
    """
    be = boundary_edges(F)
    nxt = {int(a): int(b) for a, b in be}
    loops, seen = [], set()
    for start in nxt:
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen and v in nxt:
            seen.add(v)
            loop.append(v)
            v = nxt[v]
        loops.append(np.asarray(loop, dtype=np.int64))
    return loops


def boundary_vertices(F: np.ndarray, n_vertices: int | None = None) -> np.ndarray:
    """Mask of vertices on an open or non-manifold edge, ``(n,) bool``."""
    edges, _, count = edge_faces(F)
    n = int(np.max(F)) + 1 if n_vertices is None else int(n_vertices)
    mask = np.zeros(n, dtype=bool)
    mask[edges[count != 2].reshape(-1)] = True
    return mask


def dihedral_angles(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Angle between the normals of the two faces of every edge.

    Returns
    -------
    edges : (e, 2) int64
        As :func:`unique_edges`.
    angle : (e,) float64
        Radians in ``[0, pi]``: 0 where flat, ``nan`` on boundary and non-manifold edges.
    """
    edges, ef, count = edge_faces(F)
    n = face_normals(np.asarray(V, dtype=np.float64), _check_faces(F))
    angle = np.full(len(edges), np.nan)
    inner = count == 2
    c = np.einsum("ij,ij->i", n[ef[inner, 0]], n[ef[inner, 1]])
    angle[inner] = np.arccos(np.clip(c, -1.0, 1.0))
    return edges, angle


def corner_angles(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Interior angle at each corner, ``(f, 3) float64`` radians."""
    V = np.asarray(V, dtype=np.float64)
    F = _check_faces(F)
    out = np.zeros(F.shape, dtype=np.float64)
    for k in range(3):
        a = V[F[:, (k + 1) % 3]] - V[F[:, k]]
        b = V[F[:, (k + 2) % 3]] - V[F[:, k]]
        cross = np.linalg.norm(np.cross(a, b), axis=1)
        out[:, k] = np.arctan2(cross, np.einsum("ij,ij->i", a, b))
    return out


def angle_defects(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Discrete Gaussian curvature per vertex, ``(n,) float64``.

    ``2 pi - sum of corner angles`` at interior vertices and ``pi - sum`` at
    boundary vertices (geodesic curvature), so that the sum over all vertices is
    ``2 pi`` times the Euler characteristic (Gauss-Bonnet). Unreferenced vertices get 0.
    """
    F = _check_faces(F)
    n = len(V)
    total = np.bincount(F.reshape(-1), weights=corner_angles(V, F).reshape(-1), minlength=n)
    used = np.bincount(F.reshape(-1), minlength=n) > 0
    base = np.where(boundary_vertices(F, n), np.pi, 2.0 * np.pi)
    return np.where(used, base - total, 0.0)


def vertex_faces(F: np.ndarray, n_vertices: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Faces around each vertex in CSR form.

    Returns
    -------
    indptr : (n + 1,) int64
    faces : (3f,) int64
        The faces of vertex ``v`` are ``faces[indptr[v]:indptr[v + 1]]`` (unordered).
    """
    F = _check_faces(F)
    n = int(F.max()) + 1 if n_vertices is None else int(n_vertices)
    flat = F.reshape(-1)
    order = np.argsort(flat, kind="stable")
    indptr = np.concatenate([[0], np.cumsum(np.bincount(flat, minlength=n))]).astype(np.int64)
    return indptr, (order // 3).astype(np.int64)


def vertex_neighbors(F: np.ndarray, n_vertices: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One-ring vertex neighbours in CSR form ``(indptr (n+1,), neighbors (2e,))`` int64."""
    edges, _ = unique_edges(F)
    n = int(np.max(F)) + 1 if n_vertices is None else int(n_vertices)
    src = np.concatenate([edges[:, 0], edges[:, 1]])
    dst = np.concatenate([edges[:, 1], edges[:, 0]])
    order = np.argsort(src, kind="stable")
    indptr = np.concatenate([[0], np.cumsum(np.bincount(src, minlength=n))]).astype(np.int64)
    return indptr, dst[order].astype(np.int64)


def euler_characteristic(F: np.ndarray) -> int:
    """``V - E + F`` counting only the vertices referenced by ``F``."""
    F = _check_faces(F)
    edges, _ = unique_edges(F)
    return int(len(np.unique(F)) - len(edges) + len(F))


def vertex_normals(
    V: np.ndarray, F: np.ndarray, weighting: str = "angle", *, normals: np.ndarray | None = None
) -> np.ndarray:
    """Unit vertex normals, ``(n, 3) float64`` (zero for isolated vertices).

    Parameters
    ----------
    V : (n, 3) float
    F : (f, 3) int
    weighting : {"angle", "area", "max"}
        Face normal weights: corner angle, face area, or Max (1999)
        ``|e1 x e2| / (|e1|^2 |e2|^2)`` for the two corner edges, which is exact for
        vertices on a sphere and the most accurate on irregular meshes (curvature
        estimation uses it). The angle weights are summed in one numba pass
        (:func:`crossgen._mesh_kernels.angle_vertex_normals`), in the order and with the
        rounding of ``np.bincount`` over :func:`corner_angles` times the face normals.
    normals : (f, 3) float64, optional
        The unit face normals of :func:`face_geometry`, if known.
    """
    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(_check_faces(F))
    if weighting not in ("angle", "area", "max"):
        raise ValueError(f"weighting must be angle, area or max, not {weighting!r}")
    fn = face_normals(V, F) if normals is None else np.ascontiguousarray(normals, np.float64)
    if weighting == "angle":
        from crossgen._mesh_kernels import angle_vertex_normals

        return angle_vertex_normals(V, F, fn)
    w = np.zeros(F.shape)
    for k in range(3):
        a = V[F[:, (k + 1) % 3]] - V[F[:, k]]
        b = V[F[:, (k + 2) % 3]] - V[F[:, k]]
        area2 = np.linalg.norm(np.cross(a, b), axis=1)
        if weighting == "area":
            w[:, k] = area2
        else:
            den = (a * a).sum(1) * (b * b).sum(1)
            w[:, k] = np.divide(area2, den, out=np.zeros_like(den), where=den > 0)
    idx = F.reshape(-1)
    out = np.stack(
        [np.bincount(idx, (w * fn[:, c : c + 1]).reshape(-1), len(V)) for c in range(3)], axis=1
    )
    length = np.linalg.norm(out, axis=1, keepdims=True)
    return np.divide(out, length, out=np.zeros_like(out), where=length > 0)


def orient_faces(
    F: np.ndarray, topology: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Flip faces so that every orientable manifold component is consistently oriented.

    Breadth-first over faces sharing a two-face edge: a neighbour that runs the shared
    edge in the same direction gets the opposite flip of its parent. Each component
    keeps the orientation of its first face; non-manifold edges do not connect faces.

    Parameters
    ----------
    F : (f, 3) int
    topology : tuple, optional
        ``edge_faces(F)`` if already computed (flipping keeps edges and their faces,
        so callers may reuse it, except for the column order of ``ef``).

    Returns
    -------
    F : (f, 3) int64
        Faces with corners 1 and 2 swapped where flipped.
    flipped : (f,) bool
    """
    import scipy.sparse as sp
    from scipy.sparse import csgraph

    F = _check_faces(F)
    nf = len(F)
    edges, ef, count = edge_faces(F) if topology is None else topology
    inner = np.flatnonzero(count == 2)
    f, g = ef[inner, 0], ef[inner, 1]
    lo, hi = edges[inner, 0], edges[inner, 1]
    fwd_f = np.zeros(len(inner), dtype=bool)
    fwd_g = np.zeros(len(inner), dtype=bool)
    for k in range(3):
        a, b = F[:, k], F[:, (k + 1) % 3]
        fwd_f |= (a[f] == lo) & (b[f] == hi)
        fwd_g |= (a[g] == lo) & (b[g] == hi)
    same = fwd_f == fwd_g  # both faces run the edge the same way: inconsistent pair
    flip = np.zeros(nf, dtype=bool)
    if not same.any():
        return F, flip
    # symmetric adjacency with the 'same' flag; a virtual root links one face per component
    A = sp.csr_matrix(
        (np.concatenate([same, same]).astype(np.int8) + 1, (np.r_[f, g], np.r_[g, f])),
        shape=(nf, nf),
    )
    ncomp, label = csgraph.connected_components(A, directed=False)
    first = np.full(ncomp, -1, dtype=np.int64)
    first[label[::-1]] = np.arange(nf)[::-1]
    root = sp.csr_matrix(
        (np.ones(2 * ncomp), (np.r_[np.full(ncomp, nf), first], np.r_[first, np.full(ncomp, nf)])),
        shape=(nf + 1, nf + 1),
    )
    G = sp.bmat([[A, None], [None, sp.csr_matrix((1, 1))]]).tocsr() + root
    order, pred = csgraph.breadth_first_order(G, nf, directed=False, return_predecessors=True)
    pred = pred[:nf].astype(np.int64)
    pred[pred == nf] = -1
    A.sort_indices()
    from crossgen._mesh_kernels import propagate_flips

    propagate_flips(
        order[1:].astype(np.int64),
        pred,
        A.indptr.astype(np.int64),
        A.indices.astype(np.int64),
        A.data == 2,
        flip,
    )
    out = F.copy()
    out[flip] = out[flip][:, [0, 2, 1]]
    return out, flip
