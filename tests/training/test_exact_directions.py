"""Exact principal directions of implicit shapes (training.exact_directions) and the shape
chain they rely on (training.shapes.make_shape_frame)."""

from __future__ import annotations

import numpy as np
import pytest

from crossgen import analytic, metrics
from training import data, shapes
from training.exact_directions import (
    FLAT_ROUNDOFF,
    NoReference,
    crease_vertices,
    exact_shape,
    has_implicit,
    implicit_principal,
    mesh_principal,
    mesh_rule,
    reference_shape,
    vertex_tensors,
)


@pytest.mark.parametrize("name", ["ellipsoid", "torus"])
def test_finite_differences_give_the_closed_form_principal_directions(name):
    # crossgen.analytic's shapes have closed-form gradients and Hessians; the exact module
    # sees only their values, off the surface (Newton must bring them back)
    mesh = analytic.make_shape(name, faces=4000, seed=3)
    rng = np.random.default_rng(0)
    pts = mesh.V[rng.choice(len(mesh.V), 400, replace=False)]
    off = pts + rng.uniform(-0.004, 0.004, (len(pts), 1)) * mesh.normals(pts)
    k1, k2, d1, d2 = mesh.principal(off)  # at off's Newton projection
    n = mesh.normals(off)
    p = implicit_principal(mesh.shape.value, off @ mesh.rotation)
    assert p.valid.all()
    np.testing.assert_allclose(p.k1, k1, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(p.k2, k2, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(p.normal @ mesh.rotation.T, n, atol=2e-5)  # O(step^2)
    np.testing.assert_allclose(p.points @ mesh.rotation.T, mesh.project(off), atol=1e-7)
    aniso = metrics.anisotropic_mask(k1, k2)
    assert aniso.mean() > 0.9
    ae = metrics.angular_error(p.d1 @ mesh.rotation.T, d1, d2)
    assert ae[aniso].max() < 1e-4
    np.testing.assert_allclose(np.cross(p.normal, p.d1), p.d2, atol=1e-12)


def test_planes_are_not_anisotropic_and_creases_are_not_valid():
    half = np.array([0.3, 0.2, 0.1])

    def box(x):  # sharp box: linear on each face, a crease along each edge
        return (np.abs(x) - half).max(axis=1)

    pts = np.array([[0.0, 0.05, 0.1], [0.1, -0.05, 0.1], [0.3, 0.2, 0.0], [0.3, 0.0, 0.1]])
    p = implicit_principal(box, pts)
    # face points: exactly flat (round-off curvature cleared), so 0 / 0, not anisotropic
    assert p.valid[:2].all() and (p.k1[:2] == 0).all() and (p.k2[:2] == 0).all()
    assert not metrics.anisotropic_mask(p.k1[:2], p.k2[:2]).any()
    np.testing.assert_allclose(p.normal[:2], [[0, 0, 1], [0, 0, 1]], atol=1e-9)
    assert not p.valid[2:].any()  # on an edge the stencil straddles the crease
    sphere = implicit_principal(lambda x: np.linalg.norm(x, axis=1) - 0.25, pts[:1] + 0.1)
    assert np.abs(sphere.k1 - 4.0).max() < 1e-5 and sphere.k1[0] > FLAT_ROUNDOFF


@pytest.mark.parametrize("sid", ["open/9", "torus/9"])
def test_the_rebuilt_chain_gives_the_cached_mesh_and_its_implicit(sid):
    shape = exact_shape(sid)
    V, F = data.load_shape(sid)
    # load_shape welds coincident vertices only: the same rows and the same triangles
    rows = {tuple(v) for v in shape.V}
    assert all(tuple(v) in rows for v in V)
    np.testing.assert_array_equal(np.sort(shape.V[shape.F].sum(1), axis=0),
                                  np.sort(V[F].sum(1), axis=0))  # fmt: skip
    # the cache's frame and the implicit's are one similarity apart, both ways
    raw = shape.to_implicit(shape.V)
    np.testing.assert_allclose(shape.to_cache(raw), shape.V, atol=1e-12)
    cell = 1.0 / 71  # marching cubes at 72: vertices on the zero set up to the interpolation
    assert np.abs(shape.frame.implicit(raw)).max() < 0.5 * cell  # corners cut at creases
    assert np.median(np.abs(shape.frame.implicit(raw))) < 0.02 * cell
    np.testing.assert_allclose(shape.mesh_distance(V[::50]), 0.0, atol=1e-12)


def test_make_shape_is_the_frame_s_mesh():
    V, F = shapes.make_shape("open", 9)
    V2, F2, frame = shapes.make_shape_frame("open", 9)
    np.testing.assert_array_equal(V, V2)
    np.testing.assert_array_equal(F, F2)
    assert len(frame.fits) == 2  # fitted before and after the cut
    assert len(shapes.make_shape_frame("torus", 9)[2].fits) == 1


def test_curvature_units_follow_the_chain_to_the_cache_frame():
    from crossgen.curvature import igl_vertex_curvature

    shape = exact_shape("torus/9")  # scale 1.68 from the implicit's frame to the cache's
    p = shape.principal(shape.V)
    assert p.valid.mean() > 0.99 and shape.frame.scale * shape.scale > 1.5
    # the surface g = 0 with g = f(to_implicit(X)) is the shape in the cache's own frame
    g = implicit_principal(lambda X: shape.frame.implicit(shape.to_implicit(X)), shape.V)
    np.testing.assert_allclose(g.k1, p.k1, rtol=1e-3, atol=1e-3)
    np.testing.assert_allclose(g.k2, p.k2, rtol=1e-3, atol=1e-3)
    # an independent estimate on the cached mesh (libigl's quadric fit, a small radius: the
    # tube is 5-8 marching-cubes cells across)
    k1, k2, _, _ = igl_vertex_curvature(shape.V, shape.F, radius=2)
    assert np.median(p.k1 / k1) == pytest.approx(1.0, abs=0.05)
    assert np.median(p.k2 / k2) == pytest.approx(1.0, abs=0.05)


def test_the_shared_meshes_have_no_implicit():
    assert has_implicit("cad/19") and not has_implicit("mesh/3dprint/MeshPrep__42293.stl")
    assert not has_implicit("blob/3") and not has_implicit("torus/x")
    with pytest.raises(ValueError, match="no implicit function"):
        exact_shape("mesh/3dprint/MeshPrep__42293.stl")


@pytest.mark.parametrize("name", ["ellipsoid", "torus"])
def test_the_mesh_reference_is_near_the_exact_directions_on_a_fine_mesh(name):
    from crossgen import sample

    mesh = analytic.make_shape(name, faces=12_000, seed=1)
    P, N, _ = sample.sample_surface(mesh.V, mesh.F, 3000, seed=0)
    p = mesh_principal(mesh.V, mesh.F, P)
    k1, k2, d1, d2 = mesh.principal(P)
    aniso = metrics.anisotropic_mask(p.k1, p.k2) & p.valid
    assert aniso.sum() > 0.4 * len(P)  # the umbilics' neighbourhoods drop out
    ae = metrics.angular_error(p.d1, d1, d2)
    assert ae[aniso].mean() < 0.008
    np.testing.assert_allclose(p.normal, N, atol=1e-12)  # the points' own faces
    np.testing.assert_allclose(p.points, P, atol=1e-9)
    # the points whose two radii disagree are the worse ones (0.010-0.012 here)
    loose = metrics.anisotropic_mask(p.k1, p.k2) & ~p.valid
    assert ae[loose].mean() > 1.5 * ae[aniso].mean()


def test_coarse_polyhedra_and_creases_have_no_mesh_reference():
    box = analytic.make_shape("ellipsoid", faces=600, seed=0)
    assert mesh_rule(box.V, box.F) == f"coarse polyhedron: {len(box.F)} faces"
    fine = analytic.make_shape("ellipsoid", faces=12_000, seed=0)
    assert mesh_rule(fine.V, fine.F) is None
    # a cube: every vertex of a 2-per-square triangulation is on or near a crease
    V = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=float)
    F = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])  # fmt: skip
    assert crease_vertices(V, F, 0).all()
    assert not crease_vertices(fine.V, fine.F, 5).any()
    T, bad = vertex_tensors(fine.V, fine.F, 2)  # and libigl fits every vertex
    assert not bad.any() and np.isfinite(T).all()
    with pytest.raises(NoReference, match="coarse polyhedron: 250 faces"):
        reference_shape("mesh/3dprint/MeshPrep__100173.stl")
    with pytest.raises(NoReference, match="no mesh file"):
        reference_shape("mesh/a/b.obj")
    assert reference_shape("torus/9").reference == "implicit"


def test_a_reference_gives_the_points_distances_to_its_mesh():
    from crossgen import sample
    from training.exact_directions import MeshShape, _mesh_distance

    mesh = analytic.make_shape("torus", faces=12_000, seed=2)
    P, N, _ = sample.sample_surface(mesh.V, mesh.F, 500, seed=0)
    off = P + np.linspace(0.0, 0.002, len(P))[:, None] * N
    dist, p = MeshShape("mesh/t.obj", mesh.V, mesh.F).distance_and_principal(off)
    # libigl's own distances, and the offsets where the nearest face is the sample's
    np.testing.assert_allclose(dist, _mesh_distance(mesh.V, mesh.F, off), atol=1e-15)
    own = np.linalg.norm(p.points - P, axis=1) < 1e-9
    assert own.mean() > 0.98
    np.testing.assert_allclose(dist[own], np.linspace(0.0, 0.002, len(P))[own], atol=1e-9)
    exact = exact_shape("torus/9")
    dist, e = exact.distance_and_principal(exact.V[::40])
    np.testing.assert_allclose(dist, 0.0, atol=1e-12)
    assert e.valid.mean() > 0.99


# 20 vertices and 29 faces of the shared mesh ForgeScan abc1 (``load_shape``'s frame, exact
# float64) around faces that are the same triangle twice with opposite orientations (104
# such pairs on the whole mesh, where libigl's radius-2 fit gives 30 vertices NaN
# curvatures), cut down by deleting faces while the fit still gives one NaN vertex. Round-off
# decides it: shifted or scaled, the piece fits.
ABC1_SHEET_V = np.array([
    [-0.06268688892231496, -0.06130617474915102, 0.2065632904874539],
    [-0.062256757298404984, 0.06130617474915102, 0.19584287045080145],
    [-0.0431680224535751, -0.06130617474915102, 0.19631580371280513],
    [-0.04316802245357515, -0.06130617474915102, 0.20704438800288735],
    [-0.04316802245357515, 0.06130617474915102, 0.19631580371280513],
    [-0.0431680224535751, 0.06130617474915102, 0.20704438800288735],
    [-0.02407928760874532, -0.06130617474915102, 0.19584287045080145],
    [-0.02407928760874532, 0.06130617474915102, 0.19584287045080145],
    [-0.02364915598483535, -0.06130617474915102, 0.2065632904874539],
    [-0.02364915598483535, 0.06130617474915102, 0.2065632904874539],
    [-0.005037393819248544, -0.06130617474915102, 0.19442520358982585],
    [-0.005037393819248544, 0.06130617474915102, 0.19442520358982585],
    [-0.004177692538212043, -0.06130617474915102, 0.205121148849126],
    [-0.004177692538212043, 0.06130617474915102, 0.205121148849126],
    [0.013910925757204535, -0.06130617474915102, 0.19206627383673275],
    [0.013910925757204535, 0.06130617474915102, 0.19206627383673275],
    [0.015199075009667827, -0.06130617474915102, 0.20272146976063232],
    [0.015199075009667827, 0.06130617474915102, 0.20272146976063232],
    [0.03271918972402226, -0.06130617474915102, 0.18877190766313293],
    [0.03443409655182776, -0.06130617474915102, 0.19937007969358356],
])  # fmt: skip
ABC1_SHEET_F = np.array([
    [15, 17, 11], [17, 13, 11], [13, 9, 7], [7, 9, 4], [9, 5, 4], [4, 5, 1], [13, 12, 9],
    [12, 8, 9], [9, 8, 5], [0, 3, 2], [3, 8, 6], [8, 12, 10], [10, 12, 14], [12, 16, 14],
    [14, 16, 18], [16, 19, 18], [1, 2, 4], [18, 19, 14], [19, 16, 14], [14, 16, 10], [16, 12, 10],
    [10, 12, 6], [12, 8, 6], [5, 8, 9], [8, 12, 9], [9, 12, 13], [5, 9, 7], [7, 9, 11],
    [9, 13, 11],
])  # fmt: skip


def test_vertices_libigl_cannot_fit_make_their_points_invalid_instead_of_raising():
    import igl

    V, F = ABC1_SHEET_V, ABC1_SHEET_F
    pv1, pv2 = igl.principal_curvature(V, F, 2)[2:4]
    nan = ~np.isfinite(pv1 + pv2)
    assert nan.any()  # the defect: before, these tensors were NaN and eigh raised
    T, bad = vertex_tensors(V, F, 2)
    assert np.isfinite(T).all() and (T[nan] == 0).all() and bad[nan].all()
    P = V[F].mean(axis=1)  # one point per face
    p = mesh_principal(V, F, P)
    for a in (p.k1, p.k2, p.d1, p.d2, p.normal, p.points):
        assert np.isfinite(a).all()
    assert not p.valid[nan[F].any(axis=1)].any()
