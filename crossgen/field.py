"""field.py: the classical 4-RoSy cross field on a triangle mesh (the teacher).

A cross field assigns each face four tangent directions ``{u, n x u, -u, -n x u}``.
Per face ``f`` we fix a frame ``(e1_f, e2_f)`` (first edge, ``n_f x e1_f``) and write a
representative direction as the angle ``alpha_f``; the 4-fold symmetry is removed by
the power representation ``z_f = exp(4 i alpha_f)`` (Palacios and Zhang 2007,
Knoeppel et al. 2013), in which a cross is a single complex number.

Energy
------
For two faces ``f, g`` sharing an edge with direction ``t`` (one common unit vector),
let ``theta_f`` and ``theta_g`` be the angles of ``t`` in the two frames. Unfolding
the pair into a plane about the edge (Levi-Civita transport) maps the angle
``alpha`` in ``f`` to ``alpha + rho_fg`` in ``g`` with ``rho_fg = theta_g - theta_f``,
so the transported power is ``r_fg z_f`` with ``r_fg = exp(4 i rho_fg)``. The
minimised energy is

    E(z) = sum_edges w_e |z_g - r_fg z_f|^2  +  sum_f a_f |z_f - q_f|^2

* ``w_e = |e| / |c_f - c_g|`` (primal edge length over centroid distance): the
  face-based discrete Dirichlet energy ``int |grad z|^2``, dimensionless, clipped
  to :data:`EDGE_WEIGHT_RANGE` for sliver triangles.
* The alignment term sums soft targets ``q = exp(4 i phi)`` (``phi`` the target
  angle in the face frame) with weights ``a``; several targets on one face add up
  (``a_f = sum_k a_k``, ``a_f q_f = sum_k a_k q_k``):

  - curvature: ``phi`` the angle of the principal direction ``d1`` from
    :mod:`crossgen.curvature`, weight ``curvature_weight * s_f * A_f / A_total``
    with ``s_f = |k1 - k2| / (|k1| + |k2|)`` (0 where the surface is flat), so the
    balance with smoothness does not depend on mesh resolution: the field follows
    curvature over a length of about ``sqrt(A_total / curvature_weight)``;
    optionally times ``min(1, (|k1| + |k2|) / floor)`` (``curvature_floor``), which
    fades the target out on flat parts, where the curvature is round-off and ``s_f``
    the ratio of two round-off numbers;
  - sharp feature edges (dihedral angle above ``feature_angle_deg``): both faces get
    the edge direction with weight ``feature_weight`` per face;
  - open boundaries: the face of a boundary edge gets its direction with weight
    ``boundary_weight``.

Derivation of the solve: ``E`` is a Hermitian quadratic form. Expanding,
``|z_g - r z_f|^2 = |z_g|^2 + |z_f|^2 - 2 Re(conj(z_g) r z_f)``, so
``E = z^H (L + A) z - 2 Re(z^H A q) + const`` with the connection Laplacian
``L_ff += w, L_gg += w, L_gf = -w r, L_fg = -w conj(r)`` and ``A = diag(a)``.
Setting the Wirtinger gradient to zero gives the single sparse Hermitian positive
definite system ``(L + A) z = A q``, solved once by Jacobi-preconditioned
conjugate gradients started at the targets (:mod:`crossgen._pcg`; linear memory,
unlike a sparse LU whose fill grows fast on large meshes). A connected component
without any alignment target gets the smoothest field instead: the eigenvector
of ``L`` with the smallest eigenvalue, by inverse iteration with a sparse LU
(complex, unpivoted in SuperLU's symmetric mode).
Finally ``alpha_f = arg(z_f) / 4`` and ``u_f = cos(alpha_f) e1_f + sin(alpha_f) e2_f``.

Faces are first oriented consistently per component (:func:`crossgen.mesh.orient_faces`);
the field does not depend on the sign of the normals.
"""

from __future__ import annotations

import logging

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from threadpoolctl import threadpool_limits

from crossgen import curvature, mesh
from crossgen._pcg import pcg_hermitian

log = logging.getLogger(__name__)

TWO_PI = 2.0 * np.pi
# Smoothness weights |e| / |c_f - c_g| are clipped to this range (equilateral: sqrt 3).
# Sliver triangles (CAD STL exports) give weights from 1e-2 to 5e4, and conjugate
# gradients then needs 5x the iterations; clipping leaves the fields on the analytic
# and CAD test meshes unchanged to within their reported precision.
EDGE_WEIGHT_RANGE = (0.1, 10.0)
MAX_ITERATIONS = 20_000  # CG cap; typical solves take 50-300 iterations


def _check_mesh(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return mesh.check_mesh(V, F, "cross field")


def face_frames(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Orthonormal frame per face.

    Returns
    -------
    e1, e2, n : (f, 3) float64
        ``e1`` along the first edge (``V[F[:,1]] - V[F[:,0]]``), ``n`` the unit face
        normal, ``e2 = n x e1``. Degenerate faces get zero vectors.
    """
    V, F = _check_mesh(V, F)
    n = mesh.face_normals(V, F)
    e = V[F[:, 1]] - V[F[:, 0]]
    length = np.linalg.norm(e, axis=1, keepdims=True)
    e1 = np.divide(e, length, out=np.zeros_like(e), where=length > 0)
    return e1, np.cross(n, e1), n


def _angle(vec: np.ndarray, e1: np.ndarray, e2: np.ndarray) -> np.ndarray:
    """Angle of ``vec (m,3)`` in the frames ``e1, e2 (m,3)``."""
    return np.arctan2(np.einsum("ij,ij->i", vec, e2), np.einsum("ij,ij->i", vec, e1))


def _wrap(x: np.ndarray) -> np.ndarray:
    """Principal value in ``[-pi, pi)``."""
    return (x + np.pi) % TWO_PI - np.pi


def feature_edges(V: np.ndarray, F: np.ndarray, angle_deg: float = 30.0) -> np.ndarray:
    """Indices (into :func:`crossgen.mesh.unique_edges`) of sharp manifold edges.

    An edge is sharp when the angle between its two face normals exceeds ``angle_deg``.
    Returns ``(k,) int64``.
    """
    if not 0.0 < angle_deg < 180.0:
        raise ValueError(f"feature angle must be in (0, 180) degrees, got {angle_deg}")
    _, dihedral = mesh.dihedral_angles(V, F)
    return np.flatnonzero(np.nan_to_num(dihedral, nan=0.0) > np.deg2rad(angle_deg))


def feature_edge_alignment(
    V: np.ndarray, F: np.ndarray, u: np.ndarray, angle_deg: float = 30.0
) -> np.ndarray:
    """How well a field follows sharp edges: ``|sin|`` per (feature edge, adjacent face).

    Uses :func:`crossgen.metrics.feature_alignment` on both faces of every edge from
    :func:`feature_edges`; returns ``(2k,) float64`` (empty without sharp edges).
    """
    from crossgen import metrics

    V, F = _check_mesh(V, F)
    edges, ef, _ = mesh.edge_faces(F)
    sharp = feature_edges(V, F, angle_deg)
    t = V[edges[sharp, 1]] - V[edges[sharp, 0]]
    faces = np.concatenate([ef[sharp, 0], ef[sharp, 1]])
    n = mesh.face_normals(V, F)[faces]
    return metrics.feature_alignment(np.asarray(u)[faces], np.concatenate([t, t]), n)


def curvature_fade(k1: np.ndarray, k2: np.ndarray, floor: float) -> np.ndarray:
    """``min(1, (|k1| + |k2|) / floor)`` per face, ``(f,) float64``; ``floor > 0`` absolute."""
    return np.minimum(1.0, (np.abs(k1) + np.abs(k2)) / floor)


def classical_cross_field(
    V: np.ndarray,
    F: np.ndarray,
    *,
    curvature_weight: float = 30000.0,
    feature_angle_deg: float = 30.0,
    feature_weight: float = 50.0,
    boundary_weight: float = 50.0,
    curvature_rings: int = 2,
    solver_rtol: float = 1e-6,
    curvature_floor: float = 0.0,
) -> np.ndarray:
    """Smoothest 4-RoSy field with soft curvature, feature and boundary alignment.

    See the module docstring for the energy and its derivation.

    Parameters
    ----------
    V : (n, 3) float
        Vertex positions.
    F : (f, 3) int
        Triangles; inconsistently oriented faces are flipped internally.
    curvature_weight : float
        Strength of the alignment to principal directions, per unit of area
        fraction, times the anisotropy ``|k1 - k2| / (|k1| + |k2|)``; 0 disables it.
    feature_angle_deg : float
        Dihedral angle (between face normals) above which an edge is a sharp feature.
    feature_weight : float
        Per-face weight pulling the faces of a feature edge to its direction (the
        smoothness weight of one edge of an equilateral triangle is ``sqrt(3)``).
    boundary_weight : float
        Per-face weight pulling faces on open boundaries to the boundary direction.
    curvature_rings : int
        Extra one-ring smoothing passes of the curvature tensors.
    solver_rtol : float
        Relative residual at which the conjugate-gradient solve stops.
    curvature_floor : float
        Curvature below which the curvature target fades out, relative to the shape size
        (times the inverse bounding-box diagonal, as the anisotropy's ``eps``): each face's
        curvature weight is multiplied by ``min(1, (|k1| + |k2|) / floor)``. On flat parts
        the principal curvatures are round-off whose anisotropy ratio is anything, so
        without a floor their faces follow tessellation noise; with one they take their
        directions from curved parts, features and boundaries by smoothness. 0 (the
        default) disables it.

    Returns
    -------
    u : (f, 3) float64
        Unit tangent representative of the cross on each face; the other three
        directions are ``n x u``, ``-u``, ``-n x u``. A degenerate (zero-area) face
        gets an arbitrary unit vector.
    """
    V, F = _check_mesh(V, F)
    for name, value in (
        ("curvature_weight", curvature_weight),
        ("feature_weight", feature_weight),
        ("boundary_weight", boundary_weight),
        ("curvature_floor", curvature_floor),
    ):
        if not (np.isfinite(value) and value >= 0):
            raise ValueError(f"{name} must be a finite number >= 0, got {value}")
    if not 0.0 < feature_angle_deg < 180.0:
        raise ValueError(f"feature angle must be in (0, 180) degrees, got {feature_angle_deg}")
    nf = len(F)
    topology = mesh.edge_faces(F)
    edges, ef, count = topology
    F, _ = mesh.orient_faces(F, topology)  # u does not depend on the normals' sign
    e1, e2, n = face_frames(V, F)
    areas = mesh.face_areas(V, F)
    tvec = V[edges[:, 1]] - V[edges[:, 0]]  # (e, 3) one direction per edge
    tlen = np.linalg.norm(tvec, axis=1)

    # --- smoothness: connection Laplacian over manifold edges
    inner = np.flatnonzero(count == 2)
    f, g = ef[inner, 0], ef[inner, 1]
    rho = _angle(tvec[inner], e1[g], e2[g]) - _angle(tvec[inner], e1[f], e2[f])
    centroids = V[F].mean(axis=1)
    dual = np.linalg.norm(centroids[f] - centroids[g], axis=1)
    w = tlen[inner] / np.maximum(dual, 1e-12 * max(tlen.max(), 1e-300))
    w = np.clip(w, *EDGE_WEIGHT_RANGE)  # sliver triangles: bounded conditioning
    r = np.exp(4j * rho)

    # --- alignment targets
    diag = np.zeros(nf)
    rhs = np.zeros(nf, dtype=np.complex128)

    def add_target(faces: np.ndarray, phi: np.ndarray, weight: np.ndarray) -> None:
        np.add.at(diag, faces, weight)
        np.add.at(rhs, faces, weight * np.exp(4j * phi))

    if curvature_weight > 0:
        k1, k2, d1, _ = curvature.face_curvature(V, F, rings=curvature_rings)
        scale = np.linalg.norm(V.max(axis=0) - V.min(axis=0))
        s = curvature.anisotropy(k1, k2, eps=1e-6 / max(scale, 1e-300))
        weight = curvature_weight * s * areas / max(areas.sum(), 1e-300)
        if curvature_floor > 0:
            weight = weight * curvature_fade(k1, k2, curvature_floor / max(scale, 1e-300))
        add_target(np.arange(nf), _angle(d1, e1, e2), weight)
    cos_dihedral = np.einsum("ij,ij->i", n[f], n[g])  # same test as feature_edges
    sharp = inner[cos_dihedral < np.cos(np.deg2rad(feature_angle_deg))]
    if feature_weight > 0 and len(sharp):
        for side in (0, 1):
            fs = ef[sharp, side]
            add_target(fs, _angle(tvec[sharp], e1[fs], e2[fs]), np.full(len(fs), feature_weight))
    open_edges = np.flatnonzero(count != 2)  # boundary and non-manifold edges
    if boundary_weight > 0 and len(open_edges):
        fs = ef[open_edges, 0]
        add_target(fs, _angle(tvec[open_edges], e1[fs], e2[fs]), np.full(len(fs), boundary_weight))

    # --- assemble (L + A + eps I) and solve once
    rows = np.concatenate([f, g, g, f, np.arange(nf)])
    cols = np.concatenate([f, g, f, g, np.arange(nf)])
    eps = 1e-9 * (w.mean() if len(w) else 1.0)
    vals = np.concatenate([w, w, -w * r, -w * np.conj(r), diag + eps]).astype(np.complex128)
    M = sp.csr_matrix((vals, (rows, cols)), shape=(nf, nf))
    x0 = rhs / (M.diagonal().real)  # start from the targets
    z, iters = pcg_hermitian(M, rhs, x0, rtol=solver_rtol, maxiter=MAX_ITERATIONS)
    log.debug("cross field: %d faces, %d CG iterations", nf, iters)
    if iters >= MAX_ITERATIONS:
        log.warning("cross field: CG stopped at %d iterations before reaching rtol", iters)
    z = _fill_unconstrained(M, z, diag, f, g, nf)

    alpha = np.angle(z) / 4.0
    u = np.cos(alpha)[:, None] * e1 + np.sin(alpha)[:, None] * e2
    # degenerate faces (no frame): any unit vector, their first edge where it exists
    bad = np.linalg.norm(u, axis=1) < 0.5
    if bad.any():
        fallback = V[F[bad, 2]] - V[F[bad, 0]] + e1[bad]
        fallback[np.linalg.norm(fallback, axis=1) == 0] = [1.0, 0.0, 0.0]
        u[bad] = fallback / np.linalg.norm(fallback, axis=1, keepdims=True)
    return u


def _fill_unconstrained(
    M: sp.csr_matrix, z: np.ndarray, diag: np.ndarray, f: np.ndarray, g: np.ndarray, nf: int
) -> np.ndarray:
    """Smoothest field on the connected components that have no alignment target.

    Parameters
    ----------
    M : (nf, nf) complex128 sparse
        ``L + A + eps I`` (Hermitian positive definite, ``eps > 0``).
    z : (nf,) complex128
        The solved field; entries of components without a target are replaced.
    diag : (nf,) float64
        Alignment weights ``a_f``; a component has a target where one of them is ``> 0``.
    f, g : (m,) int
        The two faces of every manifold edge (the face adjacency).
    nf : int
        Number of faces.

    Returns
    -------
    z : (nf,) complex128
        A copy of ``z`` with the free components set to the eigenvector of ``L``
        (restricted to them) with the smallest eigenvalue, by 30 steps of inverse
        iteration from a seeded random start. ``M`` is Hermitian positive definite, so
        SuperLU factors the complex matrix without pivoting in symmetric mode (one
        minimum-degree ordering of ``M + M^T``, the factors stay symmetric in pattern):
        at 60k faces that is about 4x faster than the pivoting LU of the equivalent
        real ``2n x 2n`` system and gives the same iterates (docs/BENCHMARKS.md,
        "Smoothest field speed (session 9)").
    """
    adj = sp.coo_matrix((np.ones(len(f)), (f, g)), shape=(nf, nf))
    ncomp, label = sp.csgraph.connected_components(adj, directed=False)
    has_target = np.bincount(label, weights=diag, minlength=ncomp) > 0
    free = np.flatnonzero(~has_target[label])
    if not len(free):
        return z
    sub = M[free][:, free].tocsc()
    # SuperLU's BLAS calls are small: with OpenBLAS's default threads they cost more in
    # thread hand-offs than they gain, most on a busy machine (docs/BENCHMARKS.md, field)
    with threadpool_limits(limits=1, user_api="blas"):
        lu = spla.splu(
            sub,
            permc_spec="MMD_AT_PLUS_A",
            diag_pivot_thresh=0.0,
            options={"SymmetricMode": True},
        )
        # the start of the former real-form iteration, [Re; Im], so the iterates match it
        x = np.random.default_rng(0).standard_normal(2 * len(free))
        x = x[: len(free)] + 1j * x[len(free) :]
        for _ in range(30):
            x = lu.solve(x)
            x /= np.linalg.norm(x)
    z = z.copy()
    z[free] = x
    return z


def singularities(V: np.ndarray, F: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Singular vertices of a per-face cross field and their indices in quarters.

    For an interior vertex ``v`` the faces around it are visited counter-clockwise.
    Crossing the edge ``{v, w}`` from face ``g`` to face ``f`` (``f`` holds the
    half-edge ``v -> w``), the field turns, relative to parallel transport, by
    ``delta = wrap(4 alpha_f - 4 (alpha_g + rho_gf)) / 4`` (``wrap`` to ``[-pi, pi)``:
    the matching with the smallest period jump). The index in quarters is

        index_v = (sum_ring 4 delta + 4 K_v) / (2 pi),   K_v = 2 pi - sum of corner angles,

    an integer because the holonomy of the ring equals the angle defect ``K_v``. Every
    interior edge adds ``+4 delta`` at one end and ``-4 delta`` at the other, so on a
    closed mesh the indices sum to ``4 chi`` by Gauss-Bonnet. Faces are oriented
    consistently first (the index does not depend on the orientation); vertices on
    open, non-manifold or non-orientable edges are excluded.

    Parameters
    ----------
    V : (n, 3) float
    F : (f, 3) int
    u : (f, 3) float
        Cross field representative per face (projected into the face plane).

    Returns
    -------
    vertex_ids : (s,) int64
        Vertices with a non-zero index, sorted.
    index : (s,) int64
        Index in quarters (``+1`` is a 1/4 singularity, as at the 8 corners of a cube).
    """
    V, F = _check_mesh(V, F)
    u = np.asarray(u, dtype=np.float64)
    if u.shape != F.shape:
        raise ValueError(f"u must be (f, 3) with f = {len(F)}, got shape {u.shape}")
    raw = vertex_indices(V, F, u)
    valid = ~np.isnan(raw)
    index = np.zeros(len(V), dtype=np.int64)
    index[valid] = np.rint(raw[valid]).astype(np.int64)
    ids = np.flatnonzero(index != 0)
    return ids.astype(np.int64), index[ids]


def vertex_indices(V: np.ndarray, F: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Unrounded index in quarters per vertex, ``(n,) float64``; ``nan`` where excluded.

    See :func:`singularities`. Up to round-off the values are integers; the test
    suite checks that, which validates the connection and orientation handling.
    """
    V, F = _check_mesh(V, F)
    topology = mesh.edge_faces(F)
    edges, ef, count = topology
    F, _ = mesh.orient_faces(F, topology)  # indices do not depend on the orientation
    e1, e2, _ = face_frames(V, F)
    alpha = _angle(np.asarray(u, dtype=np.float64), e1, e2)
    nv = len(V)
    excluded = np.zeros(nv, dtype=bool)
    excluded[edges[count != 2].reshape(-1)] = True
    inner = np.flatnonzero(count == 2)
    f, g = ef[inner, 0], ef[inner, 1]
    lo, hi = edges[inner, 0], edges[inner, 1]
    swap = ~_has_half_edge(F[f], lo, hi)  # after flipping, f must again hold lo -> hi
    f, g = np.where(swap, g, f), np.where(swap, f, g)
    # f must hold lo -> hi and g hi -> lo; otherwise orientation is inconsistent
    forward_f = _has_half_edge(F[f], lo, hi)
    forward_g = _has_half_edge(F[g], hi, lo)
    bad = ~(forward_f & forward_g)
    excluded[lo[bad]] = True
    excluded[hi[bad]] = True
    tvec = V[hi] - V[lo]
    rho_gf = _angle(tvec, e1[f], e2[f]) - _angle(tvec, e1[g], e2[g])
    delta4 = _wrap(4.0 * alpha[f] - 4.0 * (alpha[g] + rho_gf))
    delta4[bad] = 0.0
    total = np.bincount(lo, delta4, nv) - np.bincount(hi, delta4, nv)
    defect = mesh.angle_defects(V, F)
    raw = (total + 4.0 * defect) / TWO_PI
    used = np.bincount(F.reshape(-1), minlength=nv) > 0
    raw[excluded | ~used] = np.nan
    return raw


def _has_half_edge(tri: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Whether each triangle ``tri (m,3)`` contains the directed edge ``a -> b``."""
    out = np.zeros(len(tri), dtype=bool)
    for k in range(3):
        out |= (tri[:, k] == a) & (tri[:, (k + 1) % 3] == b)
    return out
