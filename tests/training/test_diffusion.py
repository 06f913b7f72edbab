"""Tests of training.diffusion: shape generators, the sdf cell codec, schedule and DDIM,
denoisers, resumable training, sampler determinism and ONNX export parity."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from crossgen import generate, sketch
from training.diffusion import shapes
from training.diffusion.latents import build_dataset, dense_codes, load_dataset
from training.diffusion.model import DiffusionConfig, build_models
from training.diffusion.train import TrainConfig, load_checkpoint, train

TINY = dict(occ_width=4, latent_width=4, cond_dim=8, time_dim=8)


@pytest.fixture(autouse=True)
def one_torch_thread():
    """Tiny models: one thread is fastest, and it keeps the shared cores free."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _volume(V, F):
    return np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum() / 6


@pytest.mark.parametrize("category", shapes.CATEGORIES)
@pytest.mark.parametrize("seed", [0, 7])
def test_generated_shapes_are_closed_outward_and_normalised(category, seed):
    g = shapes.generate_shape(category, seed, res=48)
    V, F = g.vertices, g.faces
    assert shapes.closed_manifold(F)
    assert _volume(V, F) > 0  # outward orientation
    extent = V.max(axis=0) - V.min(axis=0)
    assert extent.max() == pytest.approx(0.9, abs=1e-9)
    np.testing.assert_allclose(0.5 * (V.max(axis=0) + V.min(axis=0)), 0.0, atol=1e-9)
    # the kept implicit function is the mesh's: near zero on its vertices
    assert np.abs(g.sdf(V)).max() < 0.02


def test_generators_are_reproducible_and_varied():
    a, b = shapes.generate_shape("chair", 3, res=32), shapes.generate_shape("chair", 3, res=32)
    np.testing.assert_array_equal(a.vertices, b.vertices)
    c = shapes.generate_shape("chair", 4, res=32)
    assert a.params != c.params
    with pytest.raises(ValueError, match="unknown category"):
        shapes.generate_shape("table", 0)


def test_chairs_stand_upright_and_airplanes_lie_flat():
    chair = shapes.generate_shape("chair", 1, res=40)
    plane = shapes.generate_shape("airplane", 1, res=40)
    assert np.argmax(np.ptp(chair.vertices, axis=0)) == 1  # tallest along y
    assert np.argmin(np.ptp(plane.vertices, axis=0)) == 1  # flattest along y


def test_sdf_codec_round_trip_keeps_the_shape():
    g = shapes.generate_shape("chair", 2, res=64)
    occ, codes = generate.encode_sdf_cells(g.sdf, grid=16)
    assert occ.shape == (16, 16, 16) and codes.shape == (16, 16, 16, 64)
    assert 50 < occ.sum() < 4096 and np.abs(codes).max() <= 1.0
    assert not codes[~occ].any()
    V, F = generate.decode_sdf_cells(occ, codes)
    assert shapes.closed_manifold(F) and _volume(V, F) > 0
    for view in sketch.VIEWS:
        ref = sketch.render_sketch(g.vertices, g.faces, view)
        assert sketch.sketch_iou(ref, V, F, view) > 0.9


def test_inside_cells_of_a_hollow_box():
    occ = np.zeros((6, 6, 6), bool)
    occ[1:5, 1:5, 1:5] = True
    occ[2:4, 2:4, 2:4] = False  # a closed hollow shell
    inside = generate.inside_cells(occ)
    assert inside.sum() == 8 and inside[2:4, 2:4, 2:4].all()
    occ[2, 1, 2] = False  # punch a hole: the cavity now reaches the outside
    assert not generate.inside_cells(occ).any()


def test_clean_occupancy_drops_specks_and_keeps_big_parts():
    occ = np.zeros((10, 10, 10), bool)
    occ[1:5, 1:5, 1:5] = True  # 64 cells
    occ[6:9, 6:9, 6:9] = True  # 27 cells, kept
    occ[0, 9, 0] = True  # a speck
    out = generate.clean_occupancy(occ, min_fraction=0.1)
    assert out.sum() == 64 + 27 and not out[0, 9, 0]
    assert generate.clean_occupancy(occ, min_fraction=0.5).sum() == 64


def test_decode_rejects_empty_and_mismatched_grids():
    with pytest.raises(ValueError, match="empty"):
        generate.decode_sdf_cells(np.zeros((4, 4, 4), bool), np.zeros((4, 4, 4, 8)))
    with pytest.raises(ValueError, match="codes must be"):
        generate.decode_sdf_cells(np.ones((4, 4, 4), bool), np.zeros((4, 4, 4, 5)))


def test_schedule_runs_from_signal_to_noise():
    t = np.linspace(0, 1, 101)
    ab = generate.alpha_bar(t)
    assert np.all(np.diff(ab) <= 0)
    assert ab[0] > 0.999 and ab[-1] < 1e-3
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        generate.alpha_bar(1.5)


def test_ddim_with_an_oracle_denoiser_returns_the_target():
    rng = np.random.default_rng(0)
    target = rng.uniform(-1, 1, (1, 3, 4, 4, 4)).astype(np.float32)
    out = generate.ddim_sample(lambda x, t: target, target.shape, steps=5, seed=3)
    np.testing.assert_allclose(out, target, atol=1e-6)

    # a denoiser that trusts its input: x0 = x_t / sqrt(ab) moves with the starting noise
    def naive(x, t):
        return x / np.sqrt(generate.alpha_bar(t))

    a = generate.ddim_sample(naive, (2, 5), steps=4, seed=1)
    b = generate.ddim_sample(naive, (2, 5), steps=4, seed=1)
    c = generate.ddim_sample(naive, (2, 5), steps=4, seed=2)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    mask = np.array([[1, 0, 1, 0, 1]], np.float32)
    assert not generate.ddim_sample(naive, (2, 5), steps=4, seed=1, mask=mask)[:, 1].any()


def test_guidance_mixes_conditional_and_unconditional():
    def predict(x, t, cond):  # x0 = the condition's first entry, broadcast
        return np.broadcast_to(cond[:, :1, None], x.shape).copy()

    cond = np.array([[2.0, 0.0]], np.float32)
    x = np.zeros((1, 1, 3), np.float32)
    assert generate.guided(predict, cond, 1.0)(x, 0.5).ravel()[0] == pytest.approx(2.0)
    assert generate.guided(predict, cond, 0.0)(x, 0.5).ravel()[0] == pytest.approx(0.0)
    assert generate.guided(predict, cond, 3.0)(x, 0.5).ravel()[0] == pytest.approx(6.0)


def test_denoisers_run_forward_and_backward_and_learn():
    torch.manual_seed(0)
    cfg = DiffusionConfig(grid=8, latent_channels=8, sketch_size=64, **TINY)
    models = build_models(cfg)
    ink = torch.rand(2, 1, 64, 64)
    occ = (torch.rand(2, 1, 8, 8, 8) < 0.3).float()
    codes = torch.randn(2, 8, 8, 8, 8) * occ
    cond = models["sketch_encoder"](ink)
    assert cond.shape == (2, 8)
    x0 = models["occupancy_denoiser"](torch.randn(2, 1, 8, 8, 8), torch.rand(2), cond)
    z0 = models["latent_denoiser"](torch.randn(2, 8, 8, 8, 8), torch.rand(2), occ)
    assert x0.shape == (2, 1, 8, 8, 8) and z0.shape == codes.shape
    assert not (z0 * (1 - occ)).any()  # empty cells carry no code
    from training.diffusion.train import diffusion_losses

    params = [p for m in models.values() for p in m.parameters()]
    opt = torch.optim.Adam(params, lr=3e-3)
    losses = []
    for _ in range(25):
        rng = np.random.default_rng(0)  # the same noise every step: plain overfitting
        torch.manual_seed(0)
        lo, ll = diffusion_losses(models, cfg, ink, occ, codes, rng)
        opt.zero_grad()
        (lo + ll).backward()
        opt.step()
        losses.append((lo + ll).item())
    assert all(p.grad is not None for p in params)
    assert losses[-1] < 0.7 * losses[0]


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory):
    path = tmp_path_factory.mktemp("diffusion") / "data.npz"
    build_dataset(path, 2, grid=8, size=64, res=40)
    return path


def test_dataset_holds_sketches_occupancy_and_sparse_codes(tiny_data):
    data = load_dataset(tiny_data)
    assert data["sketches"].shape == (4, len(sketch.VIEWS), 64, 64)
    assert list(data["category"]) == ["chair", "chair", "airplane", "airplane"]
    dense = dense_codes(data, np.array([1]))  # (1, 64, 8, 8, 8)
    occ = data["occ"][1]
    assert dense.shape == (1, 64, 8, 8, 8)
    assert np.abs(dense[0][:, occ]).sum() > 0 and not dense[0][:, ~occ].any()
    # every sketch has lines, and the chair's differs from the airplane's
    assert (data["sketches"] < 128).any(axis=(2, 3)).all()
    assert (data["sketches"][0, 0] != data["sketches"][2, 0]).mean() > 0.01


def test_training_resumes_from_its_checkpoint(tiny_data, tmp_path):
    cfg = DiffusionConfig(**TINY)
    first = train(tiny_data, tmp_path / "a", cfg, TrainConfig(steps=4, batch=2, save_every=2))
    assert first["step"] == 4 and (tmp_path / "a" / "checkpoint.pt").is_file()
    state = torch.load(tmp_path / "a" / "checkpoint.pt", weights_only=False)
    resumed = train(tiny_data, tmp_path / "a", cfg, TrainConfig(steps=6, batch=2, save_every=2))
    assert resumed["step"] == 6
    after = torch.load(tmp_path / "a" / "checkpoint.pt", weights_only=False)
    assert after["curve"][:4] == state["curve"] and len(after["curve"]) == 6
    assert after["config"]["grid"] == 8 and after["config"]["sketch_size"] == 64
    lines = (tmp_path / "a" / "curve.csv").read_text().splitlines()
    assert lines[0] == "step,loss_occ,loss_latent" and len(lines) == 7


def test_sampler_is_deterministic_by_seed_and_onnx_matches_torch(tiny_data, tmp_path):
    from export.diffusion import PARITY_ATOL, export_models, parity
    from training.diffusion.sampler import sample

    train(tiny_data, tmp_path / "run", DiffusionConfig(**TINY), TrainConfig(steps=2, batch=2))
    models, cfg = load_checkpoint(tmp_path / "run" / "checkpoint.pt")
    for name in ("occupancy_denoiser", "latent_denoiser"):  # so that outputs depend on weights
        torch.nn.init.normal_(models[name].unet.out.weight, std=0.2)
        torch.nn.init.constant_(models[name].unet.out.bias, 0.1)
    image = load_dataset(tiny_data)["sketches"][0, 0]
    occ_a, codes_a = sample(models, cfg, image, seed=5, steps=4)
    occ_b, codes_b = sample(models, cfg, image, seed=5, steps=4)
    _, codes_c = sample(models, cfg, image, seed=6, steps=4)
    np.testing.assert_array_equal(occ_a, occ_b)
    np.testing.assert_array_equal(codes_a, codes_b)
    assert occ_a.any() and not np.array_equal(codes_a, codes_c)

    export_models(models, cfg, tmp_path / "onnx")
    diffs = parity(models, tmp_path / "onnx")
    assert set(diffs) == set(generate.GRAPHS)
    assert max(diffs.values()) < PARITY_ATOL
    # the same sample through onnxruntime
    onnx_model = generate.DiffusionModel(tmp_path / "onnx")
    cond = onnx_model.embed(generate.sketch_ink(image)[None, None])
    occ_o = generate.sample_occupancy(onnx_model.occupancy, cond, onnx_model.config, seed=5,
                                      steps=4)  # fmt: skip
    assert (occ_o != occ_a).mean() < 0.01


def test_evaluate_summarises_generated_samples(tiny_data, tmp_path):
    from export.diffusion import export_models
    from training.diffusion.evaluate import evaluate

    # 2^3 sdf samples per cell keep the surface small (16^3 fine grid)
    cfg = DiffusionConfig(grid=8, latent_channels=8, sketch_size=64, **TINY)
    models = build_models(cfg)
    # every cell occupied, every code inside: the decoded surface is the grid's closed box
    torch.nn.init.constant_(models["occupancy_denoiser"].unet.out.bias, 1.0)
    torch.nn.init.constant_(models["latent_denoiser"].unet.out.bias, -0.5)
    export_models(models, cfg, tmp_path / "model")
    summary = evaluate(tmp_path / "model", tiny_data, tmp_path / "eval", sketches=1, seeds=2,
                       steps=2, target_faces=100, split="train")  # fmt: skip
    assert summary["samples"] == 2 and summary["sketches"] == 1
    assert summary["closed_and_quad_share"] == 1.0
    assert 0.0 < summary["mean_silhouette_iou"] < 0.6  # a box is not a chair
    assert summary["mean_pairwise_chamfer"] == pytest.approx(0.0, abs=1e-3)  # seeds agree
    assert summary["mean_chamfer_to_truth"] > 0.02
    assert (tmp_path / "eval" / "summary.json").is_file()


def test_autoencoder_cells_are_the_encoders_latent_cells():
    from training.config import ModelConfig
    from training.diffusion.latents import autoencoder_cells
    from training.model import build_model

    torch.manual_seed(0)
    cfg = ModelConfig(input_res=32, latent_res=8, encoder_channels=(8, 8, 16), latent_dim=12,
                      decoder_channels=(12, 8))  # fmt: skip
    model = build_model(cfg).eval()
    g = shapes.generate_shape("airplane", 0, res=40)
    occ, codes = autoencoder_cells(model, g.vertices, g.faces, points=20_000)
    assert occ.shape == (8, 8, 8) and codes.shape == (8, 8, 8, 12)
    # occupied cells are exactly those the surface passes through
    cells = np.unique(np.clip(((g.vertices + 0.5) * 8).astype(int), 0, 7), axis=0)
    assert occ[tuple(cells.T)].all() and occ.sum() <= len(cells) + 8
    assert np.abs(codes[occ]).sum(axis=1).min() > 0 and not codes[~occ].any()


def test_one_stage_training_leaves_the_other_stage_untouched(tiny_data, tmp_path):
    cfg = DiffusionConfig(**TINY)
    train(tiny_data, tmp_path / "o", cfg, TrainConfig(steps=3, batch=2, stages="occupancy"))
    torch.manual_seed(TrainConfig().seed)
    fresh = build_models(DiffusionConfig(**torch.load(tmp_path / "o" / "checkpoint.pt",
                                                      weights_only=False)["config"]))  # fmt: skip
    trained, _ = load_checkpoint(tmp_path / "o" / "checkpoint.pt")
    for name, changed in (("latent_denoiser", False), ("occupancy_denoiser", True)):
        a = torch.cat([p.flatten() for p in fresh[name].state_dict().values()])
        b = torch.cat([p.flatten() for p in trained[name].state_dict().values()])
        assert bool((a != b).any()) == changed
    with pytest.raises(ValueError, match="stages"):
        train(tiny_data, tmp_path / "x", cfg, TrainConfig(steps=1, stages="decoder"))


def test_training_stops_and_saves_when_its_time_is_up(tiny_data, tmp_path):
    tcfg = TrainConfig(steps=1000, batch=2, save_every=500, max_minutes=1e-4)
    result = train(tiny_data, tmp_path / "t", DiffusionConfig(**TINY), tcfg)
    assert 1 <= result["step"] < 1000
    state = torch.load(tmp_path / "t" / "checkpoint.pt", weights_only=False)
    assert state["step"] == result["step"]
