"""Tests of the conformal scale's limits (crossgen.quad.scale): the deeper limit at close pairs."""

from __future__ import annotations

import numpy as np

from crossgen.field import singularities
from crossgen.quad.edges import edge_table
from crossgen.quad.scale import conformal_scale, paired_zones
from tests.crossgen.quad_shapes import analytic_field


def _strip(n: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """A triangulated ``n x 2`` strip of unit squares: ``V (2 (n + 1), 3)``, ``F (2 n, 3)``."""
    x = np.arange(n + 1, dtype=np.float64)
    V = np.concatenate([np.stack([x, 0 * x, 0 * x], 1), np.stack([x, 0 * x + 1, 0 * x], 1)])
    a, b = np.arange(n), np.arange(n) + n + 1  # bottom and top rows
    F = np.concatenate([np.stack([a, a + 1, b + 1], 1), np.stack([a, b + 1, b], 1)])
    return V, F


def test_paired_zones_keep_only_zones_with_a_close_pair():
    V, F = _strip()
    mask = np.zeros(len(V), dtype=bool)
    left, right = [0, 1, 2, 13, 14, 15], [8, 9, 10, 21, 22, 23]  # two zones, apart
    mask[left + right] = True
    points = np.array([1, 14, 9])  # 1 and 14 one unit apart (left); 9 alone (right)
    zone = paired_zones(V, F, mask, points, 1.5)
    assert zone[left].all() and not zone[right].any() and not zone[~mask].any()
    assert not paired_zones(V, F, mask, points, 0.5).any()  # no pair that close
    far = np.array([1, 9])  # one in each zone, 8 apart: no zone holds a pair
    assert not paired_zones(V, F, mask, far, 1.5).any()
    outside = np.array([5, 18])  # a close pair outside the mask deepens nothing
    assert not paired_zones(V, F, mask, outside, 1.5).any()
    area = np.ones(len(V))  # each zone has six vertices: area 6
    assert np.array_equal(paired_zones(V, F, mask, points, 1.5, area, 6.0), zone)
    assert not paired_zones(V, F, mask, points, 1.5, area, 5.9).any()  # too large a zone
    # the caller's edge table (conformal_scale shares its own) gives the same zones ...
    E = edge_table(F)[0]
    assert np.array_equal(paired_zones(V, F, mask, points, 1.5, edges=E), zone)
    # ... and is what the zones are made of: without its edges vertex 2 is a zone of its own,
    # which holds no pair
    cut = E[~(E == 2).any(axis=1)]
    expected = zone.copy()
    expected[2] = False
    assert np.array_equal(paired_zones(V, F, mask, points, 1.5, edges=cut), expected)


def test_pair_clamp_deepens_the_scale_only_around_close_positive_pairs():
    V, F, u = analytic_field("ellipsoid")
    ids, index = singularities(V, F, u)
    P = V[ids[index > 0]]
    d = np.linalg.norm(P[:, None] - P[None], axis=2)
    np.fill_diagonal(d, np.inf)
    gap = float(d.min(axis=1).max())  # every positive singularity has a partner this close
    assert len(P) == 8 and gap < 0.5 * float(d[np.isfinite(d)].max())

    plain = conformal_scale(V, F, u)
    deep = conformal_scale(V, F, u, pair_clamp=1.2, pair_distance=1.01 * gap)
    assert plain.min() >= -0.6 - 1e-12 and deep.min() < -0.9
    assert np.allclose(np.clip(deep, -0.6, 0.6), plain)  # only the lower limit moved
    lowered = np.flatnonzero(deep < -0.6)
    near = np.linalg.norm(V[lowered][:, None] - P[None], axis=2).min(axis=1)
    assert near.max() < 3.0 * gap  # the deepened zones are the pairs' neighbourhoods
    assert deep.min() >= -1.2 - 1e-12
    apart = conformal_scale(V, F, u, pair_clamp=1.2, pair_distance=0.5 * float(d.min()))
    assert np.array_equal(apart, plain)  # no pair that close: the plain clamp
