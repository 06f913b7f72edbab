"""hierarchy.py: multi-resolution vertex graph for the position field (Instant Meshes style).

Level 0 is the (refined) input mesh's vertex graph with unit link weights. Each coarser level
pairs neighbouring vertices by a greedy matching (similar normals and similar areas first), so it
has about half the nodes. Every level carries a greedy colouring: vertices of one colour share no
link and can be updated in parallel by Gauss-Seidel sweeps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from crossgen.quad.edges import bucket_order, sorted_pairs, unique_pairs


@dataclass
class Level:
    """One level of the hierarchy.

    Attributes
    ----------
    V, N : (n, 3) float64
        Positions and unit normals.
    A : (n,) float64
        Areas.
    ptr : (n + 1,) int64, idx : (l,) int64, w : (l,) float64
        CSR adjacency (both directions of each link).
    phase_ptr : (c + 1,) int64, phase_idx : (n,) int64
        Vertices of colour ``k`` are ``phase_idx[phase_ptr[k]:phase_ptr[k + 1]]``.
    to_upper : (n, 2) int64
        Children of each node on the finer level (-1 for none); empty on level 0.
    Q : (n, 3) float64
        Orientation field representative.
    CO, CQ : (n, 3) float64, COw : (n,) float64
        Position constraints (see ``prepare.feature_constraints``).
    S : (n,) float64
        Lattice spacing.
    """

    V: np.ndarray
    N: np.ndarray
    A: np.ndarray
    ptr: np.ndarray
    idx: np.ndarray
    w: np.ndarray
    phase_ptr: np.ndarray
    phase_idx: np.ndarray
    to_upper: np.ndarray
    Q: np.ndarray
    CO: np.ndarray
    CQ: np.ndarray
    COw: np.ndarray
    S: np.ndarray


def csr_from_edges(
    E: np.ndarray, n: int, w: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """CSR adjacency ``(ptr (n+1,), idx (2e,), w (2e,))`` of undirected edges ``E (e, 2)``.

    Neighbours of each vertex are sorted by index.
    """
    if w is None:
        w = np.ones(len(E))
    src = np.concatenate([E[:, 0], E[:, 1]])
    dst = np.concatenate([E[:, 1], E[:, 0]])
    ww = np.concatenate([w, w])
    order = sorted_pairs(src, dst, n)  # by source, then destination (stable)
    src, dst, ww = src[order], dst[order], ww[order]
    ptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(src, minlength=n), out=ptr[1:])
    return ptr, dst.astype(np.int64), ww.astype(np.float64)


@numba.njit(cache=True)
def _greedy_colouring(ptr, idx, order):
    n = len(ptr) - 1
    colour = np.full(n, -1, dtype=np.int64)
    used = np.full(64, -1, dtype=np.int64)
    for t in range(n):
        i = order[t]
        for e in range(ptr[i], ptr[i + 1]):
            c = colour[idx[e]]
            if c >= 0 and c < 64:
                used[c] = i
        c = 0
        while c < 64 and used[c] == i:
            c += 1
        colour[i] = c
    return colour


def colour_phases(ptr: np.ndarray, idx: np.ndarray, rng: np.random.Generator):
    """Greedy colouring in a random vertex order; returns ``(phase_ptr, phase_idx)``."""
    n = len(ptr) - 1
    colour = _greedy_colouring(ptr, idx, rng.permutation(n).astype(np.int64))
    # a stable counting sort by colour: np.argsort(colour, kind="stable") and the offsets
    phase_idx, phase_ptr = bucket_order(colour, int(colour.max()) + 1 if n else 0)
    return phase_ptr, phase_idx


@numba.njit(cache=True)
def _match(ptr, idx, order_src, order_dst, n):
    """Greedy matching over links in the given order; returns (to_upper (m, 2), to_lower (n,))."""
    to_lower = np.full(n, -1, dtype=np.int64)
    to_upper = np.full((n, 2), -1, dtype=np.int64)
    m = 0
    for t in range(len(order_src)):
        i, k = order_src[t], order_dst[t]
        if to_lower[i] >= 0 or to_lower[k] >= 0:
            continue
        to_lower[i] = m
        to_lower[k] = m
        to_upper[m, 0] = i
        to_upper[m, 1] = k
        m += 1
    for i in range(n):
        if to_lower[i] < 0:
            to_lower[i] = m
            to_upper[m, 0] = i
            m += 1
    return to_upper[:m], to_lower


def downsample(level: Level, rng: np.random.Generator) -> tuple[Level, np.ndarray]:
    """The next coarser level and the fine -> coarse map ``(n_fine,) int64``."""
    n = len(level.V)
    src = np.repeat(np.arange(n), np.diff(level.ptr))
    dst = level.idx
    once = src < dst
    src, dst = src[once], dst[once]
    ratio = level.A[src] / np.maximum(level.A[dst], 1e-30)
    score = np.einsum("ij,ij->i", level.N[src], level.N[dst]) * np.minimum(ratio, 1.0 / ratio)
    order = np.argsort(-score, kind="stable")
    to_upper, to_lower = _match(level.ptr, level.idx, src[order], dst[order], n)
    a, b = to_upper[:, 0], to_upper[:, 1]
    pair = b >= 0
    bb = np.where(pair, b, a)
    Aa, Ab = level.A[a], np.where(pair, level.A[bb], 0.0)
    A = Aa + Ab
    V = (level.V[a] * Aa[:, None] + level.V[bb] * Ab[:, None]) / np.maximum(A, 1e-30)[:, None]
    N = level.N[a] * Aa[:, None] + level.N[bb] * Ab[:, None]
    N /= np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-30)
    # coarse links: fine links mapped through to_lower, self-links dropped, duplicates summed
    cs, cd = to_lower[src], to_lower[dst]
    keep = cs != cd
    m = len(to_upper)
    lo, hi = np.minimum(cs[keep], cd[keep]), np.maximum(cs[keep], cd[keep])
    E, inv = unique_pairs(lo, hi, m)  # pairs in (lo, hi) order
    w = np.bincount(inv, weights=level.w[np.flatnonzero(once)[keep]], minlength=len(E))
    ptr, idx, ww = csr_from_edges(E, m, w)
    phase_ptr, phase_idx = colour_phases(ptr, idx, rng)
    Q = _merge_orientations(level.Q, level.N, to_upper, A, level.A, N)
    CO, CQ, COw = _merge_constraints(level, to_upper, V, N)
    S = (level.S[a] * Aa + level.S[bb] * Ab) / np.maximum(A, 1e-30)
    coarse = Level(V, N, A, ptr, idx, ww, phase_ptr, phase_idx, to_upper, Q, CO, CQ, COw, S)
    return coarse, to_lower


def _merge_orientations(Qf, Nf, to_upper, A, Af, N):
    """Coarse orientation: the area-weighted, 4-RoSy-matched mean of the children."""
    a, b = to_upper[:, 0], to_upper[:, 1]
    pair = b >= 0
    bb = np.where(pair, b, a)
    qa, qb = Qf[a], Qf[bb]
    # choose the representative of b's cross closest to qa
    tb = np.cross(Nf[bb], qb)
    da, db = np.einsum("ij,ij->i", qa, qb), np.einsum("ij,ij->i", qa, tb)
    use_t = np.abs(db) > np.abs(da)
    sign = np.sign(np.where(use_t, db, da))
    sign[sign == 0] = 1.0
    qb = np.where(use_t[:, None], tb, qb) * sign[:, None]
    q = qa * Af[a][:, None] + np.where(pair[:, None], qb * Af[bb][:, None], 0.0)
    q -= N * np.einsum("ij,ij->i", q, N)[:, None]
    length = np.linalg.norm(q, axis=1, keepdims=True)
    fallback = qa - N * np.einsum("ij,ij->i", qa, N)[:, None]
    q = np.where(length > 1e-12, q, fallback)
    return q / np.maximum(np.linalg.norm(q, axis=1, keepdims=True), 1e-30)


def _merge_constraints(level: Level, to_upper, V, N):
    """A coarse node copies the constraint of its first constrained child."""
    a, b = to_upper[:, 0], to_upper[:, 1]
    bb = np.where(b >= 0, b, a)
    pick = np.where(level.COw[a] > 0, a, bb)
    CO = level.CO[pick].copy()
    CQ = level.CQ[pick].copy()
    COw = np.maximum(level.COw[a], level.COw[bb])
    return CO, CQ, COw


def build_hierarchy(base: Level, rng: np.random.Generator, min_nodes: int = 16) -> tuple:
    """Levels ``[fine, ..., coarse]`` and the fine -> coarse maps between them."""
    levels, maps = [base], []
    while len(levels[-1].V) > min_nodes and len(levels) < 25:
        coarse, to_lower = downsample(levels[-1], rng)
        if len(coarse.V) > 0.9 * len(levels[-1].V):
            break
        levels.append(coarse)
        maps.append(to_lower)
    return levels, maps
