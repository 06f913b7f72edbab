"""_pcg.py: Jacobi-preconditioned conjugate gradients for sparse Hermitian systems (numba).

Single-threaded loops, so that the solve neither depends on nor fights over BLAS
threads; used by :mod:`crossgen.field` for its one linear solve.
"""

from __future__ import annotations

import numba
import numpy as np
import scipy.sparse as sp


@numba.njit(cache=True)
def _csr_matvec(indptr, indices, data, x, out):
    for i in range(len(indptr) - 1):
        acc = 0.0j
        for k in range(indptr[i], indptr[i + 1]):
            acc += data[k] * x[indices[k]]
        out[i] = acc


@numba.njit(cache=True)
def _pcg_kernel(indptr, indices, data, dinv, b, x, rtol, maxiter):
    n = len(b)
    r = np.zeros(n, dtype=np.complex128)
    z = np.zeros(n, dtype=np.complex128)
    p = np.zeros(n, dtype=np.complex128)
    q = np.zeros(n, dtype=np.complex128)
    _csr_matvec(indptr, indices, data, x, q)
    bnorm2 = 0.0
    for i in range(n):
        r[i] = b[i] - q[i]
        bnorm2 += b[i].real ** 2 + b[i].imag ** 2
    if bnorm2 == 0.0:
        return 0
    stop = rtol * rtol * bnorm2
    rz = 0.0
    for i in range(n):
        z[i] = dinv[i] * r[i]
        p[i] = z[i]
        rz += (np.conj(r[i]) * z[i]).real
    for it in range(maxiter):
        _csr_matvec(indptr, indices, data, p, q)
        pq = 0.0
        for i in range(n):
            pq += (np.conj(p[i]) * q[i]).real
        if pq <= 0.0:
            return it
        alpha = rz / pq
        rr = 0.0
        for i in range(n):
            x[i] += alpha * p[i]
            r[i] -= alpha * q[i]
            rr += r[i].real ** 2 + r[i].imag ** 2
        if rr < stop:
            return it + 1
        rz_new = 0.0
        for i in range(n):
            z[i] = dinv[i] * r[i]
            rz_new += (np.conj(r[i]) * z[i]).real
        beta = rz_new / rz
        rz = rz_new
        for i in range(n):
            p[i] = z[i] + beta * p[i]
    return maxiter


def pcg_hermitian(
    M: sp.spmatrix,
    b: np.ndarray,
    x0: np.ndarray | None = None,
    *,
    rtol: float = 1e-7,
    maxiter: int = 20_000,
) -> tuple[np.ndarray, int]:
    """Solve ``M x = b`` for a Hermitian positive definite sparse ``M``.

    Parameters
    ----------
    M : (n, n) sparse complex
        Hermitian positive definite, with a positive diagonal.
    b : (n,) complex
    x0 : (n,) complex, optional
        Starting guess (zero by default).
    rtol : float
        Stop when ``|b - M x| <= rtol |b|``.
    maxiter : int

    Returns
    -------
    x : (n,) complex128
    iterations : int
        ``maxiter`` means it did not converge.
    """
    M = sp.csr_matrix(M, dtype=np.complex128)
    b = np.ascontiguousarray(b, dtype=np.complex128)
    if M.shape != (len(b), len(b)):
        raise ValueError(f"matrix {M.shape} does not match right-hand side of length {len(b)}")
    d = M.diagonal().real
    if (d <= 0).any():
        raise ValueError("matrix diagonal must be positive")
    x = np.zeros(len(b), np.complex128) if x0 is None else np.array(x0, dtype=np.complex128)
    iters = _pcg_kernel(
        M.indptr.astype(np.int64),
        M.indices.astype(np.int64),
        M.data,
        1.0 / d,
        b,
        x,
        float(rtol),
        int(maxiter),
    )
    return x, int(iters)
