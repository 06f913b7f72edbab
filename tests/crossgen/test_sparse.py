"""Tests of crossgen.sparse: fast tables against their dictionary-loop references."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from crossgen import sparse

SIZES = (1, 7, 300)
RESOLUTIONS = (1, 4, 16, 64)


def _cloud(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Points on a sphere of radius 0.4 plus a few in the corners, with their normals."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    pts = 0.4 * d
    pts[: max(1, n // 10)] = rng.uniform(-0.5, 0.5, size=(max(1, n // 10), 3))
    return pts, d


@pytest.mark.parametrize(("n", "res"), list(itertools.product(SIZES, RESOLUTIONS)))
def test_voxelize_matches_naive(n: int, res: int) -> None:
    pts, nrm = _cloud(n, seed=n * 100 + res)
    coords, feats, pv = sparse.voxelize(pts, nrm, res)
    c2, f2, pv2 = sparse._voxelize_naive(pts, nrm, res)
    np.testing.assert_array_equal(coords, c2)
    np.testing.assert_allclose(feats, f2, atol=1e-6)
    np.testing.assert_array_equal(pv, pv2)
    assert coords.dtype == np.int32 and feats.dtype == np.float32 and pv.dtype == np.int64
    # each point lies in its voxel: the offset feature of a single-point voxel is within half a cell
    assert np.abs(feats[:, 3:]).max() <= 0.5 + 1e-6


@pytest.mark.parametrize("res", RESOLUTIONS)
def test_voxelize_moments_match_naive(res: int) -> None:
    pts, nrm = _cloud(500, seed=res)
    coords, feats, _ = sparse.voxelize(pts, nrm, res, moments=True)
    _, f2, _ = sparse._voxelize_naive(pts, nrm, res, moments=True)
    assert feats.shape == (len(coords), 12)
    np.testing.assert_allclose(feats, f2, atol=1e-6)
    # the first six features do not depend on the moments option
    np.testing.assert_allclose(feats[:, :6], sparse.voxelize(pts, nrm, res)[1], atol=1e-7)
    # the trace of the mean n n^T is 1 for unit normals
    np.testing.assert_allclose(feats[:, 6:9].sum(1), 1.0, atol=1e-5)


def test_voxelize_sorted_and_deterministic() -> None:
    pts, nrm = _cloud(2000, seed=3)
    a = sparse.voxelize(pts, nrm, 32)
    perm = np.random.default_rng(0).permutation(len(pts))
    b = sparse.voxelize(pts[perm], nrm[perm], 32)
    k = sparse.keys(a[0])
    assert np.all(np.diff(k) > 0)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_allclose(a[1], b[1], atol=1e-6)
    np.testing.assert_array_equal(a[2][perm], b[2])


@pytest.mark.parametrize(("n", "res"), list(itertools.product(SIZES, RESOLUTIONS)))
def test_neighbor_table_matches_naive(n: int, res: int) -> None:
    pts, nrm = _cloud(n, seed=n + res)
    coords, _, _ = sparse.voxelize(pts, nrm, res)
    # shuffle: the table must not rely on sorted input
    coords = coords[np.random.default_rng(1).permutation(len(coords))]
    t = sparse.neighbor_table(coords, res)
    np.testing.assert_array_equal(t, sparse._neighbor_table_naive(coords, res))
    # the centre column is the voxel itself
    np.testing.assert_array_equal(t[:, 13], np.arange(len(coords)))


def test_neighbor_table_is_symmetric() -> None:
    pts, nrm = _cloud(3000, seed=5)
    coords, _, _ = sparse.voxelize(pts, nrm, 32)
    t = sparse.neighbor_table(coords, 32)
    m = len(coords)
    for j in range(27):
        rows = np.nonzero(t[:, j] < m)[0]
        # if b is the j-th neighbour of a, a is the (26-j)-th neighbour of b
        np.testing.assert_array_equal(t[t[rows, j], 26 - j], rows)


def test_neighbor_table_grid_edges_do_not_wrap() -> None:
    coords = np.array([[0, 0, 0], [0, 0, 3], [3, 3, 3], [0, 1, 0]])
    t = sparse.neighbor_table(coords, 4)
    np.testing.assert_array_equal(t, sparse._neighbor_table_naive(coords, 4))
    assert (t[0] < 4).sum() == 2  # itself and (0, 1, 0)


@pytest.mark.parametrize(("n", "res"), list(itertools.product(SIZES, RESOLUTIONS[1:])))
def test_downsample_table_matches_naive(n: int, res: int) -> None:
    pts, nrm = _cloud(n, seed=2 * n + res)
    coords, _, _ = sparse.voxelize(pts, nrm, res)
    coords = coords[::-1].copy()
    parents, child = sparse.downsample_table(coords)
    p2, c2 = sparse._downsample_table_naive(coords)
    np.testing.assert_array_equal(parents, p2)
    np.testing.assert_array_equal(child, c2)
    # every child appears exactly once
    present = np.sort(child[child < len(coords)])
    np.testing.assert_array_equal(present, np.arange(len(coords)))


def test_upsample_coords_order_and_round_trip() -> None:
    parents = np.array([[0, 0, 0], [3, 1, 2]], dtype=np.int32)
    child = sparse.upsample_coords(parents)
    assert child.shape == (16, 3)
    np.testing.assert_array_equal(child[8 + 5], 2 * parents[1] + sparse.CHILD_OFFSETS[5])
    # the downsample of all children returns the parents, each child in its slot
    p2, table = sparse.downsample_table(child)
    np.testing.assert_array_equal(p2, parents)
    np.testing.assert_array_equal(table, np.arange(16).reshape(2, 8))


@pytest.mark.parametrize(("n", "res"), list(itertools.product(SIZES, RESOLUTIONS)))
def test_trilinear_table_matches_naive(n: int, res: int) -> None:
    pts, nrm = _cloud(n, seed=3 * n + res)
    coords, _, _ = sparse.voxelize(pts, nrm, res)
    rng = np.random.default_rng(n)
    query = np.concatenate([pts + rng.normal(scale=0.5 / res, size=pts.shape), [[0.6, 0, 0]]])
    idx, w, missing = sparse.trilinear_table(query, coords, res, return_missing=True)
    i2, w2 = sparse._trilinear_table_naive(query, coords, res)
    np.testing.assert_array_equal(idx, i2)
    np.testing.assert_allclose(w, w2, atol=1e-6)
    sums = w.sum(axis=1)
    np.testing.assert_allclose(sums[~missing], 1.0, atol=1e-5)
    assert np.all(sums[missing] == 0)
    assert np.all(w[idx == len(coords)] == 0)


def test_trilinear_reproduces_linear_function() -> None:
    # on a full grid, trilinear interpolation of a linear function of the centres is exact
    res = 8
    coords = np.array(list(itertools.product(range(res), repeat=3)), dtype=np.int32)
    centers = sparse.voxel_centers(coords, res)
    f = centers @ np.array([1.0, -2.0, 0.5]) + 0.25
    q = np.random.default_rng(0).uniform(-0.5 + 0.5 / res, 0.5 - 0.5 / res, size=(500, 3))
    idx, w = sparse.trilinear_table(q, coords, res)
    got = (sparse.pad(f[:, None])[idx][..., 0] * w).sum(axis=1)
    np.testing.assert_allclose(got, q @ np.array([1.0, -2.0, 0.5]) + 0.25, atol=1e-5)


def test_gather_matmul_conv_equals_dictionary_conv() -> None:
    # the 3x3x3 convolution of the contract against a per-voxel dictionary loop
    rng = np.random.default_rng(2)
    pts, nrm = _cloud(500, seed=9)
    coords, feats, _ = sparse.voxelize(pts, nrm, 16)
    W = rng.normal(size=(27 * 6, 4))
    t = sparse.neighbor_table(coords, 16)
    fast = sparse.pad(feats.astype(np.float64))[t].reshape(len(coords), -1) @ W
    row = {tuple(c): i for i, c in enumerate(coords.tolist())}
    for i, c in enumerate(coords.tolist()):
        acc = np.zeros(4)
        for j, o in enumerate(sparse.NEIGHBOR_OFFSETS.tolist()):
            r = row.get(tuple(a + b for a, b in zip(c, o, strict=True)))
            if r is not None:
                acc += feats[r].astype(np.float64) @ W[6 * j : 6 * j + 6]
        np.testing.assert_allclose(fast[i], acc, atol=1e-9)


def test_encoder_pyramid_levels() -> None:
    pts, nrm = _cloud(5000, seed=4)
    coords, _, _ = sparse.voxelize(pts, nrm, 64)
    cs, nbr, down = sparse.encoder_pyramid(coords, 64, 2)
    assert [len(c) for c in cs] == [len(t) for t in nbr]
    assert len(down) == 2 and down[1].shape == (len(cs[2]), 8)
    assert cs[2].max() < 16


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: sparse.voxelize(np.zeros((3, 2)), np.zeros((3, 2)), 8), "points must be"),
        (lambda: sparse.voxelize(np.full((3, 3), np.nan), np.zeros((3, 3)), 8), "NaN"),
        (lambda: sparse.voxelize(np.zeros((3, 3)), np.zeros((2, 3)), 8), "must match"),
        (lambda: sparse.voxelize(np.zeros((0, 3)), np.zeros((0, 3)), 8), "empty"),
        (lambda: sparse.neighbor_table(np.array([[0, 0, 9]]), 8), r"\[0, 8\)"),
        (lambda: sparse.neighbor_table(np.zeros((2, 3)), 8), "integers"),
        (lambda: sparse.voxelize(np.zeros((3, 3)), np.zeros((3, 3)), 0), "res must"),
        (lambda: sparse.encoder_pyramid(np.zeros((1, 3), int), 12, 3), "divisible"),
    ],
)
def test_bad_inputs_raise(call, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        call()
