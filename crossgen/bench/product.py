"""bench/product.py: `crossgen bench product`, the product path's stages at 150k points.

What a user's upload costs end to end through :func:`crossgen.pipeline.run` (the function
behind `crossgen run` and the service's workers), stage by stage (``load``, ``normalize``,
``points``, ``field``, ``surface``, ``quad``, ``write``, ``preview``), on three inputs:

- ``clean cloud``: ``samples/spot.obj`` normalised and sampled to 150,000 points with their
  normals (20,000 with ``--quick``), written as a binary PLY;
- ``noisy cloud``: the same points with Gaussian noise of 0.01 (the unit cube's 1 %) and no
  normals, so the pipeline estimates them (:func:`crossgen.normals.estimate_normals`, the
  ``points`` stage) and corrects their signs by the model's SDF (in ``field``);
- ``mesh``: the shared Stanford armadillo (86,482 faces, ``../shared/meshes``) when it is
  there, else ``samples/spot.obj`` (5,856 faces): the classical field.

Rows: per input and stage, the median wall seconds over ``--repeats`` runs (the report's own
stage clock) and the median process-CPU seconds (all threads; between the pipeline's progress
calls, so ``preview`` includes writing report.json), after one warm-up run per input (numba
cache loads, first ONNX runs), and the 1-min load average.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
SPOT = ROOT / "samples" / "spot.obj"
ARMADILLO = ROOT.parent / "shared" / "meshes" / "organic" / "libigl-tutorial-data__armadillo.obj"
NOISE = 0.01


def make_inputs(folder: Path, points: int, seed: int = 0) -> dict[str, Path]:
    """The three inputs of the module docstring, written into ``folder``: name -> path."""
    from crossgen import io, normalize, sample

    shape = io.load(SPOT)
    V = normalize.Normalization.fit(shape.vertices).apply(shape.vertices)
    pts, nrm, _ = sample.sample_surface(V, shape.faces, points, seed=seed)
    noisy = pts + np.random.default_rng(seed + 1).normal(scale=NOISE, size=pts.shape)
    io.save_ply(folder / "clean.ply", pts, normals=nrm)
    io.save_ply(folder / "noisy.ply", noisy)
    return {
        "clean cloud": folder / "clean.ply",
        "noisy cloud": folder / "noisy.ply",
        "mesh": ARMADILLO if ARMADILLO.is_file() else SPOT,
    }


def timed_run(path: Path, outdir: Path, options=None) -> dict[str, tuple[float, float]]:
    """One :func:`crossgen.pipeline.run`: stage -> (wall s, CPU s), plus ``total``.

    Wall seconds are the report's; CPU seconds are process time between the pipeline's
    progress calls (a stage starts at its call and ends at the next one).
    """
    from crossgen import pipeline

    marks: list[tuple[str, float]] = []
    cpu0, wall0 = time.process_time(), time.perf_counter()
    report = pipeline.run(
        path, outdir, options, progress=lambda stage, _: marks.append((stage, time.process_time()))
    )
    cpu = {a: t1 - t0 for (a, t0), (_, t1) in zip(marks, marks[1:], strict=False)}
    out = {s: (float(w), cpu.get(s, float("nan"))) for s, w in report["seconds"].items()}
    out["total"] = (time.perf_counter() - wall0, time.process_time() - cpu0)
    return out


def stage_rows(
    name: str, runs: list[dict[str, tuple[float, float]]], points: int | str
) -> list[dict]:
    """Median rows of one input's ``runs`` (from :func:`timed_run`), stages in pipeline order;
    ``points`` fills the rows' column of that name (the cloud's size, or "" for a mesh)."""
    from crossgen.pipeline import STAGES

    keys = [s for s in (*STAGES, "total") if all(s in r for r in runs)]
    return [
        {
            "input": name,
            "points": points,
            "stage": key,
            "wall_s": statistics.median(r[key][0] for r in runs),
            "cpu_s": statistics.median(r[key][1] for r in runs),
        }
        for key in keys
    ]


def run(args: argparse.Namespace) -> list[dict]:
    """Rows of ``The product path at 150k points`` (see the module docstring)."""
    points = 20_000 if getattr(args, "quick", False) else 150_000
    repeats = max(1, int(getattr(args, "repeats", 5)))
    rows: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="crossgen-bench-product-") as tmp:
        folder = Path(tmp)
        for name, path in make_inputs(folder, points).items():
            n = points if name != "mesh" else ""
            runs = [timed_run(path, folder / f"out{i}") for i in range(repeats + 1)][1:]
            rows += stage_rows(f"{name} ({path.name})", runs, n)
    rows.append(
        {"input": "1-min load average at the end", "points": points, "stage": "",
         "wall_s": os.getloadavg()[0], "cpu_s": ""}
    )  # fmt: skip
    return rows
