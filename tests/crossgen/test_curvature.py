"""Tests of crossgen.curvature against exact principal curvatures of analytic shapes."""

from __future__ import annotations

import numpy as np
import pytest

from crossgen import analytic, curvature, metrics


@pytest.fixture(scope="module")
def shapes():
    return {n: analytic.make_shape(n, faces=8000, seed=2) for n in ("ellipsoid", "torus")}


@pytest.mark.parametrize("name", ["ellipsoid", "torus"])
def test_vertex_directions_and_values(shapes, name):
    s = shapes[name]
    k1, k2, d1, d2 = s.principal(s.V)
    e1, e2, f1, f2 = curvature.vertex_curvature(s.V, s.F, rings=1)
    summary = metrics.ae_summary(f1, d1, d2, k1, k2)
    assert summary["ae_aniso"] < 0.02  # measured about 0.008 at 8k faces
    scale = np.abs(k1).mean()
    assert np.median(np.abs(e1 - k1)) < 0.05 * scale
    assert np.median(np.abs(e2 - k2)) < 0.05 * scale
    assert (e1 >= e2).all()


def test_face_curvature_is_tangent(shapes):
    from crossgen import mesh

    s = shapes["ellipsoid"]
    k1, k2, d1, d2 = curvature.face_curvature(s.V, s.F)
    n = mesh.face_normals(s.V, s.F)
    assert np.abs((d1 * n).sum(1)).max() < 1e-9
    assert np.allclose(np.cross(n, d1), d2)
    ex = s.principal(s.V[s.F].mean(1))
    assert metrics.ae_summary(d1, ex[2], ex[3], ex[0], ex[1])["ae_aniso"] < 0.03


def test_more_rings_reduce_noise(shapes):
    s = shapes["torus"]
    k1, k2, d1, d2 = s.principal(s.V)
    ae = [
        metrics.angular_error(curvature.vertex_curvature(s.V, s.F, rings=r)[2], d1, d2).mean()
        for r in (0, 2)
    ]
    assert ae[1] < ae[0]


def test_igl_baseline_agrees(shapes):
    s = shapes["torus"]
    k1, k2, d1, d2 = s.principal(s.V)
    g1, g2, gd1, gd2 = curvature.igl_vertex_curvature(s.V, s.F)
    assert (g1 >= g2).all()
    assert metrics.angular_error(gd1, d1, d2).mean() < 0.03


def test_anisotropy():
    a = curvature.anisotropy(np.array([1.0, 1.0, 0.0, 2.0]), np.array([1.0, -1.0, 0.0, 0.0]))
    assert np.allclose(a, [0.0, 1.0, 0.0, 1.0])


def test_bad_input():
    with pytest.raises(ValueError, match="points must be"):
        curvature.vertex_curvature(np.zeros((3, 2)), np.array([[0, 1, 2]]))
    with pytest.raises(ValueError, match="out of range"):
        curvature.face_curvature(np.zeros((3, 3)), np.array([[0, 1, 5]]))
