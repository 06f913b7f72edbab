"""Tests of crossgen.surface: marching cubes restricted to the occupied shell."""

from __future__ import annotations

import numpy as np
import pytest

from crossgen import mesh, sparse, surface

RADIUS = 0.3


def _sphere_sdf(p: np.ndarray) -> np.ndarray:
    return np.linalg.norm(p, axis=1) - RADIUS


def _shell_voxels(res: int) -> np.ndarray:
    """Voxels whose centre lies within one voxel of the sphere."""
    g = np.arange(res)
    c = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
    d = np.abs(_sphere_sdf(sparse.voxel_centers(c, res)))
    return c[d < 1.0 / res].astype(np.int32)


def _edge_counts(F: np.ndarray) -> np.ndarray:
    e = np.sort(F[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    return counts


@pytest.mark.parametrize(("res", "factor"), [(16, 1), (16, 2), (32, 2)])
def test_sphere_is_closed_accurate_and_outward(res: int, factor: int) -> None:
    coords = _shell_voxels(res)
    V, F = surface.extract_shell_surface(_sphere_sdf, coords, res, factor=factor)
    assert V.dtype == np.float64 and F.dtype == np.int64 and len(F) > 100
    # vertices interpolate an exact distance function: close to the sphere
    assert np.abs(np.linalg.norm(V, axis=1) - RADIUS).max() < 0.5 / (res * factor)
    # closed 2-manifold: each edge in exactly two faces
    assert np.all(_edge_counts(F) == 2)
    # normals point away from the centre
    n = mesh.face_normals(V, F)
    assert (np.einsum("ij,ij->i", n, V[F].mean(axis=1)) > 0).mean() > 0.99


def test_samples_stay_in_the_shell() -> None:
    res, factor = 32, 2
    coords = _shell_voxels(res)
    _, vmask, cmask, pts = surface.shell_grid(coords, res, factor, dilation=1)
    full = (res * factor + 1) ** 3
    assert len(pts) < 0.5 * full  # only the shell, not the whole cube
    # every sample is within the dilated shell: |sdf| bounded by ~2.5 voxels
    assert np.abs(_sphere_sdf(pts)).max() < 2.5 * np.sqrt(3) / res
    assert cmask.sum() < vmask.sum()


def test_nan_values_are_skipped() -> None:
    res = 16
    coords = _shell_voxels(res)

    def half_defined(p: np.ndarray) -> np.ndarray:
        d = _sphere_sdf(p)
        return np.where(p[:, 0] > 0.0, d, np.nan)

    V, F = surface.extract_shell_surface(half_defined, coords, res, factor=2)
    assert len(F) > 0
    assert V[:, 0].min() > -1e-9  # nothing produced where the SDF is undefined
    # the cut leaves an open boundary, everything else is 2-manifold
    assert set(np.unique(_edge_counts(F))) <= {1, 2}


def test_no_crossing_gives_empty_mesh() -> None:
    coords = _shell_voxels(16)
    V, F = surface.extract_shell_surface(lambda p: np.ones(len(p)), coords, 16)
    assert V.shape == (0, 3) and F.shape == (0, 3)


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="no occupied voxels"):
        surface.extract_shell_surface(_sphere_sdf, np.zeros((0, 3), int), 16)
    with pytest.raises(ValueError, match="factor"):
        surface.shell_grid(_shell_voxels(8), 8, factor=0)
    with pytest.raises(ValueError, match="returned"):
        surface.extract_shell_surface(lambda p: np.zeros(3), _shell_voxels(8), 8)
