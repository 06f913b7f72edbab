"""sparse.py: sparse voxel tables shared by the torch model and the ONNX runtime.

Every table here turns a sparse voxel operation into a dense gather followed by
one matrix product, so the torch model and the exported ONNX graphs do the
same arithmetic (Gather + Reshape + MatMul + Add) and neither needs a hash
table of its own.

Conventions
-----------
- Coordinates live in the unit-cube frame ``[-0.5, 0.5]^3``. At resolution
  ``res`` voxel ``(i, j, k)`` has centre ``((i, j, k) + 0.5) / res - 0.5``.
- Voxel coordinates are ``(m, 3) int32`` with each entry in ``[0, res)``.
- The linearised key of a voxel is ``(i * 2**21 + j) * 2**21 + k``; sorting by it
  is lexicographic ``(i, j, k)`` order, the same order as ``(i * res + j) * res + k``.
- A missing row is the index ``m`` (the number of rows): feature arrays are padded
  with one all-zero row at index ``m`` (see :func:`pad`), so

  - 3x3x3 conv: ``pad(feats)[nbr].reshape(m, 27 * c) @ W (27 c, c_out) + b``
  - 2x2x2 stride-2 conv: ``pad(feats)[child].reshape(p, 8 * c) @ W (8 c, c_out) + b``
  - 2x2x2 transposed conv: ``(feats (p, c) @ W (c, 8 c_out)).reshape(8 p, c_out) + b``
  - trilinear interpolation: ``(pad(feats)[idx] * w[..., None]).sum(1)``

- Neighbour offsets (:data:`NEIGHBOR_OFFSETS`) are ordered with ``dz`` fastest:
  row ``r = (dx + 1) * 9 + (dy + 1) * 3 + (dz + 1)``; ``r = 13`` is the voxel itself.
- Child / corner offsets (:data:`CHILD_OFFSETS`) are ordered ``k = ox * 4 + oy * 2 + oz``.

Each fast table has a naive dictionary-loop reference ``_<name>_naive`` next to
it, for tests only.
"""

from __future__ import annotations

import itertools

import numba
import numpy as np

_SHIFT = 21  # bits per axis in the linearised key; coordinates must be < 2**21
MAX_RES = 1 << _SHIFT
_GOLDEN = -7046029254386353131  # 0x9E3779B97F4A7C15 as int64: Fibonacci hashing multiplier

NEIGHBOR_OFFSETS = np.array(list(itertools.product((-1, 0, 1), repeat=3)), dtype=np.int32)
"""(27, 3) int32: neighbour offsets, dz fastest; row 13 is (0, 0, 0)."""

CHILD_OFFSETS = np.array(list(itertools.product((0, 1), repeat=3)), dtype=np.int32)
"""(8, 3) int32: child (and trilinear corner) offsets, k = ox * 4 + oy * 2 + oz."""


# ---------------------------------------------------------------------------- helpers


def _check_res(res: int) -> int:
    if isinstance(res, bool) or not isinstance(res, int | np.integer):
        raise ValueError(f"res must be an integer, not {type(res).__name__}")
    if not 1 <= int(res) <= MAX_RES:
        raise ValueError(f"res must be between 1 and {MAX_RES}, not {res}")
    return int(res)


def _check_coords(coords: np.ndarray, res: int | None = None) -> np.ndarray:
    coords = np.asarray(coords)
    if coords.ndim != 2 or coords.shape[1] != 3:
        raise ValueError(f"coords must be (m, 3), not {coords.shape}")
    if coords.size and not np.issubdtype(coords.dtype, np.integer):
        raise ValueError(f"coords must be integers, not {coords.dtype}")
    coords = coords.astype(np.int64, copy=False)
    hi = MAX_RES if res is None else res
    if coords.size and (coords.min() < 0 or coords.max() >= hi):
        raise ValueError(f"coords must lie in [0, {hi})")
    return coords


def _check_points(points: np.ndarray, name: str = "points") -> np.ndarray:
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"{name} must be (n, 3), not {points.shape}")
    if not np.isfinite(points).all():
        raise ValueError(f"{name} contain NaN or infinite values")
    return points


def keys(coords: np.ndarray) -> np.ndarray:
    """Linearised keys of voxel coordinates.

    Parameters
    ----------
    coords : (m, 3) integer, each entry in [0, 2**21)

    Returns
    -------
    keys : (m,) int64, ordered like lexicographic (i, j, k)
    """
    c = np.asarray(coords, dtype=np.int64)
    return (c[:, 0] << (2 * _SHIFT)) | (c[:, 1] << _SHIFT) | c[:, 2]


def pad(feats: np.ndarray) -> np.ndarray:
    """``feats (m, c)`` with one all-zero row appended: ``(m + 1, c)``, same dtype."""
    feats = np.asarray(feats)
    return np.concatenate([feats, np.zeros((1,) + feats.shape[1:], feats.dtype)], axis=0)


def voxel_centers(coords: np.ndarray, res: int) -> np.ndarray:
    """Centres of voxels in the unit-cube frame.

    Parameters
    ----------
    coords : (m, 3) int, in [0, res)
    res : grid resolution

    Returns
    -------
    centers : (m, 3) float64, ``(coords + 0.5) / res - 0.5``
    """
    res = _check_res(res)
    return (np.asarray(coords, dtype=np.float64) + 0.5) / res - 0.5


@numba.njit(cache=True)
def _hash_build(k: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Open-addressing table (linear probing) of ``k (m,)`` -> row; ``size`` a power of 2."""
    slots = np.full(size, -1, dtype=np.int64)
    rows = np.zeros(size, dtype=np.int64)
    mask = size - 1
    for r in range(k.shape[0]):
        h = (k[r] * _GOLDEN) >> 20 & mask
        while slots[h] != -1 and slots[h] != k[r]:
            h = (h + 1) & mask
        slots[h] = k[r]
        rows[h] = r
    return slots, rows


@numba.njit(cache=True)
def _hash_neighbors(
    c: np.ndarray, offs: np.ndarray, hi: int, slots: np.ndarray, rows: np.ndarray, missing: int
) -> np.ndarray:
    """Row of ``c[i] + offs[j]`` for every pair, ``missing`` when absent or outside [0, hi)."""
    m = c.shape[0]
    q = offs.shape[0]
    out = np.full((m, q), missing, dtype=np.int64)
    for i in range(m):
        for j in range(q):
            x = c[i, 0] + offs[j, 0]
            y = c[i, 1] + offs[j, 1]
            z = c[i, 2] + offs[j, 2]
            if x < 0 or y < 0 or z < 0 or x >= hi or y >= hi or z >= hi:
                continue
            out[i, j] = _probe(slots, rows, (x << 42) | (y << 21) | z, missing)
    return out


@numba.njit(cache=True, inline="always")
def _probe(slots: np.ndarray, rows: np.ndarray, key: int, missing: int) -> int:
    """Row stored for ``key`` in the table of :func:`_hash_build`, or ``missing``."""
    mask = slots.shape[0] - 1
    h = (key * _GOLDEN) >> 20 & mask
    while slots[h] != -1:
        if slots[h] == key:
            return rows[h]
        h = (h + 1) & mask
    return missing


def _hash_table(coords: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hash table (slots, rows) of ``coords (m, 3)``, load factor at most 1/2."""
    size = 1 << max(4, int(2 * max(len(coords), 1) - 1).bit_length())
    return _hash_build(keys(coords), size)


def _lookup_offsets(
    table_coords: np.ndarray, query_coords: np.ndarray, offsets: np.ndarray, hi: int
) -> np.ndarray:
    """Rows in ``table_coords (m, 3)`` of ``query_coords (q, 3) + offsets (o, 3)``.

    Returns ``(q, o) int64`` with ``m`` where the voxel is absent or outside ``[0, hi)``.
    """
    m = len(table_coords)
    slots, rows = _hash_table(table_coords)
    out = _hash_neighbors(
        np.ascontiguousarray(query_coords, dtype=np.int64),
        np.ascontiguousarray(offsets, dtype=np.int64),
        hi,
        slots,
        rows,
        m,
    )
    return out


# ---------------------------------------------------------------------------- voxelize


#: Components of the normal second moment feature, in this order: xx, yy, zz, xy, xz, yz.
MOMENT_PAIRS = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))


def voxelize(
    points: np.ndarray, normals: np.ndarray, res: int, moments: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One voxel per occupied cell, with the mean normal and mean offset as feature.

    With ``moments`` the feature also holds the mean of ``n n^T`` over the voxel's points
    (6 values, :data:`MOMENT_PAIRS`): how the normals spread inside the voxel, the local
    curvature anisotropy a cross field follows.

    Points outside the unit cube are clamped into the boundary voxels.

    Parameters
    ----------
    points : (n, 3) float, unit-cube frame [-0.5, 0.5]^3
    normals : (n, 3) float, unit normals at the points
    res : grid resolution (voxels per axis)

    Returns
    -------
    coords : (m, 3) int32, occupied voxels sorted by linearised key
    feats : (m, 6) float32, [mean normal (3), mean offset of the points from the
        voxel centre in voxel units (3), each in [-0.5, 0.5]]; (m, 12) with ``moments``,
        followed by the mean normal second moment (6)
    point_voxel : (n,) int64, row of each point's voxel
    """
    res = _check_res(res)
    points = _check_points(points)
    normals = _check_points(normals, "normals")
    if normals.shape != points.shape:
        raise ValueError(f"normals {normals.shape} must match points {points.shape}")
    if len(points) == 0:
        raise ValueError("points must not be empty")
    g = (points + 0.5) * res  # (n, 3) voxel units
    cell = np.clip(np.floor(g), 0, res - 1).astype(np.int64)
    offset = g - (cell + 0.5)
    uniq, point_voxel = np.unique(keys(cell), return_inverse=True)
    m = len(uniq)
    count = np.bincount(point_voxel, minlength=m).astype(np.float64)
    feats = np.zeros((m, 12 if moments else 6), dtype=np.float64)
    for ch in range(3):
        feats[:, ch] = np.bincount(point_voxel, weights=normals[:, ch], minlength=m)
        feats[:, 3 + ch] = np.bincount(point_voxel, weights=offset[:, ch], minlength=m)
    if moments:
        for ch, (a, b) in enumerate(MOMENT_PAIRS):
            w = normals[:, a] * normals[:, b]
            feats[:, 6 + ch] = np.bincount(point_voxel, weights=w, minlength=m)
    feats /= count[:, None]
    coords = np.stack(
        [uniq >> (2 * _SHIFT), (uniq >> _SHIFT) & (MAX_RES - 1), uniq & (MAX_RES - 1)], axis=1
    ).astype(np.int32)
    return coords, feats.astype(np.float32), point_voxel.astype(np.int64).reshape(-1)


def _voxelize_naive(points, normals, res, moments=False):
    """Dictionary-loop reference of :func:`voxelize` (tests only)."""
    cells: dict[tuple, list[int]] = {}
    for i, p in enumerate(points):
        c = tuple(min(max(int(np.floor((x + 0.5) * res)), 0), res - 1) for x in p)
        cells.setdefault(c, []).append(i)
    order = sorted(cells)
    coords = np.array(order, dtype=np.int32).reshape(-1, 3)
    feats = np.zeros((len(order), 12 if moments else 6), dtype=np.float32)
    point_voxel = np.zeros(len(points), dtype=np.int64)
    for r, c in enumerate(order):
        ids = cells[c]
        point_voxel[ids] = r
        feats[r, :3] = np.mean([normals[i] for i in ids], axis=0)
        off = [(np.asarray(points[i]) + 0.5) * res - (np.array(c) + 0.5) for i in ids]
        feats[r, 3:6] = np.mean(off, axis=0)
        if moments:
            nn = np.mean([np.outer(normals[i], normals[i]) for i in ids], axis=0)
            feats[r, 6:] = [nn[a, b] for a, b in MOMENT_PAIRS]
    return coords, feats, point_voxel


# ---------------------------------------------------------------------------- neighbours


def neighbor_table(coords: np.ndarray, res: int) -> np.ndarray:
    """Rows of the 27 neighbours of each voxel (3x3x3 sparse convolution table).

    Parameters
    ----------
    coords : (m, 3) int, in [0, res), unique, any order
    res : grid resolution

    Returns
    -------
    table : (m, 27) int64, row of neighbour ``coords[i] + NEIGHBOR_OFFSETS[j]``,
        or ``m`` where that voxel is not in ``coords`` (or outside the grid)
    """
    res = _check_res(res)
    coords = _check_coords(coords, res)
    return _lookup_offsets(coords, coords, NEIGHBOR_OFFSETS, res)


def _neighbor_table_naive(coords, res):
    """Dictionary-loop reference of :func:`neighbor_table` (tests only)."""
    row = {tuple(int(x) for x in c): i for i, c in enumerate(coords)}
    m = len(coords)
    out = np.full((m, 27), m, dtype=np.int64)
    for i, c in enumerate(coords):
        for j, o in enumerate(NEIGHBOR_OFFSETS):
            out[i, j] = row.get(tuple(int(a + b) for a, b in zip(c, o, strict=True)), m)
    return out


# ---------------------------------------------------------------------------- levels


def downsample_table(coords: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Parents (stride 2) of occupied voxels and each parent's 8 children.

    Parameters
    ----------
    coords : (m, 3) int, unique, any order

    Returns
    -------
    parent_coords : (p, 3) int32, ``coords // 2`` deduplicated, sorted by key
    child_table : (p, 8) int64, row in ``coords`` of child
        ``2 * parent + CHILD_OFFSETS[k]``, or ``m`` when absent
    """
    coords = _check_coords(coords)
    if len(coords) == 0:
        return np.zeros((0, 3), np.int32), np.zeros((0, 8), np.int64)
    parent_keys = np.unique(keys(coords >> 1))
    parents = np.stack(
        [
            parent_keys >> (2 * _SHIFT),
            (parent_keys >> _SHIFT) & (MAX_RES - 1),
            parent_keys & (MAX_RES - 1),
        ],
        axis=1,
    )
    child = _lookup_offsets(coords, parents * 2, CHILD_OFFSETS, MAX_RES)
    return parents.astype(np.int32), child


def _downsample_table_naive(coords):
    """Dictionary-loop reference of :func:`downsample_table` (tests only)."""
    row = {tuple(int(x) for x in c): i for i, c in enumerate(coords)}
    parents = sorted({tuple(int(x) // 2 for x in c) for c in coords})
    m = len(coords)
    child = np.full((len(parents), 8), m, dtype=np.int64)
    for p, pc in enumerate(parents):
        for k, o in enumerate(CHILD_OFFSETS):
            child[p, k] = row.get(tuple(2 * a + int(b) for a, b in zip(pc, o, strict=True)), m)
    return np.array(parents, dtype=np.int32).reshape(-1, 3), child


def upsample_coords(parent_coords: np.ndarray) -> np.ndarray:
    """All 8 children of each parent voxel (transposed-convolution output rows).

    Parameters
    ----------
    parent_coords : (p, 3) int

    Returns
    -------
    child_coords : (8 p, 3) int32, row ``8 i + k`` is ``2 * parent_coords[i] + CHILD_OFFSETS[k]``
    """
    parent_coords = _check_coords(parent_coords, MAX_RES // 2)
    out = 2 * parent_coords[:, None, :] + CHILD_OFFSETS[None, :, :]  # (p, 8, 3)
    return out.reshape(-1, 3).astype(np.int32)


# ---------------------------------------------------------------------------- trilinear


def trilinear_table(
    points: np.ndarray, coords: np.ndarray, res: int, *, return_missing: bool = False
) -> tuple[np.ndarray, ...]:
    """Trilinear interpolation table from the voxel centres around each point.

    Corners not in ``coords`` are dropped and the remaining weights renormalised to
    sum to 1; a point with no corner present gets weight 0 everywhere (flagged in
    ``missing``). Points beyond the outermost voxel centres are clamped onto them
    (constant extrapolation over the last half voxel).

    Parameters
    ----------
    points : (n, 3) float, unit-cube frame
    coords : (m, 3) int, in [0, res), unique, any order
    res : grid resolution of ``coords``
    return_missing : also return the flag of points with no corner present

    Returns
    -------
    idx : (n, 8) int64, row of corner ``base + CHILD_OFFSETS[k]``, with
        ``g = clip((p + 0.5) * res - 0.5, 0, res - 1)`` and
        ``base = clip(floor(g), 0, res - 2)``, or ``m`` when absent
    weights : (n, 8) float32, summing to 1 (or 0 for a flagged point)
    missing : (n,) bool, only with ``return_missing``
    """
    res = _check_res(res)
    points = _check_points(points)
    coords = _check_coords(coords, res)
    slots, rows = _hash_table(coords)
    idx, w, missing = _trilinear_kernel(points, res, slots, rows, len(coords))
    if return_missing:
        return idx, w, missing
    return idx, w


@numba.njit(cache=True)
def _trilinear_kernel(
    points: np.ndarray, res: int, slots: np.ndarray, rows: np.ndarray, m: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fused corner lookup and renormalised weights of :func:`trilinear_table`."""
    n = points.shape[0]
    idx = np.full((n, 8), m, dtype=np.int64)
    w = np.zeros((n, 8), dtype=np.float32)
    missing = np.zeros(n, dtype=np.bool_)
    top = max(res - 2, 0)
    base = np.zeros(3, dtype=np.int64)
    frac = np.zeros(3, dtype=np.float64)
    wk = np.zeros(8, dtype=np.float64)
    for i in range(n):
        for a in range(3):
            g = min(max((points[i, a] + 0.5) * res - 0.5, 0.0), res - 1.0)
            b = min(int(np.floor(g)), top)
            base[a] = b
            frac[a] = g - b
        total = 0.0
        for k in range(8):
            ox, oy, oz = k >> 2, (k >> 1) & 1, k & 1
            x, y, z = base[0] + ox, base[1] + oy, base[2] + oz
            wk[k] = 0.0
            if x >= res or y >= res or z >= res:
                continue
            row = _probe(slots, rows, (x << 42) | (y << 21) | z, m)
            if row != m:
                idx[i, k] = row
                wx = frac[0] if ox else 1.0 - frac[0]
                wy = frac[1] if oy else 1.0 - frac[1]
                wz = frac[2] if oz else 1.0 - frac[2]
                wk[k] = wx * wy * wz
                total += wk[k]
        if total > 0.0:
            for k in range(8):
                w[i, k] = wk[k] / total
        else:
            missing[i] = True
    return idx, w, missing


def _trilinear_table_naive(points, coords, res):
    """Dictionary-loop reference of :func:`trilinear_table` (tests only)."""
    row = {tuple(int(x) for x in c): i for i, c in enumerate(coords)}
    m = len(coords)
    idx = np.full((len(points), 8), m, dtype=np.int64)
    w = np.zeros((len(points), 8), dtype=np.float64)
    for i, p in enumerate(points):
        g = [min(max((float(x) + 0.5) * res - 0.5, 0.0), res - 1.0) for x in p]
        base = [min(int(np.floor(x)), max(res - 2, 0)) for x in g]
        frac = [x - b for x, b in zip(g, base, strict=True)]
        for k, o in enumerate(CHILD_OFFSETS):
            c = tuple(b + int(d) for b, d in zip(base, o, strict=True))
            if c in row:
                idx[i, k] = row[c]
                w[i, k] = np.prod([f if d else 1 - f for f, d in zip(frac, o, strict=True)])
        if w[i].sum() > 0:
            w[i] /= w[i].sum()
    return idx, w.astype(np.float32)


# ---------------------------------------------------------------------------- pyramid


def encoder_pyramid(
    coords: np.ndarray, res: int, levels: int
) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
    """Coordinates and tables of an encoder from ``res`` down ``levels`` strided steps.

    Parameters
    ----------
    coords : (m0, 3) int, occupied voxels at ``res``
    res : input resolution, divisible by ``2**levels``
    levels : number of stride-2 steps

    Returns
    -------
    coords : list of ``levels + 1`` arrays (m_l, 3) int32, level 0 = input
    nbr : list of ``levels + 1`` neighbour tables (m_l, 27) int64
    down : list of ``levels`` child tables (m_{l+1}, 8) int64 into level l
    """
    res = _check_res(res)
    if levels < 0 or res % (1 << levels):
        raise ValueError(f"res {res} must be divisible by 2**levels (levels={levels})")
    all_coords = [np.asarray(coords, dtype=np.int32)]
    nbr = [neighbor_table(all_coords[0], res)]
    down = []
    for level in range(levels):
        parents, child = downsample_table(all_coords[-1])
        all_coords.append(parents)
        down.append(child)
        nbr.append(neighbor_table(parents, res >> (level + 1)))
    return all_coords, nbr, down
