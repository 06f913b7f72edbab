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
    if radius < 0:
        raise ValueError(f"radius must be >= 0, not {radius}")
    coords = np.asarray(coords, dtype=np.int64).reshape(-1, 3)
    r = np.arange(-radius, radius + 1)
    offs = np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3)
    grown = (coords[:, None, :] + offs[None]).reshape(-1, 3)
    grown = grown[((grown >= 0) & (grown < res)).all(axis=1)]
    return np.unique(grown, axis=0)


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
    vox = dilate(coords, res, dilation)
    if len(vox) == 0:
        raise ValueError("no occupied voxels: nothing to extract")
    lo, hi = vox.min(axis=0), vox.max(axis=0) + 1
    shape = tuple((hi - lo) * factor + 1)
    base = (vox - lo) * factor  # (d, 3) fine index of each voxel's lower corner
    vertex_mask = np.zeros(shape, dtype=bool)
    cube_mask = np.zeros(shape, dtype=bool)
    for a in range(factor + 1):
        for b in range(factor + 1):
            for c in range(factor + 1):
                vertex_mask[base[:, 0] + a, base[:, 1] + b, base[:, 2] + c] = True
                if a < factor and b < factor and c < factor:
                    cube_mask[base[:, 0] + a, base[:, 1] + b, base[:, 2] + c] = True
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
