"""bench/field.py: `crossgen bench field`, timings and feature alignment of the classical field.

Timing rows: the blended-blobs analytic shape and the shared ``organic/meshes__skull.obj``
(both about 100k faces; 20k-face blobs only with ``--quick``), normalised to the
unit cube. Per stage the median over ``--repeats`` of wall seconds and of process CPU
seconds (all threads; less inflated by other load on the machine): topology
(:func:`crossgen.mesh.edge_faces`), curvature (:func:`crossgen.curvature.face_curvature`),
the whole :func:`crossgen.field.classical_cross_field` (which includes both) and
:func:`crossgen.field.singularities`; the target is 2 s for the whole field at 100k faces.

Feature rows: mean and 95th percentile ``|sin|`` between field and sharp edge
(:func:`crossgen.field.feature_edge_alignment`, 30 degrees) on the CAD meshes of
``../shared/meshes/cad`` listed in :data:`CAD_MESHES`; target mean below 0.1.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from crossgen.bench import median_times

MESHES = Path(__file__).resolve().parents[3] / "shared" / "meshes"
TIMING_MESH = "organic/meshes__skull.obj"
CAD_MESHES = (
    "cad/libigl-tutorial-data__fandisk.off",
    "cad/common-3d-test-models__fandisk.obj",
    "cad/ForgeScan__abc4.stl",
    "cad/meshes__hammer.obj",
    "cad/libigl-tutorial-data__screwdriver.off",
)
TARGET_SECONDS = 2.0


def _load(rel: str) -> tuple[np.ndarray, np.ndarray]:
    from crossgen import io, normalize

    shape = io.load(MESHES / rel)
    return normalize.Normalization.fit(shape.vertices).apply(shape.vertices), shape.faces


def timing_rows(name: str, V: np.ndarray, F: np.ndarray, repeats: int) -> list[dict]:
    """One row per stage for the mesh ``V, F``."""
    from crossgen import curvature, field, mesh

    u = field.classical_cross_field(V, F)  # warm-up (numba cache load) and u for singularities
    stages = {
        "topology": lambda: mesh.edge_faces(F),
        "curvature": lambda: curvature.face_curvature(V, F, rings=2),
        "classical_cross_field": lambda: field.classical_cross_field(V, F),
        "singularities": lambda: field.singularities(V, F, u),
    }
    rows = []
    for stage, fn in stages.items():
        wall, cpu = median_times(fn, repeats)
        row = {
            "input": name,
            "faces": int(len(F)),
            "stage": stage,
            "wall_s": round(wall, 3),
            "cpu_s": round(cpu, 3),
            "repeats": repeats,
        }
        if stage == "classical_cross_field":
            target = TARGET_SECONDS * len(F) / 100_000
            row["target_s"] = round(target, 2)
            row["ok"] = wall <= target
        rows.append(row)
    return rows


def feature_rows() -> list[dict]:
    """Feature-edge alignment of the default field on the CAD meshes."""
    from crossgen import field

    rows = []
    for rel in CAD_MESHES:
        V, F = _load(rel)
        t0 = time.perf_counter()
        u = field.classical_cross_field(V, F)
        seconds = time.perf_counter() - t0
        s = field.feature_edge_alignment(V, F, u, 30.0)
        rows.append(
            {
                "input": Path(rel).name,
                "faces": int(len(F)),
                "stage": "feature_alignment",
                "wall_s": round(seconds, 3),
                "feature_faces": int(len(s)),
                "mean_sin": round(float(s.mean()), 4) if len(s) else float("nan"),
                "p95_sin": round(float(np.percentile(s, 95)), 4) if len(s) else float("nan"),
                "ok": bool(len(s) == 0 or s.mean() < 0.1),
            }
        )
    return rows


def run(args: argparse.Namespace) -> list[dict]:
    """All rows of the suite (see the module docstring)."""
    from crossgen import analytic, normalize

    repeats = max(1, int(getattr(args, "repeats", 5)))
    faces = 20_000 if getattr(args, "quick", False) else 100_000
    s = analytic.make_shape("blobs", faces=faces, seed=0)
    V = normalize.Normalization.fit(s.V).apply(s.V)
    rows = timing_rows("blobs (analytic)", V, s.F, repeats)
    if not getattr(args, "quick", False):
        V, F = _load(TIMING_MESH)
        rows += timing_rows(Path(TIMING_MESH).name, V, F, repeats)
    return rows + feature_rows()
