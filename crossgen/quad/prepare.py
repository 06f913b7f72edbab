"""prepare.py: input clean-up for quad extraction (welding, refinement, vertex fields, features).

Everything here works on a triangle mesh ``V (n, 3) float64, F (f, 3) int64`` and a per-face
cross field ``u (f, 3)``; the output is the per-vertex data the position field needs.
"""

from __future__ import annotations

import numpy as np

from crossgen.mesh import face_areas, face_normals, weld_vertices
from crossgen.quad.edges import edge_table


def weld(V: np.ndarray, F: np.ndarray, tol: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """Merge vertices closer than ``tol`` (on a grid) and drop degenerate or unused elements.

    Parameters
    ----------
    V : (n, 3) float64
    F : (f, 3) int64

    Returns
    -------
    V2 : (m, 3) float64
    F2 : (g, 3) int64
        Faces with three distinct vertices, in the input order.
    keep : (g,) int64
        Index into ``F`` of each kept face.
    """
    first, inverse = weld_vertices(V, tol)
    F2 = inverse[F]
    ok = (F2[:, 0] != F2[:, 1]) & (F2[:, 1] != F2[:, 2]) & (F2[:, 0] != F2[:, 2])
    keep = np.flatnonzero(ok)
    F2 = F2[keep]
    used, F3 = np.unique(F2, return_inverse=True)
    V2 = V[first[used]].astype(np.float64)
    return V2, F3.reshape(-1, 3).astype(np.int64), keep


def refine_long_edges(
    V: np.ndarray,
    F: np.ndarray,
    max_len: float | np.ndarray,
    max_faces: int = 1_500_000,
    vertex_data: np.ndarray | None = None,
    return_edges: bool = False,
    table: tuple | None = None,
) -> tuple:
    """Split every edge longer than ``max_len`` at its midpoint until none is left.

    Each pass marks the long edges and splits each face by the pattern of its marked edges
    (1 -> 2, 2 -> 3 or 3 -> 4 triangles), so the mesh stays conforming and keeps its orientation.

    Parameters
    ----------
    V : (n, 3) float64
    F : (f, 3) int64
    max_len : float or (n,) float64
        Longest allowed edge, globally or per vertex (an edge uses the smaller of its two ends).
    max_faces : int
        Refinement stops before exceeding this many faces.
    vertex_data : (n, k) float64, optional
        Per-vertex values, linearly interpolated onto new vertices.
    table : tuple, optional
        :func:`edge_table` of the input ``F``, if known (the first pass needs it).

    Returns
    -------
    V2 : (m, 3) float64
    F2 : (g, 3) int64
    parent : (g,) int64
        Input face each output face lies in.
    data2 : (m, k) float64 or None
    table : tuple
        With ``return_edges``: :func:`edge_table` of ``F2`` (computed by the last pass anyway).
    """
    limit = np.broadcast_to(np.asarray(max_len, dtype=np.float64), (len(V),)).copy()
    if not (limit > 0).all():
        raise ValueError("max_len must be positive")
    data = None if vertex_data is None else np.asarray(vertex_data, np.float64).reshape(len(V), -1)
    parent = np.arange(len(F))
    while True:
        table = edge_table(F) if table is None else table
        E, FE = table[0], table[1]
        length = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
        long_edge = length > np.minimum(limit[E[:, 0]], limit[E[:, 1]])
        if not long_edge.any() or len(F) * 2 > max_faces:
            return (V, F, parent, data, table) if return_edges else (V, F, parent, data)
        mid = np.full(len(E), -1, dtype=np.int64)
        mid[long_edge] = len(V) + np.arange(long_edge.sum())
        ea, eb = E[long_edge, 0], E[long_edge, 1]
        V = np.vstack([V, 0.5 * (V[ea] + V[eb])])
        limit = np.concatenate([limit, 0.5 * (limit[ea] + limit[eb])])
        if data is not None:
            data = np.vstack([data, 0.5 * (data[ea] + data[eb])])
        F, parent = _split_faces(F, mid[FE], parent)
        table = None  # of the split faces: computed by the next pass


def _split_faces(F: np.ndarray, M: np.ndarray, parent: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split faces by their edge midpoints ``M (f, 3)`` (-1 where the edge is not split)."""
    count = (M >= 0).sum(axis=1)
    out, par = [F[count == 0]], [parent[count == 0]]
    # rotate each face so that its split pattern starts at corner 0
    for k in (1, 2, 3):
        sel = np.flatnonzero(count == k)
        if len(sel) == 0:
            continue
        f, m, p = F[sel], M[sel], parent[sel]
        if k == 1:
            r = np.argmax(m >= 0, axis=1)  # split edge r: corner r -> r+1
        elif k == 2:
            r = (np.argmin(m >= 0, axis=1) + 1) % 3  # unsplit edge is r-1; split r and r+1
        else:
            r = np.zeros(len(sel), dtype=np.int64)
        idx = (r[:, None] + np.arange(3)[None, :]) % 3
        f = np.take_along_axis(f, idx, axis=1)
        m = np.take_along_axis(m, idx, axis=1)
        a, b, c = f[:, 0], f[:, 1], f[:, 2]
        if k == 1:
            m0 = m[:, 0]
            tris = [np.stack([a, m0, c], 1), np.stack([m0, b, c], 1)]
        elif k == 2:
            m0, m1 = m[:, 0], m[:, 1]
            tris = [np.stack([a, m0, c], 1), np.stack([m0, b, m1], 1), np.stack([m0, m1, c], 1)]
        else:
            m0, m1, m2 = m[:, 0], m[:, 1], m[:, 2]
            tris = [
                np.stack([a, m0, m2], 1),
                np.stack([m0, b, m1], 1),
                np.stack([m2, m1, c], 1),
                np.stack([m0, m1, m2], 1),
            ]
        out.extend(tris)
        par.extend([p] * len(tris))
    return np.concatenate(out).astype(np.int64), np.concatenate(par)


def vertex_areas(V: np.ndarray, F: np.ndarray, *, areas: np.ndarray | None = None) -> np.ndarray:
    """Barycentric dual area per vertex, ``(n,) float64`` (``areas``: the face areas, if known)."""
    A = np.zeros(len(V))
    fa = (face_areas(V, F) if areas is None else areas) / 3.0
    for k in range(3):
        np.add.at(A, F[:, k], fa)
    return A


def tangent_frames(N: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit tangents ``e1, e2 (n, 3)`` per normal with ``e1 x e2 = n``."""
    helper = np.where(np.abs(N[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    e1 = np.cross(N, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(N, e1)
    return e1, e2


def face_field_to_vertices(
    V: np.ndarray, F: np.ndarray, N: np.ndarray, u: np.ndarray, *, areas: np.ndarray | None = None
) -> np.ndarray:
    """Average a per-face cross field onto vertices by the 4th-power (RoSy) average.

    Each incident face's ``u`` is projected into the vertex tangent plane, turned into an angle
    theta in the vertex frame and accumulated as ``area * exp(4i theta)``; the vertex cross is the
    4th root of the sum.

    Parameters
    ----------
    V : (n, 3) float64
    F : (f, 3) int64
    N : (n, 3) float64
        Unit vertex normals.
    u : (f, 3) float64
        Unit tangent representative of each face's cross.
    areas : (f,) float64, optional
        The face areas, when known.

    Returns
    -------
    Q : (n, 3) float64
        Unit tangent representative per vertex.
    """
    e1, e2 = tangent_frames(N)
    w = (face_areas(V, F) if areas is None else areas) + 1e-30
    terms = []
    for k in range(3):
        vi = F[:, k]
        theta = np.arctan2(np.einsum("ij,ij->i", u, e2[vi]), np.einsum("ij,ij->i", u, e1[vi]))
        terms.append(w * np.exp(4j * theta))
    # the sums of np.add.at over corners 0, 1, 2 in turn, in its order: one bincount per part
    c = np.concatenate(terms)
    vi = F.T.ravel()
    z = np.zeros(len(V), dtype=np.complex128)
    z.real = np.bincount(vi, c.real, len(V))
    z.imag = np.bincount(vi, c.imag, len(V))
    phi = np.angle(z) / 4.0
    return e1 * np.cos(phi)[:, None] + e2 * np.sin(phi)[:, None]


def feature_edges(V: np.ndarray, F: np.ndarray, angle_deg: float = 45.0) -> np.ndarray:
    """Sharp edges (dihedral angle above ``angle_deg``) plus open and non-manifold edges.

    Returns ``(k, 2) int64`` vertex pairs.
    """
    E, _, ef, count = edge_table(F)
    return sharp_edges(V, F, E, ef, count, angle_deg)


def sharp_edges(V, F, E, ef, count, angle_deg: float = 45.0, *, normals=None) -> np.ndarray:
    """:func:`feature_edges` from the edge table ``E, ef, count`` of :func:`edge_table`
    (``normals``: the unit face normals, if known)."""
    if not 0.0 < angle_deg < 180.0:
        raise ValueError(f"feature angle must be in (0, 180) degrees, got {angle_deg}")
    # the dihedral angle of crossgen.mesh.dihedral_angles: nan on open and non-manifold edges
    n = face_normals(np.asarray(V, dtype=np.float64), F) if normals is None else normals
    dihedral = np.full(len(E), np.nan)
    inner = count == 2
    c = np.einsum("ij,ij->i", n[ef[inner, 0]], n[ef[inner, 1]])
    dihedral[inner] = np.arccos(np.clip(c, -1.0, 1.0))
    return E[np.isnan(dihedral) | (dihedral > np.deg2rad(angle_deg))]


def feature_constraints(
    V: np.ndarray, n_vertices: int, feat: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position constraints of Instant Meshes for vertices on feature curves.

    A vertex on exactly two feature edges lies on a curve: its lattice must have a line through
    the vertex along the curve tangent ``CQ``. Other feature vertices (curve ends, corners) get
    ``CQ = 0``, i.e. a lattice point on the vertex itself.

    Returns
    -------
    CO : (n, 3) float64
        Constraint positions (the vertices themselves).
    CQ : (n, 3) float64
        Unit curve tangent or zero.
    corner : (n,) bool
        Feature vertices that are not on exactly two feature edges.
    """
    CO = V.copy()
    CQ = np.zeros_like(V)
    deg = np.bincount(feat.ravel(), minlength=n_vertices)
    # half-edges (vertex, other endpoint), grouped by vertex
    own = np.concatenate([feat[:, 0], feat[:, 1]])
    other = np.concatenate([feat[:, 1], feat[:, 0]])
    order = np.argsort(own, kind="stable")
    own, other = own[order], other[order]
    start = np.searchsorted(own, np.arange(n_vertices))
    curve = np.flatnonzero(deg == 2)
    t = V[other[start[curve] + 1]] - V[other[start[curve]]]
    CQ[curve] = t / np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-30)
    corner = (deg > 0) & (deg != 2)
    return CO, CQ, corner
