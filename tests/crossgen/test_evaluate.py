"""Tests of `crossgen eval` (crossgen.evaluate) through the CLI and its helpers."""

from __future__ import annotations

import json

import numpy as np
import pytest

from crossgen import analytic, cli, evaluate, metrics


def test_eval_cli_writes_json(tmp_path, capsys, meshes_dir):
    out = tmp_path / "eval.json"
    mesh_path = meshes_dir / "cad" / "libigl-tutorial-data__screwdriver.off"
    code = cli.main(
        [
            "eval",
            "--shapes",
            "torus",
            "--faces",
            "3000",
            "--meshes",
            str(mesh_path),
            "--field",
            "classical,igl",
            "--json",
            str(out),
        ]
    )
    assert code == 0
    table = capsys.readouterr().out
    assert "| torus |" in table and "screwdriver" in table
    rows = json.loads(out.read_text())["rows"]
    assert [(r["shape"], r["field"]) for r in rows] == [
        ("torus", "classical"),
        ("torus", "igl"),
        ("libigl-tutorial-data__screwdriver", "classical"),
        ("libigl-tutorial-data__screwdriver", "igl"),
    ]
    torus = rows[0]
    assert torus["ae_aniso"] < 0.03 and torus["index_sum"] == 0
    assert all(0 <= r["ae_all"] <= np.sqrt(2) - 1 for r in rows)


def test_noise_degrades_the_field():
    s = analytic.make_shape("ellipsoid", faces=3000, seed=0)
    ref = s.principal(s.V[s.F].mean(axis=1))
    clean, noisy = (
        evaluate.evaluate_mesh("e", s.V, s.F, ref, ["classical"], noise=n, euler=2)[0]
        for n in (0.0, 0.01)
    )
    assert clean["ae_aniso"] < 0.03
    assert noisy["ae_aniso"] > 3 * clean["ae_aniso"]
    assert noisy["index_sum"] == clean["index_sum"] == 8


def test_add_noise_scale():
    V = np.random.default_rng(0).uniform(-0.5, 0.5, (20000, 3))
    diag = np.linalg.norm(V.max(0) - V.min(0))
    d = evaluate.add_noise(V, 0.01, seed=1) - V
    assert d.std() == pytest.approx(0.01 * diag, rel=0.05)
    assert evaluate.add_noise(V, 0.0, seed=1) is V
    with pytest.raises(ValueError, match="noise"):
        evaluate.add_noise(V, -1.0, seed=1)


def test_face_cross_from_exact_vertex_directions():
    s = analytic.make_shape("torus", faces=4000, seed=1)
    _, _, d1, _ = s.principal(s.V)
    u = evaluate.face_cross_from_vertices(s.V, s.F, d1)
    k1, k2, e1, e2 = s.principal(s.V[s.F].mean(axis=1))
    assert metrics.angular_error(u, e1, e2).mean() < 0.01


def test_eval_rejects_bad_options(capsys):
    assert cli.main(["eval", "--field", "magic", "--shapes", "torus", "--meshes"]) == 2
    assert "unknown field method" in capsys.readouterr().err
    assert cli.main(["eval", "--shapes", "teapot", "--meshes"]) == 2
    assert cli.main(["eval", "--shapes", "", "--meshes", "no/such/mesh.obj"]) == 2


def test_curvature_weight_option(tmp_path):
    out = tmp_path / "cw.json"
    args = ["eval", "--shapes", "ellipsoid", "--faces", "3000", "--meshes", "--field", "classical"]
    assert cli.main([*args, "--curvature-weight", "0", "--json", str(out)]) == 0
    unaligned = json.loads(out.read_text())["rows"][0]
    assert cli.main([*args, "--json", str(out)]) == 0
    default = json.loads(out.read_text())["rows"][0]
    # without curvature alignment the smoothest field ignores the principal directions
    assert default["ae_aniso"] < 0.03 < 0.1 < unaligned["ae_aniso"]
    assert unaligned["index_sum"] == default["index_sum"] == 8
    assert cli.main([*args, "--curvature-weight", "-1"]) == 2
