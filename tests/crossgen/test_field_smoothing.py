"""crossgen.field_smoothing: nearest-neighbour averaging of a cross field on points."""

from __future__ import annotations

import numpy as np
import pytest

from crossgen import metrics
from crossgen.field_smoothing import smooth_cross_field
from crossgen.runtime import tangent_unit


def _cylinder(n: int, seed: int):
    """Points on a cylinder about z, normals, and its principal directions (z, around)."""
    rng = np.random.default_rng(seed)
    t, z = rng.uniform(0, 2 * np.pi, n), rng.uniform(-1, 1, n)
    p = np.stack([np.cos(t), np.sin(t), z], 1) * [0.3, 0.3, 1.0]
    nrm = np.stack([np.cos(t), np.sin(t), 0 * t], 1)
    d1 = np.tile([0.0, 0.0, 1.0], (n, 1))
    return rng, p, nrm, d1, np.cross(nrm, d1)


def _turned(rng, nrm, d1, d2, spread):
    a = rng.normal(scale=spread, size=len(nrm))[:, None]
    return np.cos(a) * d1 + np.sin(a) * d2


def test_smoothing_removes_point_to_point_noise() -> None:
    rng, p, nrm, d1, d2 = _cylinder(6000, 0)
    u = _turned(rng, nrm, d1, d2, 0.4)
    before = metrics.angular_error(u, d1, d2).mean()
    after = metrics.angular_error(smooth_cross_field(p, nrm, u, length=0.1), d1, d2).mean()
    assert before > 0.2 and after < 0.3 * before
    out = smooth_cross_field(p, nrm, u)
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0, atol=1e-12)
    assert np.abs(np.einsum("ij,ij->i", out, nrm)).max() < 1e-12


def test_crosses_not_representatives_or_normal_signs_matter() -> None:
    rng, p, nrm, d1, d2 = _cylinder(3000, 1)
    u = _turned(rng, nrm, d1, d2, 0.4)
    ref = smooth_cross_field(p, nrm, u)
    # a random quarter or half turn of each representative and flipped normals
    turn = rng.integers(0, 4, len(u))
    v = np.cross(nrm, u)
    u2 = np.choose(turn[:, None], [u, v, -u, -v])
    sign = np.where(rng.random(len(u)) < 0.5, -1.0, 1.0)[:, None]
    out = smooth_cross_field(p, sign * nrm, u2)
    assert metrics.angular_error(out, ref, np.cross(nrm, ref)).max() < 1e-9


def test_weights_let_confident_points_win() -> None:
    rng, p, nrm, d1, d2 = _cylinder(4000, 2)
    good = rng.random(len(p)) < 0.3
    u = np.where(good[:, None], d1, _turned(rng, nrm, d1, d2, 2.0))  # 70 % random
    w = np.where(good, 1.0, 0.01)
    plain = metrics.angular_error(smooth_cross_field(p, nrm, u), d1, d2).mean()
    weighted = metrics.angular_error(smooth_cross_field(p, nrm, u, w), d1, d2).mean()
    assert weighted < 0.02 and weighted < 0.5 * plain


def test_zero_rounds_and_bad_input() -> None:
    rng, p, nrm, d1, d2 = _cylinder(100, 3)
    u = d1 + 0.5 * nrm  # projected and normalised
    np.testing.assert_allclose(smooth_cross_field(p, nrm, u, length=0), d1, atol=1e-12)
    with pytest.raises(ValueError, match="one length"):
        smooth_cross_field(p, nrm[:50], u)
    with pytest.raises(ValueError, match="length"):
        smooth_cross_field(p, nrm, u, length=np.nan)
    with pytest.raises(ValueError, match="weights"):
        smooth_cross_field(p, nrm, u, weights=-np.ones(len(p)))


def test_cell_smoothing_of_a_dense_cloud_matches_the_full_one() -> None:
    rng, p, nrm, d1, d2 = _cylinder(12000, 4)
    u = _turned(rng, nrm, d1, d2, 0.4)
    full = smooth_cross_field(p, nrm, u, length=0.15)
    sub = smooth_cross_field(p, nrm, u, length=0.15, max_points=3000)
    err = lambda a: metrics.angular_error(a, d1, d2).mean()  # noqa: E731
    assert err(u) > 0.2 and err(full) < 0.04 and err(sub) < 0.04  # at most 3,000 cells
    assert metrics.angular_error(sub, full, np.cross(nrm, full)).mean() < 0.04


def test_all_zero_weights_keep_the_nearest_direction() -> None:
    rng, p, nrm, d1, d2 = _cylinder(500, 5)
    out = smooth_cross_field(p, nrm, d1, weights=np.zeros(len(p)))
    assert metrics.angular_error(out, d1, d2).max() < 1e-9


def test_zero_normals_are_left_out() -> None:
    rng, p, nrm, d1, d2 = _cylinder(2000, 6)
    u = _turned(rng, nrm, d1, d2, 0.4)
    nrm0 = nrm.copy()
    nrm0[:10] = 0.0
    out = smooth_cross_field(p, nrm0, u)
    assert np.isfinite(out).all()
    np.testing.assert_allclose(out[:10], u[:10] / np.linalg.norm(u[:10], axis=1, keepdims=True))
    ref = smooth_cross_field(p[10:], nrm[10:], u[10:])
    assert metrics.angular_error(out[10:], ref, np.cross(nrm[10:], ref)).max() < 1e-9


def _sphere(n: int, noise: float, seed: int) -> np.ndarray:
    """``n`` points of a sphere of radius 0.3 with Gaussian noise of std ``noise``."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return 0.3 * d + rng.normal(scale=noise, size=(n, 3))


def test_noise_level_tells_clean_from_noisy_whatever_the_density() -> None:
    from crossgen.field_smoothing import NOISE_KNEE, noise_level

    for n in (10_000, 30_000, 120_000):
        clean = noise_level(_sphere(n, 0.0, 0))
        assert clean < 0.5 * NOISE_KNEE, (n, clean)
        levels = [noise_level(_sphere(n, s, 1)) for s in (0.0025, 0.005, 0.01, 0.02)]
        assert np.all(np.diff(levels) > 0), (n, levels)
        # about the noise while it is small against the neighbourhood (docstring)
        assert 0.5 * 0.005 < levels[1] < 1.1 * 0.005, (n, levels)
    with pytest.raises(ValueError):
        noise_level(np.zeros((5, 2)))
    assert noise_level(np.zeros((3, 3))) == 0.0


def test_smoothing_length_is_the_clean_width_until_noise_then_grows() -> None:
    from crossgen.field_smoothing import MAX_LENGTH, NOISE_KNEE, smoothing_length
    from crossgen.runtime import SMOOTHING_LENGTH

    assert smoothing_length(0.0) == smoothing_length(NOISE_KNEE) == SMOOTHING_LENGTH
    grid = np.linspace(0.0, 0.05, 101)
    w = np.array([smoothing_length(x) for x in grid])
    assert np.all(np.diff(w) >= 0) and w[-1] == MAX_LENGTH
    assert SMOOTHING_LENGTH < smoothing_length(0.0075) < MAX_LENGTH
    with pytest.raises(ValueError):
        smoothing_length(-1.0)


def test_the_width_is_one_number_for_all_points() -> None:
    rng, p, nrm, d1, d2 = _cylinder(3000, 7)
    u = _turned(rng, nrm, d1, d2, 0.4)
    ref = smooth_cross_field(p, nrm, u, length=0.12)
    np.testing.assert_array_equal(smooth_cross_field(p, nrm, u, length=np.float64(0.12)), ref)
    np.testing.assert_array_equal(smooth_cross_field(p, nrm, u, length=np.array(0.12)), ref)
    for bad in (np.full(len(p), 0.12), np.array([0.12])):
        with pytest.raises(ValueError, match="one number"):
            smooth_cross_field(p, nrm, u, length=bad)
    with pytest.raises(ValueError, match="length"):
        smooth_cross_field(p, nrm, u, length=-0.12)


def _plane(n: int, seed: int, half: float = 0.5):
    """Points on the square ``|x|, |y| < half`` of the plane z = 0, normals +z, frame x / y."""
    rng = np.random.default_rng(seed)
    p = np.c_[rng.uniform(-half, half, (n, 2)), np.zeros(n)]
    nrm, d1, d2 = (np.tile(e, (n, 1)) for e in np.eye(3)[[2, 0, 1]])
    return rng, p, nrm, d1, d2


def _at(angle: float, n: int) -> np.ndarray:
    return np.tile([np.cos(angle), np.sin(angle), 0.0], (n, 1))


def test_solve_fills_an_unsure_inside_harmonically_from_a_confident_ring() -> None:
    from crossgen.field_smoothing import solve_cross_field

    rng, p, nrm, d1, d2 = _plane(6000, 10)
    ring = np.abs(p[:, :2]).max(axis=1) > 0.42  # confident border, unsure inside (most points)
    want = _at(0.3, len(p))
    u = np.where(ring[:, None], want, _turned(rng, nrm, d1, d2, 2.0))
    c = np.where(ring, 1.0, 0.0)
    err = lambda a: metrics.angular_error(a, want, np.cross(nrm, want))[~ring]  # noqa: E731
    got = solve_cross_field(p, nrm, u, c, length=0.03, tolerance=(1e-9, 5000))
    assert err(got).max() < 1e-3  # the harmonic fill of a constant ring is that constant
    # a local average of bounded width leaves the middle of the square as it was
    local = smooth_cross_field(p, nrm, u, c, length=0.05)
    middle = np.abs(p[~ring, :2]).max(axis=1) < 0.2
    assert np.median(err(local)[middle]) > 0.1


def test_solve_reproduces_a_constant_field_and_stays_near_confident_targets() -> None:
    from crossgen.field_smoothing import solve_cross_field

    rng, p, nrm, d1, d2 = _plane(3000, 11)
    want = _at(0.7, len(p))
    # any representative of the cross, and normals of either sign (mirrored neighbours)
    turn = rng.integers(0, 4, len(p))
    v = np.cross(nrm, want)
    u = np.choose(turn[:, None], [want, v, -want, -v])
    sign = np.where(rng.random(len(p)) < 0.5, -1.0, 1.0)[:, None]
    c = rng.uniform(0.1, 2.0, len(p))
    got = solve_cross_field(p, sign * nrm, u, c, 0.05, tolerance=(1e-10, 5000))
    assert metrics.angular_error(got, want, v).max() < 1e-6
    np.testing.assert_allclose(np.linalg.norm(got, axis=1), 1.0, atol=1e-12)
    assert np.abs(np.einsum("ij,ij->i", got, nrm)).max() < 1e-12
    # a short length keeps a confident field that varies slowly
    wavy = np.c_[np.cos(p[:, 0]), np.sin(p[:, 0]), np.zeros(len(p))]
    got = solve_cross_field(p, nrm, wavy, None, 0.02)
    assert metrics.angular_error(got, wavy, np.cross(nrm, wavy)).mean() < 0.01


def test_solve_carries_crosses_across_mirrored_neighbours() -> None:
    from crossgen.field_smoothing import solve_cross_field

    # a thin sheet: two close planes with opposite normals; the head is confident on the
    # top side only; the bottom's cross must come over mirrored (conjugated), not rotated
    rng, p, nrm, d1, d2 = _plane(4000, 12)
    bottom = rng.random(len(p)) < 0.5
    p[bottom, 2] = -0.004
    nrm[bottom] *= -1.0
    want = _at(0.3, len(p))
    u = np.where(bottom[:, None], _turned(rng, nrm, d1, d2, 2.0), want)
    c = np.where(bottom, 0.0, 1.0)
    got = solve_cross_field(p, nrm, u, c, 0.05, tolerance=(1e-9, 5000))
    assert metrics.angular_error(got, want, np.cross(nrm, want))[bottom].max() < 1e-3


def test_solve_on_cells_of_a_dense_cloud_matches_the_full_one() -> None:
    from crossgen.field_smoothing import solve_cross_field

    rng, p, nrm, d1, d2 = _cylinder(12000, 13)
    u = _turned(rng, nrm, d1, d2, 0.4)
    c = rng.uniform(0.2, 2.0, len(p))
    full = solve_cross_field(p, nrm, u, c, 0.15)
    sub = solve_cross_field(p, nrm, u, c, 0.15, max_points=3000)
    err = lambda a: metrics.angular_error(a, d1, d2).mean()  # noqa: E731
    assert err(u) > 0.2 and err(full) < 0.04 and err(sub) < 0.04  # at most 3,000 cells
    assert metrics.angular_error(sub, full, np.cross(nrm, full)).mean() < 0.04
    # no confidence at all keeps the given directions; zero length too
    none = solve_cross_field(p[:500], nrm[:500], d1[:500], np.zeros(500), 0.1)
    assert metrics.angular_error(none, d1[:500], d2[:500]).max() < 1e-9
    np.testing.assert_allclose(solve_cross_field(p, nrm, d1 + 0.5 * nrm, c, 0.0), d1, atol=1e-12)
    with pytest.raises(ValueError, match="one number"):
        solve_cross_field(p, nrm, u, c, np.full(len(p), 0.1))


def test_smooth_learned_field_is_the_confidence_weighted_solve() -> None:
    from crossgen.field_smoothing import (
        CLEAN_FEATURE_WEIGHT,
        CLEAN_HEAD_WEIGHT,
        CURVATURE_NOISE,
        CURVATURE_WEIGHT,
        FEATURE_WEIGHT,
        SOLVE_LENGTH,
        SOLVE_POWER,
        _clean_share,
        noise_level,
        smooth_learned_field,
        solve_cross_field,
    )

    rng, p, nrm, d1, d2 = _cylinder(3000, 14)
    u = _turned(rng, nrm, d1, d2, 0.4)
    s = rng.uniform(0.05, 1.4, len(p))
    got = smooth_learned_field(p, nrm, u, s, 0.2)
    # this sparse cylinder reads as slightly noisy (its bending over 32 neighbours, above
    # CURVATURE_NOISE), so the noisy clouds' weights apply: the head's full confidence, edges 2
    assert noise_level(p) > CURVATURE_NOISE and _clean_share(noise_level(p)) == 0.0
    ref = solve_cross_field(
        p,
        nrm,
        u,
        s**SOLVE_POWER,
        SOLVE_LENGTH * 0.2,
        feature_weight=FEATURE_WEIGHT,
        curvature_weight=CURVATURE_WEIGHT,
        noise=noise_level(p),
    )
    np.testing.assert_array_equal(got, ref)
    given = smooth_learned_field(p, nrm, u, s, 0.2, noise=noise_level(p))
    np.testing.assert_array_equal(given, ref)
    # a lightly noisy cloud takes the clean weights part-way
    half = 0.5 * CURVATURE_NOISE
    w = _clean_share(half)
    assert 0.8 < w < 0.9
    part = solve_cross_field(
        p,
        nrm,
        u,
        s**SOLVE_POWER * (1.0 - (1.0 - CLEAN_HEAD_WEIGHT) * w),
        SOLVE_LENGTH * 0.2,
        feature_weight=FEATURE_WEIGHT + (CLEAN_FEATURE_WEIGHT - FEATURE_WEIGHT) * w,
        curvature_weight=CURVATURE_WEIGHT,
        noise=half,
    )
    np.testing.assert_array_equal(smooth_learned_field(p, nrm, u, s, 0.2, noise=half), part)
    assert metrics.angular_error(got, d1, d2).mean() < 0.3 * metrics.angular_error(u, d1, d2).mean()
    with pytest.raises(ValueError, match="definiteness"):
        smooth_learned_field(p, nrm, u, -s, 0.05)


def _cube(n: int, seed: int):
    """Points on the surface of the cube [-0.5, 0.5]^3 with their face normals."""
    rng = np.random.default_rng(seed)
    face = rng.integers(0, 6, n)
    axis, side = face % 3, np.where(face < 3, 0.5, -0.5)
    p = rng.uniform(-0.5, 0.5, (n, 3))
    p[np.arange(n), axis] = side
    nrm = np.zeros((n, 3))
    nrm[np.arange(n), axis] = np.sign(side)
    return rng, p, nrm, axis


def test_feature_targets_find_a_cube_s_edges_and_their_directions() -> None:
    from crossgen.field_smoothing import feature_targets

    rng, p, nrm, axis = _cube(20000, 20)
    near = np.sort(0.5 - np.abs(p), axis=1)[:, 1]  # distance to the nearest edge line
    corner = np.sort(0.5 - np.abs(p), axis=1)[:, 2] < 0.06
    sign = np.where(rng.random(len(p)) < 0.5, -1.0, 1.0)[:, None]  # normal signs do not matter
    dirs, found = feature_targets(p, sign * nrm)
    edge, flat = (near < 0.004) & ~corner, near > 0.08
    assert found[edge].mean() > 0.95 and not found[flat].any()
    # the edge's direction: the axis along which the point is farthest from the faces
    along = np.argmax(0.5 - np.abs(p), axis=1)
    assert np.abs(dirs[edge, along[edge]]).min() > 0.99
    assert np.abs(np.einsum("ij,ij->i", dirs, nrm)).max() < 1e-12


def test_solve_aligns_a_random_unsure_head_with_sharp_edges() -> None:
    from crossgen.field_smoothing import (
        CLEAN_FEATURE_WEIGHT,
        CLEAN_HEAD_WEIGHT,
        FLAT_WEIGHT,
        SOLVE_LENGTH,
        smooth_learned_field,
        solve_cross_field,
    )

    rng, p, nrm, axis = _cube(20000, 21)
    near = np.sort(0.5 - np.abs(p), axis=1)[:, 1]
    t1 = np.eye(3)[(axis + 1) % 3]  # the teacher's cross on a cube: the axes
    u = tangent_unit(rng.normal(size=(len(p), 3)), nrm)  # a random head
    s = np.full(len(p), 0.3)  # that is unsure
    err = lambda a: metrics.angular_error(a, t1, np.cross(nrm, t1))  # noqa: E731
    edge = near < 0.01
    ell = SOLVE_LENGTH * 0.05
    plain = solve_cross_field(p, nrm, u, s**2, ell)
    got = smooth_learned_field(p, nrm, u, s, 0.05)
    # the faces are flat, so the curvature fit adds no target and the head's weight there is
    # FLAT_WEIGHT times less: the feature solve at length ell / sqrt(FLAT_WEIGHT); the cloud is
    # clean, so the head counts CLEAN_HEAD_WEIGHT and the edges CLEAN_FEATURE_WEIGHT
    ref = solve_cross_field(
        p, nrm, u, CLEAN_HEAD_WEIGHT * s**2, ell / FLAT_WEIGHT**0.5,
        feature_weight=CLEAN_FEATURE_WEIGHT,
    )  # fmt: skip
    assert metrics.angular_error(got, ref, np.cross(nrm, ref)).max() < 1e-3
    assert err(got)[edge].mean() < 0.05 and err(plain)[edge].mean() > 0.15
    assert err(got).mean() < 0.5 * err(plain).mean()  # the faces follow their edges
    with pytest.raises(ValueError, match="feature_weight"):
        solve_cross_field(p, nrm, u, s, 0.035, feature_weight=-1.0)


def _ellipsoid_cloud(n: int, noise: float, seed: int):
    """A cloud sampled from the analytic ellipsoid's mesh (unit-cube frame, the mesh's face
    normals, as the training draws have), optionally with Gaussian noise on the points, and
    the exact principal curvatures and directions at the clean points."""
    from crossgen import analytic, normalize, sample

    shape = analytic.make_shape("ellipsoid", faces=30_000, seed=seed)
    norm = normalize.Normalization.fit(shape.V)
    pts, nrm, _ = sample.sample_surface(shape.V, shape.F, n, seed=seed)
    k1, k2, d1, d2 = shape.principal(pts)
    rng = np.random.default_rng(seed)
    return norm.apply(pts) + rng.normal(scale=noise, size=pts.shape), nrm, k1, k2, d1, d2


def test_curvature_targets_recover_an_ellipsoid_s_principal_directions() -> None:
    from crossgen.field_smoothing import curvature_targets, noise_level

    p, nrm, k1, k2, d1, d2 = _ellipsoid_cloud(30_000, 0.0, 3)
    dirs, conf = curvature_targets(p, nrm, noise_level(p))
    assert np.abs(np.einsum("ij,ij->i", dirs, nrm)).max() < 1e-9
    assert conf.min() >= 0 and conf.max() < 1
    err = metrics.angular_error(dirs, d1, d2)
    aniso = metrics.anisotropic_mask(k1, k2)
    sure = aniso & (conf > 0.5)
    assert aniso.mean() > 0.5 and sure.sum() > 0.7 * aniso.sum()
    assert np.median(err[sure]) < 0.02 and err[sure].mean() < 0.03  # random: 0.27
    # near the umbilics (|k1 - k2| small against the fit's scale) the confidence is low
    ratio = np.abs(k1 - k2) / (np.abs(k1) + np.abs(k2))
    assert conf[ratio < 0.03].mean() < 0.5 * conf[ratio > 0.3].mean()
    # the far side of a thin wall (normals pointing away) is left out of each fit
    top = p.copy()
    top[:, 2] += 0.004  # a second sheet 0.004 away, its normals flipped
    both = np.concatenate([p, top[::-1]]), np.concatenate([nrm, -nrm[::-1]])
    d2s, c2s = curvature_targets(*both, noise_level(p))
    e2s = metrics.angular_error(d2s[: len(p)], d1, d2)
    assert e2s[sure].mean() < 0.05 and np.median(c2s[: len(p)][sure]) > 0.5


def test_curvature_fit_over_more_points_finds_the_directions_better(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Session 10's second fit (96 nearest of a half of the nodes) against its first one (64
    nearest of a quarter, about the same radius over half the points): on a clean ellipsoid its
    confidence-weighted error at anisotropic points is clearly lower; the shipped fit (96 of
    a half and of all the nodes, averaged) stays below 0.006 there."""
    import crossgen.field_smoothing as fs

    p, nrm, k1, k2, d1, d2 = _ellipsoid_cloud(30_000, 0.0, 3)
    assert _weighted_fit_error(p, nrm, k1, k2, d1, d2) < 0.006
    monkeypatch.setattr(fs, "CURVATURE_THIN", (2,))
    half = _weighted_fit_error(p, nrm, k1, k2, d1, d2)
    monkeypatch.setattr(fs, "CURVATURE_NEIGHBOURS", 64)
    monkeypatch.setattr(fs, "CURVATURE_THIN", (4,))
    quarter = _weighted_fit_error(p, nrm, k1, k2, d1, d2)
    assert half < 0.85 * quarter


def _weighted_fit_error(p, nrm, k1, k2, d1, d2) -> float:
    """Confidence-weighted AE of :func:`curvature_targets` (clean) at the anisotropic points."""
    from crossgen.field_smoothing import curvature_targets

    aniso = metrics.anisotropic_mask(k1, k2)
    dirs, conf = curvature_targets(p, nrm, 0.0)
    err = metrics.angular_error(dirs, d1, d2)
    return float((err * conf)[aniso].sum() / conf[aniso].sum())


def test_a_second_fit_over_all_the_nodes_follows_narrow_parts(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The shipped targets (the fits of the 96 nearest of a random half of the nodes and of all
    of them, ``CURVATURE_THIN = (2, 1)``, averaged) against the wider fit alone (session 10's):
    on a clean blobs cloud, whose blends are narrower than the wider fit, the
    confidence-weighted error at anisotropic points is clearly lower (0.0103 against 0.0132
    when written)."""
    import crossgen.field_smoothing as fs
    from crossgen import analytic, normalize, sample

    shape = analytic.make_shape("blobs", faces=30_000, seed=3)
    pts, nrm, _ = sample.sample_surface(shape.V, shape.F, 30_000, seed=3)
    p = normalize.Normalization.fit(shape.V).apply(pts)
    k1, k2, d1, d2 = shape.principal(pts)
    assert fs.CURVATURE_THIN == (2, 1)
    shipped = _weighted_fit_error(p, nrm, k1, k2, d1, d2)
    monkeypatch.setattr(fs, "CURVATURE_THIN", (2,))
    half = _weighted_fit_error(p, nrm, k1, k2, d1, d2)
    assert shipped < 0.85 * half and shipped < 0.012


def test_curvature_targets_fade_with_noise_and_help_the_solve_only_where_sure() -> None:
    from crossgen.field_smoothing import (
        CURVATURE_NOISE,
        CURVATURE_WEIGHT,
        FEATURE_WEIGHT,
        SOLVE_LENGTH,
        curvature_targets,
        noise_level,
        smooth_learned_field,
        solve_cross_field,
    )

    clean = _ellipsoid_cloud(30_000, 0.0, 4)
    noisy = _ellipsoid_cloud(30_000, 0.01, 4)
    _, c_clean = curvature_targets(clean[0], clean[1], noise_level(clean[0]))
    _, c_noisy = curvature_targets(noisy[0], noisy[1], noise_level(noisy[0]))
    assert np.median(c_clean) > 0.6 and not c_noisy.any()  # 1 % noise: off
    # an unsure, partly random head is pulled to the principal directions on the clean cloud
    p, nrm, k1, k2, d1, d2 = clean
    rng = np.random.default_rng(5)
    n_unit = nrm / np.linalg.norm(nrm, axis=1, keepdims=True)
    u = tangent_unit(_turned(rng, n_unit, d1, d2, 0.6), n_unit)
    s = np.full(len(p), 0.5)
    aniso = metrics.anisotropic_mask(k1, k2)
    err = lambda a: metrics.angular_error(a, d1, d2)[aniso].mean()  # noqa: E731
    plain = solve_cross_field(p, nrm, u, s**2, 0.035)
    with_curv = solve_cross_field(
        p, nrm, u, s**2, 0.035, curvature_weight=CURVATURE_WEIGHT, noise=noise_level(p)
    )
    assert err(with_curv) < 0.3 * err(plain) and err(with_curv) < 0.02
    # on the noisy cloud the runtime's field is the solve without them, though a fit there
    # (the cloud taken as clean) would have moved it
    q, qn = noisy[0], noisy[1]
    faded = smooth_learned_field(q, qn, u, s, 0.1)
    as_clean = smooth_learned_field(q, qn, u, s, 0.1, noise=0.0)
    none = solve_cross_field(q, qn, u, s**2, SOLVE_LENGTH * 0.1, feature_weight=FEATURE_WEIGHT)
    np.testing.assert_array_equal(faded, none)
    assert metrics.angular_error(as_clean, none, np.cross(qn, none)).mean() > 0.02
    # a fit that does not fit its points counts less, even where the noise estimate says clean
    _, c_rough = curvature_targets(noisy[0], noisy[1], 0.0)
    assert np.median(c_rough) < 0.5 * np.median(c_clean)
    # half-way noise fades the targets part-way
    _, c_half = curvature_targets(clean[0], clean[1], 0.5 * CURVATURE_NOISE)
    assert 0.8 * c_clean.mean() < c_half.mean() < 0.97 * c_clean.mean()


def test_weakly_anisotropic_parts_follow_their_curvature_targets(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """On a clean superquadric whose head is unsure and partly random, the shipped gap
    (``CURVATURE_GAP`` 0.5, ``CURVATURE_RESIDUAL`` 0.15) holds the weakly anisotropic points
    (exact ``|k1 - k2|`` below 1, unit cube) nearer the exact directions than session 10's (1,
    0.2): the fit is good there (docs/MODEL.md, "The clean field against exact directions
    (session 13)"), and a plane still gets no target."""
    import crossgen.field_smoothing as fs
    from crossgen import analytic, normalize, sample
    from crossgen.quad.prepare import tangent_frames

    shape = analytic.make_shape("superquadric", faces=30_000, seed=4)
    norm = normalize.Normalization.fit(shape.V)
    pts, nrm, _ = sample.sample_surface(shape.V, shape.F, 30_000, seed=4)
    k1, k2, d1, d2 = shape.principal(pts)
    p, k1, k2 = norm.apply(pts), k1 / norm.scale, k2 / norm.scale
    rng = np.random.default_rng(5)
    u = tangent_unit(_turned(rng, nrm, d1, d2, 0.6), nrm)
    s = np.full(len(p), 0.5)
    weak = metrics.anisotropic_mask(k1, k2) & (np.abs(k1 - k2) < 1.0)
    assert weak.mean() > 0.1

    def error() -> float:
        got = fs.smooth_learned_field(p, nrm, u, s, 0.05, noise=0.0)
        return float(metrics.angular_error(got, d1, d2)[weak].mean())

    shipped = error()
    monkeypatch.setattr(fs, "CURVATURE_GAP", 1.0)
    monkeypatch.setattr(fs, "CURVATURE_RESIDUAL", 0.2)
    before = error()
    assert shipped < 0.85 * before and shipped < 0.022  # 0.0189 against 0.0238; head 0.26
    monkeypatch.undo()
    q = np.c_[rng.uniform(0, 1, (4000, 2)), np.zeros(4000)]
    up = np.tile([0.0, 0.0, 1.0], (4000, 1))
    assert not fs._curvatures(q, up, *tangent_frames(up), 1.0)[1].any()


def test_flat_parts_average_longer_where_the_curvature_fit_finds_no_target() -> None:
    from crossgen.field_smoothing import (
        CURVATURE_NOISE,
        CURVATURE_WEIGHT,
        FLAT_WEIGHT,
        _curvatures,
        solve_cross_field,
    )
    from crossgen.quad.prepare import tangent_frames

    # a plane (a facet, a flat part): no curvature target, so the head's data weight is
    # FLAT_WEIGHT times less: the same solve as without the fit at length / sqrt(FLAT_WEIGHT)
    rng = np.random.default_rng(7)
    p = np.c_[rng.uniform(0, 1, (6000, 2)), np.zeros(6000)]
    nrm = np.tile([0.0, 0.0, 1.0], (6000, 1))
    a = rng.normal(scale=0.5, size=6000)[:, None]
    u = np.c_[np.cos(a), np.sin(a), 0 * a]
    s = rng.uniform(0.2, 1.0, 6000)
    e1, e2 = tangent_frames(nrm)
    _, conf, flat = _curvatures(p, nrm, e1, e2, 1.0)
    assert not conf.any() and np.allclose(flat, 1.0)
    kw = {"curvature_weight": CURVATURE_WEIGHT, "noise": 0.0, "tolerance": (1e-10, 5000)}
    fit = solve_cross_field(p, nrm, u, s, 0.05, **kw)
    longer = solve_cross_field(p, nrm, u, s, 0.05 / FLAT_WEIGHT**0.5, tolerance=(1e-10, 5000))
    plain = solve_cross_field(p, nrm, u, s, 0.05, tolerance=(1e-10, 5000))
    assert metrics.angular_error(fit, longer, np.cross(nrm, longer)).max() < 1e-5
    assert metrics.angular_error(fit, plain, np.cross(nrm, plain)).mean() > 0.01
    # on a noisy cloud (fit skipped) nothing changes
    noisy = solve_cross_field(p, nrm, u, s, 0.05, curvature_weight=4.0, noise=3 * CURVATURE_NOISE)
    np.testing.assert_array_equal(noisy, solve_cross_field(p, nrm, u, s, 0.05))
    # a curved part (sphere of radius 0.25, curvature 4) is hardly flat
    q = rng.normal(size=(6000, 3))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    f1, f2 = tangent_frames(q)
    assert np.median(_curvatures(0.25 * q, q, f1, f2, 1.0)[2]) < 0.1


def test_clean_clouds_trust_the_edges_more_than_a_confident_wrong_head() -> None:
    from crossgen.field_smoothing import (
        CLEAN_FEATURE_WEIGHT,
        CLEAN_HEAD_WEIGHT,
        CURVATURE_NOISE,
        CURVATURE_WEIGHT,
        FEATURE_WEIGHT,
        SOLVE_LENGTH,
        smooth_learned_field,
        solve_cross_field,
    )

    # a clean cube whose head is sure of a cross turned 0.3 rad off the edges' everywhere
    assert CLEAN_HEAD_WEIGHT < 1.0 and CLEAN_FEATURE_WEIGHT > FEATURE_WEIGHT
    rng, p, nrm, axis = _cube(20000, 22)
    t1 = np.eye(3)[(axis + 1) % 3]
    t2 = np.cross(nrm, t1)
    u = np.cos(0.3) * t1 + np.sin(0.3) * t2
    s = np.full(len(p), 1.2)
    near = np.sort(0.5 - np.abs(p), axis=1)[:, 1] < 0.02  # next to an edge
    err = lambda a: metrics.angular_error(a, t1, t2)[near].mean()  # noqa: E731
    got = smooth_learned_field(p, nrm, u, s, 0.05)
    # the same solve with the noisy clouds' weights (the head's full confidence, edges 2)
    full = solve_cross_field(
        p, nrm, u, s**2, SOLVE_LENGTH * 0.05, feature_weight=FEATURE_WEIGHT,
        curvature_weight=CURVATURE_WEIGHT, noise=0.0,
    )  # fmt: skip
    assert err(got) < 0.6 * err(full) and err(full) < err(u)  # 0.060 against 0.141 and 0.28
    # a noisy cloud (the curvature targets off) keeps them: the head's full weight, edges 2
    noisy = smooth_learned_field(p, nrm, u, s, 0.05, noise=3 * CURVATURE_NOISE)
    plain = solve_cross_field(p, nrm, u, s**2, SOLVE_LENGTH * 0.05, feature_weight=FEATURE_WEIGHT)
    np.testing.assert_array_equal(noisy, plain)


def test_solve_keeps_the_sides_of_a_plate_apart_unless_closer_than_the_neighbours() -> None:
    from crossgen.field_smoothing import solve_cross_field

    # two parallel squares with opposite normals (a plate's two sides), each sure of its own
    # cross, 0.4 rad apart: four neighbour spacings apart the k = 16 graph does not join
    # them, so each keeps its cross (three: 0.004 AE, two: 0.08); a sheet thinner than the
    # spacing mixes the two (0.16 each)
    rng, p, nrm, d1, d2 = _plane(6000, 23)
    bottom = np.arange(len(p)) % 2 == 1
    nrm[bottom] *= -1.0
    want = np.where(bottom[:, None], _at(0.4, len(p)), _at(0.0, len(p)))
    err = lambda a, side: metrics.angular_error(a, want, np.cross(nrm, want))[side]  # noqa: E731
    spacing = 1.0 / np.sqrt(len(p) / 2)
    for thickness, apart in ((4 * spacing, True), (0.1 * spacing, False)):
        q = p.copy()
        q[bottom, 2] = -thickness
        got = solve_cross_field(q, nrm, want, np.ones(len(p)), 0.05, tolerance=(1e-9, 5000))
        worst = max(err(got, bottom).mean(), err(got, ~bottom).mean())
        assert (worst < 1e-3) if apart else (worst > 0.1)


def _faceted_cloud(faces: int, n: int):
    """The analytic ellipsoid meshed at about ``faces`` triangles, ``n`` points sampled on it
    with the faces' normals (as the training draws of a mesh have), unit-cube frame."""
    from crossgen import analytic, normalize, sample

    shape = analytic.make_shape("ellipsoid", faces=faces, seed=0)
    pts, nrm, _ = sample.sample_surface(shape.V, shape.F, n, seed=0)
    return normalize.Normalization.fit(shape.V).apply(pts), nrm


def test_curvature_targets_fade_on_a_coarse_mesh_s_large_facets(monkeypatch) -> None:
    from scipy.spatial import cKDTree

    from crossgen import field_smoothing as fs

    coarse, fine = _faceted_cloud(500, 12_000), _faceted_cloud(30_000, 8000)
    fades = []
    for p, nrm in (coarse, fine):
        _, nbr = cKDTree(p).query(p, 16)
        unit = nrm / np.linalg.norm(nrm, axis=1, keepdims=True)
        fades.append(fs._facet_fade(fs.facet_share(nbr[:, 1:], unit)))
    # about 24 points a facet: a third of the nodes share their normal with 11 or more of their
    # 15 neighbours (no target), a fine mesh's nodes with few (the targets kept in full)
    assert fades[0].mean() < 0.6 and (fades[0] == 0).mean() > 0.25
    assert (fades[1] == 1).all()
    assert np.allclose(fs._facet_fade(np.array([0.0, 0.5, 0.6, 0.7, 1.0])), [1, 1, 0.5, 0, 0])
    p, nrm = coarse
    u = tangent_unit(np.random.default_rng(3).normal(size=p.shape), nrm)
    s = np.full(len(p), 0.5)
    faded = fs.smooth_learned_field(p, nrm, u, s, 0.05, noise=0.0)
    monkeypatch.setattr(fs, "FACET_SHARE", (2.0, 3.0))  # no fade
    full = fs.smooth_learned_field(p, nrm, u, s, 0.05, noise=0.0)
    assert metrics.angular_error(faded, full, np.cross(nrm, full)).mean() > 0.01


def test_a_confident_wrong_head_yields_to_sure_curvature_targets(monkeypatch) -> None:
    from crossgen import field_smoothing as fs

    # a clean cylinder (sure targets along its axis and around) whose head is sure of a cross
    # turned 0.3 rad off them everywhere
    rng, p, nrm, d1, d2 = _cylinder(8000, 5)
    p = 0.45 * p  # unit-cube frame: radius 0.135, curvature 7.4
    u = np.cos(0.3) * d1 + np.sin(0.3) * d2
    s = np.full(len(p), 1.2)
    err = lambda a: metrics.angular_error(a, d1, d2).mean()  # noqa: E731
    got = fs.smooth_learned_field(p, nrm, u, s, 0.05, noise=0.0)
    noisy = fs.smooth_learned_field(p, nrm, u, s, 0.05, noise=3 * fs.CURVATURE_NOISE)
    monkeypatch.setattr(fs, "CURVATURE_HEAD_YIELD", 0.0)
    firm = fs.smooth_learned_field(p, nrm, u, s, 0.05, noise=0.0)
    assert err(got) < 0.8 * err(firm) and err(firm) < err(u)
    # a noisy cloud has no curvature targets, so its head does not yield
    np.testing.assert_array_equal(
        noisy, fs.smooth_learned_field(p, nrm, u, s, 0.05, noise=3 * fs.CURVATURE_NOISE)
    )
