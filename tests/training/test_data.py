"""Training data: procedural shapes, split, orientation, augmentation and draw tables."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from crossgen import mesh, metrics
from tests.training.helpers import ellipsoid_sample, write_cache
from training import data, shapes
from training.config import preset


@pytest.mark.parametrize("family", shapes.FAMILIES)
def test_procedural_shape_is_a_fitted_oriented_mesh(family):
    V, F = shapes.make_shape(family, 3, res=40)
    ext = V.max(axis=0) - V.min(axis=0)
    assert abs(ext.max() - 0.9) < 1e-9 and np.abs(V.max(0) + V.min(0)).max() < 1e-9
    assert F.min() >= 0 and F.max() < len(V) and (mesh.face_areas(V, F) >= 0).all()
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    _, count = np.unique(e, axis=0, return_counts=True)
    if family == "open":
        assert (count == 1).any()  # a cut surface has a boundary
    else:
        assert (count == 2).all()  # closed, manifold
        # outward: positive enclosed volume
        vol = np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum() / 6
        assert vol > 0


def test_shape_is_deterministic_and_seeds_differ():
    a, b, c = (shapes.make_shape("organic", s, res=32)[0] for s in (5, 5, 6))
    assert np.array_equal(a, b) and not (a.shape == c.shape and np.allclose(a, c))


def test_split_keeps_variants_of_one_shape_together():
    ids = data.shape_ids(60)
    groups = {}
    for sid in ids:
        groups.setdefault(data.group_of(sid), set()).add(data.is_validation(sid))
    assert all(len(v) == 1 for v in groups.values())
    assert data.group_of("mesh/organic/meshes__bunny_hr.obj") == data.group_of(
        "mesh/organic/pmp-data__bunny.off"
    )
    val = [s for s in ids if data.is_validation(s)]
    assert 0.03 < len(val) / len(ids) < 0.3


def test_orient_rotates_consistently_and_refits():
    s = ellipsoid_sample(n=2000)
    R = shapes.random_rotation(np.random.default_rng(0))
    o = data.orient(s, R)
    ext = o["points"].max(0) - o["points"].min(0)
    assert abs(ext.max() - 0.9) < 1e-5
    # directions stay unit, tangent and orthogonal to the normals after rotation
    dot = np.abs((o["normals"] * o["u"]).sum(1))
    assert dot.max() < 5e-3 and np.allclose(np.linalg.norm(o["normals"], axis=1), 1, atol=2e-3)
    # the SDF scales with the shape: a shell query's distance to the rotated surface point
    scale = 0.9 / np.ptp(s["points"] @ R.T, axis=0).max()
    np.testing.assert_allclose(o["sdf"], s["sdf"] * scale, rtol=1e-5)


def test_augmentation_keeps_a_valid_cloud():
    s = data.orient(ellipsoid_sample(n=20000), np.eye(3))
    aug = data.Augment(min_points=3000, max_points=9000, p_noise=1.0, p_uneven=1.0,
                       p_patches=1.0)  # fmt: skip
    for seed in range(5):
        rng = np.random.default_rng(seed)
        keep, p, n = data.augment_points(s["points"], s["normals"], aug, rng)
        assert len(keep) == len(p) == len(n) and 3000 <= len(p) <= 9000
        assert np.unique(keep).size == keep.size and keep.max() < 20000
        assert (np.abs(p) <= 0.5).all() and np.isfinite(p).all()
        np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)
        assert np.abs(p - s["points"][keep]).max() < 0.15  # noise stays bounded (<= 2 % std)


def test_draw_tables_are_consistent(tmp_path):
    cfg = preset("small")
    write_cache(tmp_path, ["organic/0"])
    ds = data.CrossGenDataset(tmp_path, ["organic/0", "organic/1"], cfg, n_cf=500, n_sdf=400)
    assert len(ds) == 1  # only cached ids
    item = ds[0]
    m = [len(t) for t in item["nbr"]]
    assert len(m) == cfg.encoder_levels + 1 and item["feats0"].shape == (m[0], cfg.in_features)
    for level, down in enumerate(item["down"]):
        assert down.shape == (m[level + 1], 8) and down.max() <= m[level]
    p = m[-1]
    for nbr, target, rows in zip(
        item["child_nbr"], item["occ_target"], item["keep_rows"], strict=True
    ):
        assert nbr.shape == (8 * p, 27) and target.shape == (8 * p,)
        assert np.array_equal(rows, np.flatnonzero(target))
        p = len(rows)
    assert item["cf_idx"].shape == (500, 8) and item["cf_idx"].max() <= p
    assert item["sdf_idx"].shape == (400, 8) and item["sdf_idx"].max() <= p
    assert item["cf_valid"].mean() > 0.95
    # the ground truth of the last level covers the final kept voxels
    assert len(item["gt_keys"]) >= p


def test_build_sample_on_a_small_mesh():
    V, F = shapes.make_shape("superquadric", 0, res=28)
    s = data.build_sample(V, F, n_points=3000, n_queries=3000, seed=0)
    assert s["points"].shape == (3000, 3) and s["u"].shape == (3000, 3)
    n, u = s["normals"].astype(float), s["u"].astype(float)
    assert np.abs((n * u).sum(1)).max() < 1e-2  # the teacher field is tangent
    assert (np.abs(s["sdf"]) < data.SHELL).all() and len(s["sdf"]) > 2000
    # winding-number signs: outside points along the normal are positive
    assert 0.3 < (s["sdf"] < 0).mean() < 0.7
    d = data.signed_distance(V, F, np.array([[0.0, 0.0, 0.0], [0.49, 0.49, 0.49]]))
    assert d[0] < 0 < d[1]


def test_estimated_normals_share_and_values(tmp_path):
    s = data.orient(ellipsoid_sample(n=8000), np.eye(3))
    base = dict(min_points=2000, max_points=3000, p_noise=1.0, max_noise=0.01)

    def draws(p: float, n: int) -> list:
        aug = data.Augment(p_estimated_normals=p, **base)
        return [data.augment_points(s["points"], s["normals"], aug, np.random.default_rng(i))
                for i in range(n)]  # fmt: skip

    clean = draws(0.0, 40)
    mixed = draws(0.3, 40)
    again = draws(0.3, 40)
    estimated = []
    for (k0, p0, n0), (k1, p1, n1), (_, _, n2) in zip(clean, mixed, again, strict=True):
        # the choice is drawn last: the same points, and the same draw on a rerun
        assert np.array_equal(k0, k1) and np.array_equal(p0, p1) and np.array_equal(n1, n2)
        assert n1.dtype == np.float32 and n1.shape == (len(k1), 3)
        np.testing.assert_allclose(np.linalg.norm(n1, axis=1), 1.0, atol=1e-5)
        if not np.array_equal(n0, n1):
            estimated.append(n1)
            # outward like the clean normals, but not the clean normals with noise
            true = s["normals"][k1]
            cos = (n1 * true).sum(1)
            assert (cos > 0.9).mean() > 0.98 and np.abs(n1 - n0).max() > 1e-3
    assert 4 <= len(estimated) <= 20  # 0.3 of 40 draws: 12 expected
    # p = 1 re-estimates every draw; the supervision keeps the clean normals
    cfg, base = preset("small"), {**base, "rotate": False}
    write_cache(tmp_path, ["organic/0"])
    ds = data.CrossGenDataset(tmp_path, ["organic/0"], cfg, data.Augment(p_estimated_normals=1.0,
                              **base), n_cf=300, n_sdf=300)  # fmt: skip
    ref = data.CrossGenDataset(tmp_path, ["organic/0"], cfg, data.Augment(**base), n_cf=300,
                               n_sdf=300)  # fmt: skip
    item, plain = ds[0], ref[0]
    assert np.array_equal(item["input_points"], plain["input_points"])
    assert not np.array_equal(item["input_normals"], plain["input_normals"])
    assert item["feats0"].shape == plain["feats0"].shape
    clean_normals = data.orient(ds.load(0), np.eye(3))["normals"]
    gap, _ = cKDTree(clean_normals).query(item["cf_normals"])
    assert gap.max() == 0.0


def _arrays(path) -> dict:
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def test_refresh_teacher_is_build_with_the_floor(tmp_path):
    sid, kw = "cad/0", {"n_points": 3000, "n_queries": 2000}  # a box part: half of it flat
    src, direct = tmp_path / "src", tmp_path / "direct"
    for root, floor in ((src, 0.0), (direct, 0.15)):
        root.mkdir()
        data._build_one(root, sid, floor=floor, **kw)
    old = _arrays(data.cache_path(src, sid))
    same = data.refresh_teacher(src, tmp_path / "same", 0.0, ids=[sid])
    assert same == {"built": 1, "skipped": 0, "failed": 0}
    copy = _arrays(data.cache_path(tmp_path / "same", sid))
    assert copy.keys() == old.keys() and all(np.array_equal(copy[k], old[k]) for k in old)
    data.refresh_teacher(src, tmp_path / "flat", 0.15, ids=[sid])
    new = _arrays(data.cache_path(tmp_path / "flat", sid))
    ref = _arrays(data.cache_path(direct, sid))  # a fresh build with the same floor
    assert all(np.array_equal(new[k], ref[k]) for k in ref)
    assert all(np.array_equal(new[k], old[k]) for k in old if k != "u")
    flat = np.abs(old["k"].astype(np.float64)).sum(axis=1) < 0.05
    n, u0 = old["normals"].astype(np.float64), old["u"].astype(np.float64)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    changed = metrics.angular_error(new["u"].astype(np.float64), u0, np.cross(n, u0)) > 0.01
    assert flat.mean() > 0.2 and changed[flat].mean() > 0.3 and changed[~flat].mean() < 0.1
    # resumable: a second call skips the shape
    again = data.refresh_teacher(src, tmp_path / "flat", 0.15, ids=[sid])
    assert again == {"built": 0, "skipped": 1, "failed": 0}


def test_refresh_teacher_refuses_points_that_are_not_the_meshs(tmp_path):
    sid = "cad/0"
    src = tmp_path / "src"
    src.mkdir()
    bad = ellipsoid_sample(n=500)
    np.savez(data.cache_path(src, sid), **bad)
    counts = data.refresh_teacher(src, tmp_path / "out", 0.15, ids=[sid])
    assert counts["failed"] == 1 and not data.cache_path(tmp_path / "out", sid).exists()
    assert "not the cached points" in (tmp_path / "out" / "failed.json").read_text()


def test_build_defaults_to_the_documented_teachers_floor():
    assert data.TEACHER_CURVATURE_FLOOR == 0.15
    for argv in (["build"], ["refresh-teacher", "--out", "x"]):
        assert data.parser().parse_args(argv).curvature_floor == data.TEACHER_CURVATURE_FLOOR
    assert data.parser().parse_args(["build", "--curvature-floor", "0"]).curvature_floor == 0.0


def test_family_weights_set_the_draw_probabilities(tmp_path, monkeypatch):
    ids = ["organic/0", "organic/1", "thin/0", "mesh/cad/x.obj"]
    write_cache(tmp_path, ids, n=1500)
    ds = data.CrossGenDataset(tmp_path, ids, preset("tiny"), aug=None, n_cf=50, n_sdf=50)
    assert data.StepDraws(ds).shape_probabilities() is None
    weighted = data.StepDraws(ds, family_weights={"thin": 3.0, "mesh": 0.0})
    np.testing.assert_allclose(weighted.shape_probabilities(), [0.2, 0.2, 0.6, 0.0])
    assert data.family("mesh/cad/x.obj") == "mesh" and data.family("thin/0") == "thin"
    monkeypatch.setattr(ds, "draw", lambda i, rng: {"id": ds.ids[i]})  # the choice only
    uniform = [data.StepDraws(ds)[s]["id"] for s in range(400)]
    old = [ds.ids[np.random.default_rng([0, 1, s]).integers(4)] for s in range(400)]
    assert uniform == old  # no weights: the same draws as before the option
    drawn = [weighted[s]["id"] for s in range(400)]
    assert "mesh/cad/x.obj" not in drawn and 0.5 < drawn.count("thin/0") / 400 < 0.7
    with pytest.raises(ValueError, match="no shape"):
        data.StepDraws(ds, family_weights={f: 0.0 for f in ("organic", "thin", "mesh")})[0]
