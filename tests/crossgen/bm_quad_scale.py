"""bm_quad_scale.py: quality of quad_mesh under limits of the conformal scale, and the JR bound.

Not collected by pytest (a benchmark, not a test). Run from the repository root:

    python tests/crossgen/bm_quad_scale.py sweep --limits 0.6,0.6 1.2,0.6 [--seeds 0 1 2]
    python tests/crossgen/bm_quad_scale.py sweep --pair-clamp none 1.2
    python tests/crossgen/bm_quad_scale.py bound [--quads 10000]

``sweep``: ``quad_mesh(V, F, u, target_faces=10_000, seed=s)`` on the analytic inputs of
``crossgen bench quad`` (60k triangles, cached classical field) with the log-scale clipped to
``[-lower, upper]`` (``--limits``; the close-pair limit off) or with ``pair_clamp`` set
(``--pair-clamp``); one JSON line per run with ``metrics.quad_quality``'s figures, the mean JR
of the quads whose four corners are regular, and the CPU seconds of the call.

``bound``: the JR of an ideal field-aligned grid on the field's conformal scale. Such a grid's
quad of edge ``h`` has opposite sides in the ratio ``exp(-h |d phi / d u|)`` along ``u`` and
``exp(-h |d phi / d v|)`` along ``v`` (``grad phi = -n x W``, the field lines' geodesic
curvature), so its corner-area ratio is ``exp(-h (|phi_u| + |phi_v|))``; averaged over quads
(``area / h^2`` per face, ``h`` from the clamped scale). Printed per shape.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

import crossgen.quad as cq
from crossgen import field, metrics
from crossgen.bench.quad import _field, _inputs
from crossgen.mesh import face_areas, face_normals
from crossgen.quad import scale

_CONFORMAL = scale.conformal_scale


def _clipped(lower: float, upper: float):
    """``conformal_scale`` with the log-scale clipped to ``[-lower, upper]``, no pair limit."""

    def clipped(V, F, u, clamp=0.6, *, normals=None, areas=None, **_):
        phi = _CONFORMAL(V, F, u, np.inf, normals=normals, areas=areas)
        return np.clip(phi, -lower, upper)

    return clipped


def regular_jr(QV: np.ndarray, Q: np.ndarray) -> float:
    """Mean JR of the quads ``Q (q, 4)`` whose four corners have valence 4 (closed meshes)."""
    _, alpha = metrics._quad_corners(QV, Q)
    amax = alpha.max(axis=1)
    jr = np.where(amax > 0, alpha.min(axis=1) / np.where(amax > 0, amax, 1.0), 0.0)
    valence = np.bincount(Q.ravel(), minlength=len(QV))  # faces = edges at closed vertices
    return float(jr[(valence[Q] == 4).all(axis=1)].mean())


def _run(label: dict, V, F, u, seed: int, **kwargs) -> dict:
    t = time.process_time()
    QV, Q = cq.quad_mesh(V, F, u, target_faces=10_000, seed=seed, **kwargs)
    cpu = time.process_time() - t
    m = metrics.quad_quality(QV, Q, V, F)
    return {
        **label,
        "seed": seed,
        "quads": m["faces"],
        "singular": m["singular_vertices"],
        "angle": round(m["angle_distortion_deg"], 3),
        "jr": round(m["jacobian_ratio"], 4),
        "jr_regular": round(regular_jr(QV, Q), 4),
        "area": round(m["area_distortion"], 3),
        "chamfer": float(f"{m['chamfer']:.4g}"),
        "non_manifold": m["non_manifold_edges"],
        "open": m["open_edges"],
        "orient": m["orientation_consistency"],
        "quad_share": m["quad_share"],
        "cpu": round(cpu, 2),
    }


def sweep(args) -> None:
    variants = [("limits", tuple(float(x) for x in s.split(","))) for s in args.limits or []]
    variants += [("pair_clamp", None if s == "none" else float(s)) for s in args.pair_clamp or []]
    for name, _, V, F in _inputs(False, "analytic"):
        if name not in args.shapes:
            continue
        u = _field(V, F)
        for kind, value in variants:
            for seed in args.seeds:
                if kind == "limits":
                    cq.conformal_scale = _clipped(*value)
                    try:
                        row = _run({"shape": name, "limits": value}, V, F, u, seed)
                    finally:
                        cq.conformal_scale = _CONFORMAL
                else:
                    label = {"shape": name, "pair_clamp": value}
                    row = _run(label, V, F, u, seed, pair_clamp=value)
                print(json.dumps(row), flush=True)


def ideal_jr(V: np.ndarray, F: np.ndarray, u: np.ndarray, quads: int = 10_000):
    """``(ideal, equal)``: the mean JR of an ideal grid along the per-face field ``u (f, 3)`` on
    its conformal scale at ``quads`` quads, and with equal-size quads (see the module doc)."""
    n = face_normals(V, F)
    u = cq._tangent_field(V, F, u, n)
    fa = face_areas(V, F)
    G = -np.cross(n, scale._rotation_rate(V, F, u, n))  # grad phi per face
    v = np.cross(n, u)
    rate = np.abs(np.einsum("ij,ij->i", G, u)) + np.abs(np.einsum("ij,ij->i", G, v))
    phi = _CONFORMAL(V, F, u, normals=n, areas=fa)
    va = np.bincount(F.ravel(), weights=np.repeat(fa / 3.0, 3), minlength=len(V))
    h0 = np.sqrt(fa.sum() / quads)
    h = h0 * np.exp(phi[F].mean(axis=1)) * np.sqrt(np.sum(va * np.exp(-2 * phi)) / fa.sum())
    w = fa / h**2
    ideal = float(np.sum(w * np.exp(-h * rate)) / w.sum())
    return ideal, float(np.sum(fa * np.exp(-h0 * rate)) / fa.sum())


def bound(args) -> None:
    for name, _, V, F in _inputs(False, "analytic"):
        ideal, equal = ideal_jr(V, F, _field(V, F), args.quads)
        print(f"{name}: ideal JR {ideal:.4f} (equal-size quads {equal:.4f})")


def fields(args) -> None:
    """Quad output and JR bound of fields of other ``curvature_weight`` / ``curvature_floor``."""
    for name, _, V, F in _inputs(False, "analytic"):
        if name not in args.shapes:
            continue
        for cw in args.curvature_weights:
            for floor in args.floors:
                options = {"curvature_weight": cw, "curvature_floor": floor}
                u = _field(V, F, **options)
                ideal, equal = ideal_jr(V, F, u)
                label = {
                    "shape": name, **options,
                    "field_sing": len(field.singularities(V, F, u)[0]),
                    "ideal_jr": round(ideal, 4), "equal_jr": round(equal, 4),
                }  # fmt: skip
                for adaptive in args.adaptive:
                    for seed in args.seeds:
                        row = _run({**label, "adaptive": adaptive}, V, F, u, seed,
                                   adaptive_scale=adaptive)  # fmt: skip
                        print(json.dumps(row), flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    s = sub.add_parser("sweep")
    s.add_argument("--limits", nargs="*", help="LOWER,UPPER clip of the log-scale")
    s.add_argument("--pair-clamp", nargs="*", help="quad_mesh pair_clamp values, or none")
    s.add_argument("--shapes", nargs="*", default=["ellipsoid", "torus", "blobs", "superquadric"])
    s.add_argument("--seeds", nargs="*", type=int, default=[0, 1, 2])
    b = sub.add_parser("bound")
    b.add_argument("--quads", type=int, default=10_000)
    f = sub.add_parser("fields")
    f.add_argument("--curvature-weights", nargs="*", type=float, default=[30000.0])
    f.add_argument("--floors", nargs="*", type=float, default=[0.0])
    f.add_argument("--adaptive", nargs="*", type=lambda s: s == "1", default=[True])
    f.add_argument("--shapes", nargs="*", default=["ellipsoid", "torus", "blobs", "superquadric"])
    f.add_argument("--seeds", nargs="*", type=int, default=[0, 1, 2])
    args = parser.parse_args()
    {"sweep": sweep, "bound": bound, "fields": fields}[args.command](args)


if __name__ == "__main__":
    main()
