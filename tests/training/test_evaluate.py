"""Validation figures (training.evaluate): directions and the occupancy IoU."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from crossgen import metrics
from crossgen.runtime import REFINE_ROUNDS, SMOOTHING_LENGTH
from tests.training.helpers import coords_of, write_cache
from training import data
from training.config import preset
from training.evaluate import breakdown, direction_np, evaluate, input_rows, parser
from training.model import build_model


@pytest.mark.parametrize("channels", [3, 6])
def test_direction_of_a_zero_output_is_still_a_unit_tangent(channels):
    # a zero vector-head output once gave a zero direction, whose AE is -1
    n = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 0.6, 0.8]])
    a, _ = direction_np(np.zeros((3, channels)), n)
    np.testing.assert_allclose(np.linalg.norm(a, axis=1), 1.0, atol=1e-9)
    assert np.abs((a * n).sum(1)).max() < 1e-9
    u = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    ae = metrics.angular_error(a, u, np.cross(n, u))
    assert (ae >= -1e-12).all() and (ae <= np.sqrt(2) - 1 + 1e-12).all()


def test_iou_is_one_when_the_model_keeps_exactly_the_ground_truth(tmp_path, monkeypatch):
    cfg = preset("tiny")
    write_cache(tmp_path, ["organic/0", "torus/0"], n=8000)
    ds = data.CrossGenDataset(tmp_path, ["organic/0", "torus/0"], cfg, aug=None, n_cf=200,
                              n_sdf=200)  # fmt: skip
    torch.manual_seed(0)
    model = build_model(cfg)
    base = evaluate(model, ds, n_shapes=2)
    assert base["shapes"] == 2 and 0.0 <= base["iou"] < 0.99
    assert 0.0 <= base["ae_teacher_aniso"] <= np.sqrt(2) - 1

    from training import model as model_mod

    def oracle(m, points, normals, cf_points, queries, device="cpu", rotations=1, refine_normals=0):
        item = ds.draw(oracle.i, np.random.default_rng([0, 7, oracle.i]))
        oracle.i += 1
        k = len(cf_points), len(queries)
        return {"coords": coords_of(item["gt_keys"]).astype(np.int32), "cf": np.ones((k[0], 6)),
                "sdf": np.zeros(k[1]), "sdf_missing": np.zeros(k[1], bool)}  # fmt: skip

    oracle.i = 0
    monkeypatch.setattr(model_mod, "reconstruct", oracle)
    assert evaluate(model, ds, n_shapes=2)["iou"] == 1.0


def _one_shape(root, n_cf: int):
    """A clean dataset of one cached ellipsoid and a fresh ``tiny`` model."""
    cfg = preset("tiny")
    write_cache(root, ["organic/0"], n=8000)
    ds = data.CrossGenDataset(root, ["organic/0"], cfg, aug=None, n_cf=n_cf, n_sdf=200)
    torch.manual_seed(0)
    return ds, build_model(cfg)


def test_estimated_normals_reach_the_model_and_smoothing_is_reported(tmp_path, monkeypatch):
    ds, model = _one_shape(tmp_path, 200)
    from training import model as model_mod

    seen = []
    real = model_mod.reconstruct

    def spy(m, points, normals, *args, **kwargs):
        seen.append(np.asarray(normals).copy())
        return real(m, points, normals, *args, **kwargs)

    monkeypatch.setattr(model_mod, "reconstruct", spy)
    given = evaluate(model, ds, n_shapes=1, noise=0.01)
    est = evaluate(model, ds, n_shapes=1, noise=0.01, estimate_normals=True)
    clean = ds.draw(0, np.random.default_rng([0, 7, 0]), noise=0.01)["input_normals"]
    np.testing.assert_array_equal(seen[0], clean)
    assert np.abs(seen[1] - clean).max() > 1e-3  # estimated from the noisy points
    assert not given["estimated_normals"] and est["estimated_normals"]
    fixed = evaluate(model, ds, n_shapes=1, noise=0.01, smoothing=SMOOTHING_LENGTH)
    assert not fixed["smoothing_adaptive"] and fixed["smoothing"] == SMOOTHING_LENGTH
    clean_in = evaluate(model, ds, n_shapes=1)
    assert clean_in["smoothing_adaptive"] and clean_in["smoothing"] == SMOOTHING_LENGTH
    for v in (given, est):  # the runtime's width grows with the input's noise
        assert v["smoothing_adaptive"] and v["smoothing"] > SMOOTHING_LENGTH
        assert 0 <= v["ae_teacher_aniso"] <= np.sqrt(2) - 1
        assert 0 <= v["ae_teacher_aniso_head"] <= np.sqrt(2) - 1


def test_estimated_normals_are_refined_by_default_and_only_in_sign(tmp_path, monkeypatch):
    from crossgen import normals as normals_mod
    from training import model as model_mod

    ds, model = _one_shape(tmp_path, 100)
    seen, rounds = [], []
    real, real_refine = model_mod.reconstruct, model_mod.refine_normals_torch

    def spy(m, points, normals, *args, **kwargs):  # the normals the model encoded
        out = real(m, points, normals, *args, **kwargs)
        seen.append(np.asarray(out.get("normals", normals), dtype=np.float64).copy())
        return out

    def spy_refine(m, points, normals, k, *args, **kwargs):
        rounds.append(k)
        return real_refine(m, points, normals, k, *args, **kwargs)

    monkeypatch.setattr(model_mod, "reconstruct", spy)
    monkeypatch.setattr(model_mod, "refine_normals_torch", spy_refine)
    est = evaluate(model, ds, n_shapes=1, noise=0.01, estimate_normals=True)
    plain = evaluate(model, ds, n_shapes=1, noise=0.01, estimate_normals=True, refine_normals=0)
    clean = evaluate(model, ds, n_shapes=1, noise=0.01)
    assert rounds == [REFINE_ROUNDS]  # the default with estimated normals, as the pipeline
    reported = [v["refine_normals"] for v in (est, plain, clean)]
    assert reported == [REFINE_ROUNDS, 0, 0]
    points = ds.draw(0, np.random.default_rng([0, 7, 0]), noise=0.01)["input_points"]
    e = normals_mod.estimate_normals(points.astype(np.float64))
    np.testing.assert_allclose(seen[1], e, atol=1e-6)  # not refined: as estimated
    dots = np.einsum("ij,ij->i", seen[0], e)
    np.testing.assert_allclose(np.abs(dots), 1.0, atol=1e-5)  # refined: the same lines


def test_the_field_is_solved_on_the_input_cloud_and_read_at_its_evaluated_points(
    tmp_path, monkeypatch
):
    import training.evaluate as ev

    ds, model = _one_shape(tmp_path, 100)
    seen = []
    real = ev.smooth_learned_field

    def spy(points, normals, *args, **kwargs):
        seen.append((np.asarray(points).copy(), np.asarray(normals).copy()))
        return real(points, normals, *args, **kwargs)

    monkeypatch.setattr(ev, "smooth_learned_field", spy)
    evaluate(model, ds, n_shapes=1, noise=0.01, estimate_normals=True, refine_normals=0)
    item = ds.draw(0, np.random.default_rng([0, 7, 0]), noise=0.01)
    points, normals = seen[0]
    np.testing.assert_array_equal(points, item["input_points"])  # no second copy of any point
    rows = input_rows(item["input_points"], item["cf_points"])
    np.testing.assert_array_equal(points[rows], item["cf_points"])
    # the evaluated points carry the cloud's estimated normals, not the clean ones
    assert np.abs(np.abs((normals[rows] * item["cf_normals"]).sum(1)) - 1).max() > 1e-3


def test_input_rows_refuses_a_point_outside_the_cloud():
    cloud = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.2, 0.0]])
    np.testing.assert_array_equal(input_rows(cloud, cloud[[2, 0]]), [2, 0])
    with pytest.raises(ValueError, match="not among the input points"):
        input_rows(cloud, np.array([[0.05, 0.0, 0.0]]))


def test_flat_points_are_left_out_of_the_curved_figure(tmp_path, monkeypatch):
    ds, model = _one_shape(tmp_path, 400)
    base = evaluate(model, ds, n_shapes=1)
    assert base["flat_share"] == 0.0  # the ellipsoid is curved everywhere
    assert base["ae_teacher_curved"] == base["ae_teacher_aniso"]
    real = ds.draw

    def flattened(i, rng, noise=0.0):  # round-off curvature on the first quarter
        item = real(i, rng, noise)
        item["cf_k"][:100] *= 1e-5
        return item

    monkeypatch.setattr(ds, "draw", flattened)
    v = evaluate(model, ds, n_shapes=1)
    assert v["flat_share"] == 0.25  # the ratio still passes the anisotropy test there
    assert v["ae_teacher_aniso"] == base["ae_teacher_aniso"]
    assert v["ae_teacher_curved"] != base["ae_teacher_curved"]


def test_breakdown_pools_each_family_over_its_anisotropic_points():
    ids = ["torus/9", "torus/19", "mesh/organic/a.obj", "mesh/cad/b.obj"]
    ae = [np.array([0.1, 0.3]), np.array([0.2, 0.9]), np.array([0.4]), np.array([0.0, 0.6])]
    head = [2 * a for a in ae]
    aniso = [np.array([True, True]), np.array([True, False]), np.array([True]),
             np.array([False, True])]  # fmt: skip
    curved = [np.array([True, False]), np.array([True, False]), np.array([False]),
              np.array([False, True])]  # fmt: skip
    fam, shp = breakdown(ids, ae, head, aniso, curved)
    assert list(fam) == ["torus", "mesh"] and fam["torus"]["shapes"] == 2
    assert fam["torus"]["points"] == 3 and fam["mesh"]["points"] == 2
    assert fam["torus"]["ae_teacher_aniso"] == pytest.approx(0.2)  # 0.9 is not anisotropic
    assert fam["torus"]["ae_teacher_aniso_head"] == pytest.approx(0.4)
    assert fam["torus"]["ae_teacher_curved"] == pytest.approx(0.15)
    assert fam["mesh"]["ae_teacher_aniso"] == pytest.approx(0.5)
    assert shp == pytest.approx({"torus/9": 0.2, "torus/19": 0.2, "mesh/organic/a.obj": 0.4,
                                 "mesh/cad/b.obj": 0.6})  # fmt: skip


def test_evaluate_reports_families_that_pool_to_the_headline(tmp_path):
    cfg = preset("tiny")
    write_cache(tmp_path, ["organic/0", "torus/0", "torus/1"], n=8000)
    ds = data.CrossGenDataset(tmp_path, ["organic/0", "torus/0", "torus/1"], cfg, aug=None,
                              n_cf=300, n_sdf=100)  # fmt: skip
    torch.manual_seed(0)
    v = evaluate(build_model(cfg), ds, n_shapes=3)
    fam = v["by_family"]
    assert {k: f["shapes"] for k, f in fam.items()} == {"organic": 1, "torus": 2}
    assert set(v["by_shape"]) == {"organic/0", "torus/0", "torus/1"}
    pooled = sum(f["points"] * f["ae_teacher_aniso"] for f in fam.values())
    assert pooled / sum(f["points"] for f in fam.values()) == pytest.approx(v["ae_teacher_aniso"])


def test_the_commands_default_to_the_documented_teachers_cache():
    from training import train

    assert data.DEFAULT_CACHE == "cache/dataset_flat"
    assert parser().parse_args(["ckpt.pt"]).data == data.DEFAULT_CACHE
    assert train.parser().parse_args(["--out", "x"]).data == data.DEFAULT_CACHE
    assert data.parser().parse_args(["build"]).out == data.DEFAULT_CACHE


def _cache_exact_teacher(root, sid: str, V, F, principal, n: int = 6000) -> dict:
    """A cached sample of the mesh ``V, F`` as ``sid``, whose teacher ``u`` and ``k`` are
    ``principal(points) -> (k1, k2, d1)``, the exact directions, as float16."""
    from crossgen import sample

    pts, nrm, _ = sample.sample_surface(V, F, n, seed=0)
    k1, k2, d1 = principal(pts.astype(np.float32))
    t = np.random.default_rng(1).uniform(-data.SHELL, data.SHELL, n)
    cached = {
        "points": pts.astype(np.float32), "normals": nrm.astype(np.float16),
        "u": d1.astype(np.float16), "pd1": d1.astype(np.float16),
        "k": np.stack([k1, k2], 1).astype(np.float16),
        "query": (pts + t[:, None] * nrm).astype(np.float32), "sdf": t.astype(np.float32),
    }  # fmt: skip
    root.mkdir(parents=True, exist_ok=True)
    np.savez(data.cache_path(root, sid), **cached)
    return cached


def _exact_torus_cache(root, n: int = 6000) -> dict:
    """A cached sample of the real shape ``torus/9`` whose teacher ``u`` and ``k`` are the
    exact principal direction and curvatures (training.exact_directions), as float16."""
    from training.exact_directions import exact_shape

    def principal(x):
        p = exact_shape("torus/9").principal(x)
        return p.k1, p.k2, p.d1

    return _cache_exact_teacher(root, "torus/9", *data.load_shape("torus/9"), principal, n)


def _nearly(d: dict) -> dict:
    """``d`` with each float (also in nested dicts) as ``pytest.approx(rel=1e-9)``."""
    return {
        k: _nearly(x)
        if isinstance(x, dict)
        else pytest.approx(x, rel=1e-9)
        if isinstance(x, float)
        else x
        for k, x in d.items()
    }


@pytest.mark.parametrize("noise", [0.0, 0.01])
def test_exact_figures_are_read_at_the_clean_cached_points(tmp_path, noise):
    # a teacher that is the exact directions scores ~0 (float16), also at 1 % noise, where
    # only the clean cached positions give back those directions; the ellipsoid cached as
    # "organic/0" is not the rebuilt organic/0, a mesh id has no implicit: not available
    cfg = preset("tiny")
    _exact_torus_cache(tmp_path)
    write_cache(tmp_path, ["organic/0", "mesh/a/b.obj"], n=6000)
    ids = ["torus/9", "organic/0", "mesh/a/b.obj"]
    ds = data.CrossGenDataset(tmp_path, ids, cfg, aug=None, n_cf=300, n_sdf=100)
    torch.manual_seed(0)
    model = build_model(cfg)
    v = evaluate(model, ds, n_shapes=3, noise=noise, exact=True)
    ex = v["exact"]
    assert ex["not_available"] == {
        "organic/0": "the cached points are not on the rebuilt shape",
        "mesh/a/b.obj": "no implicit function and no mesh file: mesh/a/b.obj",
    }
    assert ex["all"] == {k: ex[k] for k in ex["all"]}  # no mesh with a reference
    assert ex["shapes"] == 1 and list(ex["by_family"]) == ["torus"]
    one = ex["by_shape"]["torus/9"]
    assert list(ex["by_shape"]) == ["torus/9"] and one == {k: ex[k] for k in one}
    assert ex["points"] == 300 and ex["valid"] > 290  # a smooth torus: all but a few
    assert ex["valid"] >= ex["aniso_points"] >= ex["curved_points"] > 150
    assert ex["ae_aniso_teacher"] < 2e-3 and ex["ae_curved_teacher"] < 2e-3
    # the headline's reading where the reference is valid: the exact directions score ~0
    # against a teacher that is them, the untrained field does not
    assert ex["valid"] >= ex["headline_points"] > 150
    assert ex["ae_headline_reference"] < 2e-3 and ex["ae_headline"] > 10 * 2e-3
    assert 0 <= ex["ae_aniso"] <= np.sqrt(2) - 1 and ex["ae_aniso_head"] > 10 * 2e-3
    # the headline figures are untouched by the exact ones (up to the BLAS's summation
    # order, which can change between two forward passes on a loaded machine: about 1e-11)
    plain = evaluate(model, ds, n_shapes=3, noise=noise)  # off by default
    assert "exact" not in plain and plain == _nearly({k: v[k] for k in plain})
    assert parser().parse_args(["c.pt", "--exact"]).exact and not parser().parse_args(["c"]).exact


def test_exact_figures_pool_the_shapes_points():
    from training.evaluate import exact_breakdown

    def row(ae, aniso, curved):
        ae, aniso, curved = np.array(ae), np.array(aniso), np.array(curved)
        return {"field": ae, "head": 2 * ae, "teacher": 3 * ae, "valid": aniso | curved,
                "aniso": aniso, "curved": curved, "reference": reference,
                "headline": curved, "field_vs_teacher": 4 * ae,
                "reference_vs_teacher": 5 * ae}  # fmt: skip

    reference, coarse = "implicit", "coarse polyhedron: 250 faces"
    rows = [row([0.1, 0.3, 0.5], [True, True, False], [True, False, False]),
            coarse, row([0.2, 0.4], [True, True], [False, True])]  # fmt: skip
    ex = exact_breakdown(["torus/9", "mesh/x.obj", "cad/9"], rows)
    assert ex["not_available"] == {"mesh/x.obj": coarse}
    assert ex["shapes"] == 2 and ex["all"] == {k: ex[k] for k in ex["all"]}
    assert (ex["points"], ex["valid"], ex["aniso_points"], ex["curved_points"]) == (5, 4, 4, 2)
    assert ex["ae_aniso"] == pytest.approx(0.25) and ex["ae_aniso_head"] == pytest.approx(0.5)
    assert ex["ae_curved"] == pytest.approx(0.25)
    assert ex["ae_curved_teacher"] == pytest.approx(0.75)
    assert ex["headline_points"] == 2 and ex["ae_headline"] == pytest.approx(1.0)
    assert ex["ae_headline_reference"] == pytest.approx(1.25)
    assert ex["by_family"]["cad"]["ae_aniso"] == pytest.approx(0.3)
    assert ex["by_shape"]["torus/9"]["ae_curved"] == pytest.approx(0.1)
    assert np.isnan(exact_breakdown(["mesh/x.obj"], ["no mesh"])["ae_aniso"])
    # a mesh reference's row: in "all", its family and its shape (marked), not in the
    # procedural figures
    reference = "mesh: libigl"
    rows[1] = row([0.6], [True], [True])
    ex2 = exact_breakdown(["torus/9", "mesh/x.obj", "cad/9"], rows)
    assert {k: ex2[k] for k in ex["all"]} == {k: ex[k] for k in ex["all"]}
    assert ex2["all"]["shapes"] == 3 and ex2["all"]["ae_aniso"] == pytest.approx(0.32)
    assert ex2["by_shape"]["mesh/x.obj"]["reference"] == "mesh: libigl"
    assert ex2["by_family"]["mesh"]["reference"] == "mesh: libigl"
    assert "reference" not in ex2["by_shape"]["torus/9"] and ex2["not_available"] == {}


def test_headline_rows_score_the_reference_as_the_headline_scores_the_field():
    from training.evaluate import headline_rows

    n = np.tile([0.0, 0.0, 1.0], (3, 1))
    u = np.tile([1.0, 0.0, 0.0], (3, 1))
    # the reference along the teacher's second axis, at 45 degrees to it, and tilted out of
    # the tangent plane (projected first)
    direction = np.array([[0.0, 1.0, 0.0], [1.0, 1.0, 0.0], [1.0, 0.0, 0.5]])
    row = {"direction": direction, "valid": np.array([True, True, False])}
    aniso, ae = np.array([True, False, True]), np.array([0.1, 0.2, 0.3])
    out = headline_rows(row, u, n, aniso, ae)
    assert out["headline"].tolist() == [True, False, False]
    assert out["field_vs_teacher"] is ae
    assert out["reference_vs_teacher"] == pytest.approx([0.0, np.sqrt(2) - 1, 0.0], abs=1e-12)


def test_a_fine_shared_mesh_gets_an_exact_row_against_its_mesh_reference(tmp_path, monkeypatch):
    # a fine analytic torus stands for a shared mesh: its teacher is the exact directions,
    # so against the mesh reference it scores about the reference's own error
    from crossgen import analytic, io, normalize

    mesh = analytic.make_shape("torus", faces=12_000, seed=2)
    (tmp_path / "meshes" / "t").mkdir(parents=True)
    io.save_obj(tmp_path / "meshes" / "t" / "torus.obj", mesh.V, mesh.F)
    monkeypatch.setattr(data, "MESHES", tmp_path / "meshes")
    sid = "mesh/t/torus.obj"
    norm = normalize.Normalization.fit(mesh.V)

    def principal(x):
        k1, k2, d1, _ = mesh.principal(x / norm.scale + norm.center)
        return k1 / norm.scale, k2 / norm.scale, d1

    _cache_exact_teacher(tmp_path / "cache", sid, *data.load_shape(sid, data.MESHES), principal)
    cfg = preset("tiny")
    ds = data.CrossGenDataset(tmp_path / "cache", [sid], cfg, aug=None, n_cf=300, n_sdf=100)
    torch.manual_seed(0)
    import igl

    calls = []  # the mesh's nearest-point queries: one for its distances and its reference
    query = igl.point_mesh_squared_distance
    monkeypatch.setattr(igl, "point_mesh_squared_distance", lambda *a: calls.append(1) or query(*a))
    model = build_model(cfg)
    ex = evaluate(model, ds, n_shapes=1, exact=True)["exact"]
    with_exact, calls[:] = len(calls), []
    evaluate(model, ds, n_shapes=1)
    assert with_exact - len(calls) == 1
    one = ex["by_shape"][sid]
    assert one["reference"].startswith("mesh: libigl principal_curvature radius 2")
    assert ex["by_family"]["mesh"]["reference"] == one["reference"]
    assert ex["shapes"] == 0 and ex["all"]["shapes"] == 1 and ex["not_available"] == {}
    assert 300 > one["valid"] >= one["aniso_points"] > 100
    assert one["ae_aniso_teacher"] < 0.01 and one["ae_aniso_head"] > 0.05
