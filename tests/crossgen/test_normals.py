"""Tests of crossgen.normals: PCA normals and their consistent outward orientation."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.spatial import cKDTree

from crossgen import io, normals, sample

# Closed meshes from every category of the shared set (3dprint, cad, organic, primitive, object).
CLOSED = [
    "3dprint/final_thesis__partitioning__gear_spur1.stl",
    "3dprint/final_thesis__partitioning__vase.stl",
    "cad/libigl-tutorial-data__fandisk.off",
    "cad/meshes__hammer.obj",
    "cad/libigl-tutorial-data__screwdriver.off",
    "organic/pmp-data__bunny.off",
    "organic/libigl-tests-data__fertility.off",
    "organic/common-3d-test-models__horse.ply",
    "organic/meshes__armadillo.obj",
    "primitive/NeurCross__doubletorus.ply",
    "primitive/libigl-tests-data__3holes.off",
    "object/libigl-tutorial-data__bumpy-cube.obj",
    "object/libigl-tests-data__decimated-knight.obj",
]


def signed_volume(V: np.ndarray, F: np.ndarray) -> float:
    return float(np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum() / 6)


def outward_samples(path) -> tuple[np.ndarray, np.ndarray]:
    """20k area-uniform samples of a closed mesh file and their outward normals."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        shape = io.load(path)
    V, F = shape.vertices, shape.faces
    points, true_normals, _ = sample.sample_surface(V, F, 20_000, seed=0)
    # the reference is the outward normal: some files (horse.ply) are wound inward
    return points, true_normals * np.sign(signed_volume(V, F))


@pytest.mark.parametrize("name", CLOSED)
def test_estimated_normals_agree_in_sign_with_the_outward_mesh_normals(name, meshes_dir):
    points, true_normals = outward_samples(meshes_dir / name)
    est = normals.estimate_normals(points)
    assert est.shape == (20_000, 3)
    np.testing.assert_allclose(np.linalg.norm(est, axis=1), 1.0, atol=1e-9)
    agree = float(np.mean(np.einsum("ij,ij->i", est, true_normals) > 0))
    assert agree >= 0.95, f"{name}: {agree:.3f} of normals agree in sign"


# Paper-thin walls (thinner than a few sample spacings): Hoppe's spanning tree alone gave
# 0.53 and 0.35 here; the thin-sheet estimate gives 0.956 and 0.953 (docs/BENCHMARKS.md).
THIN = ["cad/ForgeScan__abc9.stl", "cad/meshes__sword-quad-dominant.obj"]


@pytest.mark.parametrize("name", THIN)
def test_thin_walled_meshes_are_oriented_outward(name, meshes_dir):
    points, true_normals = outward_samples(meshes_dir / name)
    agree = float(
        np.mean(np.einsum("ij,ij->i", normals.estimate_normals(points), true_normals) > 0)
    )
    assert agree >= 0.95, f"{name}: {agree:.3f} of normals agree in sign"


def _closed_box(a: float, b: float, c: float) -> tuple[np.ndarray, np.ndarray]:
    """A box ``[0, a] x [0, b] x [0, c]`` as 12 outward-wound triangles."""
    V = np.array([[x, y, z] for x in (0, a) for y in (0, b) for z in (0, c)], dtype=float)
    F = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1]])
    F = np.concatenate([F, [[2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]])
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    inward = np.einsum("ij,ij->i", n, V[F].mean(axis=1) - V.mean(axis=0)) < 0
    F[inward] = F[inward][:, ::-1]
    return V, F


def test_a_plate_about_one_sample_spacing_thick_is_oriented_outward():
    # 20k samples on a 1 x 0.7 x 0.01 plate: spacing ~0.009, so every neighbourhood holds both
    # faces of the plate (the spanning tree alone: 0.50, a coin flip per side)
    V, F = _closed_box(1.0, 0.7, 0.01)
    points, true_normals, _ = sample.sample_surface(V, F, 20_000, seed=0)
    est = normals.estimate_normals(points)
    assert float(np.mean(np.einsum("ij,ij->i", est, true_normals) > 0)) >= 0.95


def test_a_large_thin_plate_passes_the_patch_probe():
    # 40k points (above PROBE_POINTS): the thin-sheet estimate first wins on a patch, then
    # runs on the whole cloud (the spanning tree alone: 0.50)
    assert normals.PROBE_POINTS < 40_000
    V, F = _closed_box(1.0, 0.7, 0.006)
    points, true_normals, _ = sample.sample_surface(V, F, 40_000, seed=0)
    est = normals.estimate_normals(points)
    assert float(np.mean(np.einsum("ij,ij->i", est, true_normals) > 0)) >= 0.95


def test_inconsistent_share_finds_flipped_normals():
    rng = np.random.default_rng(3)
    p = rng.normal(size=(4000, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    _, idx = cKDTree(p).query(p, k=16)
    assert normals.inconsistent_share(p, p.copy(), idx) == 0.0  # exact outward normals
    flipped = p.copy()
    flipped[rng.random(len(p)) < 0.1] *= -1.0
    share = normals.inconsistent_share(p, flipped, idx)
    assert share >= 0.1  # every flipped point contradicts its neighbours (and they it)
    assert normals.inconsistent_share(p, -p, idx) == 0.0  # inward but consistent


def test_sphere_normals_point_exactly_outward():
    rng = np.random.default_rng(1)
    p = rng.normal(size=(5000, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    est = normals.estimate_normals(p * 3.0 + [1.0, -2.0, 0.5])
    assert np.einsum("ij,ij->i", est, p).min() > 0.98


def test_an_open_plane_gets_one_consistent_orientation():
    rng = np.random.default_rng(2)
    p = np.column_stack([rng.random((3000, 2)), 1e-4 * rng.normal(size=3000)])
    est = normals.estimate_normals(p, k=12)
    assert np.abs(est[:, 2]).min() > 0.95
    assert abs(np.sign(est[:, 2]).sum()) == 3000  # all the same side


def test_separate_components_are_each_oriented_outward():
    rng = np.random.default_rng(4)
    p = rng.normal(size=(6000, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    centres = np.repeat([[0.0, 0.0, 0.0], [5.0, 0.0, 0.0]], 3000, axis=0)
    est = normals.estimate_normals(p + centres)
    assert np.einsum("ij,ij->i", est, p).min() > 0.95


def test_pca_normals_are_perpendicular_to_a_tilted_plane():
    rng = np.random.default_rng(5)
    uv = rng.random((400, 2))
    a, b = np.array([1.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0])
    p = uv[:, :1] * a + uv[:, 1:] * b
    idx = np.argsort(((p[:, None] - p[None]) ** 2).sum(-1), axis=1)[:, :10]
    n = normals.pca_normals(p, idx)
    expected = np.cross(a, b) / np.linalg.norm(np.cross(a, b))
    np.testing.assert_allclose(np.abs(n @ expected), 1.0, atol=1e-9)


@pytest.mark.parametrize(
    ("points", "k", "match"),
    [
        (np.zeros((10, 2)), 16, r"\(n, 3\)"),
        (np.zeros((2, 3)), 16, "at least 3 points"),
        (np.full((10, 3), np.nan), 16, "NaN"),
        (np.random.default_rng(0).random((10, 3)), 2, "k must be"),
    ],
)
def test_bad_input_is_rejected(points, k, match):
    with pytest.raises(ValueError, match=match):
        normals.estimate_normals(points, k=k)


def test_noisy_clouds_get_a_wider_pca_neighbourhood(meshes_dir):
    """1 % noise in the unit cube: k = 16 is filled by noise; the adaptive size is not."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        shape = io.load(meshes_dir / "organic/pmp-data__bunny.off")
    V = shape.vertices - shape.vertices.min(0)
    V = V / V.max() - 0.5
    points, ref, _ = sample.sample_surface(V, shape.faces, 30_000, seed=0)
    ref *= np.sign(signed_volume(V, shape.faces))
    noisy = points + np.random.default_rng(0).normal(scale=0.01, size=points.shape)
    assert normals.pca_size(points, cKDTree(points), 16) == 16  # clean: unchanged
    assert normals.pca_size(noisy, cKDTree(noisy), 16) > 16
    near = np.cos(np.radians(25))
    fixed = np.einsum("ij,ij->i", normals.estimate_normals(noisy, adaptive=False), ref)
    grown = np.einsum("ij,ij->i", normals.estimate_normals(noisy), ref)
    assert np.mean(grown > 0) >= 0.95
    assert np.mean(grown > near) >= 0.8 > np.mean(fixed > near)


def _noisy(points: np.ndarray, seed: int = 0, scale: float = 0.01) -> np.ndarray:
    """``points (n, 3)`` plus Gaussian noise of std ``scale`` (1 % of a unit box)."""
    return points + np.random.default_rng(seed).normal(scale=scale, size=points.shape)


def _sign_agreement(est: np.ndarray, ref: np.ndarray) -> float:
    return float(np.mean(np.einsum("ij,ij->i", est, ref) > 0))


def test_a_noisy_thin_plate_gets_both_sides_right():
    # 0.9 x 0.6 x 0.04 plate, 1 % noise: every wide PCA neighbourhood holds both faces, so
    # one sign per neighbourhood gets half the points wrong (the code before the two-sheet
    # side rule: 0.51). The best any rule can do from the noisy points is about 0.977 (a
    # point lands beyond the plate's middle with probability Phi(-0.02 / 0.01) = 0.023).
    V, F = _closed_box(0.9, 0.6, 0.04)
    points, ref, _ = sample.sample_surface(V - V.mean(axis=0), F, 30_000, seed=0)
    noisy = _noisy(points)
    assert normals.pca_size(noisy, cKDTree(noisy), 16) > 16  # the noisy code path
    assert _sign_agreement(normals.estimate_normals(noisy), ref) >= 0.88


def test_two_noisy_spheres_close_together_are_each_oriented_outward():
    # radius 0.2, 0.03 apart, 1 % noise: the wide neighbourhoods at the gap span both
    # spheres; before the inside/outside grid the sign solve flipped one sphere (0.50)
    rng = np.random.default_rng(6)
    u = rng.normal(size=(30_000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    centres = np.repeat([[-0.215, 0.0, 0.0], [0.215, 0.0, 0.0]], 15_000, axis=0)
    est = normals.estimate_normals(_noisy(0.2 * u + centres))
    assert _sign_agreement(est, u) >= 0.98


def test_a_noisy_open_cap_keeps_one_orientation():
    # a single noisy sheet: outside on both sides, so the grid is unsure and no
    # neighbourhood may be taken for two sheets (a few false ones cost 0.8 % here)
    rng = np.random.default_rng(7)
    u = rng.normal(size=(40_000, 3))
    u = u[u[:, 2] > -0.3][:30_000]
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    est = normals.estimate_normals(_noisy(0.4 * u))
    assert _sign_agreement(est, u) >= 0.97


def test_solid_signs_find_the_outside_of_a_noisy_sphere_and_nothing_in_a_sheet():
    rng = np.random.default_rng(8)
    u = rng.normal(size=(20_000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    p = _noisy(0.4 * u)
    radius = float(np.median(cKDTree(p).query(p, k=16)[0][:, -1]))  # as estimate_normals
    grid = normals.solid_grid(p, radius)
    assert grid is not None
    flipped = np.where(rng.random(len(u)) < 0.5, -1.0, 1.0)[:, None] * u
    signs, sure = normals.solid_signs(grid, p, flipped, radius, 0.15)
    assert sure.mean() >= 0.99
    assert np.all(np.einsum("ij,ij->i", signs[:, None] * flipped, u)[sure] > 0)
    sheet = np.column_stack([rng.random((20_000, 2)), np.zeros(20_000)])
    assert normals.solid_grid(_noisy(sheet), radius) is None  # encloses nothing


def test_two_sheet_kurtosis_tells_one_noisy_sheet_from_two():
    rng = np.random.default_rng(9)
    xy = rng.uniform(-0.05, 0.05, size=(2, 256, 2))
    z = np.stack([rng.normal(scale=0.01, size=256), np.sign(rng.random(256) - 0.5) * 0.02])
    z[1] += rng.normal(scale=0.01, size=256)
    p = np.concatenate([np.column_stack([xy[0], z[0]]), np.column_stack([xy[1], z[1]])])
    idx = np.arange(512).reshape(2, 256)
    frames = np.repeat(np.array([[[0.0, 0, 1], [1, 0, 0], [0, 1, 0]]]), 2, axis=0)
    _, kurtosis, _ = normals._quadric_fits(p, p[[0, 256]] * [1, 1, 0], frames, idx)
    assert kurtosis[0] > 2.6 and kurtosis[1] < 2.2  # one sheet ~3; two 4 noise std apart ~1.9
    assert list(normals.two_sheet_centres(kurtosis, np.array([[0], [1]]))) == [False, True]


def _open_shell(n: int, t: float, seed: int, r: float = 0.3, cut: float = 0.1):
    """``n`` points ``(n, 3)`` and outward normals ``(n, 3)`` of a spherical shell of radii
    ``r -+ t``, open above ``z = cut`` (its rim there a flat annulus), area-uniform."""
    rng = np.random.default_rng(seed)
    ro, ri = r + t, r - t
    area = [2 * np.pi * ro * (ro + cut), 2 * np.pi * ri * (ri + cut), np.pi * (ro**2 - ri**2)]
    counts = rng.multinomial(n, np.array(area) / sum(area))
    parts = []
    for radius, m, side in ((ro, counts[0], 1.0), (ri, counts[1], -1.0)):
        z, phi = rng.uniform(-radius, cut, m), rng.uniform(0, 2 * np.pi, m)
        s = np.sqrt(radius**2 - z**2)
        u = np.column_stack([s * np.cos(phi), s * np.sin(phi), z]) / radius
        parts.append((radius * u, side * u))
    rho = np.sqrt(rng.uniform(ri**2 - cut**2, ro**2 - cut**2, counts[2]))
    phi = rng.uniform(0, 2 * np.pi, counts[2])
    rim = np.column_stack([rho * np.cos(phi), rho * np.sin(phi), np.full(counts[2], cut)])
    parts.append((rim, np.tile([0.0, 0.0, 1.0], (counts[2], 1))))
    return np.concatenate([a for a, _ in parts]), np.concatenate([b for _, b in parts])


def test_a_noisy_open_shell_keeps_the_centres_signs_over_the_spanning_tree():
    # walls 0.05 thick, 1 % noise: the spanning tree flips whole branches. Judged by the
    # inconsistent share among neighbouring points (0.75-0.89 under this noise either way)
    # it won by more than 0.01 and gave 0.598; judged among the centres (chords longer
    # than the noise) the centres' signs are kept: 0.870 (session 10)
    points, ref = _open_shell(30_000, 0.025, seed=2)
    est = normals.estimate_normals(_noisy(points, seed=102))
    assert _sign_agreement(est, ref) >= 0.85


def _centre_balls(p, tree, size, share=16):
    """Random centres (one in ``share`` points), their ``size`` nearest and each point's nearest."""
    rows = np.sort(np.random.default_rng(3).choice(len(p), len(p) // share, replace=False))
    ball_dist, balls = tree.query(p[rows], k=size)
    return p[rows], balls, ball_dist, cKDTree(p[rows]).query(p)[1]


@pytest.mark.parametrize("size", [256, 32])
def test_nearest_points_are_the_trees_query_bit_for_bit(size):
    # a noisy sphere with duplicated points: equal distances go to the tree's query
    rng = np.random.default_rng(0)
    d = rng.normal(size=(6_000, 3))
    p = 0.4 * d / np.linalg.norm(d, axis=1, keepdims=True) + rng.normal(scale=0.01, size=d.shape)
    p = np.concatenate([p, p[:300]])
    tree = cKDTree(p)
    centres, balls, ball_dist, slot = _centre_balls(p, tree, size)
    dist, near = normals._nearest_points(p, tree, 32, centres, balls, ball_dist, slot)
    want_dist, want_near = tree.query(p, k=32)
    np.testing.assert_array_equal(near, want_near)
    np.testing.assert_array_equal(dist, want_dist)
    ok = normals._nearest_in_balls(p, tree.indices, centres, balls, ball_dist, slot, 32)[2]
    assert not ok[:300].any() and not ok[-300:].any()  # the duplicates' rows: ties
    if size > 32:  # some rows come from the balls (else all from the tree's query)
        assert ok.mean() > 0.1
    else:
        assert not ok.any()


def test_the_spanning_tree_of_the_deduplicated_edges_is_the_full_graphs():
    from scipy.sparse.csgraph import minimum_spanning_tree

    rng = np.random.default_rng(1)
    p = rng.normal(size=(3_000, 3))
    p = np.concatenate([p, p[:50]])  # duplicates: rows that do not start with the point itself
    tree = cKDTree(p)
    _, idx = tree.query(p, k=12)
    nrm = normals.pca_normals(p, idx)
    rows, cols = normals._edges(idx)
    t_rows, t_cols = normals._tree_edges(idx)
    assert len(t_rows) < 0.8 * len(rows)  # reciprocal kNN edges are listed once
    for cost in (normals._edge_costs, lambda *a: 1.0 - np.abs(normals._reflection(*a)) + 1e-6):
        full = minimum_spanning_tree(normals._csr(rows, cols, cost(p, nrm, rows, cols), len(p)))
        half = minimum_spanning_tree(
            normals._csr(t_rows, t_cols, cost(p, nrm, t_rows, t_cols), len(p))
        )
        for a in ("indptr", "indices", "data"):
            np.testing.assert_array_equal(getattr(full, a), getattr(half, a))
