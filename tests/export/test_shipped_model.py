"""The shipped model (models/default) is the export of its checkpoint, and `crossgen run`
with it gives what the torch checkpoint gives on the same input.

Tolerance: max abs difference <= 1e-4 on the cross-field vectors (unit, float32 on disk)
where the raw head output's tangent part has norm >= 0.05, <= 1e-3 everywhere.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from crossgen import io, mesh, metrics, normalize, pipeline, runtime, sample
from export import onnx_export

ROOT = Path(__file__).resolve().parents[2]
MODEL = ROOT / "models" / "default"
SPOT = ROOT / "samples" / "spot.obj"
ATOL = 1e-4


@pytest.fixture(scope="module")
def spec() -> dict:
    return json.loads((MODEL / "model.json").read_text())


@pytest.fixture(scope="module")
def checkpoint(spec: dict) -> Path:
    path = ROOT / "checkpoints" / spec["checkpoint"]["file"]
    assert path.is_file(), f"the shipped model's checkpoint {path} is missing"
    return path


def test_shipped_model_is_found_small_and_standard(spec: dict, monkeypatch) -> None:
    monkeypatch.delenv(runtime.ENV_MODEL_DIR, raising=False)
    assert runtime.find_model_dir() == MODEL.resolve()
    size = sum(f.stat().st_size for f in MODEL.iterdir())
    assert size < 20 * 2**20, f"models/default is {size / 2**20:.1f} MiB"
    assert spec["format"] == runtime.MODEL_FORMAT
    for g in [spec["graphs"]["encoder"], *spec["graphs"]["decoder"], spec["graphs"]["sdf"]]:
        assert onnx_export.graph_op_types(MODEL / g["file"]) <= onnx_export.ALLOWED_OPS


def test_shipped_model_is_the_export_of_its_checkpoint(spec: dict, checkpoint: Path) -> None:
    digest = hashlib.sha256(checkpoint.read_bytes()).hexdigest()
    assert digest == spec["checkpoint"]["sha256"]


def test_crossgen_run_equals_the_torch_checkpoint(checkpoint: Path, tmp_path) -> None:
    from training.evaluate import direction_np
    from training.model import load_model, reconstruct

    opts = pipeline.RunOptions(
        field="learned", surface="input", target_faces=0, model_dir=str(MODEL), previews=False
    )
    pipeline.run(SPOT, tmp_path, opts)
    got = np.load(tmp_path / "cross_field.npz")
    # the same input through torch: load, normalise, sample as the pipeline does
    shape = io.load(SPOT)
    V = normalize.Normalization.fit(shape.vertices).apply(shape.vertices)
    pts, nrm, _ = sample.sample_surface(V, shape.faces, opts.points, seed=opts.seed)
    centroids, fn = V[shape.faces].mean(axis=1), mesh.face_normals(V, shape.faces)
    want = reconstruct(load_model(checkpoint), pts, nrm, centroids, centroids[:8])
    u_torch, strength = direction_np(want["cf"], fn)
    assert got["u"].shape == u_torch.shape
    # the pipeline's field is the runtime's, smoothed (crossgen.field_smoothing); the
    # comparison with torch is of the head's own directions
    pred = runtime.load_predictor(MODEL)
    state = pred.encode(pts, nrm)
    # a clean cloud's field is solved on the cloud and carried to the faces
    from crossgen.field_transfer import transfer_crosses

    u_faces = transfer_crosses(pts, nrm, pred.cross_field(state, pts, nrm), centroids, fn)
    np.testing.assert_allclose(got["u"], u_faces, atol=1e-6)
    head = pred.cross_field(state, centroids, fn, smoothing=0)
    # faces with no kept cell around them use the nearest cell in the runtime (torch: none)
    ok = ~want["cf_missing"]
    assert ok.mean() > 0.95
    # normalising amplifies float32 noise by 1 / definiteness of the raw output
    sound = ok & (strength >= 0.05)
    assert sound.mean() > 0.9
    diff = np.abs(head[sound] - u_torch[sound]).max()
    assert diff <= ATOL, f"max abs difference {diff:.2e}"
    assert np.abs(head[ok] - u_torch[ok]).max() <= 10 * ATOL


def test_default_smoothing_width_follows_the_clouds_noise() -> None:
    from crossgen.field_smoothing import NOISE_KNEE, smoothing_length

    shape = io.load(SPOT)
    V = normalize.Normalization.fit(shape.vertices).apply(shape.vertices)
    pts, nrm, _ = sample.sample_surface(V, shape.faces, 20_000, seed=0)
    pred = runtime.load_predictor(MODEL)
    at, n_at = pts[:3000], nrm[:3000]
    clean = pred.encode(pts, nrm)
    assert clean.noise < NOISE_KNEE
    np.testing.assert_array_equal(
        pred.cross_field(clean, at, n_at),
        pred.cross_field(clean, at, n_at, smoothing=runtime.SMOOTHING_LENGTH),
    )
    noisy_pts = pts + np.random.default_rng(1).normal(scale=0.01, size=pts.shape)
    noisy = pred.encode(noisy_pts, nrm)
    width = smoothing_length(noisy.noise)
    assert width > runtime.SMOOTHING_LENGTH
    u = pred.cross_field(noisy, noisy_pts[:3000], n_at)
    np.testing.assert_array_equal(u, pred.cross_field(noisy, noisy_pts[:3000], n_at, width))
    narrow = pred.cross_field(noisy, noisy_pts[:3000], n_at, runtime.SMOOTHING_LENGTH)
    assert np.abs(u - narrow).max() > 1e-3
    # decoded latent codes have no cloud to estimate noise from: the clean width
    assert pred.decode_latent(*pred.encode_latent(pts, nrm)[:2]).noise == 0.0


def test_cross_field_takes_the_callers_noise_estimate() -> None:
    shape = io.load(SPOT)
    V = normalize.Normalization.fit(shape.vertices).apply(shape.vertices)
    pts, nrm, _ = sample.sample_surface(V, shape.faces, 20_000, seed=0)
    pred = runtime.load_predictor(MODEL)
    state = pred.encode(pts, nrm)
    u = pred.cross_field(state, pts, nrm)
    # on the encoded cloud itself the state's estimate is the one the solve would make
    np.testing.assert_array_equal(u, pred.cross_field(state, pts, nrm, noise=state.noise))
    # a noisy cloud's estimate switches the solve's clean-cloud targets and weights off
    other = pred.cross_field(state, pts, nrm, noise=0.01)
    assert metrics.angular_error(other, u, np.cross(nrm, u)).mean() > 1e-3
