"""train.py: train the sketch encoder and both denoisers, resumable from checkpoints.

``python -m training.diffusion.train DATA.npz --out runs/diffusion --steps N``

Each step draws a batch of training shapes, one random view's sketch each, and one
diffusion time per sample; stage 1 learns ``occ_0`` from ``occ_t`` and the sketch
embedding (the embedding zeroed with probability ``cond_drop``), stage 2 learns the
codes from ``z_t`` and the occupancy, its loss restricted to occupied cells. Both
losses are mean squared errors on ``x_0`` and are summed; one AdamW optimises all
three modules. ``OUT/checkpoint.pt`` (weights, optimiser, step, configs, curve) is
written every ``save_every`` steps and at the end; starting again with the same
``--out`` resumes from it. ``OUT/curve.csv`` holds the losses.
"""

from __future__ import annotations

import argparse
import csv
import logging
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as nnf

from crossgen.generate import GRAPHS, alpha_bar
from crossgen.io import atomic_write
from crossgen.sketch import lift_table
from training.diffusion.latents import dense_codes, latent_scale, load_dataset
from training.diffusion.model import DiffusionConfig, build_models

log = logging.getLogger(__name__)


@dataclass
class TrainConfig:
    """Optimisation settings (saved in the checkpoint)."""

    steps: int = 2000  # optimisation steps in total (a resumed run continues to this)
    batch: int = 16
    lr: float = 1e-3
    weight_decay: float = 1e-4
    save_every: int = 200
    log_every: int = 20
    seed: int = 0
    max_minutes: float = 0.0  # stop (and save) after this much wall time; 0 = no limit
    stages: str = "both"  # "occupancy" or "latent" trains one stage (two processes in parallel)
    threads: int = 1  # torch threads; more only help on an otherwise idle machine
    init: str = ""  # start a new run from this checkpoint's weights where shapes agree


def _batch(data: dict, idx: np.ndarray, rng: np.random.Generator, cfg: DiffusionConfig):
    """Tensors of one batch: ink (b,1,s,s), occ in {0,1} (b,1,g,g,g), codes (b,c,g,g,g)
    (divided by ``cfg.latent_scale`` when set), lift (b, g^3) int64 (None without spatial
    conditioning)."""
    views = rng.integers(0, data["sketches"].shape[1], len(idx))
    ink = 1.0 - data["sketches"][idx, views].astype(np.float32) / 255.0
    occ = data["occ"][idx].astype(np.float32)[:, None]
    codes = dense_codes(data, idx)
    if cfg.latent_scale is not None:
        codes /= np.asarray(cfg.latent_scale, np.float32)[None, :, None, None, None]
    lift = None
    if cfg.spatial:
        side = cfg.sketch_size // 8
        tables = np.stack([lift_table(str(v), cfg.grid, side) for v in data["views"]])
        lift = torch.from_numpy(tables[views])
    return (torch.from_numpy(ink[:, None]), torch.from_numpy(occ), torch.from_numpy(codes),
            lift)  # fmt: skip


def diffusion_losses(models: dict, cfg: DiffusionConfig, ink, occ, codes, rng,
                     stages: str = "both", lift=None):  # fmt: skip
    """Stage-1 and stage-2 losses of one batch (``occ`` in {0, 1}), as two scalars.

    ``stages`` "occupancy" or "latent" computes only that one (the other is zero).
    ``lift (b, g^3)``: the cells' sketch pixels, for spatial conditioning.
    """
    b = len(ink)
    t = rng.uniform(0.0, 1.0, size=(2, b))
    ab = torch.from_numpy(alpha_bar(t).astype(np.float32))  # (2, b)
    zero = torch.zeros(())
    if stages == "latent":
        return zero, _latent_loss(models, codes, occ, t[1], ab[1])
    keep = torch.from_numpy((rng.random(b) >= cfg.cond_drop).astype(np.float32))
    if cfg.spatial:
        cond, cond_grid = models["sketch_encoder"](ink, lift)  # (b, d), (b, spatial, g, g, g)
        conds = (cond * keep[:, None], cond_grid * keep.view(b, 1, 1, 1, 1))
    else:
        conds = (models["sketch_encoder"](ink) * keep[:, None],)  # (b, d)
    x0 = 2.0 * occ - 1.0  # (b, 1, g, g, g)
    a = ab[0].view(b, 1, 1, 1, 1)
    x_t = a.sqrt() * x0 + (1 - a).sqrt() * torch.randn_like(x0)
    pred = models["occupancy_denoiser"](x_t, torch.from_numpy(t[0].astype(np.float32)), *conds)
    loss_occ = nnf.mse_loss(pred, x0)
    if stages == "occupancy":
        return loss_occ, zero
    return loss_occ, _latent_loss(models, codes, occ, t[1], ab[1])


def _latent_loss(models: dict, codes, occ, t: np.ndarray, ab) -> torch.Tensor:
    """Stage-2 loss: mean squared error of the codes over the occupied cells."""
    a = ab.view(-1, 1, 1, 1, 1)
    z_t = (a.sqrt() * codes + (1 - a).sqrt() * torch.randn_like(codes)) * occ
    z_pred = models["latent_denoiser"](z_t, torch.from_numpy(t.astype(np.float32)), occ)
    cells = occ.sum().clamp(min=1.0) * codes.shape[1]
    return ((z_pred - codes) ** 2 * occ).sum() / cells


def learning_rate(tcfg: TrainConfig, step: int) -> float:
    """Linear warm-up over the first 100 steps, then cosine decay to zero at ``tcfg.steps``."""
    warm = min(1.0, (step + 1) / 100)
    return tcfg.lr * warm * 0.5 * (1 + np.cos(np.pi * min(step / tcfg.steps, 1.0)))


def train(
    data_path: str | Path,
    out: str | Path,
    cfg: DiffusionConfig | None = None,
    tcfg: TrainConfig | None = None,
) -> dict:
    """Train (or resume) into ``out``; returns ``{"step", "loss_occ", "loss_lat", "seconds"}``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt_path = out / "checkpoint.pt"
    cfg, tcfg = cfg or DiffusionConfig(), tcfg or TrainConfig()
    if tcfg.stages not in ("both", "occupancy", "latent"):
        raise ValueError(f"stages must be both, occupancy or latent, not {tcfg.stages!r}")
    torch.set_num_threads(tcfg.threads)
    data = load_dataset(data_path)
    cfg.grid = int(data["occ"].shape[1])
    cfg.latent_channels = int(data["codes"].shape[1])
    cfg.sketch_size = int(data["sketches"].shape[-1])
    if str(data.get("codec", "sdf")) == "autoencoder":
        cfg.codec = "autoencoder"
        scale = latent_scale(data)
        cfg.latent_scale = [float(v) for v in scale]
        largest = np.abs(data["codes"][~data["test"][data["cell_shape"]]] / scale).max()
        cfg.code_clip = float(np.ceil(largest))  # the normalised codes' range
    state = None
    if ckpt_path.is_file():
        state = torch.load(ckpt_path, weights_only=False)
        cfg = DiffusionConfig(**state["config"])
        log.info("resuming %s at step %d", ckpt_path, state["step"])
    torch.manual_seed(tcfg.seed)
    models = build_models(cfg)
    trained = {"both": GRAPHS, "occupancy": GRAPHS[:2], "latent": GRAPHS[2:]}[tcfg.stages]
    params = [p for name in trained for p in models[name].parameters()]
    opt = torch.optim.AdamW(params, lr=tcfg.lr, weight_decay=tcfg.weight_decay)
    step, curve = 0, []
    if state is not None:
        for name, m in models.items():
            m.load_state_dict(state["models"][name])
        opt.load_state_dict(state["optimizer"])
        step, curve = int(state["step"]), list(state["curve"])
    elif tcfg.init:
        log.info("initialised from %s: %s", tcfg.init, warm_start(models, tcfg.init))
    train_idx = np.flatnonzero(~data["test"])
    rng = np.random.default_rng([tcfg.seed, step])
    torch.manual_seed(tcfg.seed + step)
    t0 = time.perf_counter()
    for m in models.values():
        m.train()
    while step < tcfg.steps:
        idx = rng.choice(train_idx, size=min(tcfg.batch, len(train_idx)), replace=False)
        ink, occ, codes, lift = _batch(data, idx, rng, cfg)
        loss_occ, loss_lat = diffusion_losses(models, cfg, ink, occ, codes, rng, tcfg.stages,
                                              lift)  # fmt: skip
        for group in opt.param_groups:
            group["lr"] = learning_rate(tcfg, step)
        opt.zero_grad(set_to_none=True)
        (loss_occ + loss_lat).backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        step += 1
        curve.append((step, loss_occ.item(), loss_lat.item()))
        if step % tcfg.log_every == 0:
            recent = np.array(curve[-tcfg.log_every :])[:, 1:].mean(axis=0)
            log.info("step %d  occ %.4f  latent %.4f", step, *recent)
        out_of_time = tcfg.max_minutes > 0 and time.perf_counter() - t0 > 60 * tcfg.max_minutes
        if step % tcfg.save_every == 0 or step == tcfg.steps or out_of_time:
            _save(ckpt_path, models, opt, step, cfg, tcfg, curve)
        if out_of_time:
            log.info("stopping at step %d: %.1f minutes are up", step, tcfg.max_minutes)
            break
    _write_curve(out / "curve.csv", curve)
    last = np.array(curve[-min(len(curve), 50) :]) if curve else np.zeros((1, 3))
    return {"step": step, "loss_occ": float(last[:, 1].mean()),
            "loss_lat": float(last[:, 2].mean()), "seconds": time.perf_counter() - t0}  # fmt: skip


def warm_start(models: dict, checkpoint: str | Path) -> dict[str, int]:
    """Copy the weights of ``checkpoint`` into ``models`` wherever name and shape agree.

    A warm start for another dataset (e.g. the sketch encoder and stage 1 trained on one
    codec's occupancy, continued on the other's). Returns the number of tensors copied
    per module; the optimiser and the step start afresh.
    """
    state = torch.load(checkpoint, weights_only=False)["models"]
    copied = {}
    for name, module in models.items():
        own = module.state_dict()
        same = {
            k: v for k, v in state.get(name, {}).items() if k in own and own[k].shape == v.shape
        }
        own.update(same)
        module.load_state_dict(own)
        copied[name] = len(same)
    return copied


def _save(path: Path, models, opt, step, cfg, tcfg, curve) -> None:
    state = {
        "models": {k: m.state_dict() for k, m in models.items()},
        "optimizer": opt.state_dict(),
        "step": step,
        "config": cfg.to_dict(),
        "train_config": asdict(tcfg),
        "curve": curve,
    }
    atomic_write(path, lambda tmp: torch.save(state, tmp), to_path=True)


def _write_curve(path: Path, curve: list) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["step", "loss_occ", "loss_latent"])
        w.writerows(curve)


def load_checkpoint(path: str | Path) -> tuple[dict, DiffusionConfig]:
    """The three modules (eval mode) and their config from a ``checkpoint.pt``."""
    state = torch.load(path, weights_only=False)
    cfg = DiffusionConfig(**state["config"])
    models = build_models(cfg)
    for name, m in models.items():
        m.load_state_dict(state["models"][name])
        m.eval()
    return models, cfg


def main(argv: list[str] | None = None) -> int:
    """Command line of :func:`train`."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("data", help="dataset from python -m training.diffusion.latents")
    p.add_argument("--out", default="runs/diffusion")
    t = TrainConfig()
    for name, value in asdict(t).items():
        p.add_argument(f"--{name.replace('_', '-')}", type=type(value), default=value)
    c = DiffusionConfig()
    for name in ("occ_width", "latent_width", "cond_dim", "cond_drop", "spatial"):
        p.add_argument(f"--{name.replace('_', '-')}", type=type(getattr(c, name)),
                       default=getattr(c, name))  # fmt: skip
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    tcfg = TrainConfig(**{k: getattr(args, k) for k in asdict(t)})
    cfg = DiffusionConfig(occ_width=args.occ_width, latent_width=args.latent_width,
                          cond_dim=args.cond_dim, cond_drop=args.cond_drop,
                          spatial=args.spatial)  # fmt: skip
    result = train(args.data, args.out, cfg, tcfg)
    print(result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
