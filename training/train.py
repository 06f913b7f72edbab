"""train.py: ``python -m training.train [--data DIR] --out runs/NAME`` (``--data`` defaults to
:data:`training.data.DEFAULT_CACHE`).

Seeded and resumable: draw ``step`` is fixed by ``(seed, step)`` (see
:class:`training.data.StepDraws`), the checkpoint ``<out>/ckpt.pt`` holds model,
optimiser, step and RNG state, and is written every ``save_every_s`` seconds, at the
end, and on SIGTERM / SIGINT. ``<out>/log.jsonl`` gets one line per ``log_every``
steps (losses, steps/s) and one per validation (``"val": {...}``). A run first drops the rows
past the step it starts from (those a run logged after its last checkpoint before it was killed,
which it logs anew; all of them for a new run), and one run at a time trains into a folder
(a second one raises :class:`RunLocked`), so each step is logged once. CPU by default with
``torch.set_num_threads(threads)``; CUDA when available, unchanged.
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import json
import math
import os
import signal
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from crossgen.io import atomic_write
from training import data
from training.config import ModelConfig, TrainConfig, preset
from training.losses import CF_LOSSES, total_loss
from training.model import build_model, to_tensors


def save_checkpoint(path: Path, model, opt, step: int, tcfg: TrainConfig, extra=None) -> None:
    """Atomically write ``{"config", "model", "optimizer", "step", "train_config", ...}``."""
    ckpt = {
        "config": model.cfg.to_dict(),
        "model": model.state_dict(),
        "optimizer": opt.state_dict(),
        "step": step,
        "train_config": asdict(tcfg),
        "torch_rng": torch.get_rng_state(),
        **(extra or {}),
    }
    atomic_write(path, lambda f: torch.save(ckpt, f))


def export_fp16(src: str | Path, dst: str | Path, info: dict | None = None) -> dict:
    """Write the weights of checkpoint ``src`` as float16 to ``dst`` (no optimiser state).

    The result keeps ``config`` (rebuild with :func:`training.model.load_model`), ``step``
    and ``info`` (free-form: data, validation figures). Returns the dict written.
    """
    ckpt = torch.load(src, map_location="cpu", weights_only=False)
    small = {
        "config": ckpt["config"],
        "model": {k: v.half() for k, v in ckpt["model"].items()},
        "step": ckpt.get("step"),
        "seed": ckpt.get("train_config", {}).get("seed"),
        "train_config": ckpt.get("train_config"),
        "info": info if info is not None else _run_info(Path(src).parent),
    }
    dst = Path(dst)
    dst.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(dst, lambda f: torch.save(small, f))
    return small


def _run_info(run: Path) -> dict:
    """Facts of a run folder for the shipped checkpoint: last logged losses and validation."""
    info: dict = {"recipe": "docs/MODEL.md", "split": "training/split.json"}
    config = run / "config.json"
    if config.is_file() and "augment" in (saved := json.loads(config.read_text())):
        info["augment"] = saved["augment"]
    log = run / "log.jsonl"
    if log.is_file():
        rows = [json.loads(x) for x in log.read_text().splitlines() if x.strip()]
        train_rows = [r for r in rows if "loss" in r]
        val_rows = [r for r in rows if "val" in r]
        if train_rows:
            info["last_log"] = train_rows[-1]
            info["train_shapes_cached"] = train_rows[-1].get("shapes")
        if val_rows:
            info["validation"] = val_rows[-1]
    return info


def warm_start(model, path: str | Path) -> list[str]:
    """Copy the weights of checkpoint ``path`` into ``model`` where they fit.

    A tensor of the same shape is copied; one that differs only in its last (input)
    dimension, as the encoder's input projection does when voxel features are added, gets
    the old columns and zeros for the new ones; anything else (a head with another output
    size) keeps its fresh initialisation. Returns the names not copied in full.
    """
    old = torch.load(path, map_location="cpu", weights_only=False)["model"]
    state, partial = model.state_dict(), []
    for name, new in state.items():
        src = old.get(name)
        if src is not None and src.shape == new.shape:
            new.copy_(src.to(new.dtype))
            continue
        partial.append(name)
        if src is not None and src.dim() == 2 and src.shape[0] == new.shape[0]:
            k = min(src.shape[1], new.shape[1])
            new.zero_()
            new[:, :k] = src[:, :k].to(new.dtype)
    model.load_state_dict(state)
    return partial


def lr_at(step: int, tcfg: TrainConfig) -> float:
    """Linear warm-up then cosine decay from ``lr`` to ``lr_min`` over ``steps``."""
    if step < tcfg.warmup:
        return tcfg.lr * (step + 1) / tcfg.warmup
    t = min(1.0, (step - tcfg.warmup) / max(1, tcfg.steps - tcfg.warmup))
    return tcfg.lr_min + 0.5 * (tcfg.lr - tcfg.lr_min) * (1 + math.cos(math.pi * t))


class _Stop:
    """SIGTERM / SIGINT set a flag; the loop saves and exits at the next step."""

    def __init__(self) -> None:
        self.flag = False
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, self._set)

    def _set(self, *_):
        self.flag = True


def _ignore_stop_signals(_worker_id: int) -> None:
    """DataLoader worker init: SIGTERM / SIGINT are for the main process (a ``pkill`` of
    the command line reaches the workers too), which then saves and stops them."""
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, signal.SIG_IGN)


class RunLocked(RuntimeError):
    """Another run is training into the folder (:func:`train`)."""


@contextlib.contextmanager
def _run_lock(out: Path):
    """Hold an exclusive lock on the run folder ``out`` while the block runs (the process's end
    releases it too). A second run into the same folder, which would log every step twice and
    save over the first's checkpoint, raises :class:`RunLocked` instead."""
    fd = os.open(out, os.O_RDONLY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise RunLocked(f"another training run is writing into {out}") from None
        yield
    finally:
        os.close(fd)


def _trim_log(log: Path, step: int) -> int:
    """Drop the rows of ``log`` (jsonl) past ``step``, the step the run starts from: rows that a
    run logged after its last checkpoint and this one logs again, and a last line cut short
    by a kill. Returns how many it dropped (the file is rewritten only then)."""
    if not log.is_file():
        return 0
    lines = [x for x in log.read_text().splitlines() if x.strip()]
    keep = [x for x in lines if _logged_step(x) <= step]
    if len(keep) < len(lines):
        atomic_write(log, lambda f: f.write("".join(x + "\n" for x in keep).encode()))
    return len(lines) - len(keep)


def _logged_step(line: str) -> float:
    """The ``step`` of a log row; infinite for a line that is not a whole JSON object."""
    try:
        row = json.loads(line)
    except json.JSONDecodeError:
        return math.inf
    return row.get("step", 0) if isinstance(row, dict) else math.inf


def _loader(draws: data.StepDraws, start: int, stop: int, workers: int):
    if workers == 0:
        return (draws[s] for s in range(start, stop))
    return torch.utils.data.DataLoader(
        draws,
        batch_size=None,
        sampler=range(start, stop),
        num_workers=workers,
        collate_fn=lambda x: x,
        worker_init_fn=_ignore_stop_signals,
        prefetch_factor=2,
        persistent_workers=False,
    )


def train(
    data_dir: str | Path,
    out: str | Path,
    cfg: ModelConfig,
    tcfg: TrainConfig,
    resume: bool = False,
    workers: int = 1,
    aug: data.Augment | None = None,
    train_ids: list[str] | None = None,
    val_ids: list[str] | None = None,
    device: str | None = None,
    init: str | Path | None = None,
) -> dict:
    """Train ``cfg`` on the cache ``data_dir`` into ``out``; returns the last log record.

    ``init`` names a checkpoint to start a new run from (:func:`warm_start`); it is
    ignored when the run resumes from its own checkpoint.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with _run_lock(out):
        return _train_into(
            data_dir, out, cfg, tcfg, resume, workers, aug, train_ids, val_ids, device, init
        )


def _train_into(
    data_dir: str | Path,
    out: Path,
    cfg: ModelConfig,
    tcfg: TrainConfig,
    resume: bool,
    workers: int,
    aug: data.Augment | None,
    train_ids: list[str] | None,
    val_ids: list[str] | None,
    device: str | None,
    init: str | Path | None,
) -> dict:
    """:func:`train`'s run, with the folder ``out`` made and locked."""
    torch.set_num_threads(tcfg.threads)
    device = device or ("cuda" if torch.cuda.is_available() else "cpu")
    torch.manual_seed(tcfg.seed)
    np.random.seed(tcfg.seed)
    ckpt_path = out / "ckpt.pt"
    step = 0
    if resume and ckpt_path.is_file():
        ckpt = torch.load(ckpt_path, map_location="cpu", weights_only=False)
        cfg = ModelConfig.from_dict(ckpt["config"])
        model = build_model(cfg).to(device)
        model.load_state_dict(ckpt["model"])
        opt = torch.optim.AdamW(model.parameters(), lr=tcfg.lr, weight_decay=tcfg.weight_decay)
        opt.load_state_dict(ckpt["optimizer"])
        torch.set_rng_state(ckpt["torch_rng"])
        step = int(ckpt["step"])
    else:
        model = build_model(cfg).to(device)
        if init is not None:
            fresh = warm_start(model, init)
            sys.stderr.write(f"warm start from {init}; not copied in full: {fresh}\n")
        opt = torch.optim.AdamW(model.parameters(), lr=tcfg.lr, weight_decay=tcfg.weight_decay)
    if train_ids is None or val_ids is None:
        split = json.loads(data.SPLIT_FILE.read_text())
        train_ids, val_ids = split["train"], split["validation"]
    aug = aug or data.Augment()
    train_ds = data.CrossGenDataset(data_dir, train_ids, cfg, aug, tcfg.seed, tcfg.n_cf, tcfg.n_sdf)
    val_ds = None
    if tcfg.val_every > 0 and any(data.cache_path(data_dir, s).is_file() for s in val_ids):
        val_ds = data.CrossGenDataset(data_dir, val_ids, cfg, None, tcfg.seed, 4096, 4096)
    (out / "config.json").write_text(
        json.dumps(
            {"model": cfg.to_dict(), "train": asdict(tcfg), "augment": asdict(aug)}, indent=1
        )
    )
    dropped = _trim_log(out / "log.jsonl", step)
    if dropped:
        sys.stderr.write(f"log.jsonl: dropped {dropped} rows past step {step}\n")
    stop = _Stop()
    log_file = open(out / "log.jsonl", "a")  # noqa: SIM115 - closed in finally
    last_save, t_log, sums, record = time.time(), time.perf_counter(), {}, {}
    model.train()
    try:
        draws = data.StepDraws(train_ds, family_weights=tcfg.family_weights)
        for item in _loader(draws, step, tcfg.steps, workers):
            for group in opt.param_groups:
                group["lr"] = lr_at(step, tcfg)
            batch = to_tensors({k: v for k, v in item.items() if k != "id"}, device)
            out_ = model(batch)
            loss, terms = total_loss(out_, batch, tcfg, cfg.sdf_scale)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), tcfg.grad_clip)
            opt.step()
            step += 1
            for k, v in {"loss": loss.item(), **terms, "n": 1}.items():
                sums[k] = sums.get(k, 0.0) + v
            if step % tcfg.log_every == 0:
                dt, n = time.perf_counter() - t_log, sums.pop("n")
                record = {k: v / n for k, v in sums.items()}
                record.update(step=step, lr=lr_at(step, tcfg), steps_per_s=n / dt,
                              shapes=len(train_ds), time=time.time())  # fmt: skip
                log_file.write(json.dumps(record) + "\n")
                log_file.flush()
                sums, t_log = {}, time.perf_counter()
            if val_ds is not None and step % tcfg.val_every == 0:
                from training.evaluate import evaluate

                val_ds.refresh()
                v = evaluate(model, val_ds, tcfg.val_shapes, seed=tcfg.seed)
                log_file.write(json.dumps({"step": step, "val": v, "time": time.time()}) + "\n")
                log_file.flush()
                t_log = time.perf_counter()
            if stop.flag or time.time() - last_save > tcfg.save_every_s:
                save_checkpoint(ckpt_path, model, opt, step, tcfg)
                last_save = time.time()
            if stop.flag:
                break
        save_checkpoint(ckpt_path, model, opt, step, tcfg)
    finally:
        log_file.close()
    return {**record, "step": step}


def _family_weight(text: str) -> tuple[str, float]:
    """``"thin=3"`` -> ``("thin", 3.0)`` (``--family-weight``)."""
    name, sep, w = text.partition("=")
    try:
        weight = float(w)
    except ValueError:
        weight = -1.0
    if not sep or not name or weight < 0:
        raise argparse.ArgumentTypeError(f"expected FAMILY=W with W >= 0, not {text!r}")
    return name, weight


def parser() -> argparse.ArgumentParser:
    """The command line of :func:`main`."""
    p = argparse.ArgumentParser(prog="python -m training.train")
    p.add_argument("--data", default=data.DEFAULT_CACHE, help="cache folder (training.data build)")
    p.add_argument("--out", required=True, help="run folder (runs/NAME)")
    p.add_argument("--resume", action="store_true", help="continue from <out>/ckpt.pt")
    p.add_argument("--steps", type=int, default=TrainConfig.steps, help="total steps")
    p.add_argument("--config", default="small", help="model preset: small, paper, tiny")
    p.add_argument("--lr", type=float, default=TrainConfig.lr)
    p.add_argument("--lr-min", type=float, default=TrainConfig.lr_min, help="cosine floor")
    p.add_argument("--warmup", type=int, default=TrainConfig.warmup)
    p.add_argument("--seed", type=int, default=TrainConfig.seed)
    p.add_argument("--threads", type=int, default=TrainConfig.threads)
    p.add_argument("--workers", type=int, default=1, help="data-loading processes (0: inline)")
    p.add_argument("--val-every", type=int, default=TrainConfig.val_every)
    p.add_argument("--cf-loss", default=TrainConfig.cf_loss, choices=list(CF_LOSSES))
    p.add_argument("--init", help="checkpoint to warm-start a new run from (matching weights)")
    p.add_argument("--w-cf", type=float, default=TrainConfig.w_cf, help="weight of L_cf")
    p.add_argument("--p-estimated-normals", type=float, default=data.Augment.p_estimated_normals,
                   help="share of draws whose input normals are estimated from the augmented "
                   "points, as the runtime does for clouds without normals")  # fmt: skip
    p.add_argument("--family-weight", action="append", default=[], metavar="FAMILY=W",
                   type=_family_weight, help="draw FAMILY's shapes W times as often "
                   "(training.data.family: organic, thin, ..., mesh); repeatable")  # fmt: skip
    p.add_argument("--export-fp16", nargs=2, metavar=("CKPT", "DST"),
                   help="only write CKPT's weights as float16 to DST and exit")  # fmt: skip
    return p


def main(argv: list[str] | None = None) -> int:
    """Command line of ``python -m training.train`` (:func:`parser`)."""
    p = parser()
    args = p.parse_args(argv)
    if args.export_fp16:
        small = export_fp16(*args.export_fp16)
        sys.stdout.write(f"wrote {args.export_fp16[1]} (step {small['step']})\n")
        return 0
    tcfg = TrainConfig(
        steps=args.steps, lr=args.lr, lr_min=args.lr_min, warmup=args.warmup, seed=args.seed,
        threads=args.threads, val_every=args.val_every, cf_loss=args.cf_loss, w_cf=args.w_cf,
        family_weights=dict(args.family_weight),
    )  # fmt: skip
    if not 0.0 <= args.p_estimated_normals <= 1.0:
        p.error("--p-estimated-normals must lie in [0, 1]")
    aug = data.Augment(p_estimated_normals=args.p_estimated_normals)
    try:
        record = train(
            args.data, args.out, preset(args.config), tcfg, args.resume, args.workers, aug=aug,
            init=args.init,
        )  # fmt: skip
    except RunLocked as e:
        sys.stderr.write(f"{e}\n")
        return 1
    sys.stdout.write(json.dumps(record) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
