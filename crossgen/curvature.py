"""curvature.py: principal curvatures and directions on triangle meshes.

The estimator follows Rusinkiewicz (2004, "Estimating curvatures and their
derivatives on triangle meshes"): per face, the second fundamental form
``II`` (2x2, symmetric) is fitted by least squares to the change of the vertex
normals along the three edges, ``II [e.t1, e.t2] = [dn.t1, dn.t2]`` for each
edge ``e`` with normal difference ``dn`` in a face frame ``(t1, t2)``. Each face
tensor is lifted to 3D, ``T_f = [t1 t2] II [t1 t2]^T``, averaged to vertices with
face-area weights, projected onto the vertex tangent plane ``P T P``
(``P = I - n n^T``; the projection replaces Rusinkiewicz's frame rotation, equal to
first order in the angle between neighbouring normals) and diagonalised.
Optionally the vertex tensors are averaged over ``rings`` more one-rings, which
widens the support for noisy or sliver-rich meshes.

Sign convention: with outward normals a convex surface has positive curvature
(a sphere of radius ``r`` gives ``k1 = k2 = 1 / r``). ``k1 >= k2`` algebraically,
``d1`` is the direction of ``k1``, ``d2 = n x d1``.
"""

from __future__ import annotations

import numpy as np

from crossgen import mesh


def _check_mesh(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return mesh.check_mesh(V, F, "curvature")


def face_shape_tensors(V: np.ndarray, F: np.ndarray, vn: np.ndarray | None = None) -> np.ndarray:
    """Per-face shape operator as a symmetric 3D tensor.

    Parameters
    ----------
    V : (n, 3) float
    F : (f, 3) int
    vn : (n, 3) float, optional
        Unit vertex normals; Max-weighted normals by default (see
        :func:`crossgen.mesh.vertex_normals`: with angle weights the direction error
        on marching-cubes meshes is several times larger).

    Returns
    -------
    T : (f, 3, 3) float64
        ``T_f = B II B^T`` with ``B = [t1 t2]`` the face frame, so that
        ``T_f x`` is the change of the normal along a tangent step ``x``.
    """
    V, F = _check_mesh(V, F)
    if vn is None:
        vn = mesh.vertex_normals(V, F, weighting="max")
    p = V[F]  # (f, 3, 3) corner positions
    nv = vn[F]  # (f, 3, 3) corner normals
    e = p[:, [2, 0, 1]] - p[:, [1, 2, 0]]  # (f, 3 edges, 3) edge i opposite corner i
    dn = nv[:, [2, 0, 1]] - nv[:, [1, 2, 0]]
    fn = mesh.face_normals(V, F)
    t1 = e[:, 2] / np.maximum(np.linalg.norm(e[:, 2], axis=1, keepdims=True), 1e-300)
    t2 = np.cross(fn, t1)
    x = np.einsum("fec,fc->fe", e, t1)  # (f, 3)
    y = np.einsum("fec,fc->fe", e, t2)
    u = np.einsum("fec,fc->fe", dn, t1)
    v = np.einsum("fec,fc->fe", dn, t2)
    # rows per edge: [x y 0] (a b c) = u ; [0 x y] (a b c) = v  -> normal equations
    ata = np.zeros((len(F), 3, 3))
    ata[:, 0, 0] = (x * x).sum(1)
    ata[:, 0, 1] = ata[:, 1, 0] = (x * y).sum(1)
    ata[:, 1, 1] = (x * x + y * y).sum(1)
    ata[:, 1, 2] = ata[:, 2, 1] = (x * y).sum(1)
    ata[:, 2, 2] = (y * y).sum(1)
    atb = np.stack([(x * u).sum(1), (y * u + x * v).sum(1), (y * v).sum(1)], axis=1)
    ok = np.linalg.det(ata) > 1e-30 * np.maximum(np.abs(ata).max(axis=(1, 2)), 1e-300) ** 3
    abc = np.zeros((len(F), 3))
    abc[ok] = np.linalg.solve(ata[ok], atb[ok][..., None])[..., 0]
    a, b, c = abc.T
    T = (
        a[:, None, None] * t1[:, :, None] * t1[:, None, :]
        + b[:, None, None] * (t1[:, :, None] * t2[:, None, :] + t2[:, :, None] * t1[:, None, :])
        + c[:, None, None] * t2[:, :, None] * t2[:, None, :]
    )
    return T


def _eig_tangent(T: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, ...]:
    """Principal curvatures/directions of tensors ``T (m,3,3)`` in planes normal to ``n (m,3)``."""
    ref = np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    b1 = np.cross(n, ref)
    b1 /= np.maximum(np.linalg.norm(b1, axis=1, keepdims=True), 1e-300)
    b2 = np.cross(n, b1)
    s11 = np.einsum("mi,mij,mj->m", b1, T, b1)
    s22 = np.einsum("mi,mij,mj->m", b2, T, b2)
    s12 = 0.5 * (np.einsum("mi,mij,mj->m", b1, T, b2) + np.einsum("mi,mij,mj->m", b2, T, b1))
    mean = 0.5 * (s11 + s22)
    rad = np.sqrt(0.25 * (s11 - s22) ** 2 + s12**2)
    k1, k2 = mean + rad, mean - rad
    phi = 0.5 * np.arctan2(2.0 * s12, s11 - s22)  # angle of the k1 direction
    d1 = np.cos(phi)[:, None] * b1 + np.sin(phi)[:, None] * b2
    d2 = np.cross(n, d1)
    return k1, k2, d1, d2


def _smooth_vertex_tensors(T: np.ndarray, F: np.ndarray, rings: int) -> np.ndarray:
    if rings <= 0:
        return T
    import scipy.sparse as sp

    indptr, nbr = mesh.vertex_neighbors(F, len(T))
    n = len(T)
    A = sp.csr_matrix((np.ones(len(nbr)), nbr, indptr), shape=(n, n)) + sp.identity(n)
    A = sp.diags(1.0 / np.asarray(A.sum(axis=1)).ravel()) @ A
    T9 = T.reshape(n, 9)
    for _ in range(rings):
        T9 = A @ T9
    return T9.reshape(n, 3, 3)


def vertex_curvature(
    V: np.ndarray, F: np.ndarray, *, rings: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Principal curvatures and directions per vertex.

    Parameters
    ----------
    V : (n, 3) float
    F : (f, 3) int
    rings : int
        Extra one-ring averaging passes of the vertex tensors (0: Rusinkiewicz's
        one-ring estimate).

    Returns
    -------
    k1, k2 : (n,) float64
        Principal curvatures, ``k1 >= k2``.
    d1, d2 : (n, 3) float64
        Unit principal directions, tangent to the vertex normal, ``d2 = n x d1``.
    """
    V, F = _check_mesh(V, F)
    vn = mesh.vertex_normals(V, F, weighting="max")
    Tv = _vertex_tensors(V, F, vn, rings)
    return _eig_tangent(Tv, vn)


def _vertex_tensors(V: np.ndarray, F: np.ndarray, vn: np.ndarray, rings: int) -> np.ndarray:
    Tf = face_shape_tensors(V, F, vn) * mesh.face_areas(V, F)[:, None, None]
    flat = F.reshape(-1)
    area = np.bincount(flat, np.repeat(mesh.face_areas(V, F), 3), len(V))
    Tv = np.zeros((len(V), 9))
    Tf9 = Tf.reshape(len(F), 9)
    for c in range(9):
        Tv[:, c] = np.bincount(flat, np.repeat(Tf9[:, c], 3), len(V))
    Tv = Tv.reshape(-1, 3, 3) / np.maximum(area, 1e-300)[:, None, None]
    return _smooth_vertex_tensors(Tv, F, rings)


def face_curvature(
    V: np.ndarray, F: np.ndarray, *, rings: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Principal curvatures and directions per face.

    The three vertex tensors of each face (see :func:`vertex_curvature`) are
    averaged and diagonalised in the face plane.

    Returns
    -------
    k1, k2 : (f,) float64
        ``k1 >= k2``.
    d1, d2 : (f, 3) float64
        Unit directions in the face plane, ``d2 = n_f x d1``.
    """
    V, F = _check_mesh(V, F)
    vn = mesh.vertex_normals(V, F, weighting="max")
    Tv = _vertex_tensors(V, F, vn, rings)
    Tf = Tv[F].mean(axis=1)
    return _eig_tangent(Tf, mesh.face_normals(V, F))


def anisotropy(k1: np.ndarray, k2: np.ndarray, eps: float = 1e-12) -> np.ndarray:
    """``|k1 - k2| / (|k1| + |k2|)`` in ``[0, 1]``; 0 where both vanish (``(n,)`` float64)."""
    k1, k2 = np.asarray(k1, dtype=np.float64), np.asarray(k2, dtype=np.float64)
    den = np.abs(k1) + np.abs(k2)
    return np.divide(np.abs(k1 - k2), den, out=np.zeros_like(den), where=den > eps)


def igl_vertex_curvature(
    V: np.ndarray, F: np.ndarray, *, radius: int = 5
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """libigl ``principal_curvature`` (quadric fitting), the baseline for comparisons.

    Needs the ``bench`` extra (package ``libigl``), imported only here.

    Returns
    -------
    k1, k2 : (n,) float64
        ``k1 >= k2`` (libigl's maximal and minimal curvature).
    d1, d2 : (n, 3) float64
        Unit directions of ``k1`` and ``k2``.
    """
    V, F = _check_mesh(V, F)
    try:
        import igl
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ValueError("libigl is not installed: pip install 'crossgen[bench]'") from exc
    out = igl.principal_curvature(V, F, radius)
    pd1, pd2, pv1, pv2 = out[:4]
    pd1 = np.asarray(pd1, dtype=np.float64)
    pd2 = np.asarray(pd2, dtype=np.float64)
    pv1, pv2 = np.asarray(pv1, dtype=np.float64), np.asarray(pv2, dtype=np.float64)
    swap = pv2 > pv1
    k1, k2 = np.where(swap, pv2, pv1), np.where(swap, pv1, pv2)
    d1 = np.where(swap[:, None], pd2, pd1)
    d2 = np.where(swap[:, None], pd1, pd2)
    d1 /= np.maximum(np.linalg.norm(d1, axis=1, keepdims=True), 1e-300)
    d2 /= np.maximum(np.linalg.norm(d2, axis=1, keepdims=True), 1e-300)
    return k1, k2, d1, d2
