"""Side-by-side timing of ``quad_mesh`` from several source trees on the analytic bench inputs.

Usage: ``python tests/crossgen/bm_quad_speed.py TREE [TREE ...] [--repeats 3] [--shapes ...]``

Each TREE is a folder holding a ``crossgen`` package (e.g. ``git archive REV crossgen | tar -x
-C TREE``). The inputs are the analytic shapes of ``crossgen bench quad`` at 60k triangles with
their cached classical field (``--field quad``: the bench's quad field, as ``crossgen bench
quad`` meshes them). For every shape, each tree runs in its own child process (the trees
interleaved shape by shape): one warm-up call (numba compilation or cache load, reported apart),
then ``--repeats`` timed calls of ``quad_mesh(V, F, u, target_faces=10_000, seed=0)``; the
median and the minimum wall time and the median CPU time of the process (``time.process_time``,
all its threads) are printed as a markdown table with the load average before and after each
shape.

``--interleave``: the trees' child processes stay up side by side and take turns call by call
(round ``r`` starts with tree ``r mod k``), so that a change of the machine's load hits every
tree alike; a last column gives, per tree after the first, the median over the rounds of the
first tree's CPU time over this tree's.

``--stages``: instead, where the CPU time goes. Each tree's child wraps the stage functions that
``quad_mesh`` looks up at call time (module attributes, :data:`STAGES`) with a CPU-time counter,
makes the warm-up call, then ``--repeats`` calls, and prints one row per stage (median over the
calls) and the whole call's median CPU and wall time, trees side by side per shape. Nested rows
(``of it: ...``) are part of the row above them; the trees run one after the other, in turns
that change shape by shape, so only large differences count at a varying load.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

_CHILD = """
import json, sys, time
import numpy as np
import crossgen
from crossgen.quad import quad_mesh
d = np.load(sys.argv[1])
V, F, u = d["V"], d["F"], d["u"]
t = time.perf_counter()
quad_mesh(V, F, u, target_faces=10_000, seed=0)
warm = time.perf_counter() - t
times, cpu = [], []
for _ in range(int(sys.argv[2])):
    t, c = time.perf_counter(), time.process_time()
    QV, Q = quad_mesh(V, F, u, target_faces=10_000, seed=0)
    times.append(time.perf_counter() - t)
    cpu.append(time.process_time() - c)
r = {"warm": warm, "times": times, "cpu": cpu, "quads": len(Q), "src": crossgen.__file__}
print(json.dumps(r))
"""

_CHILD_TURNS = """
import json, sys, time
import numpy as np
import crossgen
from crossgen.quad import quad_mesh
d = np.load(sys.argv[1])
V, F, u = d["V"], d["F"], d["u"]
t = time.perf_counter()
quad_mesh(V, F, u, target_faces=10_000, seed=0)
print(json.dumps({"warm": time.perf_counter() - t, "src": crossgen.__file__}), flush=True)
for line in sys.stdin:
    t, c = time.perf_counter(), time.process_time()
    QV, Q = quad_mesh(V, F, u, target_faces=10_000, seed=0)
    r = {"time": time.perf_counter() - t, "cpu": time.process_time() - c, "quads": len(Q)}
    print(json.dumps(r), flush=True)
"""


# (label, module under crossgen.quad or "" for the package, attribute); "  of it" rows are part of
# the row above them
STAGES = [
    ("conformal scale", "", "conformal_scale"),
    ("refinement", "prepare", "refine_long_edges"),
    ("hierarchy", "hierarchy", "build_hierarchy"),
    ("position field", "position", "solve_positions"),
    ("consistency", "", "_consistent_origins"),
    ("  of it: offsets", "consistency", "consistent_offsets"),
    ("  of it: min-cost flow", "consistency", "min_cost_flow"),
    ("  of it: lattice relaxation", "lattice", "relax_lattice_points"),
    ("extraction", "extract", "extract_graph"),
    ("faces", "extract", "manifold_faces"),
    ("topology cleanup", "topology", "reduce_irregular"),
    ("polygon cuts and split", "cleanup", "cut_large_polygons"),
    ("", "cleanup", "split_to_quads"),
    ("surface projector", "smooth", "SurfaceProjector"),
    ("local smoothing", "smooth", "smooth_and_project"),
    ("tangential relaxation", "smooth", "relax_tangential"),
    ("chord offset", "smooth", "chord_offset"),
]

_CHILD_STAGES = """
import importlib, json, sys, time
from collections import defaultdict
import numpy as np
import crossgen
import crossgen.quad as cq
acc = defaultdict(float)
def wrap(mod, name, label):
    f = getattr(mod, name)
    def timed(*a, **k):
        c = time.process_time()
        try:
            return f(*a, **k)
        finally:
            acc[label] += time.process_time() - c
    setattr(mod, name, timed)
labels = []
for label, module, name in json.loads(sys.argv[3]):
    label = label or labels[-1]  # a second function of the row above
    mod = importlib.import_module("crossgen.quad" + ("." + module if module else ""))
    if hasattr(mod, name):
        wrap(mod, name, label)
        if label not in labels:
            labels.append(label)
d = np.load(sys.argv[1])
V, F, u = d["V"], d["F"], d["u"]
cq.quad_mesh(V, F, u, target_faces=10_000, seed=0)
rows, cpu, wall = [], [], []
for _ in range(int(sys.argv[2])):
    acc.clear()
    t, c = time.perf_counter(), time.process_time()
    cq.quad_mesh(V, F, u, target_faces=10_000, seed=0)
    cpu.append(time.process_time() - c)
    wall.append(time.perf_counter() - t)
    rows.append(dict(acc))
med = {k: float(np.median([r.get(k, 0.0) for r in rows])) for k in labels}
print(json.dumps({"stages": med, "cpu": float(np.median(cpu)), "wall": float(np.median(wall)),
                  "src": crossgen.__file__}))
"""


def _row(label: str, cells: list[str]) -> None:
    print(f"| {label} | " + " | ".join(cells) + " |")


def _stage_tables(trees: list[Path], inputs: dict, repeats: int, tmp: str) -> None:
    """Per-stage median CPU s of each tree, one table per shape (rows: :data:`STAGES`)."""
    for n, (shape, (path, faces)) in enumerate(inputs.items()):
        before = os.getloadavg()[0]
        results = {}
        for k in range(len(trees)):
            tree = trees[(n + k) % len(trees)]
            env = dict(os.environ, PYTHONPATH=str(tree.resolve()))
            out = subprocess.run(
                [sys.executable, "-c", _CHILD_STAGES, str(path), str(repeats), json.dumps(STAGES)],
                env=env, capture_output=True, text=True, check=True, cwd=tmp,
            )  # fmt: skip
            results[tree] = json.loads(out.stdout.strip().splitlines()[-1])
            _check_source(tree, results[tree]["src"])
        after = os.getloadavg()[0]
        print(f"\n{shape} ({faces} faces, load {before:.1f}-{after:.1f}): median CPU s per stage")
        print("| stage | " + " | ".join(str(t) for t in trees) + " |")
        print("|---|" + "---|" * len(trees))
        labels = [label for label, _, _ in STAGES if label]
        for label in labels:
            cells = [results[t]["stages"].get(label) for t in trees]
            _row(label, ["-" if c is None else f"{c:.3f}" for c in cells])
        _row("whole call, CPU", [f"{results[t]['cpu']:.2f}" for t in trees])
        _row("whole call, wall", [f"{results[t]['wall']:.2f}" for t in trees])
        sys.stdout.flush()


def _check_source(tree: Path, src: str) -> None:
    if not Path(src).resolve().is_relative_to(tree.resolve()):
        raise RuntimeError(f"{tree}: imported crossgen from {src}")


def _cell(quads, times, cpu, warm) -> str:
    t = np.array(times)
    return f"{quads}, {np.median(t):.2f}, {t.min():.2f}, {np.median(cpu):.2f} ({warm:.1f})"


def _interleaved(trees: list[Path], path: Path, repeats: int, tmp: str) -> list[str]:
    """One child per tree, kept up; the trees take turns call by call."""
    children = []
    try:
        for tree in trees:
            env = dict(os.environ, PYTHONPATH=str(tree.resolve()))
            child = subprocess.Popen(
                [sys.executable, "-c", _CHILD_TURNS, str(path)],
                env=env, cwd=tmp, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
            )  # fmt: skip
            children.append(child)
            first = json.loads(child.stdout.readline())
            _check_source(tree, first["src"])
            child.warm = first["warm"]
        runs = [[] for _ in trees]
        for r in range(repeats):
            for k in range(len(trees)):
                i = (r + k) % len(trees)
                children[i].stdin.write("run\n")
                children[i].stdin.flush()
                runs[i].append(json.loads(children[i].stdout.readline()))
    finally:
        for child in children:
            child.stdin.close()
            child.wait()
    cells = []
    for child, rs in zip(children, runs, strict=True):
        quads = {x["quads"] for x in rs}
        cells.append(_cell(quads.pop() if len(quads) == 1 else quads, [x["time"] for x in rs],
                           [x["cpu"] for x in rs], child.warm))  # fmt: skip
    first = np.array([x["cpu"] for x in runs[0]])
    ratios = [np.median(first / np.array([x["cpu"] for x in rs])) for rs in runs[1:]]
    return cells + [" / ".join(f"{q:.2f}" for q in ratios)]


def _inputs(shapes: list[str], folder: Path, field: str = "default") -> dict[str, tuple[Path, int]]:
    """The analytic bench inputs named in ``shapes``, saved with their field (``"default"``:
    the cached classical field; ``"quad"``: the bench's quad field) as ``folder/NAME.npz``."""
    from crossgen.bench.quad import _field, _inputs, _quad_field

    make = _quad_field if field == "quad" else _field
    out = {}
    for name, _, V, F in _inputs(False, "analytic"):
        if name in shapes:
            path = folder / f"{name}.npz"
            np.savez(path, V=V, F=F, u=make(V, F))
            out[name] = (path, len(F))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("trees", nargs="+", type=Path)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--interleave", action="store_true", help="trees take turns per call")
    parser.add_argument("--stages", action="store_true", help="CPU per stage instead")
    parser.add_argument(
        "--shapes", nargs="+", default=["ellipsoid", "torus", "blobs", "superquadric"]
    )
    parser.add_argument(
        "--field", choices=["default", "quad"], default="default",
        help="the cached classical field, or the bench's quad field (bench.quad._quad_field)",
    )  # fmt: skip
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        inputs = _inputs(args.shapes, Path(tmp), args.field)
        if args.stages:
            _stage_tables(args.trees, {s: inputs[s] for s in args.shapes}, args.repeats, tmp)
            return
        head = "| shape | input faces | " + " | ".join(
            f"{t}: quads, median s, min s, median CPU s (warm-up s)" for t in args.trees
        ) + " | load average |"  # fmt: skip
        if args.interleave:
            head += f" CPU {args.trees[0]} / each other (median of rounds) |"
        print(head)
        print("|" + "---|" * (3 + len(args.trees) + args.interleave))
        for shape in args.shapes:
            path, faces = inputs[shape]
            before = os.getloadavg()[0]
            cells = []
            if args.interleave:
                *cells, ratio = _interleaved(args.trees, path, args.repeats, tmp)
                after = os.getloadavg()[0]
                print(f"| {shape} | {faces} | " + " | ".join(cells)
                      + f" | {before:.1f}-{after:.1f} | {ratio} |")  # fmt: skip
                sys.stdout.flush()
                continue
            for tree in args.trees:
                env = dict(os.environ, PYTHONPATH=str(tree.resolve()))
                out = subprocess.run(
                    [sys.executable, "-c", _CHILD, str(path), str(args.repeats)],
                    env=env, capture_output=True, text=True, check=True, cwd=tmp,
                )  # fmt: skip
                r = json.loads(out.stdout.strip().splitlines()[-1])
                _check_source(tree, r["src"])
                cells.append(_cell(r["quads"], r["times"], r["cpu"], r["warm"]))
            after = os.getloadavg()[0]
            print(f"| {shape} | {faces} | " + " | ".join(cells) + f" | {before:.1f}-{after:.1f} |")
            sys.stdout.flush()


if __name__ == "__main__":
    main()
