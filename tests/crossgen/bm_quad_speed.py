"""Side-by-side timing of ``quad_mesh`` from several source trees on the analytic bench inputs.

Usage: ``python tests/crossgen/bm_quad_speed.py TREE [TREE ...] [--repeats 3] [--shapes ...]``

Each TREE is a folder holding a ``crossgen`` package (e.g. ``git archive REV crossgen | tar -x
-C TREE``). The inputs are the analytic shapes of ``crossgen bench quad`` at 60k triangles with
their cached classical field. For every shape, each tree runs in its own child process (the trees
interleaved shape by shape): one warm-up call (numba compilation or cache load, reported apart),
then ``--repeats`` timed calls of ``quad_mesh(V, F, u, target_faces=10_000, seed=0)``; the
median and the minimum wall time and the median CPU time of the process (``time.process_time``,
all its threads) are printed as a markdown table with the load average before and after each
shape.

``--interleave``: the trees' child processes stay up side by side and take turns call by call
(round ``r`` starts with tree ``r mod k``), so that a change of the machine's load hits every
tree alike; a last column gives, per tree after the first, the median over the rounds of the
first tree's CPU time over this tree's.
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


def _inputs(shapes: list[str], folder: Path) -> dict[str, tuple[Path, int]]:
    from crossgen.bench.quad import _field, _inputs

    out = {}
    for name, _, V, F in _inputs(False, "analytic"):
        if name in shapes:
            path = folder / f"{name}.npz"
            np.savez(path, V=V, F=F, u=_field(V, F))
            out[name] = (path, len(F))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("trees", nargs="+", type=Path)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--interleave", action="store_true", help="trees take turns per call")
    parser.add_argument(
        "--shapes", nargs="+", default=["ellipsoid", "torus", "blobs", "superquadric"]
    )
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        inputs = _inputs(args.shapes, Path(tmp))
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
