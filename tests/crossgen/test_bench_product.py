"""`crossgen bench product` (crossgen/bench/product.py): the product path's stage rows."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from crossgen import io, normalize, pipeline, sample
from crossgen.bench import SUITES, product

SPOT = Path(__file__).resolve().parents[2] / "samples" / "spot.obj"


def test_stage_rows_take_medians_in_pipeline_order():
    runs = [
        {"quad": (3.0, 2.0), "load": (0.1, 0.2), "total": (5.0, 4.0)},
        {"quad": (1.0, 4.0), "load": (0.3, 0.1), "total": (7.0, 3.0)},
        {"quad": (2.0, 3.0), "load": (0.2, 0.3), "total": (6.0, 5.0), "field": (1.0, 1.0)},
    ]
    rows = product.stage_rows("x", runs, 10)
    assert [r["stage"] for r in rows] == ["load", "quad", "total"]  # field: not in every run
    assert [(r["wall_s"], r["cpu_s"]) for r in rows] == [(0.2, 0.2), (2.0, 3.0), (6.0, 4.0)]
    assert "product" in SUITES


def test_a_timed_run_has_every_stage_of_the_report_with_its_cpu(tmp_path):
    shape = io.load(SPOT)
    V = normalize.Normalization.fit(shape.vertices).apply(shape.vertices)
    pts, nrm, _ = sample.sample_surface(V, shape.faces, 4_000, seed=0)
    io.save_ply(tmp_path / "cloud.ply", pts, normals=nrm)
    options = pipeline.RunOptions(target_faces=0, previews=False)
    got = product.timed_run(tmp_path / "cloud.ply", tmp_path / "out", options)
    assert set(got) == {"load", "normalize", "points", "field", "surface", "quad", "write", "total"}
    assert all(np.isfinite(c) and c >= 0 for _, c in got.values())
    assert got["total"][0] >= sum(w for s, (w, _) in got.items() if s != "total")
    assert (tmp_path / "out" / "cross_field.npz").is_file()
