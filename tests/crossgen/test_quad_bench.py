"""Tests of the quad bench helpers (peer output conversion, input list)."""

from __future__ import annotations

import numpy as np
import pytest

from crossgen.bench.quad import SHARED, _inputs, triangles_to_quads


def test_triangle_pairs_become_the_original_quads():
    Q = np.array([[0, 1, 2, 3], [1, 4, 5, 2]])
    # Instant Meshes writes quad (a, b, c, d) as (a, b, c), (d, a, c)
    T = np.concatenate([[[a, b, c], [d, a, c]] for a, b, c, d in Q])
    R = triangles_to_quads(T)
    for q, r in zip(Q, R, strict=True):
        k = int(np.flatnonzero(r == q[0])[0])
        assert np.array_equal(np.roll(r, -k), q)  # same cycle, same orientation


def test_unpaired_triangles_raise():
    with pytest.raises(ValueError, match="share an edge"):
        triangles_to_quads(np.array([[0, 1, 2], [3, 4, 5]]))
    with pytest.raises(ValueError, match="odd"):
        triangles_to_quads(np.array([[0, 1, 2]]))


def test_shared_inputs_exist_ten_per_category(meshes_dir):
    assert sorted(SHARED) == ["3dprint", "cad", "organic"]
    for names in SHARED.values():
        assert len(names) == 10 and len(set(names)) == 10
        assert all((meshes_dir / n).is_file() for n in names)


def test_inputs_choice_selects_analytic_or_shared():
    names = [(name, cat) for name, cat, _, _ in _inputs(quick=True, which="analytic")]
    assert names and all(cat == "analytic" for _, cat in names)
    cats = {cat for _, cat, _, _ in _inputs(quick=True, which="shared")}
    assert cats == set(SHARED)
    with pytest.raises(ValueError, match="inputs must be"):
        next(_inputs(quick=True, which="cad"))
