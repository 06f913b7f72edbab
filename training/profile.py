"""profile.py: seconds per training step (forward + backward + Adam) of model presets.

``python -m training.profile --configs small,res128,paper --shapes 3 --repeats 3``
prints one JSON line per (config, variant) with the median seconds per step over
the same cached shapes, each in the same random rotation. ``--plain-backward`` turns
off the gather-only backward of the 3x3x3 convolutions (the scatter_add baseline).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
import torch

from training import data, model
from training.config import TrainConfig, preset
from training.losses import total_loss


def time_steps(cfg, items: list[dict], repeats: int, seed: int = 0) -> dict:
    """Median seconds per optimiser step of ``cfg`` over ``items`` (numpy draws)."""
    torch.manual_seed(seed)
    net = model.build_model(cfg)
    opt = torch.optim.Adam(net.parameters(), 1e-3)
    tcfg = TrainConfig()
    batches = [model.to_tensors({k: v for k, v in it.items() if k != "id"}) for it in items]
    times = []
    for r in range(repeats + 1):
        for b in batches:
            t = time.perf_counter()
            loss, _ = total_loss(net(b), b, tcfg, cfg.sdf_scale)
            opt.zero_grad()
            loss.backward()
            opt.step()
            if r > 0:  # the first pass warms up allocators
                times.append(time.perf_counter() - t)
    voxels = [len(it["feats0"]) for it in items]
    return {"config": cfg.name, "s_per_step": float(np.median(times)),
            "input_voxels": int(np.mean(voxels))}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    """Command line of ``python -m training.profile``."""
    p = argparse.ArgumentParser(prog="python -m training.profile")
    p.add_argument("--data", default="cache/dataset")
    p.add_argument("--configs", default="small")
    p.add_argument("--shapes", type=int, default=3)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--plain-backward", action="store_true")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    if args.plain_backward:
        model.SparseConv.symmetric_backward = False
    split = json.loads(data.SPLIT_FILE.read_text())
    for name in args.configs.split(","):
        cfg = preset(name)
        ds = data.CrossGenDataset(args.data, split["train"], cfg, data.Augment(), seed=0)
        items = [ds.draw(i, np.random.default_rng([0, i])) for i in range(args.shapes)]
        rec = time_steps(cfg, items, args.repeats)
        rec.update(plain_backward=args.plain_backward, threads=args.threads)
        sys.stdout.write(json.dumps(rec) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
