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
    iterations: int = 500,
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
        Gauss-Seidel sweeps.

    Returns
    -------
    X : (n, 3) float64
    """
    i, j = E[:, 0], E[:, 1]
    s = 0.5 * (S[i] + S[j])
    D = s[:, None] * (t[:, :1] * Q[i] + t[:, 1:] * np.cross(N[i], Q[i]))
    src = np.concatenate([i, j])
    dst = np.concatenate([j, i])
    DD = np.concatenate([D, -D])  # X[src] ~ X[dst] - DD
    order = np.argsort(src, kind="stable")
    ptr = np.zeros(len(O) + 1, dtype=np.int64)
    np.cumsum(np.bincount(src, minlength=len(O)), out=ptr[1:])
    anchor = np.asarray(anchor, dtype=np.float64)
    if anchor.shape != (len(O),) or (anchor < 0).any():
        raise ValueError("anchor must be (n,) and non-negative")
    degree = np.diff(ptr)
    C = anchor[:, None] * O
    np.subtract.at(C, src, DD)
    w = 1.0 / (anchor + degree)
    return _relax_kernel(ptr, dst[order].astype(np.int32), C, w, O.copy(), iterations)
