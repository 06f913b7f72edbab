"""Codec ``autoencoder`` of `crossgen generate`: latents decoded by the diffusion model's
own autoencoder (``models/diffusion/autoencoder``, the one its latents came from).

``Predictor.decode_latent`` is the decoder half of ``Predictor.encode`` (same state for the
encoder's own latents), and :func:`crossgen.generate.closed_learned_surface` turns the
decoded SDF into a closed surface that keeps the shape.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from crossgen import generate, runtime, sketch
from crossgen.mesh import edge_faces
from crossgen.sample import sample_surface
from training.diffusion import shapes

MODEL = Path(__file__).resolve().parents[2] / "models" / "diffusion" / "autoencoder"


@pytest.fixture(scope="module")
def predictor() -> runtime.Predictor:
    return runtime.Predictor(MODEL, threads=1)


@pytest.fixture(scope="module")
def chair():
    g = shapes.generate_shape("chair", 3, res=48)
    pts, nrm, _ = sample_surface(g.vertices, g.faces, 30_000, seed=0)
    return g, np.clip(pts, -0.5, 0.5 - 1e-6), nrm


def test_decode_latent_of_the_encoders_latents_is_encode(predictor, chair) -> None:
    _, pts, nrm = chair
    coords, mu, counts, _ = predictor.encode_latent(pts, nrm)
    assert coords.shape == (counts["latent_cells"], 3) and mu.dtype == np.float32
    assert coords.min() >= 0 and coords.max() < predictor.latent_res
    direct = predictor.encode(pts, nrm)
    decoded = predictor.decode_latent(coords, mu)
    np.testing.assert_array_equal(decoded.coords, direct.coords)
    np.testing.assert_array_equal(decoded.feats, direct.feats)
    np.testing.assert_array_equal(decoded.shell.coords, direct.shell.coords)
    assert decoded.res == direct.res == predictor.info["output_res"]
    assert set(decoded.counts) < set(direct.counts) and "input_voxels" in direct.counts
    # other latents decode to another grid
    other = predictor.decode_latent(coords, np.zeros_like(mu))
    assert not np.array_equal(other.coords, direct.coords)


@pytest.mark.parametrize(
    ("coords", "mu", "message"),
    [
        (np.zeros((2, 3), np.float32), np.zeros((2, 128), np.float32), "integers"),
        (np.array([[0, 0, 16]]), np.zeros((1, 128), np.float32), r"\[0, 16\)"),
        (np.array([[0, 0, 1]]), np.zeros((2, 128), np.float32), "for 1 cells"),
        (np.array([[0, 0, 1], [0, 0, 1]]), np.zeros((2, 128), np.float32), "distinct"),
        (np.zeros((0, 3), np.int32), np.zeros((0, 128), np.float32), "non-empty"),
        (np.array([[1, 2, 3]]), np.full((1, 128), np.nan, np.float32), "NaN"),
    ],
)
def test_decode_latent_rejects_bad_latents(predictor, coords, mu, message) -> None:
    with pytest.raises(ValueError, match=message):
        predictor.decode_latent(coords, mu)


def test_closed_learned_surface_closes_the_shell_and_keeps_the_shape(predictor, chair) -> None:
    g, pts, nrm = chair
    state = predictor.encode(pts, nrm)
    open_v, open_f = predictor.extract_surface(state)
    V, F = generate.closed_learned_surface(predictor, state)
    assert bool(np.all(edge_faces(F)[2] == 2)) and shapes.closed_manifold(F)
    assert np.abs(V).max() <= 0.5 + 1e-6
    for view in ("front", "three_quarter"):
        ref = sketch.render_sketch(g.vertices, g.faces, view)
        closed_iou = sketch.sketch_iou(ref, V, F, view)
        assert closed_iou > 0.85
        assert closed_iou == pytest.approx(sketch.sketch_iou(ref, open_v, open_f, view), abs=0.02)


def test_shipped_generation_takes_the_field_of_the_shipped_autoencoder(chair, tmp_path) -> None:
    g, _, _ = chair
    path = tmp_path / "chair.png"
    sketch.save_sketch(path, sketch.render_sketch(g.vertices, g.faces, "front"), "front")
    opts = generate.GenerateOptions(seed=1, steps=8, target_faces=500, previews=False)
    report = generate.run(path, tmp_path / "out", opts)
    # the diffusion model's latents belong to its own autoencoder, which decodes the surface;
    # the cross field comes from the shipped model, re-encoding that surface
    assert report["model"]["decoder"]["model_dir"].endswith("autoencoder")
    shipped = runtime.find_model_dir()
    assert report["model"]["decoder"]["cross_field_model"] == str(shipped)
    assert report["model"]["field"] == "learned"
    field = np.load(tmp_path / "out" / "cross_field.npz")
    assert np.allclose(np.linalg.norm(field["u"], axis=1), 1.0, atol=1e-5)
    assert np.abs(np.einsum("ij,ij->i", field["u"], field["normals"])).max() < 1e-4
    assert (tmp_path / "out" / "quad_mesh.obj").stat().st_size > 0


def test_vector_head_models_still_run(predictor, chair) -> None:
    # models/diffusion/autoencoder is a stage-A export: the paper's vector cross-field head,
    # whose ONNX graph takes no normals; the runtime projects its output itself
    assert predictor.spec["config"].get("cf_output", "vector") == "vector"
    _, pts, nrm = chair
    state = predictor.encode(pts, nrm)
    u = predictor.cross_field(state, pts[:500], nrm[:500])
    np.testing.assert_allclose(np.linalg.norm(u, axis=1), 1.0, atol=1e-6)
    assert np.abs(np.einsum("ij,ij->i", u, nrm[:500])).max() < 1e-6
