"""bench: `crossgen bench`, per-stage timings of each part, side by side with peers.

Each suite is a module ``crossgen.bench.<name>`` exposing
``run(args) -> list[dict]`` (one dict per measured row) and optionally
``add_arguments(parser)``. Rows are printed as a Markdown table; with
``--write`` they are appended to docs/BENCHMARKS.md under the suite's heading
together with the command line that produced them.
"""

from __future__ import annotations

import argparse
import importlib
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

SUITES = {
    "field": "Classical cross field",
    "runtime": "Learned runtime",
    "quad": "Quad extraction",
    "service": "Service",
    "product": "The product path at 150k points",
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of `crossgen bench`."""
    p.add_argument("suites", nargs="*", default=[], help=f"suites to run: {', '.join(SUITES)}")
    p.add_argument("--repeats", type=int, default=5, help="repeats per timing (median reported)")
    p.add_argument("--peers", action="store_true", help="also run Instant Meshes and QuadriFlow")
    p.add_argument("--quick", action="store_true", help="small inputs, for a smoke run")
    p.add_argument(
        "--inputs", choices=["all", "analytic", "shared"], default="all",
        help="quad suite: analytic shapes, shared meshes or both",
    )  # fmt: skip
    p.add_argument("--write", action="store_true", help="append the rows to docs/BENCHMARKS.md")
    p.add_argument("--docs", default="docs/BENCHMARKS.md", help="file --write appends to")


def median_times(fn: Callable[[], object], repeats: int) -> tuple[float, float]:
    """Median wall-clock and median process CPU seconds of ``repeats`` calls of ``fn()``."""
    wall, cpu = [], []
    for _ in range(repeats):
        w, c = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - w)
        cpu.append(time.process_time() - c)
    return statistics.median(wall), statistics.median(cpu)


def format_table(rows: list[dict]) -> str:
    """Rows (dicts with the same keys) as a Markdown table."""
    if not rows:
        return "(no rows)\n"
    keys = list(rows[0])
    for r in rows[1:]:
        keys += [k for k in r if k not in keys]
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    for r in rows:
        lines.append("| " + " | ".join(_fmt(r.get(k, "")) for k in keys) + " |")
    return "\n".join(lines) + "\n"


def _fmt(x: object) -> str:
    if isinstance(x, float):
        return f"{x:.4g}"
    return str(x)


def append_rows(docs: Path, heading: str, command: str, rows: list[dict]) -> None:
    """Append a dated block of rows under ``## heading`` in ``docs``."""
    text = docs.read_text() if docs.exists() else "# Benchmarks\n"
    stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    block = (
        f"\n### {stamp}: `{command}`\n\n"
        f"Machine: {platform.machine()}, {_cpu_count()} cores, "
        f"Python {platform.python_version()}\n\n" + format_table(rows)
    )
    marker = f"## {heading}\n"
    if marker in text:
        head, tail = text.split(marker, 1)
        nxt = tail.find("\n## ")
        section, rest = (tail, "") if nxt < 0 else (tail[:nxt], tail[nxt:])
        text = head + marker + section.rstrip("\n") + "\n" + block + rest
    else:
        text = text.rstrip("\n") + f"\n\n{marker}" + block
    docs.write_text(text)


def _cpu_count() -> int:
    import os

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()


def main(args: argparse.Namespace) -> int:
    """Run the chosen suites (all that import when none named) and print their rows."""
    names = args.suites or list(SUITES)
    unknown = [n for n in names if n not in SUITES]
    if unknown:
        raise ValueError(f"unknown suite {unknown[0]!r}; choose from {', '.join(SUITES)}")
    command = "crossgen bench " + " ".join(sys.argv[2:]) if len(sys.argv) > 2 else "crossgen bench"
    for name in names:
        try:
            suite = importlib.import_module(f"crossgen.bench.{name}")
        except ImportError as exc:
            sys.stderr.write(f"bench {name}: skipped ({exc})\n")
            continue
        rows = suite.run(args)
        sys.stdout.write(f"\n## {SUITES[name]}\n\n{format_table(rows)}")
        if args.write:
            append_rows(Path(args.docs), SUITES[name], command, rows)
    return 0
