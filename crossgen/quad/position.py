"""position.py: the 4-PoSy position field on a given orientation field (Instant Meshes style).

Each vertex ``i`` carries an origin ``O_i`` near ``V_i`` in its tangent plane; with the cross
``Q_i`` and the local spacing ``s_i`` it spans the lattice ``{O_i + s_i (a q + b t)}``,
``t = n x q``, ``a, b`` integers. Gauss-Seidel sweeps make neighbouring lattices agree; each
update averages the pairwise closest lattice points and re-anchors ``O_i`` at the lattice point
nearest ``V_i``.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import prange

from crossgen.quad import threads as threads_mod
from crossgen.quad.hierarchy import Level

# Vectors are 3-tuples of floats inside the kernels: no allocation per link.


@numba.njit(cache=True, inline="always")
def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@numba.njit(cache=True, inline="always")
def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@numba.njit(cache=True, inline="always")
def _add(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


@numba.njit(cache=True, inline="always")
def _sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


@numba.njit(cache=True, inline="always")
def _mul(a, k):
    return (a[0] * k, a[1] * k, a[2] * k)


@numba.njit(cache=True, inline="always")
def _vec(x, i):
    return (x[i, 0], x[i, 1], x[i, 2])


@numba.njit(cache=True, inline="always")
def middle_point(p0, n0, p1, n1):
    """The point x minimising |x - p0|^2 + |x - p1|^2 with n0.(x - p0) = n1.(x - p1) = 0.

    Derivation: stationarity gives x = (p0 + p1)/2 - (l0 n0 + l1 n1)/4; substituting into the two
    plane equations gives l0 + c l1 = 2 n0.(p1 - p0) and c l0 + l1 = 2 n1.(p0 - p1), c = n0.n1,
    solved in closed form (1e-4 regularises parallel planes).
    """
    c = _dot(n0, n1)
    a = 2.0 * (_dot(n0, p1) - _dot(n0, p0))
    b = 2.0 * (_dot(n1, p0) - _dot(n1, p1))
    inv = 1.0 / (1.0 - c * c + 1e-4)
    l0 = (a - c * b) * inv
    l1 = (b - c * a) * inv
    return _sub(_mul(_add(p0, p1), 0.5), _mul(_add(_mul(n0, l0), _mul(n1, l1)), 0.25))


@numba.njit(cache=True)
def compat_orientation_extrinsic_4(q0, n0, q1, n1):
    """Representatives (a, b) of the two crosses with the largest |a.b|, signs matched."""
    t0 = _cross(n0, q0)
    t1 = _cross(n1, q1)
    best = -1.0
    ra = q0
    rb = q1
    for i in range(2):
        a = q0 if i == 0 else t0
        for j in range(2):
            b = q1 if j == 0 else t1
            d = _dot(a, b)
            if abs(d) > best:
                best = abs(d)
                ra = a
                rb = b if d >= 0 else _mul(b, -1.0)
    return ra, rb


@numba.njit(cache=True, inline="always")
def position_round_4(o, q, n, p, s):
    """The lattice point of (o, q, n, s) nearest p."""
    t = _cross(n, q)
    d = _sub(p, o)
    a = np.round(_dot(q, d) / s) * s
    b = np.round(_dot(t, d) / s) * s
    return _add(_add(o, _mul(q, a)), _mul(t, b))


@numba.njit(cache=True, inline="always")
def _closest_pair_near(m, n0, q0, o0, s0, n1, q1, o1, s1):
    """:func:`compat_position_extrinsic_index_4` around a given middle point ``m``."""
    t0 = _cross(n0, q0)
    t1 = _cross(n1, q1)
    d0 = _sub(m, o0)
    d1 = _sub(m, o1)
    a0 = np.floor(_dot(q0, d0) / s0)
    b0 = np.floor(_dot(t0, d0) / s0)
    a1 = np.floor(_dot(q1, d1) / s1)
    b1 = np.floor(_dot(t1, d1) / s1)
    # difference of the two cell corners (i = j = 0) and of the unit steps
    base = _sub(_add(o0, _mul(_add(_mul(q0, a0), _mul(t0, b0)), s0)),
                _add(o1, _mul(_add(_mul(q1, a1), _mul(t1, b1)), s1)))  # fmt: skip
    best = np.inf
    bi = 0
    bj = 0
    for i in range(4):
        c0 = _add(base, _mul(_add(_mul(q0, float(i & 1)), _mul(t0, float(i >> 1))), s0))
        for j in range(4):
            d = _sub(c0, _mul(_add(_mul(q1, float(j & 1)), _mul(t1, float(j >> 1))), s1))
            e = _dot(d, d)
            if e < best:
                best = e
                bi = i
                bj = j
    return (
        int(a0) + (bi & 1),
        int(b0) + (bi >> 1),
        int(a1) + (bj & 1),
        int(b1) + (bj >> 1),
        best,
    )


@numba.njit(cache=True, inline="always")
def compat_position_extrinsic_index_4(p0, n0, q0, o0, s0, p1, n1, q1, o1, s1):
    """Closest pair of lattice points of the two lattices near the middle point.

    Each lattice has its own spacing (``s0``, ``s1``). Returns the integer coordinates
    (a0, b0), (a1, b1) of the two points in their own lattices and their squared distance.
    """
    m = middle_point(p0, n0, p1, n1)
    return _closest_pair_near(m, n0, q0, o0, s0, n1, q1, o1, s1)


@numba.njit(cache=True, inline="always")
def _lattice_pair_near(m, n0, q0, o0, s0, n1, q1, o1, s1):
    """The closest pair of lattice points (c0, c1) of the two lattices near ``m``."""
    t0 = _cross(n0, q0)
    t1 = _cross(n1, q1)
    a0, b0, a1, b1, _ = _closest_pair_near(m, n0, q0, o0, s0, n1, q1, o1, s1)
    c0 = _add(o0, _mul(_add(_mul(q0, float(a0)), _mul(t0, float(b0))), s0))
    c1 = _add(o1, _mul(_add(_mul(q1, float(a1)), _mul(t1, float(b1))), s1))
    return c0, c1


@numba.njit(cache=True, inline="always")
def compat_position_extrinsic_4(p0, n0, q0, o0, s0, p1, n1, q1, o1, s1):
    """The closest pair of lattice points (c0, c1) of the two lattices near their middle point."""
    return _lattice_pair_near(middle_point(p0, n0, p1, n1), n0, q0, o0, s0, n1, q1, o1, s1)


@numba.njit(cache=True)
def _link_middles(V, N, ptr, idx):
    """:func:`middle_point` of every directed link ``(l, 3)``: it depends on the level's
    positions and normals only, so the sweeps read it instead of solving it again."""
    M = np.zeros((len(idx), 3))
    _link_middles_part(V, N, ptr, idx, M, 0, len(ptr) - 1)
    return M


@numba.njit(cache=True, nogil=True)
def _link_middles_part(V, N, ptr, idx, M, lo, hi):
    """The rows of :func:`_link_middles` of the links of vertices ``lo .. hi - 1``, into ``M``."""
    for i in range(lo, hi):
        for e in range(ptr[i], ptr[i + 1]):
            j = idx[e]
            m = middle_point(_vec(V, i), _vec(N, i), _vec(V, j), _vec(N, j))
            M[e, 0] = m[0]
            M[e, 1] = m[1]
            M[e, 2] = m[2]


@numba.njit(cache=True, inline="always")
def _update_vertex(i, V, N, Q, O, S, ptr, idx, w, CO, CQ, COw, M):
    """One Gauss-Seidel update of ``O[i]`` (Instant Meshes' position smoothing step); ``M``:
    the links' middle points (:func:`_link_middles`).

    Inlined into the serial sweep: a call per vertex passes 13 arrays, with a reference-count
    increment and decrement for each."""
    vi = _vec(V, i)
    ni = _vec(N, i)
    qi = _vec(Q, i)
    acc = _vec(O, i)
    si = S[i]
    wsum = 0.0
    for e in range(ptr[i], ptr[i + 1]):
        j = idx[e]
        wj = w[e]
        a, b = _lattice_pair_near(
            _vec(M, e), ni, qi, acc, si, _vec(N, j), _vec(Q, j), _vec(O, j), S[j]
        )
        acc = _mul(_add(_mul(a, wsum), _mul(b, wj)), 1.0 / (wsum + wj))
        wsum += wj
        acc = _sub(acc, _mul(ni, _dot(ni, _sub(acc, vi))))
    cw = COw[i]
    if cw > 0.0:
        d = _sub(_vec(CO, i), acc)
        cq = _vec(CQ, i)
        d = _sub(d, _mul(cq, _dot(cq, d)))
        acc = _add(acc, _mul(d, cw))
        acc = _sub(acc, _mul(ni, _dot(ni, _sub(acc, vi))))
    r = position_round_4(acc, qi, ni, vi, si)
    O[i, 0] = r[0]
    O[i, 1] = r[1]
    O[i, 2] = r[2]


@numba.njit(cache=True)
def _update_vertex_called(i, V, N, Q, O, S, ptr, idx, w, CO, CQ, COw, M):
    """:func:`_update_vertex` as a called function: inlined into the ``prange`` loop, it trips
    numba's parfor array analysis."""
    _update_vertex(i, V, N, Q, O, S, ptr, idx, w, CO, CQ, COw, M)


@numba.njit(cache=True, parallel=True)
def _sweep_parallel(V, N, Q, O, S, ptr, idx, w, CO, CQ, COw, phase_ptr, phase_idx, M):
    for c in range(len(phase_ptr) - 1):
        for t in prange(phase_ptr[c], phase_ptr[c + 1]):
            _update_vertex_called(phase_idx[t], V, N, Q, O, S, ptr, idx, w, CO, CQ, COw, M)


@numba.njit(cache=True, nogil=True)
def _sweep_serial(V, N, Q, O, S, ptr, idx, w, CO, CQ, COw, phase_ptr, phase_idx, M):
    for c in range(len(phase_ptr) - 1):
        for t in range(phase_ptr[c], phase_ptr[c + 1]):
            _update_vertex(phase_idx[t], V, N, Q, O, S, ptr, idx, w, CO, CQ, COw, M)


@numba.njit(cache=True, nogil=True)
def _sweep_part(V, N, Q, O, S, ptr, idx, w, CO, CQ, COw, phase_idx, M, lo, hi):
    """The updates of ``phase_idx[lo:hi]``, vertices of one colour (independent of each other):
    a chunk of a colour phase for :func:`crossgen.quad.threads.run_chunks`."""
    for t in range(lo, hi):
        _update_vertex(phase_idx[t], V, N, Q, O, S, ptr, idx, w, CO, CQ, COw, M)


# The smallest level whose colour phases two threads share (smaller levels: one call per sweep).
_THREADED_LEVEL = 8000


def _sweep_threaded(lv: Level, O: np.ndarray, M: np.ndarray, threads: int) -> None:
    """One sweep of level ``lv``, each colour phase in chunks over ``threads`` threads: the
    same updates as :func:`_sweep_serial` (a vertex reads only its neighbours, of other
    colours)."""
    for c in range(len(lv.phase_ptr) - 1):
        a, b = int(lv.phase_ptr[c]), int(lv.phase_ptr[c + 1])

        def part(lo: int, hi: int, a: int = a) -> None:
            _sweep_part(
                lv.V, lv.N, lv.Q, O, lv.S, lv.ptr, lv.idx, lv.w, lv.CO, lv.CQ, lv.COw,
                lv.phase_idx, M, a + lo, a + hi,
            )  # fmt: skip

        threads_mod.run_chunks(part, b - a, threads)


def solve_positions(
    levels: list[Level],
    maps: list[np.ndarray],
    rng: np.random.Generator,
    iterations: int = 6,
    final_iterations: int = 6,
    parallel: bool = False,
    threads: int = 1,
) -> np.ndarray:
    """Solve the position field from the coarsest level to level 0.

    Vertices of one colour are independent; ``parallel=True`` updates them with ``prange``
    (same result, faster on an idle multi-core machine, slower on an oversubscribed one);
    ``threads = 2`` shares each colour phase of the levels of at least 8,000 vertices between
    the caller and a helper thread in chunks (same result;
    :func:`crossgen.quad.threads.run_chunks`).

    Returns
    -------
    O : (n0, 3) float64
        Lattice origins of level 0, each the lattice point nearest its vertex.
    """
    from crossgen.quad.prepare import tangent_frames

    top = levels[-1]
    e1, e2 = tangent_frames(top.N)
    xy = rng.uniform(-1.0, 1.0, size=(len(top.V), 2))
    O = top.V + top.S[:, None] * (xy[:, :1] * e1 + xy[:, 1:] * e2)
    for li in range(len(levels) - 1, -1, -1):
        lv = levels[li]
        sweeps = final_iterations if li == 0 else iterations
        if threads > 1 and len(lv.V) >= _THREADED_LEVEL:
            M = np.zeros((len(lv.idx), 3))

            def middles(lo: int, hi: int, lv: Level = lv, M: np.ndarray = M) -> None:
                _link_middles_part(lv.V, lv.N, lv.ptr, lv.idx, M, lo, hi)

            threads_mod.run_chunks(middles, len(lv.V), threads)
        else:
            M = _link_middles(lv.V, lv.N, lv.ptr, lv.idx)
        for _ in range(sweeps):
            if threads > 1 and not parallel and len(lv.V) >= _THREADED_LEVEL:
                _sweep_threaded(lv, O, M, threads)
                continue
            sweep = _sweep_parallel if parallel and len(lv.V) > 20_000 else _sweep_serial
            sweep(
                lv.V, lv.N, lv.Q, O, lv.S, lv.ptr, lv.idx, lv.w, lv.CO, lv.CQ, lv.COw,
                lv.phase_ptr, lv.phase_idx, M,
            )  # fmt: skip
        if li > 0:
            O = O[maps[li - 1]]  # prolong: each fine vertex copies its coarse node
            fine = levels[li - 1]
            O = O - fine.N * np.einsum("ij,ij->i", fine.N, O - fine.V)[:, None]
    return O
