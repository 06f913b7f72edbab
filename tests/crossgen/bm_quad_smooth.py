"""bm_quad_smooth.py: time of the quad smoothing steps on the analytic bench inputs.

Not collected by pytest (a benchmark, not a test). Run from the repository root:

    python tests/crossgen/bm_quad_smooth.py [--repeats 5]

Each analytic shape of ``crossgen bench quad`` (60k triangles, cached classical field) is
remeshed once at 10k quads to capture the mesh that reaches the smoothing; then the local
passes (``smooth_and_project``, 6), the tangential relaxation (``relax_tangential``, 3 rounds,
with its SuperLU factorisation and with ``spsolve``, interleaved) and the chord offset
(``chord_offset``) are timed on it. Prints one Markdown row per shape: median seconds.
"""

from __future__ import annotations

import argparse
import statistics
import time

import scipy.sparse.linalg as spla

from crossgen.bench.quad import _field, _inputs
from crossgen.quad import quad_mesh, smooth


class _Direct:
    """``splu``'s interface on ``spsolve`` (the solver before the symmetric factorisation)."""

    def __init__(self, M, **_):
        self.M = M

    def solve(self, b):
        return spla.spsolve(self.M, b)


def _capture(V, F, u) -> tuple:
    """Arguments of the pipeline's ``smooth_and_project`` call."""
    seen = []
    real = smooth.smooth_and_project

    def spy(*args, **kwargs):
        seen.append(args)
        return real(*args, **kwargs)

    smooth.smooth_and_project = spy
    try:
        quad_mesh(V, F, u, target_faces=10_000, seed=0)
    finally:
        smooth.smooth_and_project = real
    return seen[0]


def _median(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _times(V, F, repeats: int) -> tuple[int, dict]:
    """Quad count and median seconds of each smoothing step on one bench input."""
    QV, Q, projector, on_curve, fixed = _capture(V, F, _field(V, F))[:5]
    free = ~on_curve & ~fixed
    P = smooth.smooth_and_project(QV.copy(), Q, projector, on_curve, fixed, 6)
    out = {
        "local": _median(
            lambda: smooth.smooth_and_project(QV.copy(), Q, projector, on_curve, fixed, 6),
            repeats,
        )
    }
    times: dict[str, list[float]] = {"splu": [], "spsolve": []}
    for _ in range(repeats):  # interleaved: both solvers see the same load
        for label, solver in (("splu", spla.splu), ("spsolve", _Direct)):
            smooth.spla.splu = solver
            try:
                times[label].append(
                    _median(lambda: smooth.relax_tangential(P, Q, projector, free, 3), 1)
                )
            finally:
                smooth.spla.splu = spla.splu
    out.update({k: statistics.median(v) for k, v in times.items()})
    R = smooth.relax_tangential(P, Q, projector, free, 3)
    out["chord"] = _median(lambda: smooth.chord_offset(R, Q, projector, free, 0.7), repeats)
    return len(Q), out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    print("| shape | quads | local passes (6) | relaxation, splu | relaxation, spsolve | chord |")
    print("|---|---|---|---|---|---|")
    for name, _, V, F in _inputs(False, "analytic"):
        quads, t = _times(V, F, args.repeats)
        print(
            f"| {name} | {quads} | {t['local']:.2f} | {t['splu']:.2f} | {t['spsolve']:.2f} "
            f"| {t['chord']:.2f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
