"""Tests of crossgen.field_transfer: carrying a cross field from points to other points."""

from __future__ import annotations

import numpy as np
import pytest

from crossgen import metrics
from crossgen.field_transfer import transfer_crosses

R_BIG, R_SMALL = 0.3, 0.1


def _torus(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``n`` random points of a torus ``(n, 3)``, their unit normals and the two principal
    directions there (around the axis, around the tube), each ``(n, 3)``."""
    rng = np.random.default_rng(seed)
    a, b = rng.uniform(0.0, 2.0 * np.pi, (2, n))
    ca, sa, cb, sb = np.cos(a), np.sin(a), np.cos(b), np.sin(b)
    p = np.stack([(R_BIG + R_SMALL * cb) * ca, (R_BIG + R_SMALL * cb) * sa, R_SMALL * sb], 1)
    normal = np.stack([cb * ca, cb * sa, sb], 1)
    around = np.stack([-sa, ca, np.zeros(n)], 1)
    return p, normal, around, np.cross(normal, around)


def _turn(u: np.ndarray, n: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """``u (k, 3)`` turned by ``angle (k,)`` radians about the unit normals ``n (k, 3)``."""
    c, s = np.cos(angle)[:, None], np.sin(angle)[:, None]
    return c * u + s * np.cross(n, u)


def _cross_angle(u: np.ndarray, e1: np.ndarray, e2: np.ndarray) -> np.ndarray:
    """Degrees ``(k,)`` between the crosses of ``u (k, 3)`` and of the frames ``e1, e2``,
    in ``[0, 45]``."""
    a = np.degrees(np.arctan2(np.einsum("ij,ij->i", u, e2), np.einsum("ij,ij->i", u, e1)))
    a = np.mod(a, 90.0)
    return np.minimum(a, 90.0 - a)


def test_a_smooth_torus_field_is_reproduced_at_other_points():
    p, n, d1, _ = _torus(20_000, seed=0)
    q, nq, e1, e2 = _torus(3_000, seed=1)
    u = transfer_crosses(p, n, d1, q, nq)
    assert u.shape == q.shape
    np.testing.assert_allclose(np.linalg.norm(u, axis=1), 1.0, atol=1e-12)
    assert np.abs(np.einsum("ij,ij->i", u, nq)).max() < 1e-12  # tangent at the destinations
    # AE is about the angle in radians; what is left (0.0039 mean, 0.027 at most) is the
    # field's own turn over the neighbours (the nearest source alone: 0.0052, 0.031)
    ae = metrics.angular_error(u, e1, e2)
    assert ae.mean() < 0.005 and ae.max() < 0.035
    # the field is not simply copied from anywhere: a field turned by 30 degrees stays turned
    turned = transfer_crosses(p, n, _turn(d1, n, np.full(len(p), np.pi / 6)), q, nq)
    np.testing.assert_allclose(_cross_angle(turned, e1, e2), 30.0, atol=2.5)


def test_crosses_turned_by_quarter_turns_and_flipped_normals_give_the_same_field():
    p, n, d1, _ = _torus(20_000, seed=2)
    q, nq, _, _ = _torus(3_000, seed=3)
    rng = np.random.default_rng(4)
    u0 = transfer_crosses(p, n, d1, q, nq)
    # each source's representative turned by 0, 90, 180 or 270 degrees: the same 4-RoSy cross
    quarter = _turn(d1, n, 0.5 * np.pi * rng.integers(0, 4, len(p)))
    flipped = np.where(rng.random(len(p))[:, None] < 0.5, -n, n)  # the normals' signs
    u1 = transfer_crosses(p, flipped, quarter, q, nq)
    assert _cross_angle(u1, u0, np.cross(nq, u0)).max() < 1e-9  # degrees
    # a 45-degree turn is another cross: the check above can fail
    half = transfer_crosses(p, n, _turn(d1, n, np.full(len(p), np.pi / 4)), q, nq)
    assert _cross_angle(half, u0, np.cross(nq, u0)).min() > 40.0


def test_sources_tilted_away_from_the_destination_count_less():
    # two sources at the same distance: one in the destination's plane, one tilted by 80 deg
    p = np.array([[0.01, 0.0, 0.0], [-0.01, 0.0, 0.0]])
    tilt = np.radians(80.0)
    n = np.array([[0.0, 0.0, 1.0], [np.sin(tilt), 0.0, np.cos(tilt)]])
    u = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    u[0] = _turn(u[:1], n[:1], np.array([np.radians(20.0)]))[0]  # 20 deg off the x axis
    out = transfer_crosses(p, n, u, np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]), k=2)
    angle = np.degrees(np.arctan2(out[0, 1], out[0, 0])) % 90.0
    # equal weights would give the mean of 20 and 0 (or 90) degrees, 10; |cos 80| = 0.17 gives
    # the in-plane source about 85 % of the say
    assert 15.0 < angle < 20.0


def test_degenerate_destinations_and_few_sources():
    p, n, d1, _ = _torus(5, seed=5)
    q = np.zeros((3, 3))
    nq = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    u = transfer_crosses(p, n, d1, q, nq, k=16)  # more neighbours asked for than sources
    assert u.shape == (3, 3) and np.isfinite(u).all()
    np.testing.assert_allclose(np.linalg.norm(u, axis=1), 1.0, atol=1e-12)
    assert abs(u[0, 2]) < 1e-12 and abs(u[2, 0]) < 1e-12
    assert transfer_crosses(p, n, d1, np.zeros((0, 3)), np.zeros((0, 3))).shape == (0, 3)
    with pytest.raises(ValueError, match="no source points"):
        transfer_crosses(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)), q, nq)
    with pytest.raises(ValueError, match="one length"):
        transfer_crosses(p, n[:2], d1, q, nq)


def test_a_degenerate_face_changes_no_other_faces_cross():
    # the faces with a normal take the crosses they get without the degenerate ones, bit for
    # bit, and a degenerate face its nearest source's direction (session 12's two paths)
    p, n, d1, _ = _torus(4_000, seed=6)
    q, nq, _, _ = _torus(600, seed=7)
    zero = np.zeros(600, dtype=bool)
    zero[::7] = True
    nz = np.where(zero[:, None], 0.0, 0.5 * nq)  # any length: normalised inside
    mixed = transfer_crosses(p, n, d1, q, nz)
    assert np.array_equal(mixed[~zero], transfer_crosses(p, n, d1, q[~zero], nz[~zero]))
    nearest = np.argmin(((q[zero, None] - p[None]) ** 2).sum(-1), axis=1)
    np.testing.assert_allclose(mixed[zero], d1[nearest], atol=1e-12)
