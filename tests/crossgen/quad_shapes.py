"""Shapes shared by the quad tests: a triangle torus with its principal field, a regular quad
torus, and analytic shapes with their classical cross field (computed once per session)."""

from __future__ import annotations

from functools import cache

import numpy as np

from crossgen import analytic, field


def _torus_points(R: float, r: float, nu: int, nv: int) -> np.ndarray:
    """``(nu nv, 3)`` grid points of the torus, index ``i nv + j`` (toroidal ``i``)."""
    a = np.linspace(0, 2 * np.pi, nu, endpoint=False)
    b = np.linspace(0, 2 * np.pi, nv, endpoint=False)
    A, B = np.meshgrid(a, b, indexing="ij")
    ring = R + r * np.cos(B)
    return np.stack([ring * np.cos(A), ring * np.sin(A), r * np.sin(B)], -1).reshape(-1, 3)


def _torus_cells(nu: int, nv: int) -> tuple[np.ndarray, ...]:
    """Corner indices ``v00, v10, v11, v01 (nu, nv)`` of the grid cells, counter-clockwise."""
    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    v00, v01 = i * nv + j, i * nv + (j + 1) % nv
    v10, v11 = ((i + 1) % nu) * nv + j, ((i + 1) % nu) * nv + (j + 1) % nv
    return v00, v10, v11, v01


def torus(R: float = 1.0, r: float = 0.4, nu: int = 200, nv: int = 80):
    """Grid torus ``V (n, 3), F (f, 3)`` with outward faces and its exact principal (toroidal)
    direction per face ``u (f, 3)``."""
    V = _torus_points(R, r, nu, nv)
    v00, v10, v11, v01 = _torus_cells(nu, nv)
    F = np.concatenate(
        [np.stack([v00, v10, v11], -1).reshape(-1, 3), np.stack([v00, v11, v01], -1).reshape(-1, 3)]
    )
    c = V[F].mean(axis=1)
    ang = np.arctan2(c[:, 1], c[:, 0])
    u = np.stack([-np.sin(ang), np.cos(ang), np.zeros_like(ang)], -1)
    return V, F, u


def torus_grid(nu: int = 24, nv: int = 12, R: float = 1.0, r: float = 0.4):
    """Regular quad torus (every vertex valence 4): a list of ``(4,)`` faces, counter-clockwise
    from outside, and the points ``P (nu nv, 3)``."""
    cells = np.stack(_torus_cells(nu, nv), -1).reshape(-1, 4)
    return list(cells), _torus_points(R, r, nu, nv)


@cache
def analytic_field(name: str, faces: int = 8000):
    """``V (n, 3), F (f, 3), u (f, 3)``: an analytic shape (seed 0) and its classical field,
    read-only (shared by every test that asks for the same shape)."""
    s = analytic.make_shape(name, faces=faces, seed=0)
    V, F = np.array(s.V, dtype=np.float64), np.array(s.F)
    u = field.classical_cross_field(V, F)
    for a in (V, F, u):
        a.setflags(write=False)
    return V, F, u
