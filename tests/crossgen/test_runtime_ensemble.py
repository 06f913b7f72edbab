"""The test-time rotation ensemble's torch-free parts (crossgen.runtime): the rotations map
the voxel grid onto itself, the occupancy vote and the power-representation average."""

from __future__ import annotations

import numpy as np
import pytest

from crossgen import metrics, runtime, sparse


def test_rotations_are_proper_and_start_with_the_identity():
    rots = runtime.ENSEMBLE_ROTATIONS
    np.testing.assert_array_equal(rots[0], np.eye(3))
    for r in rots:
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=0)
        assert np.linalg.det(r) == pytest.approx(1.0)
    assert len({r.tobytes() for r in rots}) == len(rots)
    assert runtime.ensemble_rotations(2).shape == (2, 3, 3)
    for bad in (0, len(rots) + 1):
        with pytest.raises(ValueError, match="rotations"):
            runtime.ensemble_rotations(bad)


@pytest.mark.parametrize("res", [8, 64])
def test_rotated_cloud_voxelises_onto_the_rotated_cells(res):
    rng = np.random.default_rng(res)
    pts = rng.uniform(-0.5, 0.5 - 1e-6, size=(3000, 3))
    nrm = rng.normal(size=(3000, 3))
    base, _, _ = sparse.voxelize(pts, nrm, res)
    for r in runtime.ENSEMBLE_ROTATIONS:
        p = np.clip(pts @ r.T, -0.5, 0.5 - 1e-6)
        cells, _, _ = sparse.voxelize(p, nrm @ r.T, res)
        back = runtime.cells_back(cells, res, r)
        assert back.min() >= 0 and back.max() < res
        np.testing.assert_array_equal(np.sort(sparse.keys(back)), np.sort(sparse.keys(base)))


def test_vote_of_one_pass_is_the_positive_logits():
    rng = np.random.default_rng(0)
    cells = rng.choice(16**3, 200, replace=False)
    cells = np.stack(np.unravel_index(cells, (16,) * 3), 1)
    logits = rng.normal(size=200)
    kept = runtime.vote_occupancy([cells], [logits])
    want = cells[logits > 0]
    np.testing.assert_array_equal(np.sort(sparse.keys(kept)), np.sort(sparse.keys(want)))


def test_vote_averages_probabilities_and_counts_absent_cells_as_empty():
    a, b, c = [0, 0, 1], [0, 0, 2], [0, 0, 3]
    # a: sure in one pass, absent from the other (mean 1/2: not kept);
    # b: sure in one, doubtful in the other; c: a bit unlikely in both
    kept = runtime.vote_occupancy(
        [np.array([a, b, c]), np.array([b, c])], [np.array([9.0, 9.0, -0.1]), [-1.0, -0.1]]
    )
    assert {tuple(x) for x in kept.tolist()} == {tuple(b)}


def _tangents(n, rng):
    u = np.cross(n, rng.normal(size=n.shape))
    return u / np.linalg.norm(u, axis=1, keepdims=True)


def test_combined_identical_passes_give_the_same_cross_and_weight():
    rng = np.random.default_rng(1)
    n = rng.normal(size=(500, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    u, w = _tangents(n, rng), rng.uniform(0.1, 2.0, 500)
    quarter = np.cross(n, u)  # the same cross, another of its four directions
    out, weight = runtime.combine_crosses(np.stack([u, quarter, -u]), np.stack([w, w, w]), n)
    assert metrics.angular_error(out, u, np.cross(n, u)).max() < 1e-9
    np.testing.assert_allclose(np.abs((out * n).sum(1)), 0.0, atol=1e-12)
    np.testing.assert_allclose(weight, w, rtol=1e-12)


def test_combined_crosses_follow_the_surer_pass_and_cancel_when_opposed():
    rng = np.random.default_rng(2)
    n = rng.normal(size=(300, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    u = _tangents(n, rng)
    v = np.cross(n, u)
    eighth = (u + v) / np.sqrt(2.0)  # 45 degrees off: the cross furthest from u's
    ones = np.ones(300)
    out, weight = runtime.combine_crosses(np.stack([u, eighth]), np.stack([3 * ones, ones]), n)
    assert metrics.angular_error(out, u, v).max() < 1e-9
    np.testing.assert_allclose(weight, 1.0, rtol=1e-12)  # |3 - 1| / 2
    _, weight = runtime.combine_crosses(np.stack([u, eighth]), np.stack([ones, ones]), n)
    assert weight.max() < 1e-12


def _blob_cloud(n: int = 20_000, seed: int = 0):
    """An ellipsoid's surface points and outward normals in the unit cube."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    axes = np.array([0.4, 0.3, 0.22])
    nrm = d / axes  # the gradient of |p / axes|^2 at p = d * axes
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return d * axes, nrm


@pytest.fixture(scope="module")
def predictor():
    folder = runtime.find_model_dir()
    assert folder is not None, "the shipped model (models/default) is missing"
    return runtime.Predictor(folder, threads=1)


def test_predictor_ensemble_of_identical_rotations_equals_one_pass(predictor, monkeypatch):
    pts, nrm = _blob_cloud()
    plain = predictor.encode(pts, nrm)
    monkeypatch.setattr(runtime, "ensemble_rotations", lambda r: np.stack([np.eye(3)] * r))
    same = predictor.encode(pts, nrm, rotations=3)
    assert same.counts["rotations"] == 3 and len(same.members) == 3
    keys = np.sort(sparse.keys(plain.coords))
    np.testing.assert_array_equal(np.sort(sparse.keys(same.coords)), keys)
    np.testing.assert_array_equal(
        np.sort(sparse.keys(same.shell.coords)), np.sort(sparse.keys(plain.shell.coords))
    )
    q = pts[:400] * 1.01
    np.testing.assert_allclose(predictor.sdf(same, q), predictor.sdf(plain, q), rtol=1e-6)
    u1 = predictor.cross_field(plain, pts[:3000], nrm[:3000])
    u3 = predictor.cross_field(same, pts[:3000], nrm[:3000])
    v1 = np.cross(nrm[:3000], u1)
    assert metrics.angular_error(u3, u1, v1).max() < 1e-4


def test_predictor_ensemble_keeps_the_surface(predictor):
    pts, nrm = _blob_cloud(seed=1)
    plain = predictor.encode(pts, nrm)
    ens = predictor.encode(pts, nrm, rotations=4)
    assert ens.feats.shape[0] == 0 and len(ens.members) == 4
    a, b = set(sparse.keys(plain.coords).tolist()), set(sparse.keys(ens.coords).tolist())
    assert len(a & b) > 0.9 * max(len(a), len(b))  # the passes agree on most cells
    on = predictor.sdf(ens, pts[:2000])
    assert np.isfinite(on).all() and np.abs(on).mean() < 0.01
    u = predictor.cross_field(ens, pts[:2000], nrm[:2000])
    np.testing.assert_allclose(np.linalg.norm(u, axis=1), 1.0, atol=1e-9)
    assert np.abs((u * nrm[:2000]).sum(1)).max() < 1e-9
    V, F = predictor.extract_surface(ens)
    assert len(F) > 1000 and np.abs(np.linalg.norm(V / [0.4, 0.3, 0.22], axis=1) - 1).mean() < 0.05
