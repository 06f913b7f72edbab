"""Tests of the quad mesh quality section of crossgen.metrics."""

from __future__ import annotations

import numpy as np
import pytest

from crossgen import metrics


def grid(n: int = 6, m: int = 4, dx: float = 1.0, dy: float = 1.0):
    """A planar n x m grid of quads, counter-clockwise seen from +z."""
    x, y = np.meshgrid(np.arange(n + 1) * dx, np.arange(m + 1) * dy, indexing="ij")
    V = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], 1)
    i, j = np.meshgrid(np.arange(n), np.arange(m), indexing="ij")
    v = i * (m + 1) + j
    Q = np.stack([v, v + m + 1, v + m + 2, v + 1], -1).reshape(-1, 4)
    return V, Q


def cube(k: int = 3):
    """Closed quad cube [0,1]^3 with k x k quads per side, outward; built from a grid per side."""
    V2, Q2 = grid(k, k, 1.0 / k, 1.0 / k)
    verts, quads = [], []
    frames = [  # (origin, axis a, axis b): outward normal = a x b
        ((0, 0, 1), (1, 0, 0), (0, 1, 0)),
        ((0, 1, 0), (1, 0, 0), (0, -1, 0)),
        ((0, 0, 0), (0, 0, 1), (0, 1, 0)),
        ((1, 0, 0), (0, 1, 0), (0, 0, 1)),
        ((0, 0, 0), (1, 0, 0), (0, 0, 1)),
        ((0, 1, 0), (0, 0, 1), (1, 0, 0)),
    ]
    for o, a, b in frames:
        P = np.array(o) + V2[:, :1] * np.array(a) + V2[:, 1:2] * np.array(b)
        quads.append(Q2 + sum(len(v) for v in verts))
        verts.append(P)
    V, Q = np.concatenate(verts), np.concatenate(quads)
    key = np.round(V * 1e6).astype(np.int64)
    _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    return V[first], inv.reshape(-1)[Q]


def test_perfect_grid_is_ideal():
    V, Q = grid()
    q = metrics.quad_quality(V, Q)
    assert q["faces"] == 24 and q["quad_share"] == 1.0
    assert q["angle_distortion_deg"] == pytest.approx(0.0, abs=1e-9)
    assert q["area_distortion"] == pytest.approx(0.0, abs=1e-12)
    assert q["jacobian_ratio"] == pytest.approx(1.0)
    assert q["scaled_jacobian"] == pytest.approx(1.0)
    # boundary valence 3, the 4 corners valence 2 at 90 degrees: nothing singular
    assert q["singular_vertices"] == 0
    assert q["open_edges"] == 2 * (6 + 4) and q["non_manifold_edges"] == 0
    assert q["orientation_consistency"] == 1.0


def test_sheared_grid_angle_and_jacobian():
    V, Q = grid()
    V = V.copy()
    V[:, 0] += V[:, 1] * np.tan(np.radians(20.0))  # every corner 70 or 110 degrees
    q = metrics.quad_quality(V, Q)
    assert q["angle_distortion_deg"] == pytest.approx(20.0, abs=1e-9)
    # corner areas are |a||b| sin(angle), equal at all corners of a parallelogram
    assert q["jacobian_ratio"] == pytest.approx(1.0)
    assert q["scaled_jacobian"] == pytest.approx(np.cos(np.radians(20.0)))


def test_area_distortion_is_std_over_mean():
    V, Q = grid(2, 1)
    V = V.copy()
    V[V[:, 0] == 2.0, 0] = 3.0  # second quad twice as wide: areas 1 and 2
    q = metrics.quad_quality(V, Q)
    assert q["area_distortion"] == pytest.approx(np.std([1.0, 2.0]) / 1.5)


def test_cube_is_closed_with_eight_corners():
    V, Q = cube(3)
    q = metrics.quad_quality(V, Q)
    assert q["open_edges"] == 0 and q["non_manifold_edges"] == 0
    assert q["orientation_consistency"] == 1.0
    assert q["singular_vertices"] == 8  # the cube corners have valence 3
    E = np.unique(np.sort(np.stack([Q, np.roll(Q, -1, 1)], 2).reshape(-1, 2), 1), axis=0)
    assert len(V) - len(E) + len(Q) == 2  # fixture sanity: a sphere


def test_flipped_face_and_non_manifold_edge_are_counted():
    V, Q = cube(2)
    flipped = Q.copy()
    flipped[0] = flipped[0, ::-1]
    q = metrics.quad_quality(V, flipped)
    assert q["orientation_consistency"] < 1.0
    extra = np.array([[Q[0, 0], Q[0, 1], len(V), len(V) + 1]])
    V2 = np.vstack([V, V[Q[0, 1]] + [0.0, 0.0, 2.0], V[Q[0, 0]] + [0.0, 0.0, 2.0]])
    q2 = metrics.quad_quality(V2, np.vstack([Q, extra]))
    assert q2["non_manifold_edges"] == 1 and q2["open_edges"] == 3


def test_degenerate_quads_lower_quad_share():
    V, Q = grid(2, 1)
    Q = Q.copy()
    Q[0, 3] = Q[0, 2]  # a triangle written as a quad
    assert metrics.quad_quality(V, Q)["quad_share"] == 0.5


def test_chamfer_zero_for_same_surface_and_offset_for_moved_copy():
    V, Q = cube(4)
    assert metrics.chamfer_distance(V, Q, V, Q, count=4000) < 1e-12
    moved = V + [0.0, 0.0, 0.01]
    d = metrics.chamfer_distance(V, Q, moved, Q, count=4000)
    # the four sides slide within themselves (distance ~0); top and bottom (1/3 of the area)
    # are 0.01 away: about 0.0033 each way
    assert 0.002 < d < 0.01


def test_quad_quality_with_reference_reports_chamfer():
    V, Q = cube(4)
    q = metrics.quad_quality(V, Q, V, Q)
    assert q["chamfer"] == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize(
    "QV, Q, message",
    [
        (np.zeros((4, 2)), np.array([[0, 1, 2, 3]]), "quad vertices"),
        (np.zeros((4, 3)), np.array([[0, 1, 2]]), "quads must be"),
        (np.zeros((4, 3)), np.array([[0, 1, 2, 9]]), "out of range"),
    ],
)
def test_bad_input_raises(QV, Q, message):
    with pytest.raises(ValueError, match=message):
        metrics.quad_quality(QV, Q)
