"""Tests of crossgen.analytic: derivatives, meshing, exact principal directions."""

from __future__ import annotations

import numpy as np
import pytest

from crossgen import analytic, mesh


def _near_surface_points(shape_name: str, n: int = 200, seed: int = 0) -> np.ndarray:
    s = analytic.make_shape(shape_name, faces=2000, seed=seed)
    rng = np.random.default_rng(seed)
    return s.V[rng.choice(len(s.V), n)] @ s.rotation  # object frame


@pytest.mark.parametrize("name", analytic.SHAPES)
def test_gradient_and_hessian_match_finite_differences(name):
    shape = analytic.implicit(name)
    x = _near_surface_points(name) * 1.02  # off the surface too
    f, g, H = shape.derivatives(x)
    assert np.allclose(f, shape.value(x), atol=1e-12)
    h = 1e-6
    for i in range(3):
        step = np.zeros(3)
        step[i] = h
        fd = (shape.value(x + step) - shape.value(x - step)) / (2 * h)
        assert np.allclose(g[:, i], fd, atol=1e-6)
        _, gp, _ = shape.derivatives(x + step)
        _, gm, _ = shape.derivatives(x - step)
        assert np.allclose(H[:, :, i], (gp - gm) / (2 * h), atol=1e-4 * np.abs(H).max())


def test_torus_principal_curvatures_closed_form():
    s = analytic.make_shape("torus", faces=3000, seed=3)
    t = analytic.Torus()
    k1, k2, d1, d2 = s.principal(s.V)
    x = s.project(s.V) @ s.rotation
    rho = np.hypot(x[:, 0], x[:, 1])
    cos_v = (rho - t.R) / t.r
    tube = np.full(len(x), 1.0 / t.r)  # around the tube
    ring = cos_v / (t.R + t.r * cos_v)  # along the ring
    assert np.allclose(k1, np.maximum(tube, ring), atol=1e-6)
    assert np.allclose(k2, np.minimum(tube, ring), atol=1e-6)
    # the ring direction is horizontal: orthogonal to the torus axis (rotated z)
    axis = s.rotation[:, 2]
    assert np.abs(d2 @ axis).max() < 1e-6


@pytest.mark.parametrize("name", analytic.SHAPES)
def test_make_shape(name):
    s = analytic.make_shape(name, faces=4000, seed=5)
    assert abs(len(s.F) - 4000) < 0.1 * 4000
    assert mesh.euler_characteristic(s.F) == s.euler == analytic.EULER[name]
    x = s.V @ s.rotation
    assert np.abs(s.shape.value(x)).max() < 1e-6  # vertices on the surface
    # faces oriented outward
    n = mesh.face_normals(s.V, s.F)
    assert ((n * s.normals(s.V[s.F].mean(1))).sum(1) > 0).mean() > 0.99
    k1, k2, d1, d2 = s.principal(s.V[s.F].mean(1))
    assert (k1 >= k2).all()
    normal = s.normals(s.V[s.F].mean(1))
    assert np.abs((d1 * d2).sum(1)).max() < 1e-9
    assert np.abs((d1 * normal).sum(1)).max() < 1e-9
    assert np.allclose(np.linalg.norm(d1, axis=1), 1.0)


def test_rotation_is_seeded():
    a = analytic.make_shape("ellipsoid", faces=1000, seed=1)
    b = analytic.make_shape("ellipsoid", faces=1000, seed=1)
    c = analytic.make_shape("ellipsoid", faces=1000, seed=2)
    assert np.array_equal(a.V, b.V)
    assert not np.allclose(a.rotation, c.rotation)
    R = c.rotation
    assert np.allclose(R @ R.T, np.eye(3)) and np.linalg.det(R) == pytest.approx(1.0)


def test_bad_arguments():
    with pytest.raises(ValueError, match="unknown analytic shape"):
        analytic.make_shape("teapot")
    with pytest.raises(ValueError, match="faces"):
        analytic.make_shape("torus", faces=10)
    s = analytic.make_shape("torus", faces=1000)
    with pytest.raises(ValueError, match="points must be"):
        s.principal(np.zeros((4, 2)))
