"""Consistent lattice offsets: the min-cost flow solver, face charges and the effect on quads."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linprog
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from crossgen import field, metrics, quad
from crossgen.mesh import unique_edges, vertex_normals
from crossgen.quad import consistency, lattice, position, prepare, quad_mesh
from crossgen.quad.flow import min_cost_flow
from crossgen.quad.hierarchy import csr_from_edges
from tests.crossgen.quad_shapes import analytic_field


def _random_network(rng, n=30, m=120):
    tail = rng.integers(0, n, m)
    head = rng.integers(0, n, m)
    keep = tail != head
    tail, head = tail[keep], head[keep]
    cap = rng.integers(1, 4, len(tail))
    cost = rng.integers(0, 20, len(tail))
    supply = np.zeros(n, dtype=np.int64)
    # supplies routed along arcs of a random feasible flow, so a solution exists
    f = rng.integers(0, 2, len(tail)) * cap
    np.add.at(supply, tail, f)
    np.add.at(supply, head, -f)
    return n, tail, head, cap, cost, supply


@pytest.mark.parametrize("seed", range(5))
def test_min_cost_flow_matches_linear_programming(seed):
    n, tail, head, cap, cost, supply = _random_network(np.random.default_rng(seed))
    flow = min_cost_flow(n, tail, head, cap, cost, supply)
    assert ((flow >= 0) & (flow <= cap)).all()
    balance = np.zeros(n, dtype=np.int64)
    np.add.at(balance, tail, flow)
    np.add.at(balance, head, -flow)
    assert (balance == supply).all()
    A = np.zeros((n, len(tail)))
    A[tail, np.arange(len(tail))] += 1.0
    A[head, np.arange(len(tail))] -= 1.0
    lp = linprog(cost, A_eq=A, b_eq=supply, bounds=list(zip(np.zeros(len(cap)), cap, strict=True)))
    assert lp.status == 0
    assert flow @ cost == pytest.approx(lp.fun, abs=1e-6)


def test_min_cost_flow_rejects_bad_input():
    with pytest.raises(ValueError, match="sum to zero"):
        min_cost_flow(2, [0], [1], [1], [1], [1, 0])
    with pytest.raises(ValueError, match="non-negative"):
        min_cost_flow(2, [0], [1], [1], [-1], [1, -1])
    with pytest.raises(ValueError, match="cannot reach"):
        min_cost_flow(2, [1], [0], [1], [1], [1, -1])


def _plane_lattice(rng, nx=14, ny=12, spacing=0.3):
    """A flat grid mesh with an exact lattice: crosses turned by random quarter turns."""
    x, y = np.meshgrid(np.arange(nx) * 0.1, np.arange(ny) * 0.1)
    V = np.stack([x.ravel(), y.ravel(), np.zeros(nx * ny)], axis=1)
    V[:, :2] += rng.uniform(-0.02, 0.02, (len(V), 2))
    idx = np.arange(nx * ny).reshape(ny, nx)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]
    F = np.concatenate([np.stack([a, b, c], -1), np.stack([a, c, d], -1)]).reshape(-1, 3)
    N = vertex_normals(V, F)
    ang = 0.3 + rng.integers(0, 4, len(V)) * np.pi / 2
    Q = np.stack([np.cos(ang), np.sin(ang), np.zeros(len(V))], axis=1)
    S = np.full(len(V), spacing)
    base = np.array([0.05, 0.07, 0.0])
    g0 = np.array([np.cos(0.3), np.sin(0.3), 0.0])
    g1 = np.array([-np.sin(0.3), np.cos(0.3), 0.0])
    k0 = np.round((V - base) @ g0 / spacing)
    k1 = np.round((V - base) @ g1 / spacing)
    O = base + spacing * (k0[:, None] * g0 + k1[:, None] * g1)  # lattice point nearest V
    return V, F, N, Q, O, S


def _combed_lattice(rng, **grid):
    """:func:`_plane_lattice` combed (one frame on the plane), with its edges, face-edge map,
    combed crosses and edge offsets: ``V, F, N, O, S, E, FE, Qc, r, t, d``."""
    V, F, N, Q, O, S = _plane_lattice(rng, **grid)
    E, FE = unique_edges(F)
    ptr, idx, _ = csr_from_edges(E, len(V))
    Qc = consistency.comb(ptr, idx, N, Q)
    r, t, d = consistency.edge_offsets(E, V, N, Qc, O, S)
    return V, F, N, O, S, E, FE, Qc, r, t, d


def test_exact_lattice_has_no_charge_and_a_cut_dislocation_is_repaired(monkeypatch):
    V, F, N, O, S, E, FE, Qc, r, t, d = _combed_lattice(np.random.default_rng(0))
    assert (r == 0).all()  # combed: one frame everywhere on a plane
    charge, free, _, _ = consistency.face_charges(F, FE, E, r, t)
    assert not free.any() and (charge == 0).all()
    # a wrong offset on one interior edge makes its two triangles opposite charges
    inner = np.flatnonzero(np.bincount(FE.ravel(), minlength=len(E)) == 2)
    bad = t.copy()
    bad[inner[len(inner) // 2], 0] += 1
    charge, _, _, _ = consistency.face_charges(F, FE, E, r, bad)
    assert (charge != 0).any(axis=1).sum() == 2 and (charge.sum(axis=0) == 0).all()
    fixed, charged, remaining = consistency.consistent_offsets(F, FE, E, r, bad, d)
    assert charged == 2 and remaining == 0
    assert (fixed == t).all()  # the cheapest repair puts the offset back
    # the two components' arcs built on two threads: the same repair
    jobs = []
    submit = consistency.submit

    def recorded(fn, *a, threads):
        jobs.append((a[0], threads))
        return submit(fn, *a, threads=threads)

    monkeypatch.setattr(consistency, "submit", recorded)
    two = consistency.consistent_offsets(F, FE, E, r, bad, d, threads=2)
    assert jobs == [(1, 2)]  # component 1 went to the helper
    assert np.array_equal(two[0], fixed) and two[1:] == (charged, remaining)
    jobs.clear()
    one = consistency.consistent_offsets(F, FE, E, r, bad, d, threads=1)
    assert jobs == [(1, 1)]  # deferred: run on this thread at its result
    assert np.array_equal(one[0], fixed) and one[1:] == (charged, remaining)


def test_junctions_constrained_in_aligned_frames_on_an_uncombed_plane():
    """Without the comb the random quarter turns leave many junction triangles (no rotation-0
    edge); constrained, they carry no charge on the exact lattice, the dual frames align every
    interior edge of the plane (no singularity), and a cut dislocation is repaired."""
    rng = np.random.default_rng(1)
    V, F, N, Q, O, S = _plane_lattice(rng)
    E, FE = unique_edges(F)
    r, t, d = consistency.edge_offsets(E, V, N, Q, O, S)
    rr = np.where(F == E[FE, 0], r[FE], (4 - r[FE]) % 4)
    junction = (rr != 0).all(axis=1)
    assert junction.sum() > 10
    _, free, _, _ = consistency.face_charges(F, FE, E, r, t)
    assert (free == junction).all()  # by default a junction is free
    charge, free, sign, turn = consistency.face_charges(F, FE, E, r, t, False)
    assert not free.any() and (charge == 0).all()
    first, face, col = consistency._dual_graph(FE, len(E))
    shift = consistency._dual_shifts(FE, first, face, col, sign, turn, free)
    turned = (turn + shift[:, None]) % 4
    two = first[:-1][np.diff(first) == 2]
    a, ca, b, cb = face[two], col[two], face[two + 1], col[two + 1]
    # R^p as the complex unit i^p: the two faces see a change with opposite signs
    za = sign[a, ca] * 1j ** turned[a, ca]
    zb = sign[b, cb] * 1j ** turned[b, cb]
    assert np.allclose(za, -zb)
    assert not np.allclose(sign[a, ca] * 1j ** turn[a, ca], -sign[b, cb] * 1j ** turn[b, cb])
    inner = np.flatnonzero(np.bincount(FE.ravel(), minlength=len(E)) == 2)
    for k in (len(inner) // 3, len(inner) // 2):
        bad = t.copy()
        bad[inner[k], 1] += 1
        fixed, charged, remaining = consistency.consistent_offsets(
            F, FE, E, r, bad, d, constrain_junctions=True
        )
        assert charged == 2 and remaining == 0
        assert (fixed == t).all()


def test_relaxed_points_follow_the_offsets():
    rng = np.random.default_rng(1)
    V, F, N, O, S, E, _, Qc, r, t, d = _combed_lattice(rng)
    noisy = O + rng.normal(0.0, 0.02, O.shape) * [1, 1, 0]
    X = lattice.relax_lattice_points(E, N, Qc, noisy, S, t, np.full(len(V), 1e-3))
    step = X[E[:, 1]] - X[E[:, 0]]
    i = E[:, 0]
    want = S[i, None] * (t[:, :1] * Qc[i] + t[:, 1:] * np.cross(N[i], Qc[i]))
    before = np.abs(noisy[E[:, 1]] - noisy[E[:, 0]] - want).max()
    assert np.abs(step - want).max() < 0.1 * before
    with pytest.raises(ValueError, match="anchor"):
        lattice.relax_lattice_points(E, N, Qc, O, S, t, np.zeros(3))


def test_relaxed_points_converge_to_the_quadratic_minimiser():
    """Enough sweeps reach the minimiser of the relaxation energy (a sparse direct solve)."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    rng = np.random.default_rng(2)
    V, F, N, O, S, E, _, Qc, _, t, _ = _combed_lattice(rng, nx=8, ny=7)
    t[len(t) // 2, 0] += 1  # a dislocation to spread
    noisy = O + rng.normal(0.0, 0.02, O.shape)
    anchor = rng.uniform(0.05, 2.0, len(V))
    i, j = E[:, 0], E[:, 1]
    s = 0.5 * (S[i] + S[j])
    D = s[:, None] * (t[:, :1] * Qc[i] + t[:, 1:] * np.cross(N[i], Qc[i]))
    n = len(V)
    A = sp.coo_matrix((np.ones(len(E)), (i, j)), shape=(n, n)).tocsr()
    A = A + A.T
    M = sp.diags(np.asarray(A.sum(axis=1)).ravel() + anchor) - A
    rhs = anchor[:, None] * noisy
    np.add.at(rhs, i, -D)
    np.add.at(rhs, j, D)
    exact = spla.spsolve(M.tocsc(), rhs)
    X = lattice.relax_lattice_points(E, N, Qc, noisy, S, t, anchor, iterations=3000)
    assert np.abs(X - exact).max() < 1e-9
    few = lattice.relax_lattice_points(E, N, Qc, noisy, S, t, anchor, iterations=2)
    assert np.abs(few - exact).max() > 1e-4  # two sweeps are not there yet


@pytest.mark.parametrize("name", ["torus", "ellipsoid"])
def test_consistent_offsets_remove_dislocation_singularities(name):
    """Analytic shapes at 1000 quads: the torus becomes a regular grid, the ellipsoid keeps
    at most 1.5x the field's singularities, and both have fewer than without the step."""
    V, F, u = analytic_field(name)
    field_sing = len(field.singularities(V, F, u)[0])
    counts = {}
    for consistent in (False, True):
        QV, Q = quad_mesh(V, F, u, target_faces=1000, consistent=consistent)
        q = metrics.quad_quality(QV, Q, V, F)
        assert q["quad_share"] == 1 and q["non_manifold_edges"] == 0 and q["open_edges"] == 0
        counts[consistent] = q["singular_vertices"]
    assert counts[True] < counts[False]
    assert counts[True] <= 1.5 * field_sing


def test_singular_axes_keep_the_singular_holonomy():
    """Tracked per axis, the singular triangles of the ellipsoid's field keep the translation of
    their holonomy unless a unit is cheaper there than elsewhere, every constrained charge is
    still cancelled, and quad_mesh with the option stays a closed pure-quad mesh."""
    V, F, u = analytic_field("ellipsoid")
    QV, Q = quad_mesh(V, F, u, target_faces=1000, singular_axes="all")
    q = metrics.quad_quality(QV, Q, V, F)
    assert q["quad_share"] == 1 and q["non_manifold_edges"] == 0 and q["open_edges"] == 0
    with pytest.raises(ValueError, match="singular_axes"):
        quad_mesh(V, F, u, target_faces=1000, singular_axes="some")
    rng = np.random.default_rng(1)
    V, F, N, Q, O, S = _plane_lattice(rng)
    E, FE = unique_edges(F)
    r, t, d = consistency.edge_offsets(E, V, N, Q, O, S)
    inner = np.flatnonzero(np.bincount(FE.ravel(), minlength=len(E)) == 2)
    bad = t.copy()
    bad[inner[len(inner) // 2], 1] += 1
    tracked = np.zeros(len(F), dtype=bool)  # no singular triangle on a plane: same as None
    for axes in (None, tracked):
        fixed, charged, remaining = consistency.consistent_offsets(
            F, FE, E, r, bad, d, singular_axes=axes
        )
        assert charged == 2 and remaining == 0 and (fixed == t).all()
    _, free, _, _ = consistency.face_charges(F, FE, E, r, t, False, True)
    assert not free.any()


def _graph(name):
    """An analytic test shape's vertex graph: ``V, F, E, FE, N, Q`` and CSR ``ptr, idx``."""
    V, F, u = analytic_field(name)
    V, F = np.array(V), np.array(F, dtype=np.int64)
    E, FE = unique_edges(F)
    N = vertex_normals(V, F)
    Q = prepare.face_field_to_vertices(V, F, N, quad._tangent_field(V, F, u))
    ptr, idx, _ = csr_from_edges(E, len(V))
    return V, F, E, FE, N, Q, ptr, idx


def test_singular_pins_are_the_singular_faces_vertices_at_their_centroids():
    V, F, E, FE, N, Q, ptr, idx = _graph("blobs")
    cell = 0.05 * np.ptp(V, axis=0).max()
    S = np.full(len(V), cell)
    r, _, _ = consistency.edge_offsets(E, V, N, consistency.comb(ptr, idx, N, Q), V, S)
    singular = np.flatnonzero(consistency.corner_rotations(F, FE, E, r).sum(axis=1) % 4 != 0)
    assert len(singular) > 0
    verts, targets = quad._singular_pins(V, F, E, FE, N, Q, S, ptr, idx, cell, "all")
    assert sorted(verts) == sorted(set(F[singular].ravel()))
    centres = V[F[singular]].mean(axis=1)
    for v, x in zip(verts, targets, strict=True):  # the centroid of a singular face holding v
        holding = (F[singular] == v).any(axis=1)
        assert np.linalg.norm(centres[holding] - x, axis=1).min() < 1e-12
    isolated, _ = quad._singular_pins(V, F, E, FE, N, Q, S, ptr, idx, cell, "isolated")
    assert set(isolated) <= set(verts)


def test_singular_pins_put_the_singular_faces_on_lattice_points(monkeypatch):
    """With ``singular_pins``, the position field's lattice of every pinned vertex passes
    through its target (the singular face's centroid, in the vertex's tangent plane), and the
    output has fewer singular vertices than without, on blobs at 1000 quads summed over seeds
    0-2 (a single seed is noise: seed 1 has more with the pins, 24 -> 27 at 500 lattice sweeps,
    and seed 0 at 200, 27 -> 30)."""
    V, F, u = analytic_field("blobs")
    seen = {}
    solve = position.solve_positions

    def capture(levels, maps, rng, **kwargs):
        O = solve(levels, maps, rng, **kwargs)
        seen.update(level=levels[0], O=O)
        return O

    monkeypatch.setattr(position, "solve_positions", capture)
    counts = {None: 0, "all": 0}
    for pins in (None, "all"):
        for seed in (0, 1, 2):  # the last call ("all", seed 2) is the one checked below
            QV, Q = quad_mesh(V, F, u, target_faces=1000, singular_pins=pins, seed=seed)
            q = metrics.quad_quality(QV, Q, V, F)
            assert q["quad_share"] == 1 and q["non_manifold_edges"] == 0
            assert q["open_edges"] == 0 and q["orientation_consistency"] == 1
            counts[pins] += q["singular_vertices"]
    assert counts["all"] < counts[None]
    lv, O = seen["level"], seen["O"]
    # point constraints: the pins (and feature corners, if any); curve vertices have CQ != 0
    pinned = np.flatnonzero((lv.COw > 0) & (np.linalg.norm(lv.CQ, axis=1) == 0))
    assert len(pinned) >= 2 * len(field.singularities(V, F, u)[0])
    n, q, s = lv.N[pinned], lv.Q[pinned], lv.S[pinned, None]
    target = lv.CO[pinned] - n * np.einsum("ij,ij->i", n, lv.CO[pinned] - lv.V[pinned])[:, None]
    d = (O[pinned] - target) / s
    t = np.cross(n, q)
    a, b = np.einsum("ij,ij->i", d, q), np.einsum("ij,ij->i", d, t)
    assert np.abs(d - np.round(a)[:, None] * q - np.round(b)[:, None] * t).max() < 1e-9
    with pytest.raises(ValueError, match="singular_pins"):
        quad_mesh(V, F, u, target_faces=1000, singular_pins="some")


def _reference_node(face, sign, turn, comp, free):
    """Node and sign of a slot's offset component, from ``R^turn e_comp`` as the complex number
    ``i^turn`` (``e_x = 1``, ``e_y = i``) instead of :func:`consistency._slot_node`'s table."""
    z = 1j**turn * (1 if comp == 0 else 1j)
    axis, unit = (0, z.real) if abs(z.real) > 0.5 else (1, z.imag)
    return (2 * face if free[face] else 2 * face + axis), int(round(unit)) * sign


def _reference_arcs(first, slot_face, slot_col, sign, turn, free, d, t, super_node):
    """The offset arcs as the rules of :func:`consistency._offset_arcs` read, edge by edge."""
    arcs = []
    for comp in (0, 1):
        for direction in (1, -1):
            for want in (2, 1):
                for e in range(len(first) - 1):
                    if first[e + 1] - first[e] != want or abs(t[e, comp] + direction) > 1:
                        continue
                    sa = first[e]
                    fa, ca = slot_face[sa], slot_col[sa]
                    node_a, ga = _reference_node(fa, sign[fa, ca], turn[fa, ca], comp, free)
                    if want == 1:
                        if free[fa]:
                            continue
                        node_b, sign_a = super_node, ga
                    else:
                        fb, cb = slot_face[sa + 1], slot_col[sa + 1]
                        node_b, gb = _reference_node(fb, sign[fb, cb], turn[fb, cb], comp, free)
                        sign_b = -ga if free[fb] else gb
                        sign_a = -sign_b if free[fa] else ga
                        if sign_a != -sign_b or (free[fa] and free[fb]):
                            continue
                    plus, minus = (node_a, node_b) if sign_a > 0 else (node_b, node_a)
                    res = d[e, comp]
                    cost = max(int(np.rint(((res * direction + 1) ** 2 - res**2) * 1000)), 1)
                    ends = (minus, plus) if direction == 1 else (plus, minus)
                    arcs.append((*ends, cost, 2 * e + comp, direction))
    return tuple(np.array(column, dtype=np.int64) for column in zip(*arcs, strict=True))


def test_fast_paths_match_straightforward_references():
    """The flow's arcs, the faces near the singular ones, the junction mask and the count of
    faces left charged agree with plain formulas on an uncombed plane (random quarter turns:
    junctions, free faces, both signs, boundary edges) with two wrong offsets."""
    rng = np.random.default_rng(1)
    V, F, N, Q, O, S = _plane_lattice(rng)
    n = len(V)  # and a pillow: two faces sharing all three edges, 3 steps apart for scipy
    F = np.concatenate([F, [[n, n + 1, n + 2], [n, n + 2, n + 1]]])
    V = np.concatenate([V, [[2.0, 0.0, 0.0], [2.1, 0.0, 0.0], [2.0, 0.1, 0.0]]])
    N, Q = np.concatenate([N, N[:3]]), np.concatenate([Q, Q[:3]])
    O, S = np.concatenate([O, V[-3:]]), np.concatenate([S, S[:3]])
    E, FE = unique_edges(F)
    r, t, d = consistency.edge_offsets(E, V, N, Q, O, S)
    inner = np.flatnonzero(np.bincount(FE.ravel(), minlength=len(E)) == 2)
    t[inner[[len(inner) // 3, len(inner) // 2]], [0, 1]] += 1
    _, free, sign, turn = consistency.face_charges(F, FE, E, r, t)
    assert 0 < free.sum() < len(F) and len(np.unique(turn)) == 4
    first, face, col = consistency._dual_graph(FE, len(E))
    args = (first, face, col, sign, turn, free, d, t, 2 * len(F))
    fast = tuple(np.concatenate(parts) for parts in consistency._offset_arcs(*args))
    reference = _reference_arcs(*args)
    assert len(reference[0]) > 1000
    for a, b in zip(fast, reference, strict=True):
        assert a.dtype == np.int64 and np.array_equal(a, b)

    two = first[:-1][np.diff(first) == 2]
    A = coo_matrix((np.ones(len(two)), (face[two], face[two + 1])), shape=(len(F), len(F)))
    sources = free.copy()
    sources[-2:] = True, False  # the pillow's first face, not its second
    for hops in (0, 1, 2, 3, 10):
        dist = dijkstra(A, directed=False, indices=np.flatnonzero(sources), min_only=True,
                        limit=hops + 0.5)  # fmt: skip
        near = consistency._near_faces(first, face, sources, hops)
        assert np.array_equal(near, np.isfinite(dist))
        assert near[-1] == (hops >= 3)
    assert not consistency._near_faces(first, face, np.zeros(len(F), dtype=bool), 10).any()

    charge, _, _, _ = consistency.face_charges(F, FE, E, r, t)
    charged = ~free & (charge != 0).any(axis=1)
    assert charged.any()
    counts = set()
    for k in range(20):  # offset changes on a few edges, some of them cancelling charges
        change = np.zeros(2 * len(E), dtype=np.int64)
        change[rng.integers(0, len(change), k)] = rng.choice([-1, 1], k)
        moved = t + change.reshape(-1, 2)
        after, _, _, _ = consistency.face_charges(F, FE, E, r, moved)
        expected = int((after[~free] != 0).any(axis=1).sum())
        left = consistency._still_charged(F, FE, E, r, moved, change, charged, free, True)
        assert left == expected
        counts.add(left)
    assert len(counts) > 3
