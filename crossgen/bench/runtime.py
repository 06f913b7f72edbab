"""bench/runtime.py: `crossgen bench runtime`, per-stage times of the learned runtime.

Input: ``samples/spot.obj`` normalised and sampled to 150,000 points (20,000 with
``--quick``). Model: :func:`crossgen.runtime.find_model_dir` (``CROSSGEN_MODEL_DIR``
or the shipped ``models/default``). Rows: median wall seconds over ``--repeats``
per stage (voxelize + tables, each graph, the cloud's noise estimate
:func:`crossgen.field_smoothing.noise_level` as ``noise``, heads, marching cubes) with
the median process CPU seconds (all threads; a view of the cost that other load on the
machine does not inflate; the encode's own stages have wall seconds only), the two
end-to-end totals with their targets, the peak resident memory of a fresh process doing
one full pass, and the classical field (:func:`crossgen.field.classical_cross_field`) on
the same mesh side by side with the learned field on that mesh's faces.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

SAMPLE = Path(__file__).resolve().parents[2] / "samples" / "spot.obj"
TARGETS = {"total: points -> cross field at points": 1.0, "total: SDF mesh + cross field": 2.5}


def _input(points: int, seed: int = 0):
    """Normalised spot mesh ``(V, F)`` and ``points`` surface samples with normals."""
    from crossgen import io, normalize, sample

    shape = io.load(SAMPLE)
    V = normalize.Normalization.fit(shape.vertices).apply(shape.vertices)
    pts, nrm, _ = sample.sample_surface(V, shape.faces, points, seed=seed)
    return V, shape.faces, pts, nrm


class _Clock:
    """Wall and process-CPU seconds (all threads) of a block: ``with clock: ...``."""

    def __enter__(self) -> _Clock:
        self.wall, self.cpu = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc) -> None:
        self.wall = time.perf_counter() - self.wall
        self.cpu = time.process_time() - self.cpu


def full_pass(pred, pts: np.ndarray, nrm: np.ndarray) -> dict[str, tuple[float, float]]:
    """One timed pass: encode, field at the points, SDF mesh, field at its faces.

    Returns ``stage -> (wall seconds, CPU seconds)``; the encode's own stages carry
    wall time only (CPU NaN); two count rows carry the count as wall value.
    """
    from crossgen import mesh, surface

    out: dict[str, tuple[float, float]] = {}
    with _Clock() as c:
        state = pred.encode(pts, nrm)
    out["encode"] = (c.wall, c.cpu)
    out.update({k: (v, float("nan")) for k, v in state.seconds.items()})
    with _Clock() as c:
        pred.cross_field(state, pts, nrm)
    out["cross field head at points"] = (c.wall, c.cpu)
    sdf_time = [0.0, 0.0]

    grid = state.shell or state  # what Predictor.extract_surface samples

    def timed_sdf(p: np.ndarray) -> np.ndarray:
        with _Clock() as q:
            value = pred.sdf(grid, p)
        sdf_time[0] += q.wall
        sdf_time[1] += q.cpu
        return value

    with _Clock() as c:
        V, F = surface.extract_shell_surface(timed_sdf, grid.coords, grid.res, factor=2)
    out["surface (all)"] = (c.wall, c.cpu)
    out["surface: SDF head queries"] = (sdf_time[0], sdf_time[1])
    out["surface: grid + marching cubes"] = (c.wall - sdf_time[0], c.cpu - sdf_time[1])
    with _Clock() as c:
        if len(F):
            pred.cross_field(state, V[F].mean(axis=1), mesh.face_normals(V, F))
    out["cross field head at SDF faces"] = (c.wall, c.cpu)
    enc, head, surf, faces = (out[k] for k in (
        "encode", "cross field head at points", "surface (all)", "cross field head at SDF faces"
    ))  # fmt: skip
    out["total: points -> cross field at points"] = (enc[0] + head[0], enc[1] + head[1])
    out["total: SDF mesh + cross field"] = (
        enc[0] + surf[0] + faces[0],
        enc[1] + surf[1] + faces[1],
    )
    out["sdf mesh faces"] = (float(len(F)), float("nan"))
    out["final cells"] = (float(len(state.coords)), float("nan"))
    return out


def peak_memory_mb(points: int) -> float:
    """Peak RSS (MiB) of a fresh process loading the model and doing one full pass."""
    code = (
        "import resource, sys; from crossgen import runtime; "
        "from crossgen.bench.runtime import _input, full_pass; "
        f"_, _, p, n = _input({points}); full_pass(runtime.load_predictor(), p, n); "
        "sys.stdout.write(str(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss))"
    )
    res = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, env=os.environ
    )
    return int(res.stdout.strip().splitlines()[-1]) / 1024.0


def run(args: argparse.Namespace) -> list[dict]:
    """Rows of the ``Learned runtime`` section (see the module docstring)."""
    from crossgen import field, mesh, runtime

    points = 20_000 if getattr(args, "quick", False) else 150_000
    repeats = max(1, int(getattr(args, "repeats", 5)))
    pred = runtime.load_predictor()
    V, F, pts, nrm = _input(points)
    full_pass(pred, pts, nrm)  # warm-up: numba cache load, first ORT runs
    runs = [full_pass(pred, pts, nrm) for _ in range(repeats)]
    load = os.getloadavg()[0]
    rows = []
    for key in runs[0]:
        wall = [r[key][0] for r in runs]
        cpu = [r[key][1] for r in runs]
        is_count = key in ("sdf mesh faces", "final cells")
        rows.append(
            {
                "stage": key,
                "points": points,
                "median": int(wall[0]) if is_count else statistics.median(wall),
                "unit": "count" if is_count else "s",
                "cpu_s": "" if np.isnan(cpu[0]) else statistics.median(cpu),
                "target": TARGETS.get(key, ""),
            }
        )
    rows.append(
        {"stage": "peak RSS, one full pass in a fresh process", "points": points,
         "median": peak_memory_mb(points), "unit": "MiB", "target": 2048}
    )  # fmt: skip

    # classical vs learned on the same mesh: the field on the mesh's own faces
    centroids, fn = V[F].mean(axis=1), mesh.face_normals(V, F)
    learned, classical = [], []
    for _ in range(repeats):
        t = time.perf_counter()
        state = pred.encode(pts, nrm)
        pred.cross_field(state, centroids, fn)
        learned.append(time.perf_counter() - t)
    for _ in range(max(1, min(repeats, 3))):
        t = time.perf_counter()
        field.classical_cross_field(V, F)
        classical.append(time.perf_counter() - t)
    lm, cm = statistics.median(learned), statistics.median(classical)
    rows += [
        {"stage": f"learned field on spot faces ({len(F)} faces)", "points": points,
         "median": lm, "unit": "s", "target": ""},
        {"stage": f"classical field on spot faces ({len(F)} faces)", "points": points,
         "median": cm, "unit": "s", "target": ""},
        {"stage": "ratio classical / learned", "points": points, "median": cm / lm,
         "unit": "x", "target": ""},
        {"stage": "1-min load average during the run", "points": points, "median": load,
         "unit": "", "target": ""},
    ]  # fmt: skip
    info = pred.info
    for r in rows:
        r["model"] = f"{info['name']} {info['version']}"
    return rows
