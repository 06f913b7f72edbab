"""SDF-guided normals: the sign rule (crossgen.runtime.flip_by_sdf), the refined encode of
the ONNX runtime and the same path in torch (training.model.refine_normals_torch)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from crossgen import io, normalize, runtime, sample

ROOT = Path(__file__).resolve().parents[2]
MODEL = ROOT / "models" / "default"
SPOT = ROOT / "samples" / "spot.obj"


def _sphere_sdf(q: np.ndarray) -> np.ndarray:
    """A sphere of radius 0.3, NaN beyond 0.05 of its surface (no feature cell there)."""
    d = np.linalg.norm(q, axis=1) - 0.3
    return np.where(np.abs(d) < 0.05, d, np.nan)


def test_the_sign_rule_flips_a_flipped_normal_set_back():
    rng = np.random.default_rng(0)
    n = rng.normal(size=(2000, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    p = 0.3 * n + rng.normal(scale=0.01, size=n.shape)
    wrong = rng.random(2000) < 0.4
    given = np.where(wrong[:, None], -n, n)
    got, flipped = runtime.flip_by_sdf(p, given, _sphere_sdf, 1 / 64)
    np.testing.assert_array_equal(flipped, wrong)
    np.testing.assert_array_equal(got, n)


def test_the_sign_rule_falls_back_to_one_side_and_keeps_undecided_normals():
    n = np.array([[1.0, 0, 0]] * 3)
    # one end beyond the band (NaN): the other end against the point itself; both ends
    # and the point beyond it: no difference, the normal stays as given
    p = np.array([[0.345, 0, 0], [0.255, 0, 0], [0.6, 0, 0]])
    got, flipped = runtime.flip_by_sdf(p, -n, _sphere_sdf, 0.01)
    np.testing.assert_array_equal(flipped, [True, True, False])
    np.testing.assert_array_equal(got, [[1.0, 0, 0], [1.0, 0, 0], [-1.0, 0, 0]])


@pytest.fixture(scope="module")
def spot_cloud():
    shape = io.load(SPOT)
    V = normalize.Normalization.fit(shape.vertices).apply(shape.vertices)
    pts, nrm, _ = sample.sample_surface(V, shape.faces, 20_000, seed=0)
    pts = np.clip(pts + np.random.default_rng(1).normal(scale=0.005, size=pts.shape), -0.5, 0.5)
    return pts, nrm


def test_the_refined_encode_corrects_flipped_estimates_on_a_small_cloud(spot_cloud):
    pts, nrm = spot_cloud
    pred = runtime.load_predictor(MODEL)
    rng = np.random.default_rng(2)
    wrong = rng.random(len(pts)) < 0.2  # a fifth of the normals turned inside out
    given = np.where(wrong[:, None], -nrm, nrm)
    state = pred.encode(pts, given, refine_normals=1)
    assert state.normals is not None and state.normals.shape == pts.shape
    assert "refine_normals" in state.seconds
    right = np.einsum("ij,ij->i", state.normals, nrm) > 0
    assert right[wrong].mean() > 0.95  # the flipped ones come back
    assert right[~wrong].mean() > 0.99  # and the right ones stay
    np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", state.normals, given)), 1.0, atol=1e-6)
    plain = pred.encode(pts, state.normals)  # the final pass is the plain pass on them
    np.testing.assert_array_equal(plain.coords, state.coords)
    assert pred.encode(pts, given).normals is None


def test_runtime_and_torch_refine_the_same_signs(spot_cloud):
    from training.model import load_model, reconstruct, refine_normals_torch

    pts, nrm = spot_cloud
    wrong = np.random.default_rng(3).random(len(pts)) < 0.2
    given = np.where(wrong[:, None], -nrm, nrm)
    pred = runtime.load_predictor(MODEL)
    ckpt = ROOT / "checkpoints" / "latest.pt"
    model = load_model(ckpt)
    rt = pred.refine_normals(pts, given, rounds=2)
    pt = refine_normals_torch(model, pts, given, rounds=2)
    # float32 graphs against torch: a point whose two ends differ by round-off may differ
    assert (np.einsum("ij,ij->i", rt, pt) > 0).mean() > 0.999
    out = reconstruct(model, pts, given, pts[:10], pts[:10], refine_normals=2)
    np.testing.assert_array_equal(out["normals"], pt)


def test_the_refined_encode_reuses_the_tables_and_gives_the_state_built_afresh(
    spot_cloud, monkeypatch
):
    # session 12: the refinement rounds and the final pass share the encoder pyramid and the
    # decoder tables of identical cells; the state must be the one of tables built every time
    pts, nrm = spot_cloud
    pred = runtime.load_predictor(MODEL)
    given = np.where((np.random.default_rng(4).random(len(pts)) < 0.2)[:, None], -nrm, nrm)
    from crossgen import sparse

    built = []
    pyramid = sparse.encoder_pyramid
    monkeypatch.setattr(
        sparse, "encoder_pyramid", lambda *a, **k: built.append(1) or pyramid(*a, **k)
    )
    shared = pred.encode(pts, given, refine_normals=2)
    assert len(built) == 1  # three encodes of one cloud, one pyramid

    class Fresh(runtime._Tables):
        def get(self, stage, cells, build, *args):
            return build(*args)

    monkeypatch.setattr(runtime, "_Tables", Fresh)
    fresh = pred.encode(pts, given, refine_normals=2)
    assert len(built) == 4
    for a, b in (
        (shared.normals, fresh.normals), (shared.coords, fresh.coords),
        (shared.feats, fresh.feats), (shared.shell.coords, fresh.shell.coords),
        (shared.shell.feats, fresh.shell.feats), (shared.spawned[1], fresh.spawned[1]),
    ):  # fmt: skip
        assert np.array_equal(a, b)
    assert (shared.normals != given).any()  # the rounds did flip some normals
