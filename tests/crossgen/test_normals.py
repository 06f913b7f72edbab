"""Tests of crossgen.normals: PCA normals and their consistent outward orientation."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from crossgen import io, normals, sample

# Closed meshes from every category of the shared set (3dprint, cad, organic, primitive, object).
CLOSED = [
    "3dprint/final_thesis__partitioning__gear_spur1.stl",
    "3dprint/final_thesis__partitioning__vase.stl",
    "cad/libigl-tutorial-data__fandisk.off",
    "cad/meshes__hammer.obj",
    "cad/libigl-tutorial-data__screwdriver.off",
    "organic/pmp-data__bunny.off",
    "organic/libigl-tests-data__fertility.off",
    "organic/common-3d-test-models__horse.ply",
    "organic/meshes__armadillo.obj",
    "primitive/NeurCross__doubletorus.ply",
    "primitive/libigl-tests-data__3holes.off",
    "object/libigl-tutorial-data__bumpy-cube.obj",
    "object/libigl-tests-data__decimated-knight.obj",
]


def signed_volume(V: np.ndarray, F: np.ndarray) -> float:
    return float(np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum() / 6)


@pytest.mark.parametrize("name", CLOSED)
def test_estimated_normals_agree_in_sign_with_the_outward_mesh_normals(name, meshes_dir):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        shape = io.load(meshes_dir / name)
    V, F = shape.vertices, shape.faces
    points, true_normals, _ = sample.sample_surface(V, F, 20_000, seed=0)
    # the reference is the outward normal: some files (horse.ply) are wound inward
    true_normals *= np.sign(signed_volume(V, F))
    est = normals.estimate_normals(points)
    assert est.shape == (20_000, 3)
    np.testing.assert_allclose(np.linalg.norm(est, axis=1), 1.0, atol=1e-9)
    agree = float(np.mean(np.einsum("ij,ij->i", est, true_normals) > 0))
    assert agree >= 0.95, f"{name}: {agree:.3f} of normals agree in sign"


def test_sphere_normals_point_exactly_outward():
    rng = np.random.default_rng(1)
    p = rng.normal(size=(5000, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    est = normals.estimate_normals(p * 3.0 + [1.0, -2.0, 0.5])
    assert np.einsum("ij,ij->i", est, p).min() > 0.98


def test_an_open_plane_gets_one_consistent_orientation():
    rng = np.random.default_rng(2)
    p = np.column_stack([rng.random((3000, 2)), 1e-4 * rng.normal(size=3000)])
    est = normals.estimate_normals(p, k=12)
    assert np.abs(est[:, 2]).min() > 0.95
    assert abs(np.sign(est[:, 2]).sum()) == 3000  # all the same side


def test_separate_components_are_each_oriented_outward():
    rng = np.random.default_rng(4)
    p = rng.normal(size=(6000, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    centres = np.repeat([[0.0, 0.0, 0.0], [5.0, 0.0, 0.0]], 3000, axis=0)
    est = normals.estimate_normals(p + centres)
    assert np.einsum("ij,ij->i", est, p).min() > 0.95


def test_pca_normals_are_perpendicular_to_a_tilted_plane():
    rng = np.random.default_rng(5)
    uv = rng.random((400, 2))
    a, b = np.array([1.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0])
    p = uv[:, :1] * a + uv[:, 1:] * b
    idx = np.argsort(((p[:, None] - p[None]) ** 2).sum(-1), axis=1)[:, :10]
    n = normals.pca_normals(p, idx)
    expected = np.cross(a, b) / np.linalg.norm(np.cross(a, b))
    np.testing.assert_allclose(np.abs(n @ expected), 1.0, atol=1e-9)


@pytest.mark.parametrize(
    ("points", "k", "match"),
    [
        (np.zeros((10, 2)), 16, r"\(n, 3\)"),
        (np.zeros((2, 3)), 16, "at least 3 points"),
        (np.full((10, 3), np.nan), 16, "NaN"),
        (np.random.default_rng(0).random((10, 3)), 2, "k must be"),
    ],
)
def test_bad_input_is_rejected(points, k, match):
    with pytest.raises(ValueError, match=match):
        normals.estimate_normals(points, k=k)
