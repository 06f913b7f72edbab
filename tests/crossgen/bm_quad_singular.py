"""bm_quad_singular.py: where the singular vertices of quad_mesh sit against the field's own.

Not collected by pytest (a diagnosis, not a test). Run from the repository root:

    python tests/crossgen/bm_quad_singular.py [--shape blobs] [--seeds 0 1 2 3 4 5] [--list]
        [--pins none|isolated|all]

For each seed, ``quad_mesh(V, F, u, target_faces=10_000, seed=s)`` on the analytic input of
``crossgen bench quad`` (60k triangles, cached classical field). Every field singularity
(:func:`crossgen.field.singularities`, index +-1) is matched to one output vertex of the same
sign of charge ``4 - valence`` (valence 3, 2 for +1; 5, 6, ... for -1) within 6 final edges, by
a minimum-distance assignment; the output's irregular vertices left over are the surplus. One
JSON line per seed: the counts by valence, the matched ones (and how many of them carry more
than one unit of charge: "wrong valence", e.g. valence 6 or 8 at a -1), the field singularities
left without a vertex, and the surplus split into near (within 3 final edges, 1.5 lattice cells,
of a field singularity) and far, with how many of the surplus lie in an adjacent 3-5 pair
(opposite charges within 1.6 final edges) and the surplus's net charge. ``--list`` also prints
each irregular vertex: valence, nearest field singularity, its index and the distance; ``--pins``
sets ``quad_mesh``'s ``singular_pins`` (default: its default, None).
"""

from __future__ import annotations

import argparse
import json

import numpy as np
from scipy.optimize import linear_sum_assignment

import crossgen.quad as cq
from crossgen import field
from crossgen.bench.quad import _field, _inputs

_MATCH_EDGES = 6.0
_NEAR_EDGES = 3.0
_DIPOLE_EDGES = 1.6


def classify(QV: np.ndarray, Q: np.ndarray, SP: np.ndarray, index: np.ndarray) -> dict:
    """The counts above for a closed quad mesh ``QV, Q`` and field singularities ``SP`` (s, 3)
    of ``index`` (s,) quarters; distances in final edges (the median edge)."""
    val = np.bincount(Q.ravel(), minlength=len(QV))
    E = np.concatenate([Q[:, [0, 1]], Q[:, [1, 2]], Q[:, [2, 3]], Q[:, [3, 0]]])
    h = float(np.median(np.linalg.norm(QV[E[:, 0]] - QV[E[:, 1]], axis=1)))
    irr = np.flatnonzero(val != 4)
    charge = 4 - val[irr]
    D = np.linalg.norm(QV[irr][:, None] - SP[None], axis=2) / h
    big = 1e3
    cost = np.where(np.sign(charge)[:, None] == np.sign(index)[None], D, big)
    cost = np.where(cost < _MATCH_EDGES, cost, big)
    rows, cols = linear_sum_assignment(cost)
    ok = cost[rows, cols] < big
    matched = rows[ok]
    rest = np.setdiff1d(np.arange(len(irr)), matched)
    near = D[rest].min(axis=1) < _NEAR_EDGES if len(rest) else np.zeros(0, bool)
    dipole = 0
    if len(rest) > 1:
        R = QV[irr[rest]]
        dd = np.linalg.norm(R[:, None] - R[None], axis=2) / h
        opposite = np.sign(charge[rest])[:, None] != np.sign(charge[rest])[None]
        dipole = int(((dd < _DIPOLE_EDGES) & opposite).any(axis=1).sum())
    counts = {f"v{k}": int((val == k).sum()) for k in (2, 3, 5, 6)}
    counts["v7+"] = int((val >= 7).sum())
    return {
        "irregular": len(irr),
        **counts,
        "field": len(SP),
        "matched": int(ok.sum()),
        "wrong_valence": int((np.abs(charge[matched]) > 1).sum()),
        "field_without": int(len(SP) - ok.sum()),
        "surplus": len(rest),
        "near": int(near.sum()),
        "far": int((~near).sum()),
        "in_dipole": dipole,
        "surplus_charge": int(charge[rest].sum()),
        "_detail": (irr, val[irr], D, h),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--shape", default="blobs")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--list", action="store_true")
    ap.add_argument("--pins", default="none", choices=["none", "isolated", "all"])
    args = ap.parse_args()
    for name, _, V, F in _inputs(False, "analytic"):
        if name != args.shape:
            continue
        u = _field(V, F)
        sv, si = field.singularities(V, F, u)
        for seed in args.seeds:
            pins = None if args.pins == "none" else args.pins
            QV, Q = cq.quad_mesh(V, F, u, target_faces=10_000, seed=seed, singular_pins=pins)
            out = classify(QV, Q, V[sv], si)
            irr, val, D, _ = out.pop("_detail")
            print(json.dumps({"shape": name, "seed": seed, **out}), flush=True)
            if args.list:
                for k in range(len(irr)):
                    j = int(D[k].argmin())
                    print(f"  vertex {irr[k]} valence {val[k]}: singularity {j} index "
                          f"{si[j]:+d} at {D[k, j]:.1f} edges")  # fmt: skip


if __name__ == "__main__":
    main()
