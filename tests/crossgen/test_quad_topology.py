"""Tests of crossgen.quad.topology: cancelling adjacent defects of a closed polygon mesh."""

from __future__ import annotations

import numpy as np
import pytest

from crossgen import metrics
from crossgen.quad import quad_mesh
from crossgen.quad.topology import reduce_irregular
from tests.crossgen.quad_shapes import analytic_field, torus_grid


def defects(faces):
    """(irregular vertices, non-quad faces, directed-edge problems) of a closed polygon mesh."""
    he = {}
    faces_at = {}
    for f in faces:
        for k, a in enumerate(f):
            e = (int(a), int(f[(k + 1) % len(f)]))
            he[e] = he.get(e, 0) + 1
            faces_at[int(a)] = faces_at.get(int(a), 0) + 1
    bad_edges = sum(1 for e, c in he.items() if c != 1 or (e[1], e[0]) not in he)
    irregular = sum(1 for c in faces_at.values() if c != 4)
    return irregular, sum(1 for f in faces if len(f) != 4), bad_edges


def test_regular_mesh_is_left_alone():
    faces, P = torus_grid()
    out, P2 = reduce_irregular(faces, P, np.zeros(len(P), bool))
    assert sorted(map(tuple, out)) == sorted(map(tuple, faces))
    assert np.array_equal(P2, P)


def test_diagonal_between_two_triangles_is_removed():
    faces, P = torus_grid()
    a, b, c, d = faces[30]
    faces = faces[:30] + [np.array([a, b, c]), np.array([a, c, d])] + faces[31:]
    assert defects(faces)[:2] == (2, 2)
    out, _ = reduce_irregular(faces, P, np.zeros(len(P), bool))
    assert defects(out) == (0, 0, 0)
    assert len(out) == len(torus_grid()[0])


def test_valence_two_vertex_is_collapsed():
    faces, P = torus_grid()
    f0 = faces[40]
    a, b = int(f0[0]), int(f0[1])
    g = next(i for i, f in enumerate(faces) if b in f and a in f and i != 40)
    m = len(P)
    P = np.vstack([P, 0.5 * (P[a] + P[b])])

    def insert(f, x, y):
        f = list(f)
        k = f.index(x)
        assert f[(k + 1) % len(f)] == y
        return np.array(f[: k + 1] + [m] + f[k + 1 :])

    faces = list(faces)
    faces[40] = insert(faces[40], a, b)
    faces[g] = insert(faces[g], b, a)
    assert defects(faces)[:2] == (1, 2)
    out, P2 = reduce_irregular(faces, P, np.zeros(len(P), bool))
    assert defects(out) == (0, 0, 0)
    used = np.unique(np.concatenate(out))
    assert len(used) == m  # one vertex fewer than the input
    assert np.isfinite(P2[used]).all()


def test_protected_vertices_block_every_operation():
    faces, P = torus_grid()
    a, b, c, d = faces[30]
    faces = faces[:30] + [np.array([a, b, c]), np.array([a, c, d])] + faces[31:]
    out, _ = reduce_irregular(faces, P, np.ones(len(P), bool))
    assert defects(out)[:2] == (2, 2)


def test_protected_flags_must_match_vertices():
    faces, P = torus_grid()
    with pytest.raises(ValueError, match="one flag per vertex"):
        reduce_irregular(faces, P, np.zeros(3, bool))


@pytest.mark.parametrize("seed", [0, 1])
def test_quad_mesh_has_fewer_singular_vertices_with_the_cleanup(seed):
    V, F, u = analytic_field("ellipsoid")
    off = metrics.quad_quality(*quad_mesh(V, F, u, target_faces=1500, seed=seed,
                                          reduce_defects=False))  # fmt: skip
    on = metrics.quad_quality(*quad_mesh(V, F, u, target_faces=1500, seed=seed))
    assert on["singular_vertices"] < 0.85 * off["singular_vertices"]
    assert on["quad_share"] == 1.0 and on["orientation_consistency"] == 1.0
    assert on["non_manifold_edges"] == 0 and on["open_edges"] == 0


def test_rotated_edge_is_turned_back():
    """An edge turned inside its two quads leaves two valence-3 and two valence-5 vertices;
    turning it back is the only single operation that removes all four."""
    faces, P = torus_grid()
    nv, i, j = 12, 5, 3
    v00, v01 = i * nv + j, i * nv + j + 1
    v10, v11 = (i + 1) * nv + j, (i + 1) * nv + j + 1
    v20, v21 = (i + 2) * nv + j, (i + 2) * nv + j + 1
    assert tuple(faces[i * nv + j]) == (v00, v10, v11, v01)
    assert tuple(faces[(i + 1) * nv + j]) == (v10, v20, v21, v11)
    faces = list(faces)
    faces[i * nv + j] = np.array([v01, v00, v10, v20])
    faces[(i + 1) * nv + j] = np.array([v20, v21, v11, v01])
    assert defects(faces) == (4, 0, 0)
    out, P2 = reduce_irregular(faces, P, np.zeros(len(P), bool))
    assert defects(out) == (0, 0, 0) and len(out) == len(faces)
    assert np.array_equal(P2, P)  # a rotation moves no vertex


def _collapsed_edge(faces, P, a, b):
    """The grid with ``b`` merged into ``a`` (at their midpoint): the two quads on the edge
    become triangles and ``a`` gets valence 6; ``b`` is left unused."""
    P = P.copy()
    P[a] = 0.5 * (P[a] + P[b])
    out = []
    for f in faces:
        f = [int(x) for x in f]
        if a in f and b in f:
            f.remove(b)
        out.append(np.array([a if x == b else x for x in f]))
    return out, P


def test_vertex_split_undoes_an_edge_collapse():
    """A valence-6 vertex between two triangles (a collapsed grid edge) is split back into two
    valence-4 vertices; the new vertex takes the unused index, the vertex array keeps its size."""
    faces, P = torus_grid()
    nv, i, j = 12, 6, 4
    a, b = i * nv + j, (i + 1) * nv + j  # a toroidal grid edge
    faces, P = _collapsed_edge(faces, P, a, b)
    assert defects(faces) == (1, 2, 0)
    kept, _ = reduce_irregular(faces, P, np.zeros(len(P), bool), split_vertices=False)
    out, P2 = reduce_irregular(faces, P, np.zeros(len(P), bool))
    assert defects(kept) != (0, 0, 0)  # the other operations alone cannot undo it
    assert defects(out) == (0, 0, 0) and len(out) == len(torus_grid()[0])
    assert len(P2) == len(P)
    assert len(np.unique(np.concatenate(out))) == len(P)  # the unused index came back
    assert np.isfinite(P2).all()


def test_vertex_split_keeps_protected_vertices():
    faces, P = torus_grid()
    nv, i, j = 12, 6, 4
    a, b = i * nv + j, (i + 1) * nv + j
    faces, P = _collapsed_edge(faces, P, a, b)
    protected = np.zeros(len(P), bool)
    protected[a] = True
    out, P2 = reduce_irregular(faces, P, protected)
    assert np.array_equal(P2[a], P[a])
    assert sum(len(f) for f in out if a in f) == sum(len(f) for f in faces if a in f)


def test_glide_brings_two_dislocations_together():
    """A strip of five sheared cells ends in two dislocations (a valence-3 and a valence-5 vertex
    each) three cells apart: no single operation or pair of operations cancels them, the
    defect-neutral moves that bring them together do."""
    faces, P = torus_grid()
    faces = list(faces)
    sheared = [(28, 27, 39, 51), (51, 63, 40, 28), (63, 75, 52, 40), (75, 87, 64, 52),
               (87, 88, 76, 64)]  # fmt: skip
    for k, f in zip((27, 39, 51, 63, 75), sheared, strict=True):
        faces[k] = np.array(f)
    assert defects(faces) == (4, 0, 0)
    stuck, _ = reduce_irregular(faces, P, np.zeros(len(P), bool), glide_rounds=0)
    out, P2 = reduce_irregular(faces, P, np.zeros(len(P), bool))
    assert defects(stuck) == (4, 0, 0)
    assert defects(out) == (0, 0, 0) and len(out) == len(faces)
    assert np.array_equal(P2, P)  # rotations only: no vertex moved


def test_large_polygons_may_have_reflex_corners_but_no_spikes():
    from crossgen.quad.topology import _corner_ok

    ell = np.array([[0, 0, 0], [2, 0, 0], [2, 1, 0], [1, 1, 0], [1, 2, 0], [0, 2, 0]], float)
    assert _corner_ok(ell, True) and not _corner_ok(ell)  # one reflex corner at (1, 1)
    spike = ell.copy()
    spike[3] = [4.0, 1.05, 0.0]  # a corner of about 2.4 degrees there
    spike[4] = [1.0, 1.1, 0.0]
    assert not _corner_ok(spike, True)
    assert not _corner_ok(np.zeros((6, 3)), True)  # degenerate


def _candidates_reference(mesh, protected, verts=None):
    """The candidate scan as it was before 2026-12-17 (``any`` over generators), for the test
    of the rewritten conditions."""
    if verts is None:
        fids, vids = list(mesh.faces), list(mesh.vf)
    else:
        fids = sorted({g for v in verts for g in mesh.vf.get(v, ())})
        vids = sorted({x for g in fids for x in mesh.faces[g]})
    out, edges = [], set()
    for fid in fids:
        f = mesh.faces[fid]
        n = len(f)
        if n != 4:
            for k in range(n):
                edges.add((min(f[k], f[(k + 1) % n]), max(f[k], f[(k + 1) % n])))
            if n >= 6:
                out.extend(("split", fid, k) for k in range(n))
        elif any(len(mesh.vf[x]) != 4 for x in f):
            out.extend([("diagonal", fid, 0), ("diagonal", fid, 1)])
    for v in vids:
        fs = mesh.vf[v]
        if len(fs) and len(fs) != 4:
            for w in mesh.neighbours(v, [mesh.faces[g] for g in fs]):
                edges.add((min(v, w), max(v, w)))
    if mesh.split_vertices:
        for v in vids:
            k = len(mesh.vf[v])
            if protected[v] or k < 4:
                continue
            if k > 4 or any(len(mesh.faces[g]) < 4 for g in mesh.vf[v]):
                out.extend(
                    ("vsplit", v, i, j) for i in range(k) for j in range(i + 2, k - 1 + (i > 0))
                )
    for a, b in sorted(edges):
        if not (protected[a] or protected[b]):
            out.extend([("collapse", a, b), ("remove", a, b), ("rotate", a, b, 1),
                        ("rotate", a, b, -1)])  # fmt: skip
    return out


@pytest.mark.parametrize("split", [False, True])
def test_candidate_scan_matches_the_reference(split):
    from crossgen.quad.topology import _candidates, _Mesh

    faces, P = torus_grid()
    a, b, c, d = faces[30]
    e, f, g, h = faces[100]
    # two triangles: valence-5 and valence-3 corners, quads next to them
    faces = faces[:30] + [np.array([a, b, c]), np.array([a, c, d])] + faces[31:]
    mesh = _Mesh(faces, P.copy())
    mesh.split_vertices = split
    protected = [False] * len(P)
    protected[int(e)] = True
    for verts in (None, {int(a)}, {int(c), int(f)}):
        assert _candidates(mesh, protected, verts) == _candidates_reference(mesh, protected, verts)
    assert any(op[0] == "diagonal" for op in _candidates(mesh, protected))
    assert any(op[0] == "vsplit" for op in _candidates(mesh, protected)) == split


def test_row_mean_is_bitwise_numpy_mean():
    from crossgen.quad.topology import _mean

    rng = np.random.default_rng(3)
    P = rng.normal(size=(50, 3)) * rng.uniform(1e-3, 1e3, size=(50, 1))
    for k in range(1, 12):
        rows = list(rng.integers(0, 50, size=k))
        assert np.array_equal(_mean(P, rows), P[rows].mean(axis=0))


def test_spare_index_is_least_unprotected_free_one():
    from crossgen.quad.topology import _Mesh, _spare

    faces, P = torus_grid()
    P = np.vstack([P, np.zeros((5, 3))])  # indices 288-292 have no faces
    m = len(P) - 5
    for prot in ([], [m], [m, m + 1, m + 3], list(range(m, m + 5))):
        protected = [False] * len(P)
        for x in prot:
            protected[x] = True
        mesh = _Mesh(faces, P, protected)
        spare = [x for x in mesh.free if not protected[x]]
        assert _spare(mesh) == (min(spare) if spare else None)


def _same_try(t1, t2) -> bool:
    """Two results of ``_try`` (``None`` or ``(delta, (removed, added, gone, pos))``) agree."""
    if t1 is None or t2 is None:
        return t1 is t2
    (d1, (r1, a1, g1, p1)), (d2, (r2, a2, g2, p2)) = t1, t2
    return (d1, r1, a1, g1, sorted(p1)) == (d2, r2, a2, g2, sorted(p2)) and all(
        np.array_equal(p1[v], p2[v]) for v in p1
    )


def _reference_defect_points(mesh, verts):
    """``_defect_points`` as it was before session 15 (no cached centroids)."""
    from crossgen.quad.topology import _mean

    vf, faces, P = mesh.vf, mesh.faces, mesh.P
    pts = [P[v] for v in verts if len(vf.get(v, ())) not in (0, 4)]
    for g in {g for v in verts for g in vf.get(v, ())}:
        if len(faces[g]) != 4:
            pts.append(_mean(P, list(faces[g])))
    return np.array(pts).reshape(-1, 3)


def test_shortcuts_match_the_full_tests(monkeypatch):
    """Along a whole cleanup of the ellipsoid's extracted polygons (with and without protected
    vertices), at every try: the quick defect change equals the built operation's and turns an
    operation down only where building and scoring it would; ``_try`` with the mesh's own flags
    (the shortcuts) returns what it returns with a copy of them (the full tests); the defect
    points with cached centroids and the attraction kernel are the uncached numpy values bit
    for bit, and the rings grown from the cached stars are the sets grown from the faces, in
    the same iteration order (which orders those points)."""
    from crossgen.quad import topology as T

    captured = []
    real = T.reduce_irregular
    monkeypatch.setattr(T, "reduce_irregular", lambda *a, **k: captured.append(a) or real(*a, **k))
    V, F, u = analytic_field("ellipsoid")
    quad_mesh(V, F, u, target_faces=1500, seed=0)
    faces, P, protected = captured[0]

    tried, rejected, points = {}, [0], [0]
    try_, defect_points, capped, grow = T._try, T._defect_points, T._capped_distances, T._grow

    def checked_try(mesh, op, prot, limit=np.inf):
        quick = T._quick_delta(mesh, op)
        built = T._build(mesh, op)
        full = None
        if built is not None and not any(prot[v] for g in built[0] for v in mesh.faces[g]):
            full = T._defect_change(mesh, *built[:3])
        assert full is None if quick is None else quick == -np.inf or full in (None, quick)
        t = try_(mesh, op, prot, limit)
        assert _same_try(t, try_(mesh, op, list(prot), limit))
        tried[op[0]] = tried.get(op[0], 0) + 1
        rejected[0] += quick is None or quick > limit
        return t

    def checked_points(mesh, verts):
        pts = defect_points(mesh, verts)
        assert np.array_equal(pts, _reference_defect_points(mesh, verts))
        ref = np.minimum(np.sqrt(((pts[:, None] - pts[None]) ** 2).sum(axis=2)), 0.05)
        assert np.array_equal(capped(pts, 0.05), ref)
        points[0] += len(pts) > 1
        return pts

    def checked_grow(mesh, verts):
        out = grow(mesh, verts)
        if verts is not None:
            vf, faces = mesh.vf, mesh.faces
            assert list(out) == list({x for v in verts for g in vf.get(v, ()) for x in faces[g]})
        return out

    monkeypatch.setattr(T, "_try", checked_try)
    monkeypatch.setattr(T, "_grow", checked_grow)
    monkeypatch.setattr(T, "_defect_points", checked_points)
    guard = np.asarray(protected).copy()
    guard[::23] = True
    for prot in (protected, guard):
        out, P2 = real([f.copy() for f in faces], P.copy(), prot)
        assert defects(out)[2] == 0
    assert set(tried) == {"collapse", "remove", "rotate", "diagonal", "split", "vsplit"}
    assert rejected[0] > 0.5 * sum(tried.values()) and points[0] > 0
