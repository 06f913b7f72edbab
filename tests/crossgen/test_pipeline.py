"""Tests of crossgen.pipeline option handling: which field `auto` takes, refusals."""

from __future__ import annotations

import numpy as np
import pytest

from crossgen import io, pipeline, runtime
from crossgen.pipeline import RunOptions, resolve_field


def test_auto_takes_classical_for_meshes_and_learned_for_point_clouds():
    assert resolve_field(RunOptions(), is_mesh=True) == "classical"
    expected = "learned" if runtime.find_model_dir() is not None else "classical"
    assert resolve_field(RunOptions(), is_mesh=False) == expected
    assert resolve_field(RunOptions(field="learned"), is_mesh=True) == "learned"


def test_classical_field_on_a_point_cloud_is_refused(tmp_path):
    points = np.random.default_rng(0).normal(size=(2000, 3))
    path = tmp_path / "cloud.xyz"
    path.write_text("\n".join(" ".join(f"{x:.6f}" for x in p) for p in points))
    assert not io.load(path).is_mesh
    with pytest.raises(ValueError, match="classical field needs a mesh"):
        pipeline.run(path, tmp_path / "out", RunOptions(field="classical", target_faces=0))


@pytest.mark.parametrize(
    ("options", "match"),
    [
        (RunOptions(field="magic"), "field must be"),
        (RunOptions(surface="cloud"), "surface must be"),
        (RunOptions(target_faces=-1), "target faces"),
        (RunOptions(points=10), "points must be"),
    ],
)
def test_impossible_options_are_refused(options, match):
    with pytest.raises(ValueError, match=match):
        options.validate()


def test_cross_field_npz_carries_the_surface_its_crosses_live_on(tmp_path, meshes_dir):
    from crossgen import field

    shape = io.load(meshes_dir / "primitive" / "meshes__sphere.obj")
    V, F = shape.vertices, shape.faces
    u = field.classical_cross_field(V, F)
    e1, e2 = V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]
    n = np.cross(e1, e2)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    shift = np.array([3.0, -1.0, 0.5])
    pipeline.write_artifacts(tmp_path, V, F, u, n, invert=lambda p: 2.5 * p + shift, sdf_mesh=False)
    with np.load(tmp_path / "cross_field.npz") as npz:
        # the contract's keys are all still there, with their shapes; `vertices` is added
        contract = {"points", "normals", "u", "v", "faces", "singularities", "index"}
        assert contract | {"vertices"} == set(npz.files)
        assert npz["faces"].dtype == np.int32 and npz["vertices"].dtype == np.float32
        np.testing.assert_array_equal(npz["faces"], F)
        np.testing.assert_allclose(npz["vertices"], 2.5 * V + shift, rtol=1e-6, atol=1e-6)
        # points are the centroids of vertices[faces], in the input's frame
        centroids = npz["vertices"][npz["faces"]].mean(axis=1)
        np.testing.assert_allclose(npz["points"], centroids, atol=1e-5)
        assert npz["points"].shape == (len(F), 3)


@pytest.mark.parametrize("with_normals", [False, True])
def test_only_estimated_normals_are_refined_by_the_models_sdf(tmp_path, monkeypatch, with_normals):
    d = np.random.default_rng(0).normal(size=(4000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    path = tmp_path / "cloud.npy"
    np.save(path, np.concatenate([0.4 * d, d], axis=1) if with_normals else 0.4 * d)
    seen = []
    real = runtime.Predictor.encode

    def spy(self, points, normals, *args, **kwargs):
        seen.append(kwargs.get("refine_normals", 0))
        return real(self, points, normals, *args, **kwargs)

    monkeypatch.setattr(runtime.Predictor, "encode", spy)
    opts = RunOptions(field="learned", target_faces=0, previews=False)
    pipeline.run(path, tmp_path / "out", opts)
    assert seen == [0 if with_normals else runtime.REFINE_ROUNDS]
    assert runtime.REFINE_ROUNDS > 0
