"""Tests of crossgen.normalize: the unit-cube transform and its inverse."""

from __future__ import annotations

import json

import numpy as np
import pytest

from crossgen.normalize import TARGET_SIZE, Normalization


@pytest.fixture
def points() -> np.ndarray:
    rng = np.random.default_rng(0)
    return rng.normal(size=(1000, 3)) * [3.0, 1.0, 0.2] + [10.0, -4.0, 7.0]


def test_fit_centres_the_bounding_box_and_scales_the_longest_side(points):
    norm = Normalization.fit(points)
    q = norm.apply(points)
    lo, hi = q.min(axis=0), q.max(axis=0)
    np.testing.assert_allclose((lo + hi) / 2, 0.0, atol=1e-12)
    assert (hi - lo).max() == pytest.approx(TARGET_SIZE)
    assert np.abs(q).max() <= TARGET_SIZE / 2 + 1e-12


def test_invert_undoes_apply_and_keeps_shapes(points):
    norm = Normalization.fit(points)
    np.testing.assert_allclose(norm.invert(norm.apply(points)), points, atol=1e-12)
    grid = points[:24].reshape(2, 4, 3, 3)
    assert norm.apply(grid).shape == grid.shape


def test_dict_round_trip_through_json(points):
    norm = Normalization.fit(points)
    back = Normalization.from_dict(json.loads(json.dumps(norm.to_dict())))
    np.testing.assert_allclose(back.apply(points), norm.apply(points), atol=1e-12)


def test_single_point_gets_unit_scale():
    norm = Normalization.fit(np.array([[1.0, 2.0, 3.0]]))
    assert norm.scale == 1.0
    np.testing.assert_allclose(norm.apply([[1.0, 2.0, 3.0]]), 0.0)


@pytest.mark.parametrize(
    "d", [{}, {"center": [0, 0], "scale": 1}, {"center": [0, 0, 0], "scale": -1.0},
          {"center": [0, "a", 0], "scale": 1}, {"center": [0, 0, 0], "scale": float("nan")}],
)  # fmt: skip
def test_from_dict_rejects_malformed_input(d):
    with pytest.raises(ValueError, match="normalization"):
        Normalization.from_dict(d)


def test_fit_rejects_nan_and_empty():
    with pytest.raises(ValueError, match="NaN"):
        Normalization.fit(np.array([[0.0, np.nan, 0.0]]))
    with pytest.raises(ValueError, match="empty"):
        Normalization.fit(np.zeros((0, 3)))
