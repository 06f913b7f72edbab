"""Fixtures: a tiny random CrossGen model, its checkpoint, and its ONNX export."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from training.config import preset
from training.model import CrossGen, build_model, reconstruct

FACTS = {"step": 7, "validation": {"ae_aniso": 0.5, "iou": 0.25}, "data": {"shapes": 3}}


@pytest.fixture(scope="session")
def tiny_model() -> CrossGen:
    """The ``tiny`` preset with seeded random weights, in eval mode."""
    torch.manual_seed(1)
    model = build_model(preset("tiny")).eval()
    with torch.no_grad():  # push occupancy logits up so pruning keeps a real shell
        for level in model.decoder:
            level.occ.bias.add_(0.5)
    # centre the SDF head on a blob so that its zero level set crosses the shell
    rng = np.random.default_rng(0)
    d = rng.normal(size=(5000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    q = 0.3 * d + rng.normal(scale=0.02, size=d.shape)
    out = reconstruct(model, 0.3 * d, d, q[:10], q)
    with torch.no_grad():
        model.sdf_head.mlp[-1].bias.sub_(float(np.median(out["sdf"])) / model.cfg.sdf_scale)
    return model


@pytest.fixture(scope="session")
def tiny_checkpoint(tiny_model: CrossGen, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("ckpt") / "tiny.pt"
    torch.save(
        {"config": tiny_model.cfg.to_dict(), "model": tiny_model.state_dict(), **FACTS}, path
    )
    return path


@pytest.fixture(scope="session")
def tiny_export(tiny_checkpoint: Path, tmp_path_factory) -> Path:
    from export.onnx_export import export_checkpoint

    out = tmp_path_factory.mktemp("models") / "tiny"
    export_checkpoint(tiny_checkpoint, out)
    return out
