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
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from crossgen import mesh


def _rotation_rate(V: np.ndarray, F: np.ndarray, u: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Per-face rotation-rate vector ``W (f, 3)`` of the cross field (tangent to each face)."""
    E, ef, count = mesh.edge_faces(F)
    inner = np.flatnonzero(count == 2)
    f, g = ef[inner, 0], ef[inner, 1]
    e = V[E[inner, 1]] - V[E[inner, 0]]
    e /= np.maximum(np.linalg.norm(e, axis=1, keepdims=True), 1e-30)

    def angle(face: np.ndarray) -> np.ndarray:
        side = np.cross(n[face], e)
        return np.arctan2(np.einsum("ij,ij->i", u[face], side), np.einsum("ij,ij->i", u[face], e))

    quarter = 0.5 * np.pi
    delta = angle(g) - angle(f)
    delta = (delta + 0.5 * quarter) % quarter - 0.5 * quarter  # (-45, 45] degrees
    c = V[F].mean(axis=1)
    d = c[g] - c[f]
    # normal equations per face: sum d d^T W = sum d delta, d in the face plane
    M = np.zeros((len(F), 3, 3))
    b = np.zeros((len(F), 3))
    for face, dd, dl in ((f, d, delta), (g, -d, -delta)):
        dp = dd - n[face] * np.einsum("ij,ij->i", dd, n[face])[:, None]
        np.add.at(M, face, dp[:, :, None] * dp[:, None, :])
        np.add.at(b, face, dp * dl[:, None])
    reg = 1e-3 * float(np.mean(np.einsum("ij,ij->i", d, d))) if len(d) else 1.0
    M += reg * (np.eye(3)[None] + 1e3 * n[:, :, None] * n[:, None, :])  # no normal component
    return np.linalg.solve(M, b[:, :, None])[:, :, 0]


def gradient_matrix(V: np.ndarray, F: np.ndarray) -> tuple[sp.csr_matrix, np.ndarray]:
    """Per-face gradient of piecewise-linear functions: ``D (3f, n)`` and face areas ``(f,)``.

    Rows ``3 t + c`` hold coordinate ``c`` of the gradient on face ``t``.
    """
    n = mesh.face_normals(V, F)
    area = mesh.face_areas(V, F)
    rows, cols, vals = [], [], []
    for k in range(3):
        i, j, l = F[:, k], F[:, (k + 1) % 3], F[:, (k + 2) % 3]
        grad = np.cross(n, V[l] - V[j]) / np.maximum(2.0 * area, 1e-30)[:, None]  # (f, 3)
        for c in range(3):
            rows.append(3 * np.arange(len(F)) + c)
            cols.append(i)
            vals.append(grad[:, c])
    D = sp.csr_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
        shape=(3 * len(F), len(V)),
    )
    return D, area


def conformal_scale(V: np.ndarray, F: np.ndarray, u: np.ndarray, clamp: float = 0.6) -> np.ndarray:
    """Log-scale ``phi (n,)`` per vertex, zero mean by area, clamped to ``[-clamp, clamp]``.

    Parameters
    ----------
    V : (n, 3) float64
    F : (f, 3) int64
    u : (f, 3) float64
        Unit tangent cross representative per face.
    clamp : float
        Largest |phi| kept (``exp(0.6)`` = 1.8 times the mean size).
    """
    n = mesh.face_normals(V, F)
    W = _rotation_rate(V, F, u, n)
    G = -np.cross(n, W)  # target gradient of phi per face
    D, area = gradient_matrix(V, F)
    A3 = sp.diags(np.repeat(area, 3))
    L = (D.T @ A3 @ D).tocsc()
    vert_area = np.bincount(F.ravel(), weights=np.repeat(area / 3.0, 3), minlength=len(V))
    eps = 1e-6 * float(L.diagonal().mean()) / max(float(vert_area.mean()), 1e-30)
    rhs = D.T @ (A3 @ G.reshape(-1))
    phi = spla.spsolve((L + eps * sp.diags(vert_area)).tocsc(), rhs)
    phi -= np.sum(phi * vert_area) / max(vert_area.sum(), 1e-30)
    return np.clip(phi, -clamp, clamp)
