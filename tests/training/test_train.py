"""The train loop: a tiny configuration on a tiny shape learns, logs, and resumes."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.training.helpers import write_cache
from training import data
from training.config import TrainConfig, preset
from training.curves import loss_table, read_log
from training.model import load_model
from training.train import RunLocked, export_fp16, lr_at, main, train


def _tcfg(steps: int, **kw) -> TrainConfig:
    kw = dict(dict(val_every=0), **kw)
    return TrainConfig(steps=steps, lr=3e-3, warmup=5, log_every=5, n_cf=256, n_sdf=256,
                       threads=1, save_every_s=1e9, **kw)  # fmt: skip


def _torus_run(tmp_path, val_ids: tuple[str, ...] = ()) -> tuple:
    """A cache of ``torus/0`` (the training shape) and ``val_ids``, and ``train``'s keywords."""
    cache = write_cache(tmp_path / "cache", ["torus/0", *val_ids])
    kw = dict(workers=0, train_ids=["torus/0"], val_ids=list(val_ids),
              aug=data.Augment(min_points=2000, max_points=2000))  # fmt: skip
    return cache, kw


def test_tiny_training_lowers_the_loss(tmp_path):
    cache = write_cache(tmp_path / "cache", ["organic/0"])
    aug = data.Augment(rotate=False, min_points=2000, max_points=2000, p_noise=0.0)
    train(cache, tmp_path / "run", preset("tiny"), _tcfg(30), workers=0, aug=aug,
          train_ids=["organic/0"], val_ids=[])  # fmt: skip
    log = [json.loads(x) for x in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    losses = [r["loss"] for r in log]
    assert len(losses) == 6 and np.isfinite(losses).all()
    assert np.mean(losses[-2:]) < 0.9 * np.mean(losses[:2]), losses
    assert log[-1]["occ"] < log[0]["occ"]
    assert load_model(tmp_path / "run" / "ckpt.pt").cfg == preset("tiny")
    rows, val = read_log(tmp_path / "run" / "log.jsonl")
    table = loss_table(rows, every=10)
    assert val == [] and table.count("\n") == 4 and "| 30 |" in table


def test_resume_continues_from_the_saved_step(tmp_path):
    cache, kw = _torus_run(tmp_path)
    out = tmp_path / "run"
    assert train(cache, out, preset("tiny"), _tcfg(5), **kw)["step"] == 5
    assert train(cache, out, preset("tiny"), _tcfg(10), resume=True, **kw)["step"] == 10
    steps = [json.loads(x)["step"] for x in (out / "log.jsonl").read_text().splitlines()]
    assert steps == [5, 10]
    # the augmentation is recorded with the run and in the exported weights' info
    assert json.loads((out / "config.json").read_text())["augment"]["min_points"] == 2000
    info = export_fp16(out / "ckpt.pt", tmp_path / "small.pt")["info"]
    assert info["augment"]["p_estimated_normals"] == 0.0


def test_resume_after_a_kill_logs_each_step_once(tmp_path):
    # a run killed after it logged steps it did not save (here: its checkpoint put back to step
    # 5 after it logged 10 and its validation) is resumed from 5: steps 10 are logged anew, once
    import shutil

    cache, kw = _torus_run(tmp_path, ("torus/1",))
    tcfg = dict(val_every=10, val_shapes=1)
    out = tmp_path / "run"
    train(cache, out, preset("tiny"), _tcfg(5, **tcfg), **kw)
    shutil.copy(out / "ckpt.pt", tmp_path / "ckpt5.pt")
    train(cache, out, preset("tiny"), _tcfg(10, **tcfg), resume=True, **kw)
    killed = (out / "log.jsonl").read_text().splitlines()
    with open(out / "log.jsonl", "a") as f:
        f.write('{"loss": 1.0, "st')  # a row cut short by the kill
    shutil.copy(tmp_path / "ckpt5.pt", out / "ckpt.pt")
    assert train(cache, out, preset("tiny"), _tcfg(15, **tcfg), resume=True, **kw)["step"] == 15
    rows = [json.loads(x) for x in (out / "log.jsonl").read_text().splitlines()]
    kinds = [(r["step"], "val" in r) for r in rows]
    assert kinds == [(5, False), (10, False), (10, True), (15, False)]
    assert [json.loads(x)["step"] for x in killed] == [5, 10, 10]
    assert rows[0] == json.loads(killed[0])  # the rows up to the checkpoint are kept as they were


def test_a_second_run_into_the_same_folder_is_refused(tmp_path, capsys):
    import fcntl
    import os

    cache, kw = _torus_run(tmp_path)
    out = tmp_path / "run"
    out.mkdir()
    fd = os.open(out, os.O_RDONLY)  # a run that holds the folder
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(RunLocked, match="another training run"):
            train(cache, out, preset("tiny"), _tcfg(5), **kw)
        assert main(["--out", str(out), "--data", str(cache), "--config", "tiny"]) == 1
        assert "another training run" in capsys.readouterr().err
        assert not (out / "log.jsonl").exists() and not (out / "config.json").exists()
    finally:
        os.close(fd)
    assert train(cache, out, preset("tiny"), _tcfg(5), **kw)["step"] == 5


def test_learning_rate_warms_up_then_decays():
    t = TrainConfig(steps=100, warmup=10, lr=1e-3, lr_min=1e-4)
    assert lr_at(0, t) < lr_at(9, t) <= 1e-3
    assert abs(lr_at(100, t) - 1e-4) < 1e-12 and lr_at(50, t) > lr_at(90, t)


def test_family_weight_flags_reach_the_train_config():
    from training.train import parser

    args = parser().parse_args(["--out", "x", "--family-weight", "thin=3", "--family-weight",
                                "mesh=1.5"])  # fmt: skip
    assert dict(args.family_weight) == {"thin": 3.0, "mesh": 1.5}
    for bad in ("thin", "thin=-1", "=2", "thin=x"):
        with pytest.raises(SystemExit):
            parser().parse_args(["--out", "x", "--family-weight", bad])
