"""surface.py: marching cubes of an SDF restricted to the occupied voxel shell.

The learned SDF is only defined near the surface, inside the voxels the decoder
kept. :func:`extract_shell_surface` samples it on a fine grid only inside those
voxels (dilated by a margin) and runs marching cubes (scikit-image, Lewiner)
with a mask, so no time is spent, and no spurious surface is produced, in the
empty space far from the input.

Grid convention (see :mod:`crossgen.sparse`): voxel ``(i, j, k)`` at resolution
``res`` spans ``[(i, j, k) / res - 0.5, (i, j, k) / res - 0.5 + 1 / res]``; with
``factor`` samples per voxel edge the fine grid vertex ``a`` sits at
``a / (res * factor) - 0.5``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from crossgen import sparse

SDFFunction = Callable[[np.ndarray], np.ndarray]


def _occupancy_crop(coords: np.ndarray, res: int, radius: int) -> tuple[np.ndarray, np.ndarray]:
    """Dense boolean crop of the voxels of ``coords`` dilated by ``radius`` (Chebyshev).

    Returns ``lo (3,) int64`` (voxel index of the crop's first cell) and
    ``occ (X, Y, Z) bool``.
    """
    if radius < 0:
        raise ValueError(f"radius must be >= 0, not {radius}")
    coords = np.asarray(coords, dtype=np.int64).reshape(-1, 3)
    if len(coords) == 0:
        raise ValueError("no occupied voxels: nothing to extract")
    lo = np.maximum(coords.min(axis=0) - radius, 0)
    hi = np.minimum(coords.max(axis=0) + radius + 1, res)
    occ = np.zeros(tuple(hi - lo), dtype=bool)
    occ[tuple((coords - lo).T)] = True
    for axis in range(3):  # separable box dilation, one axis at a time
        grown = occ.copy()
        for shift in range(1, radius + 1):
            src = [slice(None)] * 3
            dst = [slice(None)] * 3
            src[axis], dst[axis] = slice(0, -shift), slice(shift, None)
            grown[tuple(dst)] |= occ[tuple(src)]
            grown[tuple(src)] |= occ[tuple(dst)]
        occ = grown
    return lo, occ


def dilate(coords: np.ndarray, res: int, radius: int = 1) -> np.ndarray:
    """Voxels within Chebyshev distance ``radius`` of ``coords``, inside the grid.

    Parameters
    ----------
    coords : (m, 3) int, in [0, res)
    res : grid resolution
    radius : dilation in voxels, >= 0

    Returns
    -------
    dilated : (d, 3) int64, unique, sorted by key
    """
    lo, occ = _occupancy_crop(coords, res, radius)
    return np.argwhere(occ) + lo


def shell_grid(
    coords: np.ndarray, res: int, factor: int = 2, dilation: int = 1
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Fine-grid sample points and cube mask covering the dilated voxels.

    Parameters
    ----------
    coords : (m, 3) int, occupied voxels at ``res``
    res : grid resolution of ``coords``
    factor : fine samples per voxel edge (fine resolution ``res * factor``)
    dilation : voxels added around ``coords``

    Returns
    -------
    origin : (3,) int64, fine-grid index of the crop's first vertex
    vertex_mask : (X, Y, Z) bool, fine vertices to sample
    cube_mask : (X, Y, Z) bool, cubes (by lower corner) whose 8 corners are all sampled
    points : (k, 3) float64, positions of the ``vertex_mask`` vertices in C order
    """
    if factor < 1:
        raise ValueError(f"factor must be >= 1, not {factor}")
    lo, occ = _occupancy_crop(coords, res, dilation)
    shape = tuple(np.array(occ.shape) * factor + 1)
    cube_mask = np.zeros(shape, dtype=bool)
    fine = occ.repeat(factor, 0).repeat(factor, 1).repeat(factor, 2)  # cubes of kept voxels
    cube_mask[:-1, :-1, :-1] = fine
    vertex_mask = np.zeros(shape, dtype=bool)
    for a, b, c in sparse.CHILD_OFFSETS:  # a vertex is sampled when a kept cube touches it
        vertex_mask[a : shape[0] - 1 + a, b : shape[1] - 1 + b, c : shape[2] - 1 + c] |= fine
    origin = lo * factor
    idx = np.argwhere(vertex_mask)  # (k, 3), C order
    points = (idx + origin) / float(res * factor) - 0.5
    return origin, vertex_mask, cube_mask, points


def extract_shell_surface(
    sdf: SDFFunction,
    coords: np.ndarray,
    res: int,
    *,
    factor: int = 2,
    dilation: int = 1,
) -> tuple[np.ndarray, np.ndarray]:
    """Zero level set of ``sdf`` inside the dilated voxel shell.

    Parameters
    ----------
    sdf : callable, ``(k, 3) float64 points -> (k,) float`` signed distance
        (negative inside); NaN where undefined (cubes touching it are skipped)
    coords : (m, 3) int, occupied voxels at ``res``
    res : grid resolution of ``coords``
    factor : fine samples per voxel edge
    dilation : margin in voxels around ``coords``

    Returns
    -------
    V : (v, 3) float64, vertices in the unit-cube frame
    F : (f, 3) int64, triangles, counter-clockwise seen from outside
        (outward normals for an SDF negative inside)
    """
    from skimage import measure

    res = int(res)
    origin, vertex_mask, cube_mask, points = shell_grid(coords, res, factor, dilation)
    values = np.asarray(sdf(points), dtype=np.float32).reshape(-1)
    if values.shape[0] != len(points):
        raise ValueError(f"sdf returned {values.shape[0]} values for {len(points)} points")
    bad = np.zeros(vertex_mask.shape, dtype=bool)
    bad[~vertex_mask] = True
    bad[vertex_mask] = ~np.isfinite(values)
    # a cube is usable only when all 8 of its corners hold a finite value
    corner_bad = bad.copy()
    for a, b, c in sparse.CHILD_OFFSETS[1:]:
        corner_bad[: bad.shape[0] - a, : bad.shape[1] - b, : bad.shape[2] - c] |= bad[a:, b:, c:]
    cube_mask &= ~corner_bad
    volume = np.ones(vertex_mask.shape, dtype=np.float32)
    volume[vertex_mask] = np.where(np.isfinite(values), values, 1.0)
    if min(volume.shape) < 2 or not cube_mask.any():
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    vol_in = volume[cube_mask]
    if vol_in.min() > 0 or vol_in.max() < 0:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    step = 1.0 / (res * factor)
    # scikit-image's mask entry x gates the cube whose *upper* corner is x (measured)
    sk_mask = np.zeros_like(cube_mask)
    sk_mask[1:, 1:, 1:] = cube_mask[:-1, :-1, :-1]
    V, F, _, _ = measure.marching_cubes(
        volume, 0.0, spacing=(step, step, step), mask=sk_mask, allow_degenerate=False
    )
    V = V.astype(np.float64) + origin * step - 0.5
    # gradient_direction="descent" (the default) winds faces outward for values rising
    # outward, as a signed distance does (checked by the tests)
    return _compact(V, F.astype(np.int64))


def _compact(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop vertices no face uses; ``(V (v', 3), F (f, 3))`` renumbered."""
    used = np.zeros(len(V), dtype=bool)
    used[F.reshape(-1)] = True
    if used.all():
        return V, F
    remap = np.cumsum(used) - 1
    return V[used], remap[F]
