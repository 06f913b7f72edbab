"""Tests of the cross-field section of crossgen.metrics."""

from __future__ import annotations

import numpy as np
import pytest

from crossgen import metrics

D1 = np.array([[1.0, 0.0, 0.0]])
D2 = np.array([[0.0, 1.0, 0.0]])


def _at(theta: np.ndarray) -> np.ndarray:
    return np.stack([np.cos(theta), np.sin(theta), np.zeros_like(theta)], axis=1)


def test_angular_error_symmetry_and_range():
    theta = np.array([0.0, np.pi / 2, np.pi, -np.pi / 2, np.pi / 4, 0.01])
    n = len(theta)
    ae = metrics.angular_error(_at(theta), np.repeat(D1, n, 0), np.repeat(D2, n, 0))
    # any of the four cross directions has zero error; 45 degrees is the maximum
    assert np.allclose(ae[:4], 0.0, atol=1e-15)
    assert ae[4] == pytest.approx(np.sqrt(2) - 1)
    assert ae[5] == pytest.approx(0.01, rel=0.02)  # ~ the angle for small angles


def test_angular_error_random_field_mean():
    rng = np.random.default_rng(0)
    theta = rng.uniform(0, 2 * np.pi, 200_000)
    n = len(theta)
    ae = metrics.angular_error(_at(theta), np.repeat(D1, n, 0), np.repeat(D2, n, 0))
    assert ae.mean() == pytest.approx(4 / np.pi - 1, abs=2e-3)


def test_angular_error_projects_onto_tangent_plane():
    a = np.array([[1.0, 0.0, 5.0]]) / np.sqrt(26)  # off-plane component is ignored
    assert metrics.angular_error(a, D1, D2)[0] == pytest.approx(0.0, abs=1e-15)


def test_angular_error_validates():
    with pytest.raises(ValueError, match="d1 has 1 rows"):
        metrics.angular_error(np.zeros((2, 3)), D1, D2)
    with pytest.raises(ValueError, match="NaN"):
        metrics.angular_error(np.full((1, 3), np.nan), D1, D2)


def test_anisotropic_mask_and_summary():
    k1 = np.array([1.0, 1.0, 1.0, 0.0])
    k2 = np.array([1.0, 0.95, 0.5, 0.0])
    mask = metrics.anisotropic_mask(k1, k2)
    # |k1-k2|/(|k1|+|k2|): 0, 0.026, 0.33, undefined -> 0
    assert mask.tolist() == [False, False, True, False]
    a = _at(np.array([0.0, 0.3, 0.1, 0.0]))
    s = metrics.ae_summary(a, np.repeat(D1, 4, 0), np.repeat(D2, 4, 0), k1, k2)
    assert s["n_aniso"] == 1
    assert s["ae_aniso"] == pytest.approx(np.cos(0.1) + np.sin(0.1) - 1)
    with pytest.raises(ValueError, match="equal length"):
        metrics.anisotropic_mask(k1, k2[:2])


def test_singularity_summary():
    s = metrics.singularity_summary(np.array([1, 1, -1, 1, 2, 1, 1, 1, 1]), euler=2)
    assert s["count"] == 9 and s["negative"] == 1 and s["sum_quarters"] == 8
    assert s["by_index"] == {-1: 1, 1: 7, 2: 1}
    assert s["sum_ok"] is True
    assert metrics.singularity_summary(np.array([], dtype=int), euler=0)["sum_ok"] is True
    assert metrics.singularity_summary(np.array([1]), euler=0)["sum_ok"] is False


def test_feature_alignment():
    n = np.repeat([[0.0, 0.0, 1.0]], 3, 0)
    t = np.repeat([[1.0, 0.0, 0.0]], 3, 0)
    u = _at(np.array([0.0, np.pi / 2, 0.2]))
    s = metrics.feature_alignment(u, t, n)
    assert np.allclose(s, [0.0, 0.0, np.sin(0.2)], atol=1e-12)
