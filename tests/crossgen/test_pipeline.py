"""Tests of crossgen.pipeline: which field `auto` takes, refusals, the learned path."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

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


def _torus_cloud(tmp_path, with_normals: bool) -> tuple:
    """A clean torus cloud of 6000 points ``(n, 3)`` in some frame, its normals ``(n, 3)``
    and the file it is saved in (with or without the normals)."""
    rng = np.random.default_rng(1)
    a, b = rng.uniform(0.0, 2.0 * np.pi, (2, 6000))
    normal = np.stack([np.cos(b) * np.cos(a), np.cos(b) * np.sin(a), np.sin(b)], 1)
    ring = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], 1)
    cloud = 3.0 * (0.3 * ring + 0.12 * normal) + np.array([1.0, -2.0, 0.5])  # any frame
    path = tmp_path / "torus.npy"
    np.save(path, np.concatenate([cloud, normal], axis=1) if with_normals else cloud)
    return cloud, normal, path


def _spy_solves(monkeypatch) -> tuple[list, list]:
    """Record the states ``Predictor.encode`` returns and, per ``Predictor.cross_field``
    call, its points, normals and result."""
    states, solves = [], []
    encode, cross_field = runtime.Predictor.encode, runtime.Predictor.cross_field

    def spy_encode(self, *args, **kwargs):
        states.append(encode(self, *args, **kwargs))
        return states[-1]

    def spy_cross_field(self, state, points, normals, *args, **kwargs):
        solves.append((np.array(points), np.array(normals)))
        solves[-1] += (cross_field(self, state, points, normals, *args, **kwargs),)
        return solves[-1][2]

    monkeypatch.setattr(runtime.Predictor, "encode", spy_encode)
    monkeypatch.setattr(runtime.Predictor, "cross_field", spy_cross_field)
    return states, solves


@pytest.mark.parametrize("with_normals", [True, False])
def test_learned_field_is_solved_on_the_cloud_and_carried_to_the_faces(
    tmp_path, monkeypatch, with_normals
):
    from crossgen import normalize
    from crossgen.field_transfer import transfer_crosses

    cloud, normal, path = _torus_cloud(tmp_path, with_normals)
    states, solves = _spy_solves(monkeypatch)
    opts = RunOptions(field="learned", target_faces=0, previews=False)
    pipeline.run(path, tmp_path / "out", opts)
    assert states[-1].noise < pipeline.CLOUD_FIELD_NOISE  # a clean cloud
    # one solve, on the encoded cloud (in the unit-cube frame) with the normals it was encoded
    # with: the SDF-refined ones for a cloud without normals
    assert len(solves) == 1
    norm = normalize.Normalization.fit(cloud)
    pts, nrm, u_pts = solves[0]
    np.testing.assert_allclose(pts, norm.apply(cloud), atol=1e-9)
    if with_normals:
        np.testing.assert_allclose(nrm, normal, atol=1e-6)
    else:
        assert states[0].normals is not None
        np.testing.assert_array_equal(nrm, states[0].normals)
    with np.load(tmp_path / "out" / "cross_field.npz") as npz:
        u, n = npz["u"].astype(np.float64), npz["normals"].astype(np.float64)
        centroids = norm.apply(npz["points"].astype(np.float64))
    assert len(u) > 1000
    # the faces' crosses are the cloud's, carried by transfer_crosses ...
    expected = transfer_crosses(pts, nrm, u_pts, centroids, n)
    assert np.percentile(_cross_angle(u, expected, np.cross(n, expected)), 99) < 0.01
    # ... so they agree with the nearest solved point's cross, turned into the face's plane
    near = runtime.tangent_unit(u_pts[cKDTree(pts).query(centroids)[1]], n)
    assert np.median(_cross_angle(u, near, np.cross(n, near))) < 3.0


@pytest.mark.parametrize("with_normals", [True, False])
def test_a_noisy_clouds_learned_field_is_solved_on_the_cloud_moved_onto_the_faces(
    tmp_path, monkeypatch, with_normals
):
    from crossgen import normalize
    from crossgen.field_transfer import transfer_crosses

    cloud, normal, path = _torus_cloud(tmp_path, with_normals)
    states, solves = _spy_solves(monkeypatch)
    monkeypatch.setattr(pipeline, "CLOUD_FIELD_NOISE", 0.0)  # any cloud counts as noisy
    opts = RunOptions(field="learned", target_faces=0, previews=False)
    pipeline.run(path, tmp_path / "out", opts)
    assert len(solves) == 1
    pts, nrm, u_pts = solves[0]
    with np.load(tmp_path / "out" / "cross_field.npz") as npz:
        u, n = npz["u"].astype(np.float64), npz["normals"].astype(np.float64)
        centroids = normalize.Normalization.fit(cloud).apply(npz["points"].astype(np.float64))
    # the solve ran on the cloud's points moved onto their nearest face's plane ...
    p = normalize.Normalization.fit(cloud).apply(cloud)
    face = cKDTree(centroids).query(p)[1]
    np.testing.assert_allclose(np.einsum("ij,ij->i", pts - centroids[face], n[face]), 0, atol=1e-5)
    shift = np.linalg.norm(pts - p, axis=1)
    assert np.median(shift) > 1e-4  # the SDF mesh is not the cloud: the points did move
    np.testing.assert_allclose(shift, np.abs(np.einsum("ij,ij->i", p - centroids[face], n[face])),
                               atol=1e-5)  # fmt: skip
    # ... with the given normals, or the faces' (signed as the refined ones) for estimated ones
    if with_normals:
        np.testing.assert_allclose(nrm, normal, atol=1e-6)
    else:
        signs = np.sign(np.einsum("ij,ij->i", n[face], states[0].normals))
        np.testing.assert_allclose(nrm, n[face] * signs[:, None], atol=1e-5)
    # and the faces take its crosses by transfer_crosses
    expected = transfer_crosses(pts, nrm, u_pts, centroids, n)
    assert np.percentile(_cross_angle(u, expected, np.cross(n, expected)), 99) < 0.01


def test_onto_faces_moves_points_onto_their_nearest_faces_plane():
    rng = np.random.default_rng(3)
    # faces of the plane z = 0 near x < 0, of the plane x = 0.3 and a degenerate one
    centroids = np.array([[-0.2, 0.0, 0.0], [0.3, 0.0, 0.1], [0.0, 0.4, 0.0]])
    normals = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    p = np.c_[rng.uniform(-0.3, -0.1, 50), rng.uniform(-0.05, 0.05, 50), rng.normal(0, 0.02, 50)]
    q = np.c_[
        rng.uniform(0.28, 0.32, 50), rng.uniform(-0.05, 0.05, 50), rng.uniform(0.05, 0.15, 50)
    ]
    r = np.array([[0.0, 0.41, 0.03]])  # nearest a degenerate face (zero normal): stays
    moved, face = pipeline.onto_faces(np.concatenate([p, q, r]), centroids, normals)
    assert face.tolist() == [0] * 50 + [1] * 50 + [2]
    np.testing.assert_allclose(moved[:50, 2], 0.0, atol=1e-15)
    np.testing.assert_array_equal(moved[:50, :2], p[:, :2])
    np.testing.assert_allclose(moved[50:100, 0], 0.3, atol=1e-15)
    np.testing.assert_array_equal(moved[50:100, 1:], q[:, 1:])
    np.testing.assert_array_equal(moved[100:], r)
    far = pipeline.onto_faces(np.array([[0.45, 0.0, 0.0]]), np.array([[0.6, 0.0, 0.0]]),
                              np.array([[1.0, 0.0, 0.0]]))[0]  # fmt: skip
    np.testing.assert_array_equal(far, [[0.5, 0.0, 0.0]])  # clipped to the unit cube
    with pytest.raises(ValueError, match="no faces"):
        pipeline.onto_faces(p, np.zeros((0, 3)), np.zeros((0, 3)))
    # with normals: a point facing away from its nearest face (a thin wall's far side) stays
    nrm = np.tile([0.0, 0.0, 1.0], (50, 1))
    nrm[::3] *= -1.0
    kept, face = pipeline.onto_faces(p, centroids, normals, nrm)
    stay = np.arange(50) % 3 == 0
    assert (face[stay] == -1).all() and (face[~stay] == 0).all()
    np.testing.assert_array_equal(kept[stay], p[stay])
    np.testing.assert_array_equal(kept[~stay], moved[:50][~stay])
    with pytest.raises(ValueError, match="normals"):
        pipeline.onto_faces(p, centroids, normals, nrm[:10])


def _cross_angle(u: np.ndarray, e1: np.ndarray, e2: np.ndarray) -> np.ndarray:
    """Degrees ``(k,)`` between the crosses of ``u (k, 3)`` and of the frames ``e1, e2``."""
    a = np.mod(np.degrees(np.arctan2(np.sum(u * e2, 1), np.sum(u * e1, 1))), 90.0)
    return np.minimum(a, 90.0 - a)


def test_the_cloud_field_gate_is_where_the_curvature_targets_switch_off():
    from crossgen import field_smoothing

    assert pipeline.CLOUD_FIELD_NOISE == field_smoothing.CURVATURE_NOISE_OFF
    assert field_smoothing._noise_fade(field_smoothing.CURVATURE_NOISE_OFF) == 0.0
    assert field_smoothing._noise_fade(0.99 * field_smoothing.CURVATURE_NOISE_OFF) > 0.0
