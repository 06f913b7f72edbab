"""Tests of crossgen.sample: area-uniform surface samples with face normals."""

from __future__ import annotations

import numpy as np
import pytest

from crossgen.mesh import face_normals
from crossgen.sample import sample_surface

# two triangles in different planes, areas 0.5 and 4.5 (ratio 1:9)
V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 3, 1], [0, 0, 4]], dtype=float)
F = np.array([[0, 1, 2], [3, 4, 5]])


def test_same_seed_same_points_different_seed_different_points():
    a = sample_surface(V, F, 100, seed=7)
    b = sample_surface(V, F, 100, seed=7)
    c = sample_surface(V, F, 100, seed=8)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[0], c[0])


def test_points_lie_inside_their_faces_with_the_face_normal():
    points, normals, face = sample_surface(V, F, 2000, seed=0)
    assert points.shape == (2000, 3) and normals.shape == (2000, 3) and face.dtype == np.int64
    np.testing.assert_array_equal(normals, face_normals(V, F)[face])
    a, b, c = (V[F[face, i]] for i in range(3))
    # barycentric coordinates: solve [b-a, c-a] w = p - a in the least squares sense
    m = np.stack([b - a, c - a], axis=2)
    w = np.array([np.linalg.lstsq(m[i], points[i] - a[i], rcond=None)[0] for i in range(200)])
    assert (w >= -1e-12).all() and (w.sum(axis=1) <= 1 + 1e-12).all()
    plane = np.einsum("ij,ij->i", points - a, normals)
    np.testing.assert_allclose(plane, 0.0, atol=1e-12)


def test_faces_are_chosen_in_proportion_to_area():
    _, _, face = sample_surface(V, F, 100_000, seed=1)
    share = np.mean(face == 1)
    # binomial std of the share is 0.00095: 5 sigma
    assert abs(share - 0.9) < 0.005


def test_points_are_uniform_inside_a_triangle():
    points, _, _ = sample_surface(V[:3], F[:1], 100_000, seed=2)
    # the mean of a uniform density is the centroid; x < 0.5 holds 3/4 of the area
    np.testing.assert_allclose(points.mean(axis=0), V[:3].mean(axis=0), atol=0.005)
    assert np.mean(points[:, 0] < 0.5) == pytest.approx(0.75, abs=0.005)


def test_zero_area_faces_are_never_sampled():
    V2 = np.vstack([V, [[2, 0, 0], [3, 0, 0], [4, 0, 0]]])
    F2 = np.vstack([F, [[6, 7, 8]]])
    _, _, face = sample_surface(V2, F2, 10_000, seed=3)
    assert not (face == 2).any()


def test_zero_count_and_bad_input():
    points, normals, face = sample_surface(V, F, 0, seed=0)
    assert points.shape == (0, 3) and normals.shape == (0, 3) and face.shape == (0,)
    with pytest.raises(ValueError, match="count"):
        sample_surface(V, F, -1)
    with pytest.raises(ValueError, match="out of range"):
        sample_surface(V, F + 10, 10)
    with pytest.raises(ValueError, match="positive area"):
        sample_surface(V, np.array([[0, 1, 1]]), 10)
