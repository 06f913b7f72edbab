"""curves.py: markdown tables of a run's log.jsonl (loss terms by step, validation rows).

``python -m training.curves runs/NAME/log.jsonl [--every 50]``
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def read_log(path: str | Path) -> tuple[list[dict], list[dict]]:
    """Training records and validation records of a log.jsonl."""
    rows = [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]
    return [r for r in rows if "loss" in r], [r for r in rows if "val" in r]


def loss_table(train: list[dict], every: int = 50) -> str:
    """Markdown table of the logged loss terms, one row per ``every`` steps."""
    lines = [
        "| step | loss | L_o | L_cf | L_sdf (/0.02) | L_kl | steps/s |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in train:
        if r["step"] % every == 0 or r is train[-1]:
            lines.append(
                f"| {r['step']} | {r['loss']:.3f} | {r['occ']:.3f} | {r['cf']:.3f} | "
                f"{r['sdf']:.3f} | {r['kl']:.1f} | {r['steps_per_s']:.3f} |"
            )
    return "\n".join(lines)


def val_table(val: list[dict]) -> str:
    """Markdown table of the validation records."""
    lines = [
        "| step | AE teacher (aniso) | AE teacher (all) | AE principal (aniso) | SDF MAE | "
        "SDF no-voxel share | IoU 64^3 |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in val:
        v = r["val"]
        lines.append(
            f"| {r['step']} | {v['ae_teacher_aniso']:.3f} | {v['ae_teacher_all']:.3f} | "
            f"{v['ae_pd_aniso']:.3f} | {v['sdf_mae']:.4f} | {v['sdf_missing']:.3f} | "
            f"{v['iou']:.3f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Print both tables."""
    p = argparse.ArgumentParser(prog="python -m training.curves")
    p.add_argument("log")
    p.add_argument("--every", type=int, default=50)
    args = p.parse_args(argv)
    train, val = read_log(args.log)
    sys.stdout.write(loss_table(train, args.every) + "\n\n" + val_table(val) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
