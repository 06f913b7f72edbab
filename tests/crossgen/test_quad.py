"""Tests of crossgen.quad: pure quads, manifold, closed, oriented, on surface, deterministic."""

from __future__ import annotations

import numpy as np
import pytest

from crossgen import analytic, field, io, metrics
from crossgen.mesh import face_normals
from crossgen.normalize import Normalization
from crossgen.quad import QUAD_FIELD_OPTIONS, quad_field, quad_mesh
from crossgen.quad.scale import conformal_scale
from crossgen.quad.smooth import SurfaceProjector, chord_offset, relax_tangential
from tests.crossgen.quad_shapes import torus, torus_grid

CLOSED = [
    "cad/ForgeScan__abc6.stl",
    "primitive/pmp-data__sphere_low.off",
    "organic/libigl-tests-data__bunny_small.off",
]
OPEN = [
    "primitive/libigl-tests-data__hemisphere.obj",
    "primitive/libigl-tests-data__halftunnel.off",
]
TARGET = 1200


def axis_field(V, F):
    """A cheap cross field: the x axis projected into each face (the y axis near +-x normals).

    Smooth except where it switches axes; enough for the topological invariants tested here
    (the classical field is exercised by the bench and the pipeline tests).
    """
    n = face_normals(V, F)
    axis = np.where(np.abs(n[:, :1]) < 0.8, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    u = axis - n * np.einsum("ij,ij->i", axis, n)[:, None]
    return u / np.linalg.norm(u, axis=1, keepdims=True)


def _load(meshes_dir, name):
    shape = io.load(meshes_dir / name)
    V = Normalization.fit(shape.vertices).apply(shape.vertices)
    return V, shape.faces, axis_field(V, shape.faces)


def _signed_volume(V, F):
    F = F if F.shape[1] == 3 else np.concatenate([F[:, [0, 1, 2]], F[:, [0, 2, 3]]])
    return float(np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum() / 6)


def _open_degree(Q, n):
    E = np.sort(np.stack([Q, np.roll(Q, -1, axis=1)], 2).reshape(-1, 2), axis=1)
    E, count = np.unique(E, axis=0, return_counts=True)
    return np.bincount(E[count == 1].ravel(), minlength=n)


@pytest.fixture(scope="module")
def torus_result():
    V, F, u = torus()
    return (V, F, u), quad_mesh(V, F, u, target_faces=2000, seed=0)


@pytest.mark.parametrize("name", CLOSED)
def test_closed_mesh_gives_closed_oriented_pure_quads(meshes_dir, name):
    V, F, u = _load(meshes_dir, name)
    QV, Q = quad_mesh(V, F, u, target_faces=TARGET, seed=0)
    assert QV.dtype == np.float64 and Q.dtype == np.int64 and Q.shape[1] == 4
    q = metrics.quad_quality(QV, Q, V, F)
    assert q["quad_share"] == 1.0  # every face has four distinct corners
    assert q["non_manifold_edges"] == 0
    assert q["open_edges"] == 0  # closed input -> closed output
    assert q["orientation_consistency"] == 1.0
    # outward like the input: the enclosed volumes agree in sign and roughly in size
    vin, vout = _signed_volume(V, F), _signed_volume(QV, Q)
    assert vin > 0 and 0.8 * vin < vout < 1.2 * vin
    assert 0.6 * TARGET < len(Q) < 1.6 * TARGET
    assert q["chamfer"] < 0.01


@pytest.mark.parametrize("name", OPEN)
def test_open_mesh_keeps_closed_boundary_loops(meshes_dir, name):
    V, F, u = _load(meshes_dir, name)
    QV, Q = quad_mesh(V, F, u, target_faces=TARGET, seed=0)
    q = metrics.quad_quality(QV, Q, V, F)
    assert q["quad_share"] == 1.0 and q["non_manifold_edges"] == 0
    assert q["orientation_consistency"] == 1.0
    deg = _open_degree(Q, len(QV))
    assert deg.sum() > 0  # the boundary is kept open
    assert set(np.unique(deg[deg > 0])) <= {2, 4}  # loops close (4 only at a pinch)
    # boundary vertices lie on the input's boundary curves
    proj = SurfaceProjector(V, F, np.zeros((0, 2), np.int64))
    on_b = np.flatnonzero(deg > 0)
    dist = np.linalg.norm(proj.to_surface(QV[on_b]) - QV[on_b], axis=1)
    assert dist.max() < 1e-6
    # outward like the input: each quad's normal agrees with the closest input face
    centre = QV[Q].mean(axis=1)
    qn = np.cross(QV[Q[:, 2]] - QV[Q[:, 0]], QV[Q[:, 3]] - QV[Q[:, 1]])
    qn /= np.linalg.norm(qn, axis=1, keepdims=True)
    nearest = np.argmin(((V[F].mean(axis=1)[None] - centre[:200, None]) ** 2).sum(-1), axis=1)
    agree = np.einsum("ij,ij->i", qn[:200], face_normals(V, F)[nearest])
    assert np.mean(agree > 0) > 0.95


def test_features_are_kept(meshes_dir):
    """Vertices of the CAD part sit on its sharp edges, and the sharp edges carry vertices."""
    V, F, u = _load(meshes_dir, "cad/ForgeScan__abc6.stl")
    QV, Q = quad_mesh(V, F, u, target_faces=TARGET, seed=0)
    from crossgen.quad.prepare import feature_edges

    feat = feature_edges(V, F, 45.0)
    assert len(feat) > 0
    curves = SurfaceProjector(V, F, feat)
    h = np.median(np.linalg.norm(QV[Q[:, 1]] - QV[Q[:, 0]], axis=1))
    # samples along the sharp edges are close to some output vertex
    t = np.linspace(0, 1, 5)[:, None, None]
    samples = (V[feat[:, 0]][None] * (1 - t) + V[feat[:, 1]][None] * t).reshape(-1, 3)
    from scipy.spatial import cKDTree

    gap, _ = cKDTree(QV).query(samples)
    assert np.quantile(gap, 0.9) < 0.75 * h
    # output vertices near a sharp edge lie on it (face centres of quads straddling an edge
    # the field does not follow are the exception)
    d = np.linalg.norm(curves.to_curves(QV) - QV, axis=1)
    near = d < 0.1 * h
    assert near.sum() > 20 and np.mean(d[near] < 1e-9) > 0.9


def test_torus_principal_field_gives_near_regular_grid(torus_result):
    (V, F, u), (QV, Q) = torus_result
    q = metrics.quad_quality(QV, Q)
    assert q["quad_share"] == 1.0 and q["open_edges"] == 0 and q["non_manifold_edges"] == 0
    # a torus has Euler characteristic 0: V - E + F of the quad mesh must be 0
    E = np.unique(np.sort(np.stack([Q, np.roll(Q, -1, 1)], 2).reshape(-1, 2), 1), axis=0)
    assert len(np.unique(Q)) - len(E) + len(Q) == 0
    assert q["singular_vertices"] <= 0.03 * q["vertices"]
    assert q["jacobian_ratio"] > 0.85 and q["angle_distortion_deg"] < 10.0


def test_quad_field_is_the_smoothest_field_and_gives_fewer_singular_vertices():
    """Blobs: the quad mesher's field is the smoothest one (8 singularities, the
    Poincare-Hopf minimum of a sphere, against the curvature field's 24), and its quads are
    closed, manifold, oriented pure quads with fewer singular vertices and a higher JR."""
    s = analytic.make_shape("blobs", faces=8000, seed=0)
    V, F = np.asarray(s.V, np.float64), np.asarray(s.F)
    u = quad_field(V, F)
    assert np.array_equal(u, field.classical_cross_field(V, F, **QUAD_FIELD_OPTIONS))
    default = field.classical_cross_field(V, F)
    ids, index = field.singularities(V, F, u)
    assert len(ids) == 8 and np.all(index == 1)
    assert len(field.singularities(V, F, default)[0]) > 16
    q, q0 = (
        metrics.quad_quality(*quad_mesh(V, F, w, target_faces=1500, seed=0), V, F)
        for w in (u, default)
    )
    assert q["quad_share"] == 1.0 and q["non_manifold_edges"] == 0 and q["open_edges"] == 0
    assert q["orientation_consistency"] == 1.0
    assert q["singular_vertices"] < q0["singular_vertices"]
    assert q["jacobian_ratio"] > q0["jacobian_ratio"]


def test_quad_field_on_a_torus_falls_back_to_the_curvature_field():
    """A torus's smoothest field has singularities (degenerate eigenvectors); the quad field
    is then the default one, without any, and the quad mesh a regular grid."""
    V, F, _ = torus(nu=90, nv=36)
    smoothest = field.classical_cross_field(V, F, **QUAD_FIELD_OPTIONS)
    assert len(field.singularities(V, F, smoothest)[0]) > 0
    u = quad_field(V, F)
    assert np.array_equal(u, field.classical_cross_field(V, F))
    assert len(field.singularities(V, F, u)[0]) == 0
    # a given default field is the one compared (not as few singularities: the smoothest stays)
    assert np.array_equal(quad_field(V, F, default=smoothest), smoothest)
    QV, Q = quad_mesh(V, F, u, target_faces=800, seed=0)
    q = metrics.quad_quality(QV, Q)
    assert q["quad_share"] == 1.0 and q["open_edges"] == 0 and q["non_manifold_edges"] == 0
    assert q["singular_vertices"] == 0


def test_quad_edges_follow_the_field(torus_result):
    (V, F, u), (QV, Q) = torus_result
    d = QV[Q[:, 1]] - QV[Q[:, 0]]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    c = QV[Q].mean(axis=1)
    ang = np.arctan2(c[:, 1], c[:, 0])
    toroidal = np.stack([-np.sin(ang), np.cos(ang), np.zeros_like(ang)], -1)
    cos = np.abs(np.einsum("ij,ij->i", d, toroidal))
    aligned = np.maximum(cos, np.sqrt(np.clip(1 - cos**2, 0, 1)))  # along u or along n x u
    assert np.median(aligned) > np.cos(np.radians(5.0))


def test_conformal_scale_on_torus_is_log_radius():
    V, F, u = torus(nu=120, nv=48)
    phi = conformal_scale(V, F, u)
    rho = np.linalg.norm(V[:, :2], axis=1)
    slope = np.polyfit(np.log(rho), phi, 1)[0]
    assert abs(slope - 1.0) < 0.05
    rotated = conformal_scale(V, F, np.cross(face_normals(V, F), u))  # another representative
    assert np.allclose(rotated, phi, atol=1e-8)
    # the factorisation on the helper thread, and the edge table handed back: the same
    from crossgen.quad.edges import edge_table

    two, table = conformal_scale(V, F, u, threads=2, return_table=True)
    assert np.array_equal(two, phi)
    assert all(np.array_equal(a, b) for a, b in zip(table, edge_table(F), strict=True))


def test_deterministic_given_seed():
    V, F, u = torus(nu=90, nv=36)
    a = quad_mesh(V, F, u, target_faces=500, seed=3)
    b = quad_mesh(V, F, u, target_faces=500, seed=3)
    assert np.array_equal(a[1], b[1]) and np.array_equal(a[0], b[0])


def test_parallel_sweeps_match_serial():
    V, F, u = torus(nu=300, nv=80)  # 24k vertices: level 0 takes the parallel kernel
    a = quad_mesh(V, F, u, target_faces=400, seed=1)
    b = quad_mesh(V, F, u, target_faces=400, seed=1, parallel=True)
    assert np.array_equal(a[1], b[1]) and np.allclose(a[0], b[0])


def test_edge_length_sets_density():
    V, F, u = torus(nu=90, nv=36)
    QV, Q = quad_mesh(V, F, u, edge_length=0.1, seed=0)
    h = np.linalg.norm(QV[Q] - QV[np.roll(Q, -1, axis=1)], axis=2)
    assert 0.07 < np.median(h) < 0.14


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"u": np.zeros((3, 3))}, "cross field u"),
        ({"target_faces": 0}, "target_faces"),
        ({"edge_length": -1.0}, "edge_length"),
    ],
)
def test_bad_input_raises(kwargs, message):
    V, F, u = torus(nu=30, nv=12)
    args = {"u": u, **kwargs}
    with pytest.raises(ValueError, match=message):
        quad_mesh(V, F, args.pop("u"), **args)


def test_bad_faces_raise():
    V, F, u = torus(nu=30, nv=12)
    with pytest.raises(ValueError, match="out of range"):
        quad_mesh(V, F + len(V), u)
    with pytest.raises(ValueError, match="finite"):
        bad = V.copy()
        bad[0, 0] = np.nan
        quad_mesh(bad, F, u)


def _grid_on_torus():
    """A coarse regular quad grid on the fine triangle torus (vertices projected onto it)."""
    V, F, _ = torus()
    faces, P = torus_grid(nu=40, nv=16)
    proj = SurfaceProjector(V, F, np.zeros((0, 2), np.int64))
    return V, F, proj, np.array(faces), proj.to_surface(P)


def test_chord_offset_lets_quads_straddle_the_surface():
    V, F, proj, Q, P = _grid_on_torus()
    before = metrics.chamfer_distance(P, Q, V, F)
    moved = chord_offset(P, Q, proj, np.ones(len(P), bool), 0.7)
    assert metrics.chamfer_distance(moved, Q, V, F) < 0.6 * before
    step = np.linalg.norm(moved - P, axis=1)
    edge = np.linalg.norm(P[Q[:, 1]] - P[Q[:, 0]], axis=1).min()
    assert 0 < step.max() <= 0.1 * 2 * edge  # along the normal, capped by the edge length
    assert np.array_equal(chord_offset(P, Q, proj, np.zeros(len(P), bool)), P)
    # vertices on open edges stay on the surface: drop a strip of quads, offset the rest
    cut = Q[16:]
    rim = _open_degree(cut, len(P)) > 0
    kept = chord_offset(P, cut, proj, np.ones(len(P), bool))
    assert rim.sum() == 2 * 16 and np.array_equal(kept[rim], P[rim])
    assert not np.allclose(kept[~rim], P[~rim])


def test_relax_tangential_restores_a_perturbed_grid():
    V, F, proj, Q, P = _grid_on_torus()
    rng = np.random.default_rng(0)
    noisy = proj.to_surface(P + rng.normal(0.0, 0.02, P.shape))
    free = np.ones(len(P), bool)
    free[:5] = False
    relaxed = relax_tangential(noisy, Q, proj, free)
    regular = metrics.quad_quality(P, Q)["angle_distortion_deg"]
    perturbed = metrics.quad_quality(noisy, Q)["angle_distortion_deg"]
    after = metrics.quad_quality(relaxed, Q)["angle_distortion_deg"]
    assert perturbed > 3 * regular and after < regular + 0.2 * (perturbed - regular)
    assert np.array_equal(relaxed[:5], noisy[:5])
    assert np.linalg.norm(proj.to_surface(relaxed) - relaxed, axis=1).max() < 1e-9


def test_relax_tangential_later_rounds_match_fresh_factorisations(monkeypatch):
    """The preconditioned conjugate gradients of rounds 2-3 give the direct solves' result."""
    import scipy.sparse.linalg as spla

    V, F, proj, Q, P = _grid_on_torus()
    noisy = proj.to_surface(P + np.random.default_rng(3).normal(0.0, 0.02, P.shape))
    free = np.ones(len(P), bool)
    calls = []
    splu = spla.splu
    monkeypatch.setattr(spla, "splu", lambda *a, **k: calls.append(1) or splu(*a, **k))
    warm = relax_tangential(noisy, Q, proj, free, rounds=3)
    assert len(calls) == 1  # one factorisation, reused
    # a zero tolerance never converges, so every round falls back to its own factorisation
    fresh = relax_tangential(noisy, Q, proj, free, rounds=3, cg_rtol=0.0)
    assert len(calls) == 4
    one = relax_tangential(noisy, Q, proj, free, rounds=1)
    edge = np.linalg.norm(P[Q[:, 1]] - P[Q[:, 0]], axis=1).min()
    assert np.abs(warm - fresh).max() < 1e-8 * edge
    assert np.abs(warm - one).max() > 1e-4 * edge  # the later rounds do move the vertices


def test_quad_edges_match_lexicographic_unique():
    from crossgen.quad.cleanup import split_to_quads
    from crossgen.quad.edges import quad_edges

    _, _, _, Q, P = _grid_on_torus()
    Q = Q[np.random.default_rng(4).permutation(len(Q))]
    E, count = quad_edges(Q)
    key = np.sort(np.stack([Q, np.roll(Q, -1, axis=1)], 2).reshape(-1, 2), axis=1)
    want, want_count = np.unique(key, axis=0, return_counts=True)
    assert np.array_equal(E, want) and np.array_equal(count, want_count)
    assert (count == 2).all()  # a closed grid
    QV, Q2, ends, _ = split_to_quads(list(Q[:50]), P)
    assert np.array_equal(ends, np.unique(np.sort(ends, axis=1), axis=0))
    mids = QV[len(P) : len(P) + len(ends)]
    assert np.allclose(mids, 0.5 * (P[ends[:, 0]] + P[ends[:, 1]]))
    assert len(Q2) == 200


def test_cut_large_polygons_leaves_quads_and_cuts_an_octagon():
    from crossgen.quad.cleanup import cut_large_polygons

    ang = np.arange(8) * np.pi / 4
    P = np.stack([np.cos(ang), np.sin(ang), np.zeros(8)], axis=1)
    P = np.vstack([P, [[2.0, 0.0, 0.0], [2.0, 1.0, 0.0]]])
    quad = np.array([0, 8, 9, 1])
    out = cut_large_polygons([np.arange(8), quad], P)
    assert [len(f) for f in out] == [4, 4, 4, 4] and all(f.dtype == np.int64 for f in out)
    assert np.array_equal(out[-1], quad)

    def edges(faces):
        pairs = (zip(f, np.roll(f, -1), strict=True) for f in faces)
        return {tuple(sorted((int(a), int(b)))) for pair in pairs for a, b in pair}

    ring = edges([np.arange(8)])
    cut = edges(out[:3])
    assert ring <= cut and len(cut - ring) == 2  # two new diagonals inside the octagon
    # nothing to cut: the faces come back as they are
    again = cut_large_polygons([quad, np.array([1, 9, 2])], P)
    assert [f.tolist() for f in again] == [quad.tolist(), [1, 9, 2]]


def test_cut_large_polygons_cuts_a_hexagon_only_where_no_singular_vertex_is_added():
    from crossgen.quad.cleanup import cut_large_polygons

    ang = np.arange(6) * np.pi / 3
    P = np.vstack([np.stack([np.cos(ang), np.sin(ang), np.zeros(6)], axis=1), np.eye(3) * 5])
    hexagon = np.arange(6)

    def with_valences(valence):  # the hexagon plus triangles on far points, one per extra face
        extra = [np.array([v, 6, 7]) for v in range(6) for _ in range(valence[v] - 1)]
        return [hexagon, *extra]

    # corners 1 and 4 of valence 3: the cut between them makes both regular
    out = cut_large_polygons(with_valences([4, 3, 4, 4, 3, 4]), P)
    quads = [f for f in out if len(f) == 4 and 6 not in f]
    assert len(quads) == 2
    cut = {frozenset(f.tolist()) for f in quads}
    assert cut == {frozenset({1, 2, 3, 4}), frozenset({4, 5, 0, 1})}
    # every corner regular: any cut gives two valence-5 corners, so the hexagon stays whole
    # (one valence-6 centre after the split)
    out = cut_large_polygons(with_valences([4] * 6), P)
    assert [f.tolist() for f in out if 6 not in f] == [hexagon.tolist()]


def test_quad_mesh_runs_blas_on_one_thread_and_restores_it(monkeypatch):
    from threadpoolctl import threadpool_info, threadpool_limits

    from crossgen.quad import smooth

    def blas_threads():
        return max(i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas")

    seen = []
    relax = smooth.relax_tangential

    def spy(*args, **kwargs):
        seen.append(blas_threads())
        return relax(*args, **kwargs)

    monkeypatch.setattr(smooth, "relax_tangential", spy)
    V, F, u = torus(nu=90, nv=36)
    with threadpool_limits(limits=2, user_api="blas"):
        before = blas_threads()
        QV, Q = quad_mesh(V, F, u, target_faces=500, seed=3)
        after = blas_threads()
    assert seen == [1] and before == after == 2
    assert len(Q) > 300


def test_scatter_add_matches_add_at_bit_for_bit():
    from crossgen.quad.smooth import scatter_add

    rng = np.random.default_rng(5)
    index = rng.integers(0, 50, 4000)
    values = rng.normal(size=(4000, 3)) * 10.0 ** rng.integers(-8, 8, (4000, 1))
    want = np.zeros((60, 3))
    np.add.at(want, index, values)
    got = scatter_add(index, values, 60)
    assert got.shape == (60, 3) and np.array_equal(got, want)
    assert (got[50:] == 0).all() and np.abs(got).max() > 1e6


def test_two_threads_give_the_same_mesh(monkeypatch):
    from crossgen.quad import position

    calls = []
    part = position._sweep_part
    monkeypatch.setattr(position, "_sweep_part", lambda *a: calls.append(a[-2:]) or part(*a))
    V, F, u = torus(nu=300, nv=80)  # 24k vertices: level 0's phases are shared
    a = quad_mesh(V, F, u, target_faces=400, seed=1, threads=1)
    assert not calls
    b = quad_mesh(V, F, u, target_faces=400, seed=1, threads=2)
    assert calls  # the threaded sweep ran
    assert np.array_equal(a[1], b[1]) and np.array_equal(a[0], b[0])


def test_threaded_projection_equals_the_serial_one():
    V, F, _ = torus(nu=120, nv=48)
    rng = np.random.default_rng(2)
    X = V[rng.integers(0, len(V), 9000)] + rng.normal(0.0, 0.02, (9000, 3))
    one = SurfaceProjector(V, F, np.zeros((0, 2), np.int64), threads=1)
    two = SurfaceProjector(V, F, np.zeros((0, 2), np.int64), threads=2)
    ref = one.to_surface(X)
    assert np.array_equal(two.to_surface(X), ref)
    assert np.array_equal(two.tri_grid.query(X, 8, threads=2), one.tri_grid.query(X, 8))
    assert np.abs(ref - X).max() > 1e-3  # the points moved onto the surface


def test_run_chunks_covers_every_item_once_and_raises_the_helpers_error():
    from crossgen.quad.threads import resolve, run_chunks

    for threads in (1, 2):
        for n in (0, 100, 10_000, 12_345):
            seen = np.zeros(n, dtype=np.int64)
            parts = []

            def add(lo, hi, seen=seen, parts=parts):
                seen[lo:hi] += 1
                parts.append(hi - lo)

            run_chunks(add, n, threads)
            assert (seen == 1).all()
            assert len(parts) == (0 if n == 0 else 1 if n <= 256 else 16)

    def fail(lo, hi):
        if lo >= 5000:
            raise RuntimeError("chunk failed")

    with pytest.raises(RuntimeError, match="chunk failed"):
        run_chunks(fail, 10_000, 2)
    assert resolve(1) == 1 and resolve(8) == 2 and resolve(None) in (1, 2)
    with pytest.raises(ValueError):
        resolve(0)


def test_a_job_the_helper_has_not_started_runs_on_the_caller():
    import threading

    from crossgen.quad import threads

    gate = threading.Event()
    busy = threads.submit(gate.wait, 10.0)  # holds the helper
    waiting = threads.submit(threading.get_ident)
    assert waiting.result() == threading.get_ident()  # run here, not on the helper
    gate.set()
    assert busy.result() is True
    started = threads.submit(threading.get_ident)
    assert started._future.result(timeout=10.0) != threading.get_ident()  # on the helper
    assert started.result() == started._future.result()
    threads._after_fork()  # as in a forked child: a new pool on need
    assert threads._POOL is None
    assert threads.submit(lambda: 7).result() == 7


def test_default_threads_follow_the_free_cores(monkeypatch):
    from crossgen.quad import threads

    monkeypatch.setattr(threads, "available_cores", lambda: 2)
    for busy, expected in ((0, 2), (1, 1), (3, 1), (None, 2)):
        monkeypatch.setattr(threads, "other_runnable", lambda busy=busy: busy)
        assert threads.resolve(None) == expected
    monkeypatch.setattr(threads, "available_cores", lambda: 1)
    monkeypatch.setattr(threads, "other_runnable", lambda: 0)
    assert threads.resolve(None) == 1
    assert threads.resolve(2) == 2  # an explicit count is kept
