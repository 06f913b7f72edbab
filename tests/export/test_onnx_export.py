"""Parity of the exported ONNX graphs with the torch model, graph by graph and end to end.

Tolerance: max abs difference <= 1e-4 on every output (float32 on both sides).
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest
import torch
from scipy.spatial import cKDTree

from crossgen import metrics, runtime, sparse
from crossgen.field_smoothing import smooth_learned_field
from export import onnx_export
from export.__main__ import main as export_main
from training.config import ModelConfig
from training.evaluate import direction_np
from training.model import CrossFieldDirection, reconstruct

from .conftest import FACTS

ATOL = 1e-4


def _session(path) -> ort.InferenceSession:
    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])


def _t(arrays):
    return [torch.from_numpy(np.ascontiguousarray(a)) for a in arrays]


def test_graphs_use_only_standard_ops(tiny_export) -> None:
    spec = json.loads((tiny_export / "model.json").read_text())
    files = [spec["graphs"]["encoder"]["file"], *(g["file"] for g in spec["graphs"]["decoder"])]
    files += [spec["graphs"]["sdf"]["file"], spec["graphs"]["cross_field"]["file"]]
    for f in files:
        ops = onnx_export.graph_op_types(tiny_export / f)
        assert ops <= onnx_export.ALLOWED_OPS, (f, ops - onnx_export.ALLOWED_OPS)
        assert "Gather" in ops and ops & {"MatMul", "Gemm"}, (f, ops)
        if "head" in f:  # trilinear sum exported as a batched MatMul (export.matmul_trilinear)
            assert "MatMul" in ops, (f, ops)
        if f == spec["graphs"]["sdf"]["file"]:  # (the cross-field graph sums dot products)
            assert "ReduceSum" not in ops, (f, ops)


def test_model_json_contents(tiny_export, tiny_model) -> None:
    spec = json.loads((tiny_export / "model.json").read_text())
    assert spec["format"] == runtime.MODEL_FORMAT and spec["opset"] == onnx_export.OPSET
    assert spec["name"] == "tiny" and spec["version"] == "7"
    assert ModelConfig.from_dict(spec["config"]) == tiny_model.cfg
    assert spec["input_res"] == 32 and spec["output_res"] == 64
    assert spec["validation"] == FACTS["validation"] and spec["data"] == FACTS["data"]
    assert len(spec["graphs"]["decoder"]) == len(tiny_model.decoder)
    enc = spec["graphs"]["encoder"]
    assert enc["inputs"] == ["feats", "nbr_0", "nbr_1", "down_0"]
    for g in [enc, spec["graphs"]["sdf"], *spec["graphs"]["decoder"]]:
        digest = hashlib.sha256((tiny_export / g["file"]).read_bytes()).hexdigest()
        assert digest == g["sha256"]


@pytest.mark.parametrize(("points", "seed"), [(1500, 3), (9000, 4)])
def test_each_graph_matches_torch(tiny_export, tiny_model, points: int, seed: int) -> None:
    # inputs of other sizes than the traced ones: the voxel and point axes are dynamic
    ex = onnx_export.example_inputs(tiny_model, points=points, seed=seed)
    spec = json.loads((tiny_export / "model.json").read_text())["graphs"]
    with torch.no_grad():
        enc_graph = onnx_export.EncoderGraph(tiny_model)
        want = [t.numpy() for t in enc_graph(*_t(ex["encoder"]))]
        sess = _session(tiny_export / spec["encoder"]["file"])
        got = sess.run(None, dict(zip(spec["encoder"]["inputs"], ex["encoder"], strict=True)))
        for a, b in zip(got, want, strict=True):
            assert a.shape == b.shape and np.abs(a - b).max() <= ATOL
        for g, level, args in zip(spec["decoder"], tiny_model.decoder, ex["decoder"], strict=True):
            want = [t.numpy() for t in level(*_t(args))]
            feeds = dict(zip(g["inputs"], args, strict=True))
            got = _session(tiny_export / g["file"]).run(None, feeds)
            for a, b in zip(got, want, strict=True):
                assert a.shape == b.shape and np.abs(a - b).max() <= ATOL
        cf = CrossFieldDirection(tiny_model.cf_head)
        for key, head, args in (
            ("sdf", tiny_model.sdf_head, ex["heads"]),
            ("cross_field", cf, (*ex["heads"], ex["normals"])),
        ):
            out = head(*_t(args))
            want = [t.numpy() for t in (out if isinstance(out, tuple) else (out,))]
            got = _session(tiny_export / spec[key]["file"]).run(
                None, dict(zip(spec[key]["inputs"], args, strict=True))
            )
            assert len(got) == len(want)  # the cross field: directions and their weights
            for a, b in zip(got, want, strict=True):
                assert a.shape == b.shape and np.abs(a - b).max() <= ATOL


def _blob(n: int, seed: int):
    """A bumpy closed surface (radius 0.3 +- 0.05) with its normals."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = 0.3 + 0.05 * np.sin(3 * d[:, 0]) * np.cos(2 * d[:, 1])
    return r[:, None] * d, d


def test_runtime_matches_torch_end_to_end(tiny_export, tiny_model) -> None:
    pts, nrm = _blob(20_000, seed=0)
    queries = pts[:3000] + np.random.default_rng(1).normal(scale=0.01, size=(3000, 3))
    want = reconstruct(tiny_model, pts, nrm, pts, queries)
    pred = runtime.Predictor(tiny_export)
    state = pred.encode(pts, nrm)
    np.testing.assert_array_equal(state.coords, want["coords"])
    assert state.counts["latent_cells"] > 0 and len(state.coords) > 100
    sdf = pred.sdf(state, queries)
    ok = ~want["sdf_missing"]
    assert ok.mean() > 0.5  # most queries near the kept cells (a random model keeps fewer)
    assert np.abs(sdf[ok] - want["sdf"][ok]).max() <= ATOL
    assert np.isnan(sdf[~ok]).all()
    u = pred.cross_field(state, pts, nrm, smoothing=0)
    u_torch, strength = direction_np(want["cf"], nrm)
    good = ~want["cf_missing"]
    assert good.mean() > 0.5
    # normalising amplifies float32 noise by 1 / definiteness of the raw output: the
    # 1e-4 bound holds where that part is not tiny, 1e-3 everywhere
    sound = good & (strength >= 0.05)
    assert sound.mean() > 0.4
    assert np.abs(u[sound] - u_torch[sound]).max() <= ATOL
    assert np.abs(u[good] - u_torch[good]).max() <= 10 * ATOL
    np.testing.assert_allclose(np.einsum("ij,ij->i", u, nrm), 0.0, atol=1e-9)
    # by default the field is smoothed, weighted by the graph's definiteness output
    smooth = pred.cross_field(state, pts, nrm)
    u_rt, w_rt = pred._cross_head(state, pts, nrm)
    assert np.abs(w_rt[sound] - strength[sound]).max() <= ATOL * max(1.0, strength.max())
    # the smoothing is global (a solve), so the points without a kept cell, where the
    # runtime reads the nearest cell and torch nothing, take the runtime's head in the
    # reference; everywhere else the reference starts from torch's head
    u_in = np.where(good[:, None], u_torch, u_rt)
    ref = smooth_learned_field(
        pts, nrm, u_in, np.where(good, strength, w_rt), runtime.SMOOTHING_LENGTH
    )
    ae = metrics.angular_error(smooth, ref, np.cross(nrm, ref))
    assert np.median(ae) < 1e-5 and ae.mean() < 1e-3
    assert metrics.angular_error(smooth, u, np.cross(nrm, u)).mean() > 1e-3  # it did average
    # the one-shot wrapper and the cached loader give the same field
    assert runtime.load_predictor(tiny_export) is runtime.load_predictor(tiny_export)
    np.testing.assert_array_equal(runtime.predict_cross_field(pts, nrm, tiny_export), smooth)


def test_extract_surface_runs_in_the_shell(tiny_export) -> None:
    pts, nrm = _blob(20_000, seed=2)
    pred = runtime.Predictor(tiny_export)
    state = pred.encode(pts, nrm)
    V, F = pred.extract_surface(state)
    assert V.ndim == 2 and V.shape[1] == 3 and F.dtype == np.int64 and len(F) > 0
    # the sampled shell: the kept cells plus decoded neighbours, each within one cell
    shell = state.shell
    kept, near = set(map(tuple, state.coords.tolist())), set(map(tuple, shell.coords.tolist()))
    assert kept <= near and len(near) == state.counts["shell_cells"]
    gap = sparse.neighbor_table(shell.coords, shell.res)
    is_kept = np.array([tuple(c) in kept for c in shell.coords.tolist()] + [False])
    assert is_kept[gap].any(axis=1).all()  # every shell cell touches a kept one
    # the zero set stays near the shell (within the one-voxel dilation)
    centers = sparse.voxel_centers(shell.coords, shell.res)
    dist, _ = cKDTree(centers).query(V)
    assert dist.max() <= 2.0 * np.sqrt(3) / state.res
    # and the SDF is ~0 at its vertices (marching cubes interpolates linearly between
    # fine-grid samples of a nonlinear network, so only nearly)
    at_vertices = np.abs(pred.sdf(state, V))
    assert np.nanmedian(at_vertices) < 1e-3 and np.nanpercentile(at_vertices, 95) < 5e-3


def test_bad_input_fails_before_any_graph_runs(tiny_export) -> None:
    pred = runtime.Predictor(tiny_export)

    class Forbidden:
        def run(self, *args, **kwargs):
            raise AssertionError("a graph ran on bad input")

    pred._encoder = Forbidden()
    pts, nrm = _blob(500, seed=3)
    cases = [
        ((pts[:, :2], nrm), r"\(n, 3\)"),
        ((pts, nrm[:10]), "rows but points"),
        ((np.where(np.arange(500)[:, None] == 7, np.nan, pts), nrm), "NaN"),
        ((pts * 3.0, nrm), "unit-cube frame"),
        ((np.zeros((runtime.MAX_POINTS + 1, 3), np.float32), nrm), "more than the limit"),
    ]
    for args, message in cases:
        with pytest.raises(ValueError, match=message):
            pred.encode(*args)


def test_cli_exports_and_rejects_missing_checkpoint(tiny_checkpoint, tmp_path, capsys) -> None:
    out = tmp_path / "m"
    assert export_main([str(tiny_checkpoint), "-o", str(out), "--name", "x"]) == 0
    assert json.loads((out / "model.json").read_text())["name"] == "x"
    assert not list(out.glob(".export-*"))  # no temporary folder left behind
    assert export_main([str(tmp_path / "nope.pt"), "-o", str(out)]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_cross_field_far_points_use_the_nearest_cell(tiny_export) -> None:
    pts, nrm = _blob(20_000, seed=5)
    pred = runtime.Predictor(tiny_export)
    state = pred.encode(pts, nrm)
    far = np.array([[0.47, 0.43, 0.41], [-0.46, 0.013, 0.44]])  # no ties between cells
    far_n = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    assert np.isnan(pred.sdf(state, far)).all()  # no cell near: SDF undefined
    u = pred.cross_field(state, far, far_n, smoothing=0)  # the head, not the solve
    np.testing.assert_allclose(np.linalg.norm(u, axis=1), 1.0)
    # equals the field of a point at the nearest cell's centre
    centers = sparse.voxel_centers(state.coords, state.res)
    nearest = centers[np.argmin(((centers[:, None] - far[None]) ** 2).sum(-1), axis=0)]
    np.testing.assert_allclose(u, pred.cross_field(state, nearest, far_n, 0), atol=1e-5)
    assert np.isfinite(pred.cross_field(state, far, far_n)).all()  # and smoothed


def test_bench_full_pass_reports_every_stage(tiny_export) -> None:
    from crossgen.bench.runtime import full_pass

    pts, nrm = _blob(5000, seed=6)
    pred = runtime.Predictor(tiny_export)
    out = full_pass(pred, pts, nrm)
    assert out["sdf mesh faces"][0] > 0
    for key in ("tables_encoder", "encoder", "decoder_0", "decoder_1", "noise", "surface (all)"):
        assert out[key][0] >= 0.0
    assert 0.0 < out["noise"][0] < out["encode"][0]  # the noise estimate is part of the encode
    wall, cpu = out["total: points -> cross field at points"]
    assert wall >= out["encoder"][0] and cpu > 0.0


def test_crossgen_run_learned_cli(tiny_export, tmp_path) -> None:
    spot = Path(__file__).resolve().parents[2] / "samples" / "spot.obj"
    cmd = [sys.executable, "-m", "crossgen.cli", "run", str(spot), "-o", str(tmp_path)]
    cmd += ["--field", "learned", "--model", str(tiny_export), "--target-faces", "0"]
    cmd += ["--no-previews", "--points", "20000"]
    done = subprocess.run(cmd, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["model"]["name"] == "tiny" and report["model"]["format"] == runtime.MODEL_FORMAT
    npz = np.load(tmp_path / "cross_field.npz")
    assert npz["u"].shape == npz["normals"].shape
    np.testing.assert_allclose(np.einsum("ij,ij->i", npz["u"], npz["normals"]), 0, atol=1e-5)
    # a bad model folder is one readable line and exit code 2
    cmd[cmd.index(str(tiny_export))] = str(tmp_path / "nowhere")
    bad = subprocess.run(cmd, capture_output=True, text=True)
    assert bad.returncode == 2 and "holds no model.json" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1
