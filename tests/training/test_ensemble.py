"""The test-time rotation ensemble of training.model.reconstruct and training.evaluate."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from crossgen import runtime, sparse
from tests.training.helpers import ellipsoid_sample, write_cache
from training import data
from training.config import preset
from training.cross_output import direction
from training.evaluate import evaluate
from training.model import _rotate_raw, build_model, reconstruct

TURN = runtime.ENSEMBLE_ROTATIONS[3]  # not the identity


def _model_and_cloud(seed: int = 0):
    cfg = preset("tiny")
    torch.manual_seed(seed)
    model = build_model(cfg).eval()
    s = ellipsoid_sample(n=3000, seed=seed)
    return model, s["points"], s["normals"].astype(np.float32), s["query"][:80]


def _keyset(coords):
    return set(sparse.keys(np.asarray(coords, dtype=np.int64)).tolist())


def test_raw_output_rotated_back_gives_the_rotated_back_direction():
    rng = np.random.default_rng(0)
    n = rng.normal(size=(200, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    for raw in (rng.normal(size=(200, 6)), rng.normal(size=(200, 3))):
        turned = _rotate_raw(raw, TURN.T)  # the output seen in the rotated frame
        back = _rotate_raw(turned, TURN)
        np.testing.assert_allclose(back, raw, atol=1e-12)
        d = direction(torch.from_numpy(raw), torch.from_numpy(n)).numpy()
        d_rot = direction(torch.from_numpy(turned), torch.from_numpy(n @ TURN.T)).numpy()
        np.testing.assert_allclose(np.abs((d_rot @ TURN * d).sum(1)), 1.0, atol=1e-6)


def test_ensemble_of_identical_rotations_equals_one_pass(monkeypatch):
    model, pts, nrm, q = _model_and_cloud()
    one = reconstruct(model, pts, nrm, pts[:50], q)
    assert "cf_passes" not in one
    monkeypatch.setattr(runtime, "ensemble_rotations", lambda r: np.stack([np.eye(3)] * r))
    two = reconstruct(model, pts, nrm, pts[:50], q, rotations=2)
    assert _keyset(two["coords"]) == _keyset(one["coords"]) and len(one["coords"]) > 0
    np.testing.assert_array_equal(two["sdf_missing"], one["sdf_missing"])
    ok = ~one["sdf_missing"]
    np.testing.assert_allclose(two["sdf"][ok], one["sdf"][ok], rtol=1e-6)
    assert two["cf_passes"].shape == (2, *one["cf"].shape)
    for raw in two["cf_passes"]:
        np.testing.assert_array_equal(raw, one["cf"])


def test_ensemble_of_one_turned_pass_is_that_pass_turned_back(monkeypatch):
    model, pts, nrm, q = _model_and_cloud(1)
    rot = lambda a: (a.astype(np.float64) @ TURN.T).astype(np.float32)  # noqa: E731
    plain = reconstruct(model, rot(pts), rot(nrm), rot(pts[:50]), rot(q))
    monkeypatch.setattr(runtime, "ensemble_rotations", lambda r: np.stack([TURN] * r))
    ens = reconstruct(model, pts, nrm, pts[:50], q, rotations=2)
    res = model.cfg.output_res
    assert _keyset(ens["coords"]) == _keyset(runtime.cells_back(plain["coords"], res, TURN))
    np.testing.assert_array_equal(ens["sdf_missing"], plain["sdf_missing"])
    ok = ~plain["sdf_missing"]
    np.testing.assert_allclose(ens["sdf"][ok], plain["sdf"][ok], rtol=1e-6)
    np.testing.assert_allclose(ens["cf_passes"][1], _rotate_raw(plain["cf"], TURN), atol=1e-6)


def test_evaluate_with_an_ensemble_of_identical_rotations_matches_one_pass(tmp_path, monkeypatch):
    cfg = preset("tiny")
    write_cache(tmp_path, ["organic/0"], n=8000)
    ds = data.CrossGenDataset(tmp_path, ["organic/0"], cfg, aug=None, n_cf=300, n_sdf=200)
    torch.manual_seed(0)
    model = build_model(cfg)
    one = evaluate(model, ds, n_shapes=1)
    real = evaluate(model, ds, n_shapes=1, rotations=4)
    monkeypatch.setattr(runtime, "ensemble_rotations", lambda r: np.stack([np.eye(3)] * r))
    same = evaluate(model, ds, n_shapes=1, rotations=3)
    assert one["rotations"] == 1 and same["rotations"] == 3
    for key in ("iou", "sdf_mae", "sdf_missing", "ae_teacher_aniso", "ae_teacher_aniso_head"):
        assert same[key] == pytest.approx(one[key], rel=1e-4), key
    assert real["iou"] != one["iou"]  # four different passes do change the cells
