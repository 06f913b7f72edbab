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
    parser.add_argument(
        "--shapes", nargs="+", default=["ellipsoid", "torus", "blobs", "superquadric"]
    )
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        inputs = _inputs(args.shapes, Path(tmp))
        head = "| shape | input faces | " + " | ".join(
            f"{t}: quads, median s, min s, median CPU s (warm-up s)" for t in args.trees
        ) + " | load average |"  # fmt: skip
        print(head)
        print("|" + "---|" * (3 + len(args.trees)))
        for shape in args.shapes:
            path, faces = inputs[shape]
            before = os.getloadavg()[0]
            cells = []
            for tree in args.trees:
                env = dict(os.environ, PYTHONPATH=str(tree.resolve()))
                out = subprocess.run(
                    [sys.executable, "-c", _CHILD, str(path), str(args.repeats)],
                    env=env, capture_output=True, text=True, check=True, cwd=tmp,
                )  # fmt: skip
                r = json.loads(out.stdout.strip().splitlines()[-1])
                if not Path(r["src"]).resolve().is_relative_to(tree.resolve()):
                    raise RuntimeError(f"{tree}: imported crossgen from {r['src']}")
                t = np.array(r["times"])
                c = np.median(r["cpu"])
                cells.append(
                    f"{r['quads']}, {np.median(t):.2f}, {t.min():.2f}, {c:.2f} ({r['warm']:.1f})"
                )
            after = os.getloadavg()[0]
            print(f"| {shape} | {faces} | " + " | ".join(cells) + f" | {before:.1f}-{after:.1f} |")
            sys.stdout.flush()


if __name__ == "__main__":
    main()
