"""consistency.py: globally consistent integer lattice offsets (QuadriFlow-style min-cost flow).

The position field gives every input edge ``(i, j)`` an integer offset ``t`` (in lattice units,
in the frame of ``i``) between the lattice points of its two vertices, and a rotation ``r``
(quarter turns) between their crosses. Around a triangle whose rotations sum to zero the offsets
should sum to zero too; a non-zero sum (a "charge") is a position-field dislocation, which the
extraction turns into a pair of irregular vertices. Corrections of the offsets move charges
between the two faces of an edge, so cancelling them all at the least cost is a min-cost flow on
the dual graph (Huang et al. 2018, QuadriFlow, "consistency"):

- nodes: the two axes of every triangle, one node per orientation-singular triangle (its sum is
  not constrained: one node for both axes; also a junction of the comb's seams near one) and one
  free node for the open boundary; a singular
  triangle passes charge to the free node, one unit cheaply (its lattice node may sit half a cell
  off), every further unit at two squared lattice units (it would move the singularity by a
  cell, which the extraction turns into a cluster of irregular vertices around it);
- arcs: one per edge, axis and direction, where the change of the offset adds +1 to one node and
  -1 to the other (an edge across a seam of the combed field may add the same sign to both: it
  keeps its offset); the cost of a unit change is the growth of the squared distance between
  the two lattice points it asks to identify, ``(d +- 1)^2 - d^2`` for the residual ``d``;
- supplies: the charges.

Each offset changes by at most one step and stays within one step per axis, so that every lattice
point the corrected offsets ask for keeps an input vertex. The crosses are combed first (a
breadth-first spanning tree with zero rotation on its edges), so almost every edge has ``r = 0``
and its two triangles use the same frame. The corrected offsets are not used as edge classes
directly (a cancelled dislocation leaves a strip of cells of zero width); instead the lattice
points are relaxed to agree with them (:func:`crossgen.quad.lattice.relax_lattice_points`),
which spreads the shift over the neighbourhood, and the extraction classifies the relaxed
lattices as usual.
"""

from __future__ import annotations

import numba
import numpy as np

from crossgen.quad.edges import bucket_order
from crossgen.quad.flow import min_cost_flow
from crossgen.quad.position import compat_position_extrinsic_index_4
from crossgen.quad.threads import submit

_SCALE = 1000.0  # integer costs for the flow solver, in thousandths of a squared lattice unit
_FALLBACK = 100_000  # cost of absorbing a unit of charge at the free node (always feasible)
_SINGULAR_COST = 2000  # price of each unit a singular face absorbs beyond the first
# singular_axes: price of each unit of change of a tracked singular face's holonomy, per axis,
# beyond the first (10,000 and 50,000 gave more singular vertices on blobs, docs/BENCHMARKS.md)
_AXIS_COST = 20_000
# constrain_junctions: junctions this close to a singular face stay free (20 before the large
# polygons of the extraction were handled by the cleanup; 4 still bends quads on blobs)
_JUNCTION_FREE_HOPS = 10


@numba.njit(cache=True, inline="always")
def _rot(q, n, k):
    """``q`` turned ``k`` quarter turns about ``n`` (``k = 1`` is ``n x q``)."""
    for _ in range(k % 4):
        q = (n[1] * q[2] - n[2] * q[1], n[2] * q[0] - n[0] * q[2], n[0] * q[1] - n[1] * q[0])
    return q


@numba.njit(cache=True, inline="always")
def _best_turn(q0, q1, n1):
    """Quarter turns ``k`` of ``q1`` about ``n1`` that bring it closest to ``q0``."""
    best = -2.0
    bk = 0
    for k in range(4):
        c = _rot(q1, n1, k)
        d = q0[0] * c[0] + q0[1] * c[1] + q0[2] * c[2]
        if d > best:
            best = d
            bk = k
    return bk


@numba.njit(cache=True, nogil=True)
def comb(ptr, idx, N, Q):
    """Crosses turned by quarter turns so that every breadth-first tree edge has rotation 0.

    Parameters
    ----------
    ptr, idx : CSR adjacency of the vertex graph.
    N, Q : (n, 3) float64
        Vertex normals and cross representatives.

    Returns
    -------
    (n, 3) float64
    """
    n = len(Q)
    Qc = Q.copy()
    seen = np.zeros(n, dtype=np.bool_)
    queue = np.zeros(n, dtype=np.int64)
    for s in range(n):
        if seen[s]:
            continue
        seen[s] = True
        head = 0
        tail = 1
        queue[0] = s
        while head < tail:
            i = queue[head]
            head += 1
            qi = (Qc[i, 0], Qc[i, 1], Qc[i, 2])
            for e in range(ptr[i], ptr[i + 1]):
                j = idx[e]
                if seen[j]:
                    continue
                seen[j] = True
                nj = (N[j, 0], N[j, 1], N[j, 2])
                qj = (Q[j, 0], Q[j, 1], Q[j, 2])
                c = _rot(qj, nj, _best_turn(qi, qj, nj))
                Qc[j, 0] = c[0]
                Qc[j, 1] = c[1]
                Qc[j, 2] = c[2]
                queue[tail] = j
                tail += 1
    return Qc


@numba.njit(cache=True, inline="always")
def _gap(oi, qi, ti, si, a0, b0, oj, qj, tj, sj, a1, b1, c):
    """Component ``c`` of lattice point ``(a0, b0)`` of ``i`` minus lattice point ``(a1, b1)`` of
    ``j`` (``oj`` is the origin of ``j``'s component ``c`` alone)."""
    return (oi[c] + si * (a0 * qi[c] + b0 * ti[c])) - (oj + sj * (a1 * qj[c] + b1 * tj[c]))


@numba.njit(cache=True)
def edge_offsets(E, V, N, Q, O, S):
    """Rotation, integer offset and residual of every edge ``(i, j)``, in the frame of ``i``.

    Returns
    -------
    r : (e,) int64
        Quarter turns that bring the cross of ``j`` onto the cross of ``i``.
    t : (e, 2) int64
        ``O_j - O_i`` in lattice units of ``i``'s frame ``(q_i, n_i x q_i)``.
    d : (e, 2) float64
        Distance of the two lattice points the offset identifies, in the same frame and units.
    """
    m = len(E)
    r = np.zeros(m, dtype=np.int64)
    t = np.zeros((m, 2), dtype=np.int64)
    d = np.zeros((m, 2))
    for e in range(m):
        i = E[e, 0]
        j = E[e, 1]
        vi = (V[i, 0], V[i, 1], V[i, 2])
        ni = (N[i, 0], N[i, 1], N[i, 2])
        qi = (Q[i, 0], Q[i, 1], Q[i, 2])
        oi = (O[i, 0], O[i, 1], O[i, 2])
        nj = (N[j, 0], N[j, 1], N[j, 2])
        qj = (Q[j, 0], Q[j, 1], Q[j, 2])
        k = _best_turn(qi, qj, nj)
        qj = _rot(qj, nj, k)
        a0, b0, a1, b1, _ = compat_position_extrinsic_index_4(
            vi, ni, qi, oi, S[i],
            (V[j, 0], V[j, 1], V[j, 2]), nj, qj, (O[j, 0], O[j, 1], O[j, 2]), S[j],
        )  # fmt: skip
        r[e] = k
        t[e, 0] = a0 - a1
        t[e, 1] = b0 - b1
        ti = _rot(qi, ni, 1)
        tj = _rot(qj, nj, 1)
        # the gap of the two lattice points, one scalar per axis (no array per edge)
        dv0 = _gap(oi, qi, ti, S[i], a0, b0, O[j, 0], qj, tj, S[j], a1, b1, 0)
        dv1 = _gap(oi, qi, ti, S[i], a0, b0, O[j, 1], qj, tj, S[j], a1, b1, 1)
        dv2 = _gap(oi, qi, ti, S[i], a0, b0, O[j, 2], qj, tj, S[j], a1, b1, 2)
        s = 0.5 * (S[i] + S[j])
        d[e, 0] = (dv0 * qi[0] + dv1 * qi[1] + dv2 * qi[2]) / s
        d[e, 1] = (dv0 * ti[0] + dv1 * ti[1] + dv2 * ti[2]) / s
    return r, t, d


@numba.njit(cache=True, inline="always")
def _turn2(x, y, p):
    """``R^p (x, y)`` with ``R (x, y) = (-y, x)``."""
    for _ in range(p % 4):
        x, y = -y, x
    return x, y


@numba.njit(cache=True)
def face_charges(F, FE, E, r, t, junction_free=True, singular_frames=False):
    """Charges and offset-to-charge maps of the triangles.

    Each non-singular triangle is expressed in the frame of a corner that starts a rotation-0
    edge; singular triangles are ``free``. A junction (not singular, but no rotation-0 edge:
    where two seams of the comb meet) is free too, or with ``junction_free=False`` constrained
    in the frame of its first corner.

    Returns
    -------
    charge : (f, 2) int64
    free : (f,) bool
    sign, turn : (f, 3) int64
        The offset change ``delta`` of edge ``FE[f, k]`` changes the charge of ``f`` by
        ``sign R^turn delta``.
    """
    nf = len(F)
    charge = np.zeros((nf, 2), dtype=np.int64)
    free = np.zeros(nf, dtype=np.bool_)
    sign = np.zeros((nf, 3), dtype=np.int64)
    turn = np.zeros((nf, 3), dtype=np.int64)
    rr = np.zeros(3, dtype=np.int64)
    for f in range(nf):
        total = 0
        for k in range(3):
            e = FE[f, k]
            rr[k] = r[e] if F[f, k] == E[e, 0] else (4 - r[e]) % 4
            total += rr[k]
        start = -1
        for k in range(3):
            if rr[k] == 0:
                start = k
                break
        if start < 0 and not junction_free:
            start = 0
        if total % 4 != 0 or start < 0:
            free[f] = True
            if not singular_frames or total % 4 == 0:
                continue
            start = max(start, 0)  # a singular face: its holonomy's translation, in a frame
        m = 0
        cx = 0
        cy = 0
        for kk in range(3):
            c = (start + kk) % 3
            e = FE[f, c]
            if F[f, c] == E[e, 0]:
                sign[f, c] = 1
                turn[f, c] = m
                x, y = _turn2(t[e, 0], t[e, 1], m)
            else:
                sign[f, c] = -1
                turn[f, c] = (m + r[e]) % 4
                x, y = _turn2(t[e, 0], t[e, 1], m + r[e])
                x, y = -x, -y
            cx += x
            cy += y
            m = (m - rr[c] + 4) % 4
        charge[f, 0] = cx
        charge[f, 1] = cy
    return charge, free, sign, turn


@numba.njit(cache=True)
def _dual_shifts(FE, edge_first, slot_face, slot_col, sign, turn, free):
    """Quarter turns added to the frame of each constrained face so that every edge of a
    breadth-first spanning tree of the dual graph (free faces left out) joins two faces in the
    same frame, where the flow keeps both of the edge's arcs."""
    nf = len(FE)
    shift = np.zeros(nf, dtype=np.int64)
    seen = free.copy()
    queue = np.zeros(nf, dtype=np.int64)
    for root in range(nf):
        if seen[root]:
            continue
        seen[root] = True
        head = 0
        tail = 1
        queue[0] = root
        while head < tail:
            a = queue[head]
            head += 1
            for k in range(3):
                e = FE[a, k]
                if edge_first[e + 1] - edge_first[e] != 2:
                    continue
                for q in range(edge_first[e], edge_first[e + 1]):
                    b = slot_face[q]
                    if b == a or seen[b]:
                        continue
                    c = slot_col[q]
                    ta = (turn[a, k] + shift[a]) % 4
                    # opposite signs in one frame, or equal signs in frames half a turn apart
                    tb = ta if sign[a, k] == -sign[b, c] else (ta + 2) % 4
                    shift[b] = (tb - turn[b, c]) % 4
                    seen[b] = True
                    queue[tail] = b
                    tail += 1
    return shift


def corner_rotations(F: np.ndarray, FE: np.ndarray, E: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Rotation index ``(f, 3)`` of each face edge ``FE`` (``r (e,)`` of :func:`edge_offsets`)
    taken in the face's own direction around it; a face whose sum is not 0 mod 4 is
    orientation-singular."""
    return np.where(F == E[FE, 0], r[FE], (4 - r[FE]) % 4)


def _dual_graph(FE, n_edges):
    """Slots (face, corner) of each edge, sorted by edge: ``(first (e+1,), face, corner)``."""
    # the stable order of np.argsort(FE.ravel(), kind="stable"), by one counting pass
    order, first = bucket_order(np.ascontiguousarray(FE, dtype=np.int64).ravel(), n_edges)
    return first, order // 3, order % 3


def _near_faces(first, face, sources, hops):
    """Faces within ``hops`` steps of the ``sources`` (bool ``(f,)``) over the dual graph
    ``first, face`` (:func:`_dual_graph`): two faces sharing ``k`` edges are ``k`` steps apart
    (as scipy's Dijkstra counts them on the dual adjacency matrix, duplicates summed), one face
    pair per shared edge of two slots (:func:`_hop_search`)."""
    nf = len(sources)
    if not sources.any():
        return np.zeros(nf, dtype=bool)
    return _hop_search(first, face, np.flatnonzero(sources), nf, hops)


@numba.njit(cache=True)
def _hop_search(first, face, sources, nf, hops):
    """Dijkstra with integer steps (a bucket per distance) from ``sources (s,)`` over the faces
    ``nf`` joined by the edges of two slots; returns ``(nf,)`` bool, distance ``<= hops``."""
    ptr = np.zeros(nf + 1, dtype=np.int64)  # CSR of the face pairs, both directions
    ne = len(first) - 1
    for e in range(ne):
        if first[e + 1] - first[e] == 2:
            ptr[face[first[e]] + 1] += 1
            ptr[face[first[e] + 1] + 1] += 1
    for f in range(nf):
        ptr[f + 1] += ptr[f]
    fill = ptr[:-1].copy()
    nbr = np.zeros(ptr[nf], dtype=np.int64)
    for e in range(ne):
        if first[e + 1] - first[e] == 2:
            a = face[first[e]]
            b = face[first[e] + 1]
            nbr[fill[a]] = b
            fill[a] += 1
            nbr[fill[b]] = a
            fill[b] += 1
    dist = np.full(nf, hops + 1, dtype=np.int64)
    # the buckets as linked lists: entry k holds face item[k], the next entry of its bucket nxt[k]
    top = np.full(hops + 1, -1, dtype=np.int64)
    item = np.zeros(len(nbr) + len(sources), dtype=np.int64)
    nxt = np.zeros(len(item), dtype=np.int64)
    used = 0
    for s in sources:
        if dist[s] > 0:
            dist[s] = 0
            item[used] = s
            nxt[used] = top[0]
            top[0] = used
            used += 1
    for level in range(hops + 1):
        k = top[level]
        while k >= 0:
            a = item[k]
            k = nxt[k]
            if dist[a] != level:
                continue  # reached more cheaply after it was queued here
            for q in range(ptr[a], ptr[a + 1]):
                b = nbr[q]
                if b == a or dist[b] <= level + 1:
                    continue
                step = 0  # a pair of faces sharing several edges: that many steps apart
                for w in range(ptr[a], ptr[a + 1]):
                    if nbr[w] == b:
                        step += 1
                nd = level + step
                if nd < dist[b]:
                    dist[b] = nd
                    item[used] = b
                    nxt[used] = top[nd]
                    top[nd] = used
                    used += 1
    return dist <= hops


@numba.njit(cache=True, inline="always")
def _slot_node(face, sign, turn, comp, free):
    """Node and sign that offset component ``comp`` of a slot (face, sign, turn) touches."""
    # R^p e_x = +x, +y, -x, -y and R^p e_y = +y, -x, -y, +x for p = 0..3
    p = turn % 4
    if comp == 0:
        axis = p % 2
        sg = 1 if p < 2 else -1
    else:
        axis = 1 - p % 2
        sg = 1 if p == 0 or p == 3 else -1
    node = 2 * face if free[face] else 2 * face + axis  # a free face: one node for both axes
    return node, sg * sign


def _offset_arcs(first, slot_face, slot_col, sign, turn, free, d, t, super_node, threads=1):
    """The flow's arcs of the offset changes: ``(tail, head, cost, var, delta)``, each a list of
    two arrays, component 0's and component 1's (concatenated once, with the other arcs, by
    :func:`consistent_offsets`).

    Components 0 and 1 in turn (:func:`_offset_arcs_of`), each with the changes +1 then -1,
    each over the interior edges then the boundary edges (the slot and the free node) in edge
    order; an edge's arc is left out where its two slots do not take opposite signs of the
    change, where both faces are free, or where the offset would leave ``[-1, 1]``. The cost of
    a unit change is ``max(rint(((res * direction + 1)^2 - res^2) * _SCALE), 1)`` for the
    residual ``res``. With ``threads = 2`` component 1's arcs are built on the helper thread
    (:func:`crossgen.quad.threads.submit`; with 1 after component 0's, on this thread; the same
    arrays).
    """
    args = (first, slot_face, slot_col, sign, turn, free, d, t, super_node)
    other = submit(_offset_arcs_of, 1, *args, threads=threads)
    a = _offset_arcs_of(0, *args)
    b = other.result()
    return tuple(list(pair) for pair in zip(a, b, strict=True))


@numba.njit(cache=True, nogil=True)
def _arc_ends(comp, first, slot_face, slot_col, sign, turn, free, super_node):
    """The edges that get arcs of offset component ``comp`` and their two nodes.

    Returns ``edges (k,)``: the interior edges in edge order, then the boundary edges in edge
    order (:func:`_offset_arcs`' rules; the offset bounds are left to the caller), and ``plus,
    minus (k,)``: the nodes that a change +1 of the offset adds +1 and -1 to. One gather pass
    over the faces' signs and turns."""
    ne = len(first) - 1
    edges = np.zeros(ne, dtype=np.int64)
    plus = np.zeros(ne, dtype=np.int64)
    minus = np.zeros(ne, dtype=np.int64)
    m = 0
    for boundary in range(2):
        want = 1 if boundary else 2
        for e in range(ne):
            if first[e + 1] - first[e] != want:
                continue
            sa = first[e]
            fa = slot_face[sa]
            node_a, ga = _slot_node(fa, sign[fa, slot_col[sa]], turn[fa, slot_col[sa]],
                                    comp, free)  # fmt: skip
            if boundary:
                if free[fa]:
                    continue
                node_b = super_node
                sign_a = ga
            else:
                fb = slot_face[sa + 1]
                node_b, gb = _slot_node(fb, sign[fb, slot_col[sa + 1]],
                                        turn[fb, slot_col[sa + 1]], comp, free)  # fmt: skip
                sign_b = -ga if free[fb] else gb
                sign_a = -sign_b if free[fa] else ga
                if sign_a != -sign_b or (free[fa] and free[fb]):
                    continue
            edges[m] = e
            plus[m] = node_a if sign_a > 0 else node_b
            minus[m] = node_b if sign_a > 0 else node_a
            m += 1
    return edges[:m], plus[:m], minus[:m]


@numba.njit(cache=True, nogil=True)
def _offset_arcs_of(comp, first, slot_face, slot_col, sign, turn, free, d, t, super_node):
    """The arcs of :func:`_offset_arcs` of offset component ``comp`` alone (independent of the
    other component's: the two can be built on two threads and concatenated).

    The edges' nodes are gathered once (:func:`_arc_ends`), then each direction's arcs are
    written in one sequential pass over them: the order of the two-pass loop over all edges per
    direction and kind (interior, boundary) that :func:`_offset_arcs` describes."""
    edges, plus, minus = _arc_ends(comp, first, slot_face, slot_col, sign, turn, free,
                                      super_node)  # fmt: skip
    k = len(edges)
    tail = np.zeros(2 * k, dtype=np.int64)
    head = np.zeros(2 * k, dtype=np.int64)
    cost = np.zeros(2 * k, dtype=np.int64)
    var = np.zeros(2 * k, dtype=np.int64)
    delta = np.zeros(2 * k, dtype=np.int64)
    m = 0
    for di in range(2):
        direction = 1 - 2 * di
        for q in range(k):
            e = edges[q]
            if abs(t[e, comp] + direction) > 1:
                continue
            res = d[e, comp]
            grow = (res * direction + 1.0) ** 2 - res**2
            c = np.rint(grow * _SCALE)
            tail[m] = minus[q] if direction == 1 else plus[q]
            head[m] = plus[q] if direction == 1 else minus[q]
            cost[m] = np.int64(c) if c > 1.0 else 1
            var[m] = e * 2 + comp
            delta[m] = direction
            m += 1
    return tail[:m], head[:m], cost[:m], var[:m], delta[:m]


def consistent_offsets(
    F: np.ndarray,
    FE: np.ndarray,
    E: np.ndarray,
    r: np.ndarray,
    t: np.ndarray,
    d: np.ndarray,
    constrain_junctions: bool = True,
    singular_axes: np.ndarray | None = None,
    threads: int = 1,
) -> tuple[np.ndarray, int, int]:
    """Offsets corrected by the cheapest integer changes that cancel every charge.

    Parameters
    ----------
    F : (f, 3) int64
    FE : (f, 3) int64
        Edge of corners ``k, k + 1`` of each face (:func:`crossgen.mesh.unique_edges`).
    E : (e, 2) int64
    r, t, d : as returned by :func:`edge_offsets`.
    constrain_junctions : bool
        Junction triangles (where two seams of the comb meet; :func:`face_charges`) farther than
        ``_JUNCTION_FREE_HOPS`` dual steps from a singular one get their charge cancelled like any
        other instead of being free (a free junction keeps its charge: a dislocation there), and
        the faces' frames are turned along a dual spanning tree (:func:`_dual_shifts`) so that
        the flow keeps both arcs of most edges across the comb's seams. At 10k quads fewer
        singular vertices summed over seeds 0-2 on the analytic shapes (docs/BENCHMARKS.md);
        ``False`` is the previous step.
    singular_axes : (f,) bool, optional
        Orientation-singular triangles tracked per axis (with ``constrain_junctions``): each
        gets two nodes in the frame of its first rotation-0 corner (or corner 0) and keeps the
        translation of its holonomy, every unit of change costing 1 for the first and
        ``_AXIS_COST`` for each further one per axis; by default (and for the others) a singular
        triangle is one node for both axes, through which flow passes at no cost.
    threads : int
        2: the two offset components' arcs are built on two threads
        (:mod:`crossgen.quad.threads`); the same result.

    Returns
    -------
    t : (e, 2) int64
        Corrected offsets.
    charged : int
        Constrained triangles with a non-zero charge before the correction.
    remaining : int
        Constrained triangles still charged afterwards (charges absorbed by the fallback arcs).
    """
    track = singular_axes is not None and constrain_junctions and bool(np.any(singular_axes))
    charge, free, sign, turn = face_charges(F, FE, E, r, t, not constrain_junctions, track)
    # free here: the singular faces only (junctions are constrained until below)
    singular = free & np.asarray(singular_axes, dtype=bool) if track else np.zeros_like(free)
    charge[singular] = 0  # the holonomy the position field gave a tracked face is its target
    first, slot_face, slot_col = _dual_graph(FE, len(E))
    if constrain_junctions:
        junction = ~free & (corner_rotations(F, FE, E, r) != 0).all(axis=1)
        keep_free = junction & _near_faces(first, slot_face, free, _JUNCTION_FREE_HOPS)
        free = free | keep_free
        charge[keep_free] = 0
        shift = _dual_shifts(FE, first, slot_face, slot_col, sign, turn, free)
        turn = (turn + shift[:, None]) % 4
        for _ in range(3):  # charge turned by the shift: R (x, y) = (-y, x), shift times
            turned = shift > 0
            charge[turned] = np.stack([-charge[turned, 1], charge[turned, 0]], axis=1)
            shift = np.maximum(shift - 1, 0)
    charged_faces = ~free & (charge != 0).any(axis=1)  # a turn keeps a charge non-zero
    charged = int(charged_faces.sum())
    if charged == 0:
        return t.copy(), 0, 0
    nf = len(F)
    super_node = 2 * nf
    args = (
        first, slot_face, slot_col, np.ascontiguousarray(sign), np.ascontiguousarray(turn),
        free & ~singular, np.ascontiguousarray(d, dtype=np.float64),
        np.ascontiguousarray(t, dtype=np.int64), super_node,
    )  # fmt: skip
    tails, heads, costs, var, delta = _offset_arcs(*args, threads=threads)
    caps = [np.ones(len(tail), dtype=np.int64) for tail in tails]
    supply = np.zeros(2 * nf + 1, dtype=np.int64)
    supply[: 2 * nf] = np.where(np.repeat(free, 2), 0, charge.ravel())
    supply[super_node] = -supply.sum()
    # fallback: each charge may go to the free node directly, at a high price (always feasible)
    nodes = np.flatnonzero(supply[: 2 * nf])
    tails += [nodes, np.full(len(nodes), super_node)]
    heads += [np.full(len(nodes), super_node), nodes]
    for _ in range(2):
        costs.append(np.full(len(nodes), _FALLBACK, dtype=np.int64))
        caps.append(np.abs(supply[nodes]))
        var.append(np.full(len(nodes), -1))
        delta.append(np.zeros(len(nodes), dtype=np.int64))
    # a free (orientation-singular) face absorbs one unit cheaply: its lattice node may sit half
    # a cell off; every further unit would move the singularity a cell, at a price
    # (a tracked singular face has a node per axis in its own frame instead, and every unit of
    # change of its holonomy beyond the first per axis moves the singularity, at _AXIS_COST)
    fnodes = 2 * np.flatnonzero(free & ~singular)
    anodes = np.concatenate([2 * np.flatnonzero(singular), 2 * np.flatnonzero(singular) + 1])
    big = int(np.abs(supply[: 2 * nf]).sum()) + 1
    for nodes, price2 in ((fnodes, _SINGULAR_COST), (anodes, _AXIS_COST)):
        for cap, price in ((1, 1), (big, price2)):
            if len(nodes) == 0:
                continue
            tails += [nodes, np.full(len(nodes), super_node)]
            heads += [np.full(len(nodes), super_node), nodes]
            for _ in range(2):
                costs.append(np.full(len(nodes), price, dtype=np.int64))
                caps.append(np.full(len(nodes), cap, dtype=np.int64))
                var.append(np.full(len(nodes), -1))
                delta.append(np.zeros(len(nodes), dtype=np.int64))
    t = t.copy()
    f = min_cost_flow(
        len(supply),
        np.concatenate(tails),
        np.concatenate(heads),
        np.concatenate(caps),
        np.concatenate(costs),
        supply,
    )
    var = np.concatenate(var)
    delta = np.concatenate(delta)
    used = (f != 0) & (var >= 0)
    change = np.zeros(2 * len(E), dtype=np.int64)
    np.add.at(change, var[used], f[used] * delta[used])
    t += change.reshape(-1, 2)
    remaining = _still_charged(F, FE, E, r, t, change, charged_faces, free, not constrain_junctions)
    return t, charged, remaining


def _still_charged(F, FE, E, r, t, change, charged, free, junction_free):
    """Constrained faces charged under the corrected offsets ``t``: those :func:`face_charges`
    charges among the faces with a changed edge (``change (2 e,)``), and the others as they were
    (``charged (f,)`` bool; a face's charge depends on its own three edges alone)."""
    moved = change.reshape(-1, 2).any(axis=1)[FE].any(axis=1)
    again = np.flatnonzero(moved & ~free)
    after, _, _, _ = face_charges(F[again], FE[again], E, r, t, junction_free)
    return int(charged[~moved].sum()) + int((after != 0).any(axis=1).sum())
