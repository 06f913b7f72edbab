"""lattice.py: lattice points relaxed to agree with corrected integer offsets.

After :func:`crossgen.quad.consistency.consistent_offsets` has changed some edge offsets, the
lattice points of the position field no longer agree with them; this module moves the points so
that they do, spreading each cancelled dislocation's shift over its neighbourhood.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def _relax_kernel(ptr, dst, C, w, X, iterations):
    """Gauss-Seidel sweeps ``X_i = w_i (C_i + sum_{j in N(i)} X_j)`` in vertex order.

    ``C (n, 3)`` holds the constant part of each update (anchor term minus the summed edge
    targets) and ``w (n,)`` the inverse diagonal, so a sweep reads only ``X`` and the adjacency.
    """
    n = len(X)
    for _ in range(iterations):
        for i in range(n):
            acc0 = C[i, 0]
            acc1 = C[i, 1]
            acc2 = C[i, 2]
            for k in range(ptr[i], ptr[i + 1]):
                j = dst[k]
                acc0 += X[j, 0]
                acc1 += X[j, 1]
                acc2 += X[j, 2]
            X[i, 0] = acc0 * w[i]
            X[i, 1] = acc1 * w[i]
            X[i, 2] = acc2 * w[i]
    return X


def relax_lattice_points(
    E: np.ndarray,
    N: np.ndarray,
    Q: np.ndarray,
    O: np.ndarray,
    S: np.ndarray,
    t: np.ndarray,
    anchor: np.ndarray,
    iterations: int = 200,
) -> np.ndarray:
    """Lattice points that agree with the offsets ``t``: Gauss-Seidel on
    ``sum_e |X_j - X_i - s (t_x q_i + t_y n_i x q_i)|^2 + sum_i anchor_i |X_i - O_i|^2``.

    A corrected offset asks two lattice points one cell apart to be one point; this spreads the
    shift over the neighbourhood (a dislocation relaxed), so the extracted vertex positions match
    the corrected connectivity.

    Parameters
    ----------
    E : (e, 2) int64
    N, Q, O : (n, 3) float64
        Normals, combed crosses (the frames of ``t``) and lattice origins.
    S : (n,) float64
    t : (e, 2) int64
        Offsets in the frame of ``E[:, 0]``.
    anchor : (n,) float64
        Weight that keeps each point at its origin: small (a dislocation's shift spreads over
        about ``anchor ** -0.5`` edges), large on constrained vertices.
    iterations : int
        Gauss-Seidel sweeps. Far from converged at 200 on 60k-vertex inputs, so the count acts
        as a smoothing setting: 500 gave the same quality over seeds 0-5 on the analytic shapes
        at 10k quads and took 0.15-0.46 s more (docs/BENCHMARKS.md, "Speed trades with the quad
        field (session 9)").

    Returns
    -------
    X : (n, 3) float64
    """
    anchor = np.asarray(anchor, dtype=np.float64)
    if anchor.shape != (len(O),) or (anchor < 0).any():
        raise ValueError("anchor must be (n,) and non-negative")
    E = np.ascontiguousarray(E, dtype=np.int64)
    t = np.ascontiguousarray(t, dtype=np.int64)
    ptr, dst, C, w = _system(E, N, Q, O, S, t, anchor)
    return _relax_kernel(ptr, dst, C, w, O.copy(), iterations)


@numba.njit(cache=True)
def _system(E, N, Q, O, S, t, anchor):
    """The adjacency ``(ptr, dst int32)``, constants ``C`` and inverse diagonal ``w`` of the sweeps.

    The numpy expressions this replaces, with their products and summation order:
    ``D = s (t_x q_i + t_y n_i x q_i)`` per edge (``np.cross``), ``C = anchor O`` minus
    ``D`` at each edge's first end and plus it at its second, first ends of all edges first,
    in edge order (``np.subtract.at`` over ``[i, j]`` with ``[D, -D]``), and the neighbours of
    each vertex in that same order (a stable sort of the sources).
    """
    n = len(O)
    m = len(E)
    C = np.zeros((n, 3))
    for v in range(n):
        for c in range(3):
            C[v, c] = anchor[v] * O[v, c]
    D = np.zeros((m, 3))
    for e in range(m):
        i = E[e, 0]
        j = E[e, 1]
        s = 0.5 * (S[i] + S[j])
        q0, q1, q2 = Q[i, 0], Q[i, 1], Q[i, 2]
        n0, n1, n2 = N[i, 0], N[i, 1], N[i, 2]
        x = np.float64(t[e, 0])
        y = np.float64(t[e, 1])
        D[e, 0] = s * (x * q0 + y * (n1 * q2 - n2 * q1))
        D[e, 1] = s * (x * q1 + y * (n2 * q0 - n0 * q2))
        D[e, 2] = s * (x * q2 + y * (n0 * q1 - n1 * q0))
    for e in range(m):
        i = E[e, 0]
        for c in range(3):
            C[i, c] -= D[e, c]
    for e in range(m):
        j = E[e, 1]
        for c in range(3):
            C[j, c] += D[e, c]
    degree = np.zeros(n, dtype=np.int64)
    for e in range(m):
        degree[E[e, 0]] += 1
        degree[E[e, 1]] += 1
    ptr = np.zeros(n + 1, dtype=np.int64)
    for v in range(n):
        ptr[v + 1] = ptr[v] + degree[v]
    fill = ptr[:-1].copy()
    dst = np.zeros(2 * m, dtype=np.int32)
    for e in range(m):  # sources E[:, 0] first, then E[:, 1], each in edge order
        i = E[e, 0]
        dst[fill[i]] = E[e, 1]
        fill[i] += 1
    for e in range(m):
        j = E[e, 1]
        dst[fill[j]] = E[e, 0]
        fill[j] += 1
    w = np.zeros(n)
    for v in range(n):
        w[v] = 1.0 / (anchor[v] + np.float64(degree[v]))
    return ptr, dst, C, w
