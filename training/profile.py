"""profile.py: seconds per training step (forward + backward + Adam) of model presets.

``python -m training.profile --configs small,res128,paper --shapes 2 --repeats 3``
prints one JSON line per (config, backward variant) with the median seconds per step
over the same cached shapes in the same random rotations. The variants are timed
interleaved (round robin, one step each), so a change in the load of the shared
machine hits all of them alike. ``--compare-backward`` adds, per config, the
``scatter_add`` backward of ``index_select`` next to the gather-only backward of
:class:`training.model._SymmetricConv`.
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


class _Case:
    """One (config, backward variant): a model, its optimiser and its batches."""

    def __init__(self, cfg, items: list[dict], symmetric: bool, seed: int = 0) -> None:
        torch.manual_seed(seed)
        self.cfg, self.symmetric = cfg, symmetric
        self.net = model.build_model(cfg)
        self.opt = torch.optim.Adam(self.net.parameters(), 1e-3)
        self.batches = [model.to_tensors({k: v for k, v in it.items() if k != "id"})
                        for it in items]  # fmt: skip
        self.voxels = int(np.mean([len(it["feats0"]) for it in items]))
        self.times: list[float] = []

    def step(self, b: dict, record: bool) -> None:
        model.SparseConv.symmetric_backward = self.symmetric
        t = time.perf_counter()
        loss, _ = total_loss(self.net(b), b, TrainConfig(), self.cfg.sdf_scale)
        self.opt.zero_grad()
        loss.backward()
        self.opt.step()
        if record:
            self.times.append(time.perf_counter() - t)


def main(argv: list[str] | None = None) -> int:
    """Command line of ``python -m training.profile``."""
    p = argparse.ArgumentParser(prog="python -m training.profile")
    p.add_argument("--data", default="cache/dataset")
    p.add_argument("--configs", default="small")
    p.add_argument("--shapes", type=int, default=2)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--compare-backward", action="store_true")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    split = json.loads(data.SPLIT_FILE.read_text())
    cases = []
    for name in args.configs.split(","):
        cfg = preset(name)
        ds = data.CrossGenDataset(args.data, split["train"], cfg, data.Augment(), seed=0)
        items = [ds.draw(i, np.random.default_rng([0, i])) for i in range(args.shapes)]
        for symmetric in (True, False) if args.compare_backward else (True,):
            cases.append(_Case(cfg, items, symmetric))
    for r in range(args.repeats + 1):  # pass 0 warms up allocators and caches
        for i in range(args.shapes):
            for case in cases:
                case.step(case.batches[i], record=r > 0)
    model.SparseConv.symmetric_backward = True
    for case in cases:
        rec = {"config": case.cfg.name, "s_per_step": float(np.median(case.times)),
               "backward": "gather" if case.symmetric else "scatter_add",
               "input_voxels": case.voxels, "threads": args.threads}  # fmt: skip
        sys.stdout.write(json.dumps(rec) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
