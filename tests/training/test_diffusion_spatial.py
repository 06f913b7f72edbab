"""Spatial sketch conditioning and the autoencoder codec, trained tiny, exported, generated.

The spatial sketch encoder lifts per-view image features into the coarse grid; its
ONNX export must match torch and go through :func:`export.onnx_export.export_graph`'s
op check. The autoencoder codec trains on the shipped encoder's latents (divided by
``latent_scale``) and `crossgen generate` decodes them with the shipped decoder and
its cross-field head.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from crossgen import generate, sketch
from export import onnx_export
from export.diffusion import DIFFUSION_OPS, PARITY_ATOL, export_models, parity
from training.diffusion.latents import build_dataset, latent_scale, load_dataset
from training.diffusion.model import DiffusionConfig, SpatialSketchEncoder, build_models
from training.diffusion.train import TrainConfig, load_checkpoint, train

TINY = {"occ_width": 4, "latent_width": 4, "cond_dim": 8, "time_dim": 8, "spatial": 4}


def test_spatial_features_follow_the_lift_table() -> None:
    torch.manual_seed(0)
    cfg = DiffusionConfig(grid=8, latent_channels=8, sketch_size=64, **TINY)
    enc = build_models(cfg)["sketch_encoder"]
    assert isinstance(enc, SpatialSketchEncoder)
    ink = torch.rand(2, 1, 64, 64)
    front = torch.from_numpy(np.stack([sketch.lift_table("front", 8, 8)] * 2))
    cond, grid = enc(ink, front)
    assert cond.shape == (2, 8) and grid.shape == (2, 4, 8, 8, 8)
    # front view: a cell's features do not depend on its depth (z, the last axis)
    torch.testing.assert_close(grid, grid[..., :1].expand_as(grid))
    side = torch.from_numpy(np.stack([sketch.lift_table("side", 8, 8)] * 2))
    assert not torch.allclose(enc(ink, side)[1], grid)
    with pytest.raises(ValueError, match="spatial"):
        build_models(DiffusionConfig(**{**TINY, "spatial": -1}))


@pytest.fixture(scope="module")
def ae_data(tmp_path_factory) -> Path:
    """One chair encoded by the shipped autoencoder (latent grid 16, 128-d codes)."""
    path = tmp_path_factory.mktemp("ae") / "data.npz"
    build_dataset(path, 1, grid=16, size=64, res=40, autoencoder="default",
                  categories=("chair",))  # fmt: skip
    return path


def test_autoencoder_dataset_holds_the_encoders_latents(ae_data) -> None:
    data = load_dataset(ae_data)
    assert str(data["codec"]) == "autoencoder"
    assert json.loads(str(data["autoencoder"]))["latent_res"] == 16
    assert data["codes"].shape[1] == 128 and data["occ"].shape == (1, 16, 16, 16)
    assert len(data["codes"]) == data["occ"].sum()
    scale = latent_scale(data)
    assert scale.shape == (128,) and (scale > 1e-3).all()


@pytest.fixture(scope="module")
def ae_model(ae_data, tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("ae_model")
    tcfg = TrainConfig(steps=100, batch=1, lr=1e-2, save_every=100, threads=1)
    train(ae_data, root / "run", DiffusionConfig(**TINY), tcfg)
    models, cfg = load_checkpoint(root / "run" / "checkpoint.pt")
    export_models(models, cfg, root / "model", name="tiny-ae", version="t1")
    diffs = parity(models, root / "model")
    assert set(diffs) == set(generate.GRAPHS) and max(diffs.values()) < PARITY_ATOL
    return root / "model"


def test_autoencoder_model_config_and_graphs(ae_model) -> None:
    spec = json.loads((ae_model / "model.json").read_text())
    cfg = spec["config"]
    assert cfg["codec"] == "autoencoder" and cfg["latent_channels"] == 128
    assert len(cfg["latent_scale"]) == 128 and cfg["code_clip"] >= 1.0
    assert spec["graphs"]["sketch_encoder"]["inputs"] == ["ink", "lift"]
    assert spec["graphs"]["occupancy_denoiser"]["inputs"] == ["x", "t", "cond", "cond_grid"]
    for g in spec["graphs"].values():
        assert onnx_export.graph_op_types(ae_model / g["file"]) <= DIFFUSION_OPS


def test_generate_with_the_autoencoder_codec_uses_the_learned_field(ae_model, ae_data,
                                                                     tmp_path) -> None:  # fmt: skip
    data = load_dataset(ae_data)
    png = tmp_path / "chair.png"
    view = list(data["views"]).index("side")
    sketch.save_sketch(png, data["sketches"][0, view], "side")
    options = generate.GenerateOptions(steps=4, target_faces=0, model_dir=str(ae_model),
                                       previews=False)  # fmt: skip
    report = generate.run(png, tmp_path / "out", options)
    assert report["model"]["field"] == "learned" and report["model"]["codec"] == "autoencoder"
    assert report["model"]["decoder"]["latent_res"] == 16
    assert report["generation"]["closed_surface"] is True
    assert report["generation"]["view"] == "side"
    with np.load(tmp_path / "out" / "cross_field.npz") as npz:
        u, n = npz["u"], npz["normals"]
    np.testing.assert_allclose(np.linalg.norm(u, axis=1), 1.0, atol=1e-5)
    assert np.abs(np.einsum("ij,ij->i", u, n)).max() < 1e-3


def test_ground_truth_latents_decode_to_the_shape(ae_model, ae_data) -> None:
    data = load_dataset(ae_data)
    model = generate.DiffusionModel(ae_model)
    scale = np.asarray(model.config["latent_scale"], np.float32)
    occ = data["occ"][0]
    codes = np.zeros(occ.shape + (128,), np.float32)
    flat = codes.reshape(-1, 128)
    flat[data["cell_index"][data["cell_shape"] == 0]] = data["codes"][data["cell_shape"] == 0]
    V, F, field, info = generate.decode_surface(model, occ, codes / scale)
    assert info["latent_res"] == 16 and field is not None
    truth = sketch.sketch_silhouette(data["sketches"][0, 0])
    got = sketch.sketch_silhouette(sketch.render_sketch(V, F, str(data["views"][0]), size=64))
    assert sketch.silhouette_iou(truth, got) > 0.8


def test_warm_start_copies_the_weights_whose_shapes_agree(tmp_path) -> None:
    from training.diffusion.train import warm_start

    torch.manual_seed(0)
    source = build_models(DiffusionConfig(grid=8, latent_channels=16, sketch_size=64, **TINY))
    path = tmp_path / "source.pt"
    torch.save({"models": {k: m.state_dict() for k, m in source.items()}}, path)
    target = build_models(DiffusionConfig(grid=8, latent_channels=8, sketch_size=64, **TINY))
    copied = warm_start(target, path)
    for name in ("sketch_encoder", "occupancy_denoiser"):
        assert copied[name] == len(source[name].state_dict())
        for k, v in source[name].state_dict().items():
            torch.testing.assert_close(target[name].state_dict()[k], v)
    inp = "unet.inp.weight"  # 8 + 1 input channels instead of 16 + 1: left as it was
    assert 0 < copied["latent_denoiser"] < len(source["latent_denoiser"].state_dict())
    assert target["latent_denoiser"].state_dict()[inp].shape[1] == 9


def test_merge_configs_takes_stage_two_from_the_second_run() -> None:
    from export.diffusion import merge_configs

    occ = DiffusionConfig(occ_width=16, latent_width=32, spatial=16)
    lat = DiffusionConfig(occ_width=8, latent_width=16)
    merged = merge_configs(occ, lat)
    assert (merged.occ_width, merged.spatial, merged.latent_width) == (16, 16, 16)
    with pytest.raises(ValueError, match="codec"):
        merge_configs(occ, DiffusionConfig(codec="autoencoder"))


def test_half_weights_halve_the_files_and_keep_parity(tmp_path) -> None:
    from export.diffusion import PARITY_ATOL_HALF

    torch.manual_seed(0)
    cfg = DiffusionConfig(grid=8, latent_channels=8, sketch_size=64, **TINY)
    models = build_models(cfg)
    for name in ("occupancy_denoiser", "latent_denoiser"):  # outputs that depend on weights
        torch.nn.init.normal_(models[name].unet.out.weight, std=0.2)
    export_models(models, cfg, tmp_path / "full")
    export_models(models, cfg, tmp_path / "half", half=True)
    spec = json.loads((tmp_path / "half" / "model.json").read_text())
    for graph in generate.GRAPHS:
        full = (tmp_path / "full" / f"{graph}.onnx").stat().st_size
        half = (tmp_path / "half" / f"{graph}.onnx").stat().st_size
        assert half < 0.7 * full
        assert spec["graphs"][graph]["weights"] == "float16"
        assert onnx_export.graph_op_types(tmp_path / "half" / f"{graph}.onnx") <= DIFFUSION_OPS
    diffs = parity(models, tmp_path / "half")
    assert 0 < max(diffs.values()) < PARITY_ATOL_HALF


def test_export_cli_names_the_autoencoder_of_the_codes(ae_model, tmp_path, capsys) -> None:
    from export.diffusion import main as export_main

    ckpt = str(ae_model.parent / "run" / "checkpoint.pt")
    assert export_main([ckpt, "-o", str(tmp_path / "refused")]) == 2
    assert "--autoencoder" in capsys.readouterr().out
    assert not (tmp_path / "refused" / "model.json").exists()
    assert export_main([ckpt, "-o", str(tmp_path / "named"), "--autoencoder", "ae"]) == 0
    spec = json.loads((tmp_path / "named" / "model.json").read_text())
    assert spec["autoencoder"] == "ae"
