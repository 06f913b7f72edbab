"""The quad pipeline's sped-up parts against references: min-cost flow, hierarchy, scale."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linprog

from crossgen.quad.flow import min_cost_flow


def _lp_optimum(n, tail, head, cap, cost, supply) -> float:
    A = np.zeros((n, len(tail)))
    A[tail, np.arange(len(tail))] += 1.0
    A[head, np.arange(len(tail))] -= 1.0
    lp = linprog(cost, A_eq=A, b_eq=supply, bounds=list(zip(np.zeros(len(cap)), cap, strict=True)))
    assert lp.status == 0
    return float(lp.fun)


def _check_flow(n, tail, head, cap, cost, supply, flow) -> None:
    assert ((flow >= 0) & (flow <= cap)).all()
    balance = np.zeros(n, dtype=np.int64)
    np.add.at(balance, tail, flow)
    np.add.at(balance, head, -flow)
    assert (balance == supply).all()
    assert flow @ cost == pytest.approx(_lp_optimum(n, tail, head, cap, cost, supply), abs=1e-6)


def _grid_network(rng, nx, ny, units, hub=False):
    """Both directions of every grid link (unit capacity, cost 50-150, some zero), charges far
    apart, and optionally a hub node linked to many grid nodes (as the quad flow's free node)."""
    idx = np.arange(nx * ny).reshape(ny, nx)
    pairs = np.concatenate(
        [np.stack([idx[:, :-1].ravel(), idx[:, 1:].ravel()], 1),
         np.stack([idx[:-1].ravel(), idx[1:].ravel()], 1)]
    )  # fmt: skip
    tail = np.concatenate([pairs[:, 0], pairs[:, 1]])
    head = np.concatenate([pairs[:, 1], pairs[:, 0]])
    n = nx * ny
    if hub:
        hub_links = rng.choice(n, 100, replace=False)
        tail = np.concatenate([tail, hub_links, np.full(100, n)])
        head = np.concatenate([head, np.full(100, n), hub_links])
        n += 1
    cost = rng.integers(50, 150, len(tail))
    cost[rng.random(len(tail)) < 0.05] = 0
    cap = np.ones(len(tail), dtype=np.int64)
    cap[rng.random(len(tail)) < 0.1] = 2
    nodes = rng.choice(nx * ny, 2 * units, replace=False)
    supply = np.zeros(n, dtype=np.int64)
    supply[nodes[:units]] = 1
    supply[nodes[units:]] = -1
    return n, tail, head, cap, cost, supply


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("ratio", [0.0, 0.3, 1e9])
def test_min_cost_flow_optimal_on_grids(seed, ratio):
    rng = np.random.default_rng(seed)
    n, tail, head, cap, cost, supply = _grid_network(rng, 14, 11, units=9, hub=seed % 2 == 1)
    stats = {}
    flow = min_cost_flow(n, tail, head, cap, cost, supply, refresh_ratio=ratio, stats=stats)
    _check_flow(n, tail, head, cap, cost, supply, flow)
    assert stats["searches"] == 9  # one search per unit of supply
    assert 1 <= stats["refreshes"] <= 9
    if ratio == 0.0:
        assert stats["refreshes"] == 9


@pytest.mark.parametrize("seed", range(6))
def test_min_cost_flow_optimal_with_multi_unit_supplies(seed):
    """Random sparse graphs with zero-cost cycles, parallel arcs and supplies above one."""
    rng = np.random.default_rng(100 + seed)
    n, m = 40, 200
    tail = rng.integers(0, n, m)
    head = rng.integers(0, n, m)
    keep = tail != head
    tail, head = tail[keep], head[keep]
    cap = rng.integers(1, 5, len(tail))
    cost = rng.integers(0, 6, len(tail))  # many ties and zero-cost cycles
    f = rng.integers(0, 2, len(tail)) * cap
    supply = np.zeros(n, dtype=np.int64)
    np.add.at(supply, tail, f)
    np.add.at(supply, head, -f)
    flow = min_cost_flow(n, tail, head, cap, cost, supply)
    _check_flow(n, tail, head, cap, cost, supply, flow)


def test_min_cost_flow_disconnected_components_and_infeasible():
    # two separate paths 0 -> 1 -> 2 and 3 -> 4, each with its own unit
    tail, head = np.array([0, 1, 3]), np.array([1, 2, 4])
    flow = min_cost_flow(5, tail, head, [1, 1, 1], [2, 3, 4], [1, 0, -1, 1, -1])
    assert flow.tolist() == [1, 1, 1]
    with pytest.raises(ValueError, match="cannot reach"):
        min_cost_flow(5, tail, head, [1, 1, 1], [2, 3, 4], [1, 0, 0, -1, 0])


def _blob_field():
    from crossgen import analytic, field
    from crossgen.quad import _tangent_field, prepare

    shape = analytic.make_shape("blobs", faces=3000, seed=1)
    V, F, _ = prepare.weld(shape.V, shape.F)
    return V, F, _tangent_field(V, F, field.classical_cross_field(V, F))


def test_rotation_rate_fit_matches_dense_least_squares():
    from crossgen import mesh
    from crossgen.quad import scale

    V, F, u = _blob_field()
    n = mesh.face_normals(V, F)
    W = scale._rotation_rate(V, F, u, n)
    # reference: per face, the regularised normal equations of its inner edges, np.linalg.solve
    E, ef, count = mesh.edge_faces(F)
    inner = np.flatnonzero(count == 2)
    f, g = ef[inner, 0], ef[inner, 1]
    e = V[E[inner, 1]] - V[E[inner, 0]]
    e /= np.linalg.norm(e, axis=1, keepdims=True)
    c = V[F].mean(axis=1)
    d_all = c[g] - c[f]
    reg = 1e-3 * float(np.mean(np.einsum("ij,ij->i", d_all, d_all)))
    rng = np.random.default_rng(0)
    for face in rng.choice(len(F), 40, replace=False):
        rows, rhs = [], []
        for k in np.flatnonzero((f == face) | (g == face)):
            sgn = 1.0 if f[k] == face else -1.0
            a_f, a_g = (np.arctan2(u[t] @ np.cross(n[t], e[k]), u[t] @ e[k]) for t in (f[k], g[k]))
            delta = (a_g - a_f + np.pi / 4) % (np.pi / 2) - np.pi / 4
            rows.append(sgn * (d_all[k] - n[face] * (d_all[k] @ n[face])))
            rhs.append(sgn * delta)
        A = np.array(rows)
        M = A.T @ A + reg * (np.eye(3) + 1e3 * np.outer(n[face], n[face]))
        ref = np.linalg.solve(M, A.T @ np.array(rhs))
        assert np.allclose(W[face], ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())


def test_conformal_scale_solves_the_poisson_system():
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    from crossgen import mesh
    from crossgen.quad import scale

    V, F, u = _blob_field()
    phi = scale.conformal_scale(V, F, u, clamp=10.0)
    n = mesh.face_normals(V, F)
    G = -np.cross(n, scale._rotation_rate(V, F, u, n))
    D, area = scale.gradient_matrix(V, F)
    A3 = sp.diags(np.repeat(area, 3))
    L = (D.T @ A3 @ D).tocsc()
    va = np.bincount(F.ravel(), weights=np.repeat(area / 3.0, 3), minlength=len(V))
    eps = 1e-6 * float(L.diagonal().mean()) / float(va.mean())
    ref = spla.spsolve((L + eps * sp.diags(va)).tocsc(), D.T @ (A3 @ G.reshape(-1)))
    ref -= np.sum(ref * va) / va.sum()
    assert np.ptp(ref) > 0.1  # a field that does need a scale
    assert np.abs(phi - ref).max() < 1e-9


def test_csr_from_edges_sorted_like_lexsort_with_duplicates():
    from crossgen.quad.hierarchy import csr_from_edges

    rng = np.random.default_rng(3)
    E = rng.integers(0, 50, (300, 2))
    E = E[E[:, 0] != E[:, 1]]
    w = rng.random(len(E))
    ptr, idx, ww = csr_from_edges(E, 50, w)
    src = np.concatenate([E[:, 0], E[:, 1]])
    dst = np.concatenate([E[:, 1], E[:, 0]])
    order = np.lexsort((dst, src))
    assert np.array_equal(idx, dst[order])
    assert np.array_equal(ww, np.concatenate([w, w])[order])
    assert np.array_equal(ptr, np.concatenate([[0], np.cumsum(np.bincount(src, minlength=50))]))


def test_downsample_links_are_the_merged_unique_pairs():
    from crossgen.mesh import unique_edges
    from crossgen.quad import hierarchy, prepare

    V, F, u = _blob_field()
    N = np.tile([0.0, 0.0, 1.0], (len(V), 1))
    E, _ = unique_edges(F)
    ptr, idx, w = hierarchy.csr_from_edges(E, len(V))
    rng = np.random.default_rng(0)
    pp, pi = hierarchy.colour_phases(ptr, idx, rng)
    Q = prepare.face_field_to_vertices(V, F, N, u)
    zero = np.zeros_like(V)
    base = hierarchy.Level(
        V, N, prepare.vertex_areas(V, F), ptr, idx, w, pp, pi, np.zeros((0, 2), np.int64), Q,
        zero, zero, np.zeros(len(V)), np.ones(len(V)),
    )  # fmt: skip
    coarse, to_lower = hierarchy.downsample(base, rng)
    cs, cd = to_lower[E[:, 0]], to_lower[E[:, 1]]
    keep = cs != cd
    pairs = np.sort(np.stack([cs[keep], cd[keep]], 1), axis=1)
    pairs, inv = np.unique(pairs, axis=0, return_inverse=True)
    ref = hierarchy.csr_from_edges(pairs, len(coarse.V), np.bincount(inv.ravel()))
    ref_ptr, ref_idx, ref_w = ref
    assert len(coarse.V) < 0.7 * len(V)
    assert np.array_equal(coarse.ptr, ref_ptr) and np.array_equal(coarse.idx, ref_idx)
    assert np.array_equal(coarse.w, ref_w)


def test_feature_edges_are_sharp_plus_open_and_non_manifold_edges():
    from crossgen import field, io, mesh
    from crossgen.bench.quad import MESHES
    from crossgen.quad import prepare

    names = ("cad/common-3d-test-models__fandisk.obj", "organic/libigl-tests-data__camelhead.off")
    for name in names:  # sharp edges; an open boundary
        s = io.load(MESHES / name)
        V, F = s.vertices, s.faces
        E, _, count = mesh.edge_faces(F)
        expected = np.zeros(len(E), dtype=bool)
        expected[field.feature_edges(V, F, 45.0)] = True
        expected |= count != 2
        got = prepare.feature_edges(V, F, 45.0)
        assert expected.sum() > 100
        assert np.array_equal(got, E[expected])
    with pytest.raises(ValueError, match="feature angle"):
        prepare.feature_edges(V, F, 0.0)


def test_edge_table_equals_unique_edges_and_edge_faces():
    from crossgen import mesh
    from crossgen.quad.edges import edge_table

    rng = np.random.default_rng(7)
    meshes = [_blob_field()[1]]
    for _ in range(100):  # small random soups: open, non-manifold and repeated faces
        n = int(rng.integers(3, 25))
        F = rng.integers(0, n, size=(int(rng.integers(1, 50)), 3))
        F = F[(F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 0] != F[:, 2])]
        if len(F):
            meshes.append(np.concatenate([F, F[: len(F) // 4]]))
    non_manifold = 0
    for F in meshes:
        E, FE, ef, count = edge_table(F)
        non_manifold += int((count > 2).sum())
        E_ref, FE_ref = mesh.unique_edges(F)
        _, ef_ref, count_ref = mesh.edge_faces(F)
        assert np.array_equal(E, E_ref) and np.array_equal(FE, FE_ref)
        assert np.array_equal(ef, ef_ref) and np.array_equal(count, count_ref)
    assert non_manifold > 0  # the soups did hold non-manifold edges


def test_sorted_and_unique_pairs_equal_numpy_sorts():
    from crossgen.quad.edges import sorted_pairs, unique_pairs

    rng = np.random.default_rng(11)
    for n in (1, 7, 60):
        src = rng.integers(0, n, 400)
        dst = rng.integers(0, 9, 400)  # many equal pairs: the order must be stable
        order = sorted_pairs(src, dst, n)
        assert np.array_equal(order, np.argsort(src * 9 + dst, kind="stable"))
        ends, inverse = unique_pairs(src, dst, n)
        key, inv = np.unique(src * 9 + dst, return_inverse=True)
        assert np.array_equal(ends, np.stack([key // 9, key % 9], 1))
        assert np.array_equal(inverse, inv.ravel())


def test_weld_equals_unique_rows():
    from crossgen.quad import prepare

    rng = np.random.default_rng(5)
    V = rng.integers(-3, 3, size=(200, 3)) * 1e-9  # many coincident and negative vertices
    V[::3] += 0.3e-9  # within the tolerance: welded onto the grid point
    F = rng.integers(0, 200, size=(300, 3))
    V2, F2, keep = prepare.weld(V, F)
    key = np.round(V / 1e-9).astype(np.int64)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    G = inverse.reshape(-1)[F]
    ok = (G[:, 0] != G[:, 1]) & (G[:, 1] != G[:, 2]) & (G[:, 0] != G[:, 2])
    used, G3 = np.unique(G[ok], return_inverse=True)
    assert len(V2) < 150 and np.array_equal(keep, np.flatnonzero(ok))
    assert np.array_equal(V2, V[first[used]]) and np.array_equal(F2, G3.reshape(-1, 3))


def test_face_field_to_vertices_sums_like_add_at():
    from crossgen import mesh
    from crossgen.quad import prepare

    V, F, u = _blob_field()
    N = mesh.vertex_normals(V, F)
    Q = prepare.face_field_to_vertices(V, F, N, u)
    e1, e2 = prepare.tangent_frames(N)
    w = mesh.face_areas(V, F) + 1e-30
    z = np.zeros(len(V), dtype=np.complex128)
    for k in range(3):
        vi = F[:, k]
        theta = np.arctan2(np.einsum("ij,ij->i", u, e2[vi]), np.einsum("ij,ij->i", u, e1[vi]))
        np.add.at(z, vi, w * np.exp(4j * theta))
    phi = np.angle(z) / 4.0
    assert np.array_equal(Q, e1 * np.cos(phi)[:, None] + e2 * np.sin(phi)[:, None])


def test_min_cost_flow_refuses_costs_beyond_its_heap_keys():
    from crossgen.quad.flow import _KEY_LIMIT

    tail, head = np.array([0, 1]), np.array([1, 2])
    flow = min_cost_flow(3, tail, head, [1, 1], [5, _KEY_LIMIT // 16], [1, 0, -1])
    assert flow.tolist() == [1, 1]
    with pytest.raises(ValueError, match="cost sum"):
        min_cost_flow(3, tail, head, [1, 1], [5, _KEY_LIMIT // 4], [1, 0, -1])


def test_gradient_matrix_and_edge_rotations_equal_the_numpy_expressions():
    import scipy.sparse as sp

    from crossgen import mesh
    from crossgen.quad import scale
    from crossgen.quad.edges import edge_table

    V, F, u = _blob_field()
    n = mesh.face_normals(V, F)
    area = mesh.face_areas(V, F)
    rows, cols, vals = [], [], []
    for k in range(3):
        j, l = F[:, (k + 1) % 3], F[:, (k + 2) % 3]  # noqa: E741
        grad = np.cross(n, V[l] - V[j]) / np.maximum(2.0 * area, 1e-30)[:, None]
        for c in range(3):
            rows.append(3 * np.arange(len(F)) + c)
            cols.append(F[:, k])
            vals.append(grad[:, c])
    ref = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))))
    D, _ = scale.gradient_matrix(V, F)
    assert np.array_equal(D.indptr, ref.indptr) and np.array_equal(D.indices, ref.indices)
    assert np.array_equal(D.data, ref.data)
    E, _, ef, count = edge_table(F)
    inner = np.flatnonzero(count == 2)
    f, g = ef[inner, 0], ef[inner, 1]
    delta, d, dd = scale._edge_rotations(V, F, u, n, E[inner], f, g)
    e = V[E[inner, 1]] - V[E[inner, 0]]
    e /= np.linalg.norm(e, axis=1, keepdims=True)
    dot = lambda a, b: np.einsum("ij,ij->i", a, b)  # noqa: E731
    ang = [np.arctan2(dot(u[t], np.cross(n[t], e)), dot(u[t], e)) for t in (f, g)]
    ref_delta = (ang[1] - ang[0] + np.pi / 4) % (np.pi / 2) - np.pi / 4
    c = V[F].mean(axis=1)
    assert np.allclose(delta, ref_delta, rtol=0, atol=1e-12) and np.abs(delta).max() > 0.1
    assert np.allclose(d, c[g] - c[f], rtol=1e-14, atol=0)
    assert np.allclose(dd, np.einsum("ij,ij->i", d, d), rtol=1e-14, atol=0)


def _relax_lattice_numpy(E, N, Q, O, S, t, anchor, iterations):
    """``lattice.relax_lattice_points`` before its numba setup (numpy expressions, 217ecfe)."""
    from crossgen.quad import lattice

    i, j = E[:, 0], E[:, 1]
    s = 0.5 * (S[i] + S[j])
    D = s[:, None] * (t[:, :1] * Q[i] + t[:, 1:] * np.cross(N[i], Q[i]))
    src, dst = np.concatenate([i, j]), np.concatenate([j, i])
    order = np.argsort(src, kind="stable")
    ptr = np.zeros(len(O) + 1, dtype=np.int64)
    np.cumsum(np.bincount(src, minlength=len(O)), out=ptr[1:])
    C = anchor[:, None] * O
    np.subtract.at(C, src, np.concatenate([D, -D]))
    w = 1.0 / (anchor + np.diff(ptr))
    return lattice._relax_kernel(ptr, dst[order].astype(np.int32), C, w, O.copy(), iterations)


def test_relax_lattice_points_equals_the_numpy_setup():
    from crossgen.quad import lattice, prepare
    from crossgen.quad.edges import edge_table

    V, F, _ = _blob_field()
    E = edge_table(F)[0]
    rng = np.random.default_rng(3)
    N = rng.standard_normal(V.shape)
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    Q = prepare.tangent_frames(N)[0]
    O = V + 0.01 * rng.standard_normal(V.shape)
    S = rng.uniform(0.02, 0.05, len(V))
    t = rng.integers(-2, 3, (len(E), 2))
    anchor = 1e-3 + 10.0 * (rng.random(len(V)) < 0.05)
    E = E[rng.permutation(len(E))]  # edges in any order, both orientations
    flip = rng.random(len(E)) < 0.5
    E[flip] = E[flip, ::-1]
    for iterations in (0, 1, 40):
        ref = _relax_lattice_numpy(E, N, Q, O, S, t, anchor, iterations)
        X = lattice.relax_lattice_points(E, N, Q, O, S, t, anchor, iterations)
        assert np.array_equal(X, ref)
    assert np.abs(X - O).max() > 1e-3  # the sweeps moved the points


@pytest.mark.parametrize("spread", [0.0, 0.01, 0.2, 5.0])
def test_point_grid_neighbours_equal_the_kd_tree(spread):
    from scipy.spatial import cKDTree

    from crossgen.quad.smooth import PointGrid

    V, F, _ = _blob_field()
    C = V[F].mean(axis=1)  # centroids on a surface, as SurfaceProjector's
    rng = np.random.default_rng(4)
    X = V + rng.normal(0.0, spread, V.shape) if spread else V.copy()
    tree = cKDTree(C)
    for spacing, k in [(0.02, 8), (0.005, 8), (0.2, 3), (0.02, 1)]:
        grid = PointGrid(C, spacing)
        _, ref = tree.query(X, k=k)
        assert np.array_equal(grid.query(X, k), np.asarray(ref).reshape(len(X), k))
    lone = PointGrid(C[:5], 0.02)  # fewer points than k
    assert np.array_equal(lone.query(X[:50], 8), cKDTree(C[:5]).query(X[:50], k=5)[1])


def test_tangent_system_equals_the_scipy_blocks():
    import scipy.sparse as sp

    from crossgen.quad import quad_mesh, smooth
    from crossgen.quad.edges import quad_edges
    from crossgen.quad.prepare import tangent_frames

    V, F, u = _blob_field()
    P, Q = quad_mesh(V, F, u, target_faces=400, seed=0)
    E, _ = quad_edges(Q)
    m = len(P)
    A = sp.csr_matrix((np.ones(len(E)), (E[:, 0], E[:, 1])), shape=(m, m))
    A = A + A.T
    L = (sp.diags(np.asarray(A.sum(axis=1)).ravel()) - A).tocsr()
    rng = np.random.default_rng(5)
    N = smooth.quad_vertex_normals(P, Q)
    # as relax_tangential: vertices whose corners cancel (zero normal) never move
    fi = np.flatnonzero((rng.random(m) < 0.8) & (np.linalg.norm(N, axis=1) > 0.5))
    t1, t2 = tangent_frames(N[fi])
    t1[:3], t2[:3] = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0)  # exact zeros in the off-diagonal blocks
    Lff, T = L[fi][:, fi].tocoo(), (t1, t2)
    blocks = [
        [
            sp.csr_matrix(
                (
                    Lff.data * np.einsum("ij,ij->i", T[k][Lff.row], T[j][Lff.col]),
                    (Lff.row, Lff.col),
                ),
                shape=Lff.shape,
            )
            for j in range(2)
        ]
        for k in range(2)
    ]
    ref = sp.bmat(blocks).tocsc() + 0.01 * sp.identity(2 * len(fi), format="csc")
    data, rows, colptr = smooth._tangent_system(L.indptr, L.indices, L.data, fi, t1, t2, 0.01)
    assert np.array_equal(colptr, ref.indptr) and np.array_equal(rows, ref.indices)
    # bit-identical where numpy's einsum sums a row's terms 0 and 2 first, as on this build
    assert np.allclose(data, ref.data, rtol=0.0, atol=1e-15)


def test_bounded_projection_equals_testing_every_candidate():
    from scipy.spatial import cKDTree

    from crossgen.quad import smooth

    V, F, _ = _blob_field()
    proj = smooth.SurfaceProjector(V, F, np.zeros((0, 2), np.int64))
    assert np.array_equal(proj.tri_grid.points, V[F].mean(axis=1))
    rng = np.random.default_rng(6)
    for spread in (0.0, 1e-4, 0.01, 0.3):
        X = V + rng.normal(0.0, spread, V.shape)
        cand = np.asarray(cKDTree(V[F].mean(axis=1)).query(X, k=8)[1], dtype=np.int64)
        every = np.full(len(F), np.inf)  # no bound: every candidate tested
        ref = smooth._project_triangles(X, cand, V, F, proj.tri_grid.points, every)
        assert np.array_equal(proj.to_surface(X), ref)


def test_position_sweep_with_stored_middle_points_equals_the_per_link_solve():
    import numba

    from crossgen.quad import position

    @numba.njit
    def both(V, N, Q, O, S, ptr, idx, M):
        out = np.zeros((len(idx), 2, 2, 3))
        for i in range(len(ptr) - 1):
            for e in range(ptr[i], ptr[i + 1]):
                j = idx[e]
                vi, ni, qi, oi = V[i], N[i], Q[i], O[i]
                vj, nj, qj, oj = V[j], N[j], Q[j], O[j]
                a = position.compat_position_extrinsic_4(
                    (vi[0], vi[1], vi[2]), (ni[0], ni[1], ni[2]), (qi[0], qi[1], qi[2]),
                    (oi[0], oi[1], oi[2]), S[i], (vj[0], vj[1], vj[2]),
                    (nj[0], nj[1], nj[2]), (qj[0], qj[1], qj[2]), (oj[0], oj[1], oj[2]), S[j],
                )  # fmt: skip
                b = position._lattice_pair_near(
                    (M[e, 0], M[e, 1], M[e, 2]), (ni[0], ni[1], ni[2]), (qi[0], qi[1], qi[2]),
                    (oi[0], oi[1], oi[2]), S[i], (nj[0], nj[1], nj[2]), (qj[0], qj[1], qj[2]),
                    (oj[0], oj[1], oj[2]), S[j],
                )  # fmt: skip
                for k in range(2):
                    for c in range(3):
                        out[e, 0, k, c] = a[k][c]
                        out[e, 1, k, c] = b[k][c]
        return out

    from crossgen.quad import hierarchy, prepare
    from crossgen.quad.edges import edge_table

    V, F, _ = _blob_field()
    ptr, idx, _ = hierarchy.csr_from_edges(edge_table(F)[0], len(V))
    rng = np.random.default_rng(7)
    N = rng.standard_normal(V.shape)
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    Q = prepare.tangent_frames(N)[0]
    S = rng.uniform(0.02, 0.05, len(V))
    O = V + 0.03 * rng.standard_normal(V.shape)
    out = both(V, N, Q, O, S, ptr, idx, position._link_middles(V, N, ptr, idx))
    assert np.array_equal(out[:, 0], out[:, 1])


def test_quad_vertex_normals_equal_the_numpy_expression():
    from crossgen.quad import quad_mesh, smooth

    V, F, u = _blob_field()
    P, Q = quad_mesh(V, F, u, target_faces=400, seed=0)
    P = P + 1e-3 * np.random.default_rng(3).standard_normal(P.shape)
    corner = np.concatenate(
        [
            np.cross(P[Q[:, (k + 1) % 4]] - P[Q[:, k]], P[Q[:, (k + 3) % 4]] - P[Q[:, k]])
            for k in range(4)
        ]
    )
    N = np.zeros_like(P)
    np.add.at(N, Q.T.ravel(), corner)
    ref = N / np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-30)
    assert np.array_equal(smooth.quad_vertex_normals(P, Q), ref)
    unused = np.vstack([P, [[9.0, 9.0, 9.0]]])  # a vertex in no quad: a zero normal
    assert np.array_equal(smooth.quad_vertex_normals(unused, Q)[-1], np.zeros(3))


def test_serial_sweep_equals_the_called_update():
    import numba

    from crossgen.quad import hierarchy, position, prepare
    from crossgen.quad.edges import edge_table

    @numba.njit
    def called(V, N, Q, O, S, ptr, idx, w, CO, CQ, COw, phase_ptr, phase_idx, M):
        for c in range(len(phase_ptr) - 1):
            for t in range(phase_ptr[c], phase_ptr[c + 1]):
                position._update_vertex_called(
                    phase_idx[t], V, N, Q, O, S, ptr, idx, w, CO, CQ, COw, M
                )

    V, F, _ = _blob_field()
    ptr, idx, w = hierarchy.csr_from_edges(edge_table(F)[0], len(V))
    rng = np.random.default_rng(11)
    phase_ptr, phase_idx = hierarchy.colour_phases(ptr, idx, rng)
    N = rng.standard_normal(V.shape)
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    Q = prepare.tangent_frames(N)[0]
    S = rng.uniform(0.02, 0.05, len(V))
    CO, CQ = V + 0.01, Q.copy()
    COw = (rng.random(len(V)) < 0.1).astype(np.float64)
    M = position._link_middles(V, N, ptr, idx)
    O1 = V + 0.03 * rng.standard_normal(V.shape)
    O2 = O1.copy()
    args = (ptr, idx, w, CO, CQ, COw, phase_ptr, phase_idx, M)
    for _ in range(3):
        position._sweep_serial(V, N, Q, O1, S, *args)
        called(V, N, Q, O2, S, *args)
    assert np.array_equal(O1, O2)
    assert not np.array_equal(O1, V)


def test_colour_phases_are_the_stable_colour_order_and_independent():
    from crossgen.quad import hierarchy
    from crossgen.quad.edges import edge_table

    V, F, _ = _blob_field()
    ptr, idx, _ = hierarchy.csr_from_edges(edge_table(F)[0], len(V))
    phase_ptr, phase_idx = hierarchy.colour_phases(ptr, idx, np.random.default_rng(4))
    colour = hierarchy._greedy_colouring(
        ptr, idx, np.random.default_rng(4).permutation(len(V)).astype(np.int64)
    )
    assert np.array_equal(phase_idx, np.argsort(colour, kind="stable"))
    assert np.array_equal(phase_ptr[1:], np.cumsum(np.bincount(colour)))
    src = np.repeat(np.arange(len(V)), np.diff(ptr))
    assert len(phase_ptr) > 2 and (colour[src] != colour[idx]).all()


def test_face_geometry_and_angle_vertex_normals_equal_their_numpy_expressions():
    from crossgen import mesh

    V, F, _ = _blob_field()
    V = V + 1e-3 * np.random.default_rng(4).standard_normal(V.shape)
    V = np.vstack([V, [[9.0, 9.0, 9.0]]])  # an isolated vertex: a zero normal
    F = np.vstack([F, [[0, 1, 1]]])  # a degenerate face: a zero face normal
    fn, fa = mesh.face_geometry(V, F)
    cross = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    length = np.linalg.norm(cross, axis=1, keepdims=True)
    unit = np.divide(cross, length, out=np.zeros_like(cross), where=length > 0)
    assert np.array_equal(fn, unit) and np.array_equal(fn, mesh.face_normals(V, F))
    assert np.array_equal(fa, 0.5 * np.linalg.norm(cross, axis=1))
    assert np.array_equal(fa, mesh.face_areas(V, F))
    # the numba pass of the angle weights: np.bincount over corner_angles times the face normals
    w, idx = mesh.corner_angles(V, F), F.reshape(-1)
    total = np.stack([np.bincount(idx, (w * fn[:, [c]]).ravel(), len(V)) for c in range(3)], 1)
    length = np.linalg.norm(total, axis=1, keepdims=True)
    ref = np.divide(total, length, out=np.zeros_like(total), where=length > 0)
    # equal to rounding: numpy's summation order inside corner_angles' norms and dots follows
    # the CPU's SIMD dispatch, so the last bit can differ by machine (1 ulp on some CPUs)
    ulps = dict(rtol=0, atol=4 * np.finfo(float).eps)
    np.testing.assert_allclose(mesh.vertex_normals(V, F), ref, **ulps)
    np.testing.assert_allclose(mesh.vertex_normals(V, F, normals=fn), ref, **ulps)
    assert not ref[-1].any() and not mesh.vertex_normals(V, F)[-1].any()


def _offset_arcs_numpy(first, slot_face, slot_col, sign, turn, free, d, t, super_node):
    """The arcs of consistency._offset_arcs as the numpy expressions it replaces."""
    axis_x, sgn_x = np.array([0, 1, 0, 1]), np.array([1, 1, -1, -1])
    axis_y, sgn_y = np.array([1, 0, 1, 0]), np.array([1, -1, -1, 1])

    def nodes(f, comp, sg, tn):
        axis = (axis_x if comp == 0 else axis_y)[tn]
        return np.where(free[f], 2 * f, 2 * f + axis), (sgn_x if comp == 0 else sgn_y)[tn] * sg

    count = np.diff(first)
    s_sign, s_turn = sign[slot_face, slot_col], turn[slot_face, slot_col]
    one, two = np.flatnonzero(count == 1), np.flatnonzero(count == 2)
    out = [[], [], [], [], []]
    for comp in range(2):
        sa, sb = first[two], first[one]
        na, ga = nodes(slot_face[sa], comp, s_sign[sa], s_turn[sa])
        nb, gb = nodes(slot_face[sa + 1], comp, s_sign[sa + 1], s_turn[sa + 1])
        nc, gc = nodes(slot_face[sb], comp, s_sign[sb], s_turn[sb])
        fb = free[slot_face[sa + 1]]
        free_a = np.concatenate([free[slot_face[sa]], free[slot_face[sb]]])
        free_b = np.concatenate([fb, np.ones(len(one), dtype=bool)])
        node_a, sign_a = np.concatenate([na, nc]), np.concatenate([ga, gc])
        node_b = np.concatenate([nb, np.full(len(one), super_node)])
        sign_b = np.concatenate([np.where(fb, -ga, gb), -gc])
        sign_a = np.where(free_a, -sign_b, sign_a)
        edge = np.concatenate([two, one])
        ok = (sign_a == -sign_b) & ~(free_a & free_b)
        node_a, sign_a, node_b, edge = node_a[ok], sign_a[ok], node_b[ok], edge[ok]
        plus, minus = np.where(sign_a > 0, node_a, node_b), np.where(sign_a > 0, node_b, node_a)
        res, cur = d[edge, comp], t[edge, comp]
        for direction, tail, head in ((1, minus, plus), (-1, plus, minus)):
            ok2 = np.abs(cur + direction) <= 1
            grow = (res * direction + 1.0) ** 2 - res**2
            cost = np.maximum(np.rint(grow[ok2] * 1000.0), 1).astype(np.int64)
            for k, x in enumerate((tail[ok2], head[ok2], cost, edge[ok2] * 2 + comp)):
                out[k].append(x)
            out[4].append(np.full(int(ok2.sum()), direction))
    return [np.concatenate(x) for x in out]


def test_offset_arcs_equal_the_numpy_expressions():
    from crossgen.quad import consistency
    from crossgen.quad.edges import edge_table

    rng = np.random.default_rng(6)
    V, F, _ = _blob_field()
    F = F[rng.random(len(F)) > 0.02]  # holes: boundary edges
    E, FE, _, _ = edge_table(F)
    r = rng.integers(0, 4, len(E)) * (rng.random(len(E)) < 0.1)
    t = rng.integers(-1, 2, size=(len(E), 2))
    d = rng.normal(0.0, 0.4, size=(len(E), 2))
    _, free, sign, turn = consistency.face_charges(F, FE, E, r, t)
    first, slot_face, slot_col = consistency._dual_graph(FE, len(E))
    order = np.argsort(FE.ravel(), kind="stable")
    assert np.array_equal(slot_face, np.repeat(np.arange(len(F)), 3)[order])
    assert np.array_equal(slot_col, np.tile(np.arange(3), len(F))[order])
    assert free.any() and (~free).any()
    args = (first, slot_face, slot_col, sign, turn, free, d, t, 2 * len(F))
    got = consistency._offset_arcs(*args)  # each a list: component 0's arcs, component 1's
    assert all(len(parts) == 2 for parts in got)
    for parts, b in zip(got, _offset_arcs_numpy(*args), strict=True):
        assert np.array_equal(np.concatenate(parts), b)
