"""Ground-truth occupancy: deterministic, nested, and the cells near the surface."""

from __future__ import annotations

import numpy as np

from crossgen import sparse
from tests.training.helpers import coords_of, write_cache
from training import data, occupancy
from training.config import preset

RADIUS = 0.3


def _sphere(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    d = np.random.default_rng(seed).normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return RADIUS * d, d


def _box_distance_range(coords: np.ndarray, res: int) -> tuple[np.ndarray, np.ndarray]:
    """Least and largest distance from the origin over each cell ``(m,), (m,)``."""
    lo, hi = coords / res - 0.5, (coords + 1) / res - 0.5
    near = np.clip(0.0, lo, hi)
    far = np.where(np.abs(lo) > np.abs(hi), lo, hi)
    return np.linalg.norm(near, axis=1), np.linalg.norm(far, axis=1)


def test_target_is_the_band_of_cells_within_one_voxel_of_the_surface():
    res = 64
    p, n = _sphere(40_000)
    got = occupancy.surface_cells(p, n, res)
    grid = np.stack(np.meshgrid(*[np.arange(res)] * 3, indexing="ij"), -1).reshape(-1, 3)
    dist = np.abs(np.linalg.norm(sparse.voxel_centers(grid, res), axis=1) - RADIUS)
    exact = sparse.keys(grid[dist <= 1.0 / res])
    assert occupancy.iou(sparse.keys(got), exact) > 0.98
    # every cell the sphere passes through is kept, and every cell holding a sample
    near, far = _box_distance_range(grid, res)
    meets = sparse.keys(grid[(near <= RADIUS) & (far >= RADIUS)])
    assert np.isin(meets, sparse.keys(got)).all()
    assert np.isin(np.unique(sparse.keys(occupancy._cells(p, res))), sparse.keys(got)).all()
    assert np.array_equal(sparse.keys(got), np.sort(sparse.keys(got)))


def test_surface_points_see_kept_corners_on_both_sides():
    res = 64
    p, n = _sphere(40_000)
    coords = occupancy.surface_cells(p, n, res)
    idx, w = sparse.trilinear_table(p[:5000], coords, res)
    side = np.sign(np.linalg.norm(sparse.voxel_centers(coords, res), axis=1) - RADIUS)
    side = np.append(side, 0.0)[idx] * (w > 0)  # (k, 8), 0 where missing
    both = (side > 0).any(1) & (side < 0).any(1)
    assert both.mean() > 0.99


def test_levels_nest():
    p, n = _sphere(20_000, seed=1)
    levels = occupancy.level_targets(p, n, 64, 3)
    assert [len(x) > 0 for x in levels] == [True] * 3
    for coarse, fine in zip(levels[:-1], levels[1:], strict=True):
        assert np.array_equal(coarse, np.unique(sparse.keys(coords_of(fine) // 2)))
    assert len(levels[0]) < len(levels[1]) < len(levels[2])


def test_target_does_not_depend_on_the_input_subset(tmp_path):
    cfg = preset("small")
    write_cache(tmp_path, ["organic/0"], n=20_000)
    ds = data.CrossGenDataset(tmp_path, ["organic/0"], cfg, n_cf=300, n_sdf=300)
    oriented = data.orient(ds.load(0), data.random_rotation(np.random.default_rng(4)))
    items, clouds = [], []
    for seed in (1, 2):
        rng = np.random.default_rng(seed)
        keep, pts, nrm = data.augment_points(oriented["points"], oriented["normals"], ds.aug, rng)
        clouds.append((keep, pts, nrm))
        items.append(data.prepare(oriented, keep, pts, nrm, cfg, rng, 300, 300))
    assert not np.array_equal(clouds[0][0], clouds[1][0])
    assert np.array_equal(items[0]["gt_keys"], items[1]["gt_keys"])
    gt = occupancy.level_targets(oriented["points"], oriented["normals"], cfg.output_res, 2)
    assert np.array_equal(items[0]["gt_keys"], gt[-1])
    # the kept children of every level are exactly the ground-truth cells among them
    for item, (_, pts, nrm) in zip(items, clouds, strict=True):
        coords0 = sparse.voxelize(pts, nrm, cfg.input_res)[0]
        parent = sparse.encoder_pyramid(coords0, cfg.input_res, cfg.encoder_levels)[0][-1]
        res = cfg.latent_res
        for level, rows, target in zip(gt, item["keep_rows"], item["occ_target"], strict=True):
            res *= 2
            child = sparse.upsample_coords(parent)
            assert np.array_equal(np.isin(sparse.keys(child), level), target > 0)
            parent = child[rows]


def test_compare_measures_the_previous_target_as_less_repeatable(tmp_path):
    from crossgen import sample as sampling

    sid = "superquadric/0"
    V, F = data.load_shape(sid)
    s = data.build_sample(V, F, 20_000, 16_384, seed=3, teacher=False)
    np.savez(data.cache_path(tmp_path, sid), **s)
    pts, _, _ = sampling.sample_surface(V, F, 20_000, seed=3)
    assert np.array_equal(s["points"], pts.astype(np.float32))
    row = occupancy.compare([sid], tmp_path)[sid]
    assert row["new_exact"] > 0.97 and row["new_cover"] > 0.98 and row["new_repeat"] > 0.97
    assert row["band_repeat"] < row["new_repeat"] and row["band_exact"] < row["new_exact"]
