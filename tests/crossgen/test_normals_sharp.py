"""Tests of crossgen.normals at sharp edges of noisy clouds (session 7, :func:`_sharp_normals`)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from crossgen import normals, sample


def _noisy_cube(n: int, scale: float = 0.01) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Noisy samples of the unit cube at the origin, their face normals, their edge distance."""
    V = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=float) - 0.5
    F = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1]])
    F = np.concatenate([F, [[2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]])
    points, ref, _ = sample.sample_surface(V, F, n, seed=0)
    ref *= np.sign(np.einsum("ij,ij->i", ref, points))[:, None]  # outward, whatever the winding
    edge = 0.5 - np.sort(np.abs(points), axis=1)[:, 1]  # second-largest |coordinate|
    noisy = points + np.random.default_rng(1).normal(scale=scale, size=points.shape)
    return noisy, ref, edge


def _angles(est: np.ndarray, ref: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", est, ref), -1.0, 1.0)))


def test_a_noisy_cube_keeps_its_edges_sharper():
    # 40k points, 1 % noise (PCA over 64 points). Mean angle to the face normal with the
    # normals of 17d8a03 (the wide fit alone; one-off measurement): 16.1 degrees at 0.02-0.05
    # from an edge, 2.60 beyond 0.1; with the offset quadrics (721f461) 14.2 and 2.68; with
    # them at more points and the bilateral filter (session 8) 14.4 and 1.55; with gate 0.7
    # and the filter over the 64 nearest (session 10) 12.6 and 1.17
    noisy, ref, edge = _noisy_cube(40_000)
    assert normals.pca_size(noisy, cKDTree(noisy), 16) > 16  # the noisy code path
    a = _angles(normals.estimate_normals(noisy), ref)
    assert a[(edge >= 0.02) & (edge < 0.05)].mean() < 13.5
    assert a[edge >= 0.1].mean() < 1.4
    assert (a < 90).mean() > 0.999  # signs


def test_a_smooth_noisy_sphere_keeps_the_wide_fit():
    # radius 0.25, 30k points, 1 % noise: no sharp edge, so the wide fit should stay about as
    # good (one-off: 3.801 degrees with the normals of 17d8a03, 3.803 at 721f461, 3.858 with
    # session 8's quadrics at half the points and the filter: a small loss on this sphere;
    # 3.985 with session 10's gate 0.7 and the filter over the 64 nearest: per-point noise,
    # which the model does not mind, docs/MODEL.md, "Estimated normals and IoU (session 10)")
    u = np.random.default_rng(3).normal(size=(30_000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    noisy = 0.25 * u + np.random.default_rng(4).normal(scale=0.01, size=u.shape)
    a = _angles(normals.estimate_normals(noisy), u)
    assert a.mean() < 4.05 and (a < 90).all()


def test_the_quadric_normal_is_that_of_the_paraboloid():
    # z = 0.5 (x^2 + y^2) + 0.1 x: normal (-(x + 0.1), -y, 1) / norm at any (x, y)
    rng = np.random.default_rng(5)
    xy = rng.uniform(-0.1, 0.1, size=(256, 2))
    p = np.column_stack([xy, 0.5 * (xy**2).sum(1) + 0.1 * xy[:, 0]])
    frames = np.array([[[0.0, 0, 1], [1, 0, 0], [0, 1, 0]]])
    coef, _, variance = normals._quadric_fits(p, np.zeros((1, 3)), frames, np.arange(256)[None])
    assert variance[0] < 1e-16
    q = np.array([[0.05, -0.03, 0.0], [-0.08, 0.02, 0.0]])
    got = normals._quadric_normals(q, np.zeros(2, np.int64), np.zeros((1, 3)), frames, coef)
    want = np.column_stack([-(q[:, 0] + 0.1), -q[:, 1], np.ones(2)])
    np.testing.assert_allclose(got, want / np.linalg.norm(want, axis=1, keepdims=True), atol=1e-6)


def test_best_quadric_takes_the_face_the_points_lie_on():
    # two centres at an edge: the plane z = 0 and the plane x = 0; points of z = 0 pick the first
    frames = np.array([[[0.0, 0, 1], [1, 0, 0], [0, 1, 0]], [[1.0, 0, 0], [0, 1, 0], [0, 0, 1]]])
    coef = np.zeros((2, 6))
    xy = np.random.default_rng(6).uniform(0.01, 0.05, size=(64, 2))
    p = np.column_stack([xy, np.zeros(64)])
    best = normals._best_quadric(
        p, np.arange(64)[None], np.array([[1, 0]]), np.zeros((2, 3)), frames, coef, np.zeros(2)
    )
    assert list(best) == [0]


def test_clean_clouds_do_not_take_the_sharp_edge_step(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("the clean path called _sharp_normals")

    monkeypatch.setattr(normals, "_sharp_normals", refuse)
    clean, ref, _ = _noisy_cube(20_000, scale=0.0)
    assert (_angles(normals.estimate_normals(clean), ref) < 90).mean() > 0.999
    with pytest.raises(AssertionError, match="clean path"):
        normals.estimate_normals(_noisy_cube(20_000)[0])


def _noisy_fold(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A right-angle fold (x < 0: normal +z; x > 0: normal +x) of 2,000 points on a line with
    normals 10 degrees noisy, each point's 32 nearest on the line, and the clean normals."""
    x = np.sort(rng.uniform(-1.0, 1.0, 2000))
    clean = np.where((x < 0)[:, None], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0])
    noisy = clean + rng.normal(scale=np.radians(10.0) / np.sqrt(2.0), size=clean.shape)
    noisy /= np.linalg.norm(noisy, axis=1, keepdims=True)
    _, idx = cKDTree(x[:, None]).query(x[:, None], k=32)
    return noisy, idx, clean


def test_bilateral_normals_denoise_without_mixing_the_faces():
    noisy, idx, clean = _noisy_fold(np.random.default_rng(7))
    before = _angles(noisy, clean)
    after = _angles(normals.bilateral_normals(noisy, idx), clean)
    assert after.mean() < 0.5 * before.mean()
    near = np.argsort(np.abs(np.arange(2000) - 999.5))[:40]  # the 20 points either side of x = 0
    assert after[near].max() < 5.0  # measured 1.5 degrees
    # an angle weight that lets the other face in (one-off: 25 degrees) mixes them there
    mixed = _angles(normals.bilateral_normals(noisy, idx, angle=90.0), clean)
    assert mixed[near].max() > 15.0


def test_bilateral_normals_keep_each_sign():
    rng = np.random.default_rng(8)
    noisy, idx, clean = _noisy_fold(rng)
    signs = rng.choice([-1.0, 1.0], size=len(noisy))  # both sides of a thin wall, say
    out = normals.bilateral_normals(noisy * signs[:, None], idx)
    np.testing.assert_array_equal(np.sign(np.einsum("ij,ij->i", out, clean)), signs)
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0)
    same = normals.bilateral_normals(noisy, idx)
    np.testing.assert_allclose(out, same * signs[:, None], atol=1e-12)
    np.testing.assert_array_equal(normals.bilateral_normals(noisy, idx, rounds=0), noisy)


def test_bilateral_normals_do_not_depend_on_the_order_of_the_points():
    noisy, idx, _ = _noisy_fold(np.random.default_rng(9))
    order = np.random.default_rng(10).permutation(len(noisy))
    np.testing.assert_array_equal(
        normals.bilateral_normals(noisy, idx, order=order), normals.bilateral_normals(noisy, idx)
    )


def _tied_cloud() -> tuple[np.ndarray, cKDTree]:
    """Noisy sphere points, a quarter of them twice (ties in the distances), and their tree."""
    rng = np.random.default_rng(11)
    p = rng.normal(size=(3000, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    p = np.concatenate([p, p[:750]]) + 0.0
    return p, cKDTree(p)


def test_queries_in_tree_order_give_the_same_answers():
    p, tree = _tied_cloud()
    rows = np.random.default_rng(12).choice(len(p), 1000, replace=False)
    order = normals._tree_order(tree, rows)
    np.testing.assert_array_equal(np.sort(order), np.arange(len(rows)))
    dist, idx = normals._query(tree, p[rows], 24, order)
    want_dist, want_idx = tree.query(p[rows], k=24)
    np.testing.assert_array_equal(idx, want_idx)
    np.testing.assert_array_equal(dist, want_dist)


def test_nearest_reuses_a_wider_query_only_where_it_is_exact():
    p, tree = _tied_cloud()
    rows = np.arange(0, len(p), 2)  # every other point, duplicates among them
    r_dist, r_near = tree.query(p[rows], k=40)
    dist, near = normals._nearest(tree, 16, rows, r_dist, r_near)
    want_dist, want_near = tree.query(p, k=16)
    assert not np.array_equal(r_near[:, :16], want_near[rows])  # ties: the prefix differs
    np.testing.assert_array_equal(near, want_near)
    np.testing.assert_array_equal(dist, want_dist)


def _frame_coordinates(p, c, frames):
    """Heights and tangent coordinates ``(..., 3)`` of ``p`` in ``frames`` at ``c``."""
    return np.einsum("...j,...ij->...i", p - c, frames)


def _quadric_heights(coef, xyz):
    """Height residuals ``z - q(x, y)`` of frame coordinates ``xyz (..., 3)`` (normal first)."""
    h, x, y = xyz[..., 0], xyz[..., 1], xyz[..., 2]
    a = coef[..., None, :]
    return (
        h
        - (a[..., 0] * x * x + a[..., 1] * x * y + a[..., 2] * y * y)
        - (a[..., 3] * x + a[..., 4] * y + a[..., 5])
    )


def test_the_fits_and_the_best_quadric_agree_with_plain_numpy():
    # session 12 made both kernels cheaper (mirrored normal matrix; a candidate abandoned once
    # its partial score loses); one-off checks gave the previous kernels' results bit for bit
    # on three noisy 150k clouds (docs/BENCHMARKS.md, "The product path at 150k points")
    noisy = _noisy_cube(6_000)[0]
    tree = cKDTree(noisy)
    rows = np.sort(np.random.default_rng(7).choice(len(noisy), 400, replace=False))
    c = noisy[rows]
    _, idx = tree.query(c, k=96)
    frames = np.linalg.eigh(normals._covariances(noisy, idx))[1].transpose(0, 2, 1)
    frames = np.ascontiguousarray(frames)
    coef, kurtosis, variance = normals._quadric_fits(noisy, c, frames, idx)
    xyz = _frame_coordinates(noisy[idx], c[:, None], frames[:, None])
    x, y = xyz[..., 1], xyz[..., 2]
    A = np.stack([x * x, x * y, y * y, x, y, np.ones_like(x)], axis=-1)
    AtA = A.transpose(0, 2, 1) @ A
    ridge = 1e-12 * np.einsum("mii->mi", AtA).max(1)  # the kernel's ridge
    AtA += ridge[:, None, None] * np.eye(6)
    want = np.linalg.solve(AtA, A.transpose(0, 2, 1) @ xyz[..., :1])[..., 0]
    np.testing.assert_allclose(coef, want, rtol=1e-6, atol=1e-9)
    r = _quadric_heights(coef, xyz)
    m2 = (r * r).mean(1)
    np.testing.assert_allclose(variance, m2, rtol=1e-9)
    np.testing.assert_allclose(kurtosis, (r**4).mean(1) / m2**2, rtol=1e-9)
    _, pts = tree.query(noisy[:1500], k=64)
    _, cand = cKDTree(c).query(noisy[:1500], k=16)
    best = normals._best_quadric(noisy, pts, cand, c, frames, coef, variance)
    xyz = _frame_coordinates(noisy[pts][:, None], c[cand][:, :, None], frames[cand][:, :, None])
    h = _quadric_heights(coef[cand], xyz)
    score = (h * h).mean(-1) + variance[cand]
    assert np.array_equal(best, cand[np.arange(len(cand)), np.argmin(score, axis=1)])
    assert (best != cand[:, 0]).mean() > 0.2  # the nearest centre is often not the best


def test_one_query_gives_the_blend_centres_and_the_candidates():
    # session 12: the 4 nearest centres come from the 16-nearest query where the distances
    # leave no doubt, and from their own query where centres are equally far (duplicates)
    rng = np.random.default_rng(8)
    c = rng.uniform(-0.5, 0.5, (300, 3))
    c[150:170] = c[130:150]  # duplicate centres: equal distances from every point
    p = rng.uniform(-0.5, 0.5, (2_000, 3))
    p[:50] = c[130:180:1][:50]  # some points on the centres themselves
    tree = cKDTree(c)
    order = np.argsort(p[:, 0])
    near, cand = normals._nearest_centres(tree, p, 4, order)
    assert np.array_equal(near, tree.query(p, k=4)[1])
    assert np.array_equal(cand, tree.query(p, k=normals.SHARP_CANDIDATES)[1])
    d = tree.query(p, k=5)[0]
    assert (np.diff(d, axis=1) == 0).any(axis=1).sum() >= 20  # the re-query path is taken
