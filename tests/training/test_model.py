"""The torch model: sparse conv against a dictionary loop, gather-only backward,
checkpoint round trip, and forward passes of the paper and CPU configs."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from crossgen import sparse
from tests.training.helpers import ellipsoid_sample
from training import data
from training.config import ModelConfig, TrainConfig, preset
from training.model import SparseConv, build_model, load_model, reconstruct, to_tensors
from training.train import export_fp16, save_checkpoint


def _random_voxels(rng, m, res):
    cells = rng.choice(res**3, size=m, replace=False)
    return np.stack(np.unravel_index(cells, (res, res, res)), axis=1).astype(np.int32)


def _conv_naive(coords, x, W, b):
    """Dictionary loop: out[i] = b + sum over present neighbours j at offset k of x[j] @ W_k."""
    row = {tuple(c): i for i, c in enumerate(coords.tolist())}
    c_in = x.shape[1]
    out = np.tile(b, (len(coords), 1)).astype(np.float64)
    for i, c in enumerate(coords.tolist()):
        for k, off in enumerate(itertools.product((-1, 0, 1), repeat=3)):
            j = row.get((c[0] + off[0], c[1] + off[1], c[2] + off[2]))
            if j is not None:
                out[i] += x[j] @ W[k * c_in : (k + 1) * c_in]
    return out


@pytest.mark.parametrize("m,res,c_in,c_out", [(40, 6, 3, 5), (300, 10, 4, 2)])
def test_sparse_conv_matches_dictionary_loop(m, res, c_in, c_out):
    rng = np.random.default_rng(m)
    coords = _random_voxels(rng, m, res)
    x = rng.normal(size=(m, c_in)).astype(np.float32)
    conv = SparseConv(c_in, c_out)
    table = torch.from_numpy(sparse.neighbor_table(coords, res))
    with torch.no_grad():
        got = conv(torch.from_numpy(x), table).numpy()
    W = conv.linear.weight.detach().numpy().T  # (27 c_in, c_out)
    want = _conv_naive(coords, x, W, conv.linear.bias.detach().numpy())
    np.testing.assert_allclose(got, want, atol=1e-5)


def test_gather_only_backward_matches_autograd():
    rng = np.random.default_rng(3)
    coords = _random_voxels(rng, 500, 12)
    table = torch.from_numpy(sparse.neighbor_table(coords, 12))
    conv = SparseConv(4, 6)
    x = torch.from_numpy(rng.normal(size=(500, 4)).astype(np.float32))
    grads = []
    for fast in (True, False):
        SparseConv.symmetric_backward = fast
        xi = x.clone().requires_grad_(True)
        conv.zero_grad()
        (conv(xi, table) ** 2).sum().backward()
        grads.append((xi.grad.clone(), conv.linear.weight.grad.clone()))
    SparseConv.symmetric_backward = True
    torch.testing.assert_close(grads[0][0], grads[1][0], atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(grads[0][1], grads[1][1], atol=1e-3, rtol=1e-4)


def _draw(cfg: ModelConfig, seed: int = 0, n: int = 3000) -> dict:
    rng = np.random.default_rng(seed)
    oriented = data.orient(ellipsoid_sample(n=n, seed=seed), np.eye(3))
    keep = np.arange(len(oriented["points"]))
    pts = np.clip(oriented["points"], -0.5, 0.5 - 1e-6)
    return data.prepare(oriented, keep, pts, oriented["normals"], cfg, rng, 512, 512)


@pytest.mark.parametrize("name", ["paper", "small"])
def test_config_trains_and_infers_on_a_tiny_input(name):
    cfg = preset(name)
    torch.manual_seed(0)
    model = build_model(cfg)
    item = _draw(cfg)
    assert len(item["nbr"]) == cfg.encoder_levels + 1
    out = model(to_tensors(item))
    assert out["mu"].shape == (len(item["nbr"][-1]), cfg.latent_dim)
    assert out["cf"].shape == (512, cfg.cf_channels) and out["sdf"].shape == (512,)
    assert [len(x) for x in out["occ_logits"]] == [len(t) for t in item["child_nbr"]]
    model.eval()
    rec = reconstruct(model, item["cf_points"], item["cf_normals"], item["cf_points"][:50],
                      item["sdf_points"][:60])  # fmt: skip
    assert rec["cf"].shape == (50, cfg.cf_channels) and rec["sdf"].shape == (60,)
    assert np.isfinite(rec["cf"]).all() and np.isfinite(rec["sdf"]).all()
    assert rec["coords"].max() < cfg.output_res


def test_model_rebuilt_from_checkpoint_config_gives_identical_outputs(tmp_path):
    cfg = preset("tiny")
    torch.manual_seed(1)
    model = build_model(cfg)
    opt = torch.optim.Adam(model.parameters())
    save_checkpoint(tmp_path / "ckpt.pt", model, opt, 7, TrainConfig())
    export_fp16(tmp_path / "ckpt.pt", tmp_path / "small.pt")
    batch = to_tensors(_draw(cfg, seed=2))
    model.eval()
    with torch.no_grad():
        want = model(batch)
        full = load_model(tmp_path / "ckpt.pt")(batch)
        half = load_model(tmp_path / "small.pt")(batch)
    for key in ("cf", "sdf", "mu"):
        torch.testing.assert_close(full[key], want[key], atol=0, rtol=0)
        torch.testing.assert_close(half[key], want[key], atol=2e-2, rtol=2e-2)
    ckpt = torch.load(tmp_path / "small.pt", weights_only=False)
    assert all(v.dtype == torch.float16 for v in ckpt["model"].values())
    assert ModelConfig.from_dict(ckpt["config"]) == cfg


def test_config_rejects_inconsistent_resolutions():
    with pytest.raises(ValueError, match="input_res"):
        ModelConfig(input_res=100)
