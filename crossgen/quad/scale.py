"""scale.py: a lattice-size field that makes the cross field integrable (conformal scaling).

A uniform lattice can follow a curved cross field only with dislocations: where field lines
spread (a torus' outer equator) the number of lattice lines must change, which costs a pair of
irregular vertices each time. Scaling the lattice by ``exp(phi)`` removes this when the scaled
frame is curl-free. For a unit frame ``(u, v = n x u)`` the conditions
``d(exp(-phi) u) = d(exp(-phi) v) = 0`` give

    grad phi = (v . D_v u) u - (v . D_u u) v = -n x W,

where ``W`` is the rotation rate of the field (``W . X = v . D_X u``, the change of the field
angle along ``X`` after parallel transport). Per face ``W`` is fitted to the field's rotation
across the three edges (reduced modulo 90 degrees, so any cross representative works); ``phi``
is the least-squares potential of ``-n x W`` (one sparse solve of a cotangent Laplacian). On a
torus with its principal field this gives ``exp(phi)`` proportional to the distance from the axis.

``phi`` has a logarithmic spike at every field singularity, so it is clamped. Where two
positive singularities lie closer than about a lattice cell (an ellipsoid's umbilic carries two
+1/4 singularities 0.75 cells apart), the clamped zone around them, if small, keeps a deeper
lower limit: the cells there shrink so that the two get a lattice vertex each more often,
instead of one cluster of irregular vertices (docs/BENCHMARKS.md, session 6).
"""

from __future__ import annotations

from functools import partial

import numba
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.sparse.csgraph import connected_components

from crossgen import mesh
from crossgen.field import singularities
from crossgen.quad.edges import edge_table
from crossgen.quad.threads import submit


@numba.njit(cache=True, nogil=True)
def _fit_rates(nf, f, g, d, delta, n, reg):
    """Per face, ``W`` minimising ``sum (d . W - delta)^2 + reg (|W|^2 + 1e3 (n . W)^2)`` over
    its inner edges, ``d`` projected into the face plane (a 3x3 solve per face).

    Parameters
    ----------
    nf : int
    f, g : (k,) int64
        The two faces of each inner edge; ``d (k, 3)`` runs from the centroid of ``f`` to that
        of ``g`` and ``delta (k,)`` is the field's rotation from ``f`` to ``g``.
    n : (nf, 3) float64
        Unit face normals.

    Returns
    -------
    W : (nf, 3) float64
    """
    M = np.zeros((nf, 3, 3))
    b = np.zeros((nf, 3))
    for side in range(2):
        sgn = 1.0 if side == 0 else -1.0
        for k in range(len(f)):
            face = f[k] if side == 0 else g[k]
            dn = d[k, 0] * n[face, 0] + d[k, 1] * n[face, 1] + d[k, 2] * n[face, 2]
            dp0 = sgn * (d[k, 0] - n[face, 0] * dn)
            dp1 = sgn * (d[k, 1] - n[face, 1] * dn)
            dp2 = sgn * (d[k, 2] - n[face, 2] * dn)
            dl = sgn * delta[k]
            M[face, 0, 0] += dp0 * dp0
            M[face, 0, 1] += dp0 * dp1
            M[face, 0, 2] += dp0 * dp2
            M[face, 1, 1] += dp1 * dp1
            M[face, 1, 2] += dp1 * dp2
            M[face, 2, 2] += dp2 * dp2
            b[face, 0] += dp0 * dl
            b[face, 1] += dp1 * dl
            b[face, 2] += dp2 * dl
    W = np.zeros((nf, 3))
    for t in range(nf):
        # symmetric positive definite: Cholesky
        a00 = M[t, 0, 0] + reg * (1.0 + 1e3 * n[t, 0] * n[t, 0])
        a01 = M[t, 0, 1] + reg * 1e3 * n[t, 0] * n[t, 1]
        a02 = M[t, 0, 2] + reg * 1e3 * n[t, 0] * n[t, 2]
        a11 = M[t, 1, 1] + reg * (1.0 + 1e3 * n[t, 1] * n[t, 1])
        a12 = M[t, 1, 2] + reg * 1e3 * n[t, 1] * n[t, 2]
        a22 = M[t, 2, 2] + reg * (1.0 + 1e3 * n[t, 2] * n[t, 2])
        l00 = np.sqrt(a00)
        l10 = a01 / l00
        l20 = a02 / l00
        l11 = np.sqrt(a11 - l10 * l10)
        l21 = (a12 - l20 * l10) / l11
        l22 = np.sqrt(a22 - l20 * l20 - l21 * l21)
        y0 = b[t, 0] / l00
        y1 = (b[t, 1] - l10 * y0) / l11
        y2 = (b[t, 2] - l20 * y0 - l21 * y1) / l22
        W[t, 2] = y2 / l22
        W[t, 1] = (y1 - l21 * W[t, 2]) / l11
        W[t, 0] = (y0 - l10 * W[t, 1] - l20 * W[t, 2]) / l00
    return W


def _rotation_rate(
    V: np.ndarray, F: np.ndarray, u: np.ndarray, n: np.ndarray, table=None
) -> np.ndarray:
    """Per-face rotation-rate vector ``W (f, 3)`` of the cross field (tangent to each face);
    ``table``: :func:`edge_table` of ``F``, if known."""
    E, _, ef, count = edge_table(F) if table is None else table
    inner = np.flatnonzero(count == 2)
    f, g = ef[inner, 0], ef[inner, 1]
    delta, d, dd = _edge_rotations(V, F, u, n, E[inner], f, g)
    reg = 1e-3 * float(np.mean(dd)) if len(d) else 1.0
    return _fit_rates(len(F), f, g, d, delta, n, reg)


@numba.njit(cache=True, nogil=True)
def _edge_rotations(V, F, u, n, E, f, g):
    """Per inner edge: the field's rotation ``delta`` from face ``f`` to ``g`` (reduced to
    (-45, 45] degrees), the centroid step ``d`` and ``d . d``, with the products and order of
    the numpy expressions they replace (``np.cross``, ``einsum`` on contiguous rows, which sums
    terms 0 and 2 first, ``mean`` over the corners): identical bits, tested."""
    k = len(E)
    delta = np.zeros(k)
    d = np.zeros((k, 3))
    dd = np.zeros(k)
    quarter = 0.5 * np.pi
    for r in range(k):
        e0 = V[E[r, 1], 0] - V[E[r, 0], 0]
        e1 = V[E[r, 1], 1] - V[E[r, 0], 1]
        e2 = V[E[r, 1], 2] - V[E[r, 0], 2]
        length = max(np.sqrt(e0 * e0 + e1 * e1 + e2 * e2), 1e-30)
        e0 /= length
        e1 /= length
        e2 /= length
        theta = np.zeros(2)
        for side in range(2):
            t = g[r] if side == 0 else f[r]
            a0, a1, a2 = n[t, 0], n[t, 1], n[t, 2]
            s0 = a1 * e2 - a2 * e1
            s1 = a2 * e0 - a0 * e2
            s2 = a0 * e1 - a1 * e0
            y = (u[t, 0] * s0 + u[t, 2] * s2) + u[t, 1] * s1  # einsum's order: 0, 2, then 1
            x = (u[t, 0] * e0 + u[t, 2] * e2) + u[t, 1] * e1
            theta[side] = np.arctan2(y, x)
        delta[r] = (theta[0] - theta[1] + 0.5 * quarter) % quarter - 0.5 * quarter
        for c in range(3):
            cg = (V[F[g[r], 0], c] + V[F[g[r], 1], c] + V[F[g[r], 2], c]) / 3.0
            cf = (V[F[f[r], 0], c] + V[F[f[r], 1], c] + V[F[f[r], 2], c]) / 3.0
            d[r, c] = cg - cf
        dd[r] = (d[r, 0] * d[r, 0] + d[r, 2] * d[r, 2]) + d[r, 1] * d[r, 1]
    return delta, d, dd


def gradient_matrix(
    V: np.ndarray, F: np.ndarray, *, normals: np.ndarray | None = None, areas=None
) -> tuple[sp.csr_matrix, np.ndarray]:
    """Per-face gradient of piecewise-linear functions: ``D (3f, n)`` and face areas ``(f,)``.

    Rows ``3 t + c`` hold coordinate ``c`` of the gradient on face ``t``; ``normals`` and
    ``areas``, when given, are the mesh's face normals and areas (not computed again).
    """
    n = mesh.face_normals(V, F) if normals is None else normals
    area = mesh.face_areas(V, F) if areas is None else areas
    F = np.ascontiguousarray(F, dtype=np.int64)
    shape = (3 * len(F), len(V))
    if len(F) and (np.diff(np.sort(F, axis=1), axis=1) != 0).all():
        data, cols = _gradient_rows(V, F, n, area)
        return sp.csr_matrix((data, cols, np.arange(0, 9 * len(F) + 1, 3)), shape=shape), area
    rows, cols, vals = [], [], []  # repeated corners: the COO constructor sums them
    for k in range(3):
        i, j, l = F[:, k], F[:, (k + 1) % 3], F[:, (k + 2) % 3]
        grad = np.cross(n, V[l] - V[j]) / np.maximum(2.0 * area, 1e-30)[:, None]  # (f, 3)
        for c in range(3):
            rows.append(3 * np.arange(len(F)) + c)
            cols.append(i)
            vals.append(grad[:, c])
    D = sp.csr_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=shape
    )
    return D, area


@numba.njit(cache=True)
def _gradient_rows(V, F, n, area):
    """CSR data and columns of :func:`gradient_matrix` for faces with three distinct corners.

    Row ``3 t + c`` holds the three corners of face ``t`` in increasing vertex order, as the COO
    constructor sorts them; the gradient of corner ``k`` is ``n x (V[l] - V[j]) / (2 area)``
    with ``j, l`` the next corners, in the products and order of ``np.cross``.
    """
    nf = len(F)
    data = np.zeros(9 * nf)
    cols = np.zeros(9 * nf, dtype=np.int32)
    for t in range(nf):
        den = max(2.0 * area[t], 1e-30)
        a0, a1, a2 = n[t, 0], n[t, 1], n[t, 2]
        # corners in increasing vertex order (three distinct indices): a 3-element sort
        o0, o1, o2 = 0, 1, 2
        if F[t, o1] < F[t, o0]:
            o0, o1 = o1, o0
        if F[t, o2] < F[t, o1]:
            o1, o2 = o2, o1
        if F[t, o1] < F[t, o0]:
            o0, o1 = o1, o0
        order = (o0, o1, o2)
        for slot in range(3):
            k = order[slot]
            j = F[t, (k + 1) % 3]
            l = F[t, (k + 2) % 3]  # noqa: E741
            b0 = V[l, 0] - V[j, 0]
            b1 = V[l, 1] - V[j, 1]
            b2 = V[l, 2] - V[j, 2]
            g = (a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0)
            for c in range(3):
                data[9 * t + 3 * c + slot] = g[c] / den
                cols[9 * t + 3 * c + slot] = F[t, k]
    return data, cols


def conformal_scale(
    V: np.ndarray,
    F: np.ndarray,
    u: np.ndarray,
    clamp: float = 0.6,
    *,
    pair_clamp: float | None = None,
    pair_distance: float = 0.0,
    pair_area: float = np.inf,
    normals: np.ndarray | None = None,
    areas: np.ndarray | None = None,
    threads: int = 1,
    table: tuple | None = None,
    return_table: bool = False,
) -> np.ndarray | tuple[np.ndarray, tuple]:
    """Log-scale ``phi (n,)`` per vertex, zero mean by area, clamped to ``[-clamp, clamp]``.

    Parameters
    ----------
    V : (n, 3) float64
    F : (f, 3) int64
    u : (f, 3) float64
        Unit tangent cross representative per face.
    clamp : float
        Largest |phi| kept (``exp(0.6)`` = 1.8 times the mean size).
    pair_clamp : float, optional
        Lower limit ``-pair_clamp`` instead of ``-clamp`` in each connected zone of
        ``phi < -clamp`` that holds two positive field singularities closer than
        ``pair_distance`` (:func:`paired_zones`); None or ``pair_distance = 0``: none.
    pair_distance : float
        Distance below which two positive singularities make a pair (about a lattice cell).
    pair_area : float
        Largest zone that gets the deeper limit: a pair's spike of ``phi`` is a few cells
        across, a larger zone is a part of the surface that wants small cells as a whole, and
        lowering it there would resize that whole part.
    normals, areas : (f, 3) and (f,) float64, optional
        The face normals and areas of ``V, F`` when the caller has them.
    threads : int
        2: the sparse factorisation runs on a helper thread (:mod:`crossgen.quad.threads`)
        while the caller fits the rotation rates; the same result.
    table : tuple, optional
        :func:`crossgen.quad.edges.edge_table` of ``F``, if known.
    return_table : bool
        Return ``(phi, table)``: the edge table too (computed during the factorisation).
    """
    n = mesh.face_normals(V, F) if normals is None else normals
    D, area = gradient_matrix(V, F, normals=n, areas=areas)
    A3 = sp.diags(np.repeat(area, 3))
    L = (D.T @ A3 @ D).tocsc()
    vert_area = np.bincount(F.ravel(), weights=np.repeat(area / 3.0, 3), minlength=len(V))
    eps = 1e-6 * float(L.diagonal().mean()) / max(float(vert_area.mean()), 1e-30)
    # symmetric positive definite: a symmetric fill-reducing order without row pivoting
    system = (L + eps * sp.diags(vert_area)).tocsc()
    factor = partial(
        spla.splu, system, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
        options={"SymmetricMode": True},
    )  # fmt: skip
    # the factorisation does not need the field: on the helper thread while this one fits the
    # field's rotation rates
    pending = submit(factor, threads=threads)
    if table is None:  # shared by the rotation rates and the paired zones
        table = edge_table(F)
    W = _rotation_rate(V, F, u, n, table)
    G = -np.cross(n, W)  # target gradient of phi per face
    rhs = D.T @ (A3 @ G.reshape(-1))
    lu = pending.result()
    phi = lu.solve(rhs)
    phi -= np.sum(phi * vert_area) / max(vert_area.sum(), 1e-30)
    lower = np.full(len(V), -float(clamp))
    low = phi < -clamp
    if pair_clamp is not None and pair_distance > 0.0 and bool(low.any()):
        # a positive singularity is a spike of phi to -inf, so it lies inside the zones: the
        # indices of their vertices need only the faces around them
        near = low[F].any(axis=1)
        ids, index = singularities(V, F[near], u[near])
        ids = ids[(index > 0) & low[ids]]
        zone = paired_zones(V, F, low, ids, pair_distance, vert_area, pair_area, edges=table[0])
        lower[zone] = -float(pair_clamp)
    phi = np.clip(phi, lower, clamp)
    return (phi, table) if return_table else phi


def paired_zones(
    V: np.ndarray,
    F: np.ndarray,
    mask: np.ndarray,
    points: np.ndarray,
    distance: float,
    areas: np.ndarray | None = None,
    max_area: float = np.inf,
    edges: np.ndarray | None = None,
) -> np.ndarray:
    """Vertices ``(n,) bool`` of the connected zones of ``mask`` that hold a vertex of
    ``points (s,)`` with another of ``points`` closer than ``distance``, and whose summed
    vertex ``areas (n,)`` is at most ``max_area`` (any size without ``areas``).

    Zones are the components of the mesh edges ``F (f, 3)`` whose two ends are in ``mask``;
    ``edges (e, 2)``: those edges (:func:`edge_table` of ``F``), if known.
    """
    zone = np.zeros(len(V), dtype=bool)
    if len(points) < 2:
        return zone
    P = V[points]
    d = np.linalg.norm(P[:, None] - P[None], axis=2)
    np.fill_diagonal(d, np.inf)
    paired = points[(d < distance).any(axis=1) & mask[points]]
    if len(paired) == 0:
        return zone
    E = edge_table(F)[0] if edges is None else edges
    E = E[mask[E[:, 0]] & mask[E[:, 1]]]
    graph = sp.coo_matrix((np.ones(len(E)), (E[:, 0], E[:, 1])), shape=(len(V), len(V)))
    _, label = connected_components(graph, directed=False)
    hit = np.zeros(label.max() + 1, dtype=bool)
    hit[label[paired]] = True
    if areas is not None:
        size = np.bincount(label[mask], weights=areas[mask], minlength=len(hit))
        hit &= size <= max_area
    return mask & hit[label]
