"""Tests of crossgen.runtime that need no exported model: finding, validation, import hygiene."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from crossgen import runtime


def test_runtime_never_imports_torch() -> None:
    code = (
        "import sys, crossgen, crossgen.runtime, crossgen.sparse, crossgen.surface; "
        "assert 'torch' not in sys.modules, 'torch imported'; "
        "assert 'onnx' not in sys.modules, 'onnx imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_find_model_dir_order(tmp_path, monkeypatch) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    for d in (a, b):
        d.mkdir()
        (d / "model.json").write_text("{}")
    monkeypatch.setenv(runtime.ENV_MODEL_DIR, str(b))
    assert runtime.find_model_dir(a) == a.resolve()  # explicit wins
    assert runtime.find_model_dir() == b.resolve()  # then the environment
    monkeypatch.setenv(runtime.ENV_MODEL_DIR, str(tmp_path))
    with pytest.raises(ValueError, match="holds no model.json"):
        runtime.find_model_dir()
    with pytest.raises(ValueError, match="holds no model.json"):
        runtime.find_model_dir(tmp_path / "missing")


def test_find_model_dir_without_any_model(tmp_path, monkeypatch) -> None:
    monkeypatch.delenv(runtime.ENV_MODEL_DIR, raising=False)
    monkeypatch.setattr(runtime, "_DEFAULT_DIRS", (tmp_path / "none",))
    assert runtime.find_model_dir() is None
    with pytest.raises(ValueError, match="no learned model found"):
        runtime.load_predictor()


def test_bad_model_json(tmp_path) -> None:
    (tmp_path / "model.json").write_text("{not json")
    with pytest.raises(ValueError, match="cannot read"):
        runtime.Predictor(tmp_path)
    (tmp_path / "model.json").write_text(json.dumps({"format": "other"}))
    with pytest.raises(ValueError, match="format"):
        runtime.Predictor(tmp_path)


def test_tangent_unit_is_unit_and_tangent() -> None:
    rng = np.random.default_rng(0)
    n = rng.normal(size=(1000, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    a = rng.normal(size=(1000, 3))
    a[:10] = 3.0 * n[:10]  # parallel to the normal: falls back to a fixed tangent
    u = runtime.tangent_unit(a, n)
    np.testing.assert_allclose(np.linalg.norm(u, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.einsum("ij,ij->i", u, n), 0.0, atol=1e-12)
    # away from the degenerate rows u is the normalised projection of a
    proj = a[10:] - np.einsum("ij,ij->i", a[10:], n[10:])[:, None] * n[10:]
    np.testing.assert_allclose(u[10:], proj / np.linalg.norm(proj, axis=1, keepdims=True))


@pytest.mark.parametrize(
    ("points", "message"),
    [
        (np.zeros((5, 2)), r"\(n, 3\)"),
        (np.zeros((0, 3)), "empty"),
        (np.array([[0.0, np.nan, 0.0]]), "NaN"),
        (np.array([["a", "b", "c"]]), "real numbers"),
    ],
)
def test_check_points_messages(points, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        runtime._check_points(points)


def test_check_points_size_cap() -> None:
    with pytest.raises(ValueError, match="more than the limit"):
        runtime._check_points(np.zeros((11, 3)), limit=10)


def test_check_normals() -> None:
    with pytest.raises(ValueError, match="rows but points have"):
        runtime._check_normals(np.ones((4, 3)), 5)
    with pytest.raises(ValueError, match="all zero"):
        runtime._check_normals(np.zeros((5, 3)), 5)
    raw = np.full((5, 3), 2.0)
    raw[2] = 0.0  # a degenerate face's normal stays zero
    out = runtime._check_normals(raw, 5)
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), [1, 1, 0, 1, 1])


def test_tangent_unit_with_zero_normal() -> None:
    u = runtime.tangent_unit(np.array([[0.0, 3.0, 4.0], [0.0, 0.0, 0.0]]), np.zeros((2, 3)))
    np.testing.assert_allclose(u, [[0.0, 0.6, 0.8], [1.0, 0.0, 0.0]])


def test_model_json_missing_entries(tmp_path) -> None:
    (tmp_path / "model.json").write_text(json.dumps({"format": runtime.MODEL_FORMAT}))
    with pytest.raises(ValueError, match="missing or malformed entry 'input_res'"):
        runtime.Predictor(tmp_path)
    spec = {"format": runtime.MODEL_FORMAT, "input_res": 64, "latent_res": 16}
    spec |= {"encoder_levels": 2, "graphs": {"encoder": {"file": "encoder.onnx"}}}
    (tmp_path / "model.json").write_text(json.dumps(spec))
    with pytest.raises(ValueError, match="'decoder'"):
        runtime.Predictor(tmp_path)
    spec["graphs"] |= {"decoder": [], "sdf": {}, "cross_field": {}}
    (tmp_path / "model.json").write_text(json.dumps(spec))
    with pytest.raises(ValueError, match="graph file 'encoder.onnx' is missing"):
        runtime.Predictor(tmp_path)
