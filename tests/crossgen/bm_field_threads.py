"""bm_field_threads.py: the classical field's time with the default BLAS threads and with one.

Not collected by pytest (a benchmark, not a test). Run from the repository root:

    python tests/crossgen/bm_field_threads.py [--repeats 5]

Each case runs in a fresh child process per setting (``OPENBLAS_NUM_THREADS`` unset, or
``=1``), interleaved, so both settings see the same machine load. Cases: the data
builder's teacher call (``classical_cross_field`` on ``training.shapes.make_shape("cad",
0, res=40)``, where the 50x was first seen), and closed analytic shapes with
``curvature_weight=0`` (no alignment target: the whole mesh goes through the SuperLU
inverse iteration of ``crossgen.field._fill_unconstrained``). Prints one Markdown row per
case and setting: median wall and CPU seconds (``time.process_time``, all threads).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

CHILD = r"""
import json, sys, time
import numpy as np
from crossgen import analytic, field
case, repeats = sys.argv[1], int(sys.argv[2])
if case == "cad-res40":
    from training.shapes import make_shape
    V, F = make_shape("cad", 0, res=40)
    kw = {}
else:
    name, faces = case.split("-")
    m = analytic.make_shape(name, faces=int(faces), seed=0)
    V, F, kw = m.V, m.F, {"curvature_weight": 0.0}
field.classical_cross_field(V, F, **kw)  # warm (numba, imports)
walls, cpus = [], []
for _ in range(repeats):
    w, c = time.perf_counter(), time.process_time()
    field.classical_cross_field(V, F, **kw)
    walls.append(time.perf_counter() - w)
    cpus.append(time.process_time() - c)
try:
    from threadpoolctl import threadpool_info
    blas = [(i["internal_api"], i["num_threads"]) for i in threadpool_info()]
except ImportError:
    blas = []
print(json.dumps({"faces": len(F), "walls": walls, "cpus": cpus, "blas": blas}))
"""

CASES = ("cad-res40", "ellipsoid-7000", "ellipsoid-30000")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--cases", default=",".join(CASES))
    args = parser.parse_args()
    base = {
        k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")
    }
    settings = {
        "default threads": base,
        "OPENBLAS_NUM_THREADS=1": {**base, "OPENBLAS_NUM_THREADS": "1"},
    }
    rows = {}
    for case in args.cases.split(","):
        for _ in range(args.repeats):  # interleave the two settings, one run each per round
            for label, env in settings.items():
                out = subprocess.run(
                    [sys.executable, "-c", CHILD, case, "1"],
                    env=env,
                    capture_output=True,
                    text=True,
                    check=True,
                )
                got = json.loads(out.stdout.strip().splitlines()[-1])
                row = rows.setdefault((case, label), {"faces": got["faces"], "w": [], "c": []})
                row["w"] += got["walls"]
                row["c"] += got["cpus"]
                row["blas"] = got["blas"]
    sys.stdout.write(
        "| case | faces | BLAS setting | wall_s (median) | cpu_s (median) | runs | blas pools |\n"
    )
    sys.stdout.write("|---|---|---|---|---|---|---|\n")
    for (case, label), r in rows.items():
        sys.stdout.write(
            f"| {case} | {r['faces']} | {label} | {statistics.median(r['w']):.3f} | "
            f"{statistics.median(r['c']):.3f} | {len(r['w'])} | {r['blas']} |\n"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
