"""Tests of the topology helpers in crossgen.mesh (invariants on small and analytic meshes)."""

from __future__ import annotations

import numpy as np
import pytest

from crossgen import analytic, mesh

TETRA_V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
TETRA_F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])  # outward
SQUARE_V = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
SQUARE_F = np.array([[0, 1, 2], [0, 2, 3]])


@pytest.fixture(scope="module")
def ellipsoid():
    return analytic.make_shape("ellipsoid", faces=3000, seed=1)


def test_unique_edges_tetrahedron():
    edges, face_edge = mesh.unique_edges(TETRA_F)
    assert edges.shape == (6, 2)
    assert (edges[:, 0] < edges[:, 1]).all()
    # face_edge k joins corners k and k+1
    for f in range(4):
        for k in range(3):
            assert set(edges[face_edge[f, k]]) == {TETRA_F[f, k], TETRA_F[f, (k + 1) % 3]}


def test_edge_faces_orientation(ellipsoid):
    edges, ef, count = mesh.edge_faces(ellipsoid.F)
    assert (count == 2).all()  # closed manifold
    # column 0 holds the face where the edge runs low -> high
    F = ellipsoid.F
    for e in range(0, len(edges), 97):
        a, b = edges[e]
        tri = list(F[ef[e, 0]])
        k = tri.index(a)
        assert tri[(k + 1) % 3] == b
        tri = list(F[ef[e, 1]])
        k = tri.index(b)
        assert tri[(k + 1) % 3] == a


def test_boundary_edges_and_loops():
    be = mesh.boundary_edges(SQUARE_F)
    assert len(be) == 4
    # oriented as in their faces: each vertex starts exactly one boundary edge
    assert sorted(be[:, 0].tolist()) == [0, 1, 2, 3]
    loops = mesh.boundary_loops(SQUARE_F)
    assert len(loops) == 1 and sorted(loops[0].tolist()) == [0, 1, 2, 3]
    assert mesh.boundary_vertices(SQUARE_F).all()
    assert len(mesh.boundary_edges(TETRA_F)) == 0


def test_dihedral_angles():
    _, flat = mesh.dihedral_angles(SQUARE_V, SQUARE_F)
    assert np.nanmax(flat) == pytest.approx(0.0, abs=1e-12)
    assert np.isnan(flat).sum() == 4  # boundary edges
    # fold: the second triangle stands at 90 degrees about the edge 0-1
    edges, angle = mesh.dihedral_angles(
        np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]]), np.array([[0, 1, 2], [0, 3, 1]])
    )
    inner = edges.tolist().index([0, 1])
    assert angle[inner] == pytest.approx(np.pi / 2)


def test_angle_defects_gauss_bonnet(ellipsoid):
    chi = mesh.euler_characteristic(ellipsoid.F)
    assert chi == 2
    assert mesh.angle_defects(ellipsoid.V, ellipsoid.F).sum() == pytest.approx(2 * np.pi * chi)
    # open disk: interior 2 pi - sum, boundary pi - sum, total 2 pi
    assert mesh.angle_defects(SQUARE_V, SQUARE_F).sum() == pytest.approx(2 * np.pi)


def test_corner_angles_sum_to_pi(ellipsoid):
    assert np.allclose(mesh.corner_angles(ellipsoid.V, ellipsoid.F).sum(axis=1), np.pi)


def test_vertex_rings():
    indptr, faces = mesh.vertex_faces(TETRA_F)
    assert np.diff(indptr).tolist() == [3, 3, 3, 3]
    for v in range(4):
        assert all(v in TETRA_F[f] for f in faces[indptr[v] : indptr[v + 1]])
    indptr, nbr = mesh.vertex_neighbors(TETRA_F)
    for v in range(4):
        assert sorted(nbr[indptr[v] : indptr[v + 1]].tolist()) == [u for u in range(4) if u != v]


def test_weld_vertices_equal_unique_rows():
    rng = np.random.default_rng(3)
    V = rng.integers(-4, 4, size=(500, 3)) * 1e-7  # many coincident and negative vertices
    V[::4] += 0.4e-7  # within the tolerance: merged with the grid point's others
    first, inverse = mesh.weld_vertices(V, 1e-7)
    key = np.round(V / 1e-7).astype(np.int64)
    _, first_u, inverse_u = np.unique(key, axis=0, return_index=True, return_inverse=True)
    assert len(first) < 400 and first.dtype == inverse.dtype == np.int64
    assert np.array_equal(first, first_u) and np.array_equal(inverse, inverse_u.reshape(-1))


def test_vertex_normals_match_surface(ellipsoid):
    exact = ellipsoid.normals(ellipsoid.V)
    err = {}
    for weighting in ("angle", "area", "max"):
        n = mesh.vertex_normals(ellipsoid.V, ellipsoid.F, weighting=weighting)
        assert np.allclose(np.linalg.norm(n, axis=1), 1.0)
        err[weighting] = np.degrees(np.arccos(np.clip((n * exact).sum(1), -1, 1))).mean()
    assert max(err.values()) < 5.0
    # Max's weights are exact on spheres and the most accurate here (curvature relies on it)
    assert err["max"] < err["angle"] < err["area"]


def test_bad_faces_rejected():
    with pytest.raises(ValueError, match="faces must be"):
        mesh.unique_edges(np.zeros((3, 4), dtype=int))
    with pytest.raises(ValueError, match="weighting"):
        mesh.vertex_normals(TETRA_V, TETRA_F, weighting="bogus")


def test_orient_faces_restores_random_flips():
    s = analytic.make_shape("torus", faces=3000, seed=0)
    rng = np.random.default_rng(0)
    flip = rng.random(len(s.F)) < 0.3
    F = s.F.copy()
    F[flip] = F[flip][:, [0, 2, 1]]
    fixed, flipped = mesh.orient_faces(F)
    # the component keeps its first face's orientation: either all restored or all reversed
    assert np.array_equal(flipped, flip) or np.array_equal(flipped, ~flip)
    edges, ef, count = mesh.edge_faces(fixed)
    he = fixed[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    assert len(np.unique(he, axis=0)) == len(he)  # every directed edge once: consistent
    same, none = mesh.orient_faces(s.F)
    assert np.array_equal(same, s.F) and not none.any()
