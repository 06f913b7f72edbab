"""field_smoothing.py: diffuse a cross field over the nearest-neighbour graph of its points.

The learned field is predicted point by point, so its errors include a part that changes
from one point to the next. A few rounds of averaging over each point's ``k`` nearest
neighbours remove that part while keeping the field's large-scale layout.

Averaging crosses: a cross ``{u, n x u, -u, -n x u}`` in the tangent frame ``(e1, e2)`` of
a point is the unit complex number ``exp(4 i alpha)`` (``alpha`` the angle of ``u``), the
same for all four directions. A neighbour's cross is carried into the point's tangent
plane by the smallest rotation that takes its normal to the point's, with the normal's
sign matched first, so any of its four directions gives the same result and neighbours
whose normals point the other way (the two sides of a thin sheet, estimated normals with
flipped signs) count alike. Each round

    z_i <- sum_{j in N(i)} m_j exp(4 i alpha_ij),        m_i <- |z_i| / k

with ``alpha_ij`` the angle of ``u_j`` in frame ``i`` and ``m`` starting at the given
weights (e.g. how sharply the model's tensor defines the direction), so confident points
carry more and a point whose neighbours disagree carries less in the next round. After
``r`` rounds the field has been averaged over about ``sqrt(r k)`` point spacings.
"""

from __future__ import annotations

import numba
import numpy as np
from scipy.spatial import cKDTree

from crossgen.runtime import tangent_unit


@numba.njit(parallel=True, cache=True)
def _round(nbr, u, m, n_src, n_dst, e1, e2, out_u, out_m):  # pragma: no cover - compiled
    """One averaging round: destination point ``i`` sums the crosses of source points
    ``nbr[i]`` (directions ``u``, weights ``m``, normals ``n_src``) in its frame ``e1, e2``
    (normal ``n_dst``); writes its direction and new weight (``|sum| / k``)."""
    n, k = nbr.shape
    for i in numba.prange(n):
        zx = 0.0
        zy = 0.0
        fx = 1.0  # fallback: the nearest source's direction, when all weights are 0
        fy = 0.0
        for t in range(k):
            j = nbr[i, t]
            # turn u_j by the smallest rotation taking n_j (sign matched) to n_i:
            # R x = x + w x x + w x (w x x) / (1 + c), w = n_j x n_i, c = n_j . n_i
            c = n_src[j, 0] * n_dst[i, 0] + n_src[j, 1] * n_dst[i, 1] + n_src[j, 2] * n_dst[i, 2]
            sg = 1.0 if c >= 0.0 else -1.0
            c *= sg
            wx = sg * (n_src[j, 1] * n_dst[i, 2] - n_src[j, 2] * n_dst[i, 1])
            wy = sg * (n_src[j, 2] * n_dst[i, 0] - n_src[j, 0] * n_dst[i, 2])
            wz = sg * (n_src[j, 0] * n_dst[i, 1] - n_src[j, 1] * n_dst[i, 0])
            ax = wy * u[j, 2] - wz * u[j, 1]
            ay = wz * u[j, 0] - wx * u[j, 2]
            az = wx * u[j, 1] - wy * u[j, 0]
            f = 1.0 / (1.0 + c)
            rx = u[j, 0] + ax + f * (wy * az - wz * ay)
            ry = u[j, 1] + ay + f * (wz * ax - wx * az)
            rz = u[j, 2] + az + f * (wx * ay - wy * ax)
            x = rx * e1[i, 0] + ry * e1[i, 1] + rz * e1[i, 2]
            y = rx * e2[i, 0] + ry * e2[i, 1] + rz * e2[i, 2]
            r2 = x * x + y * y
            if r2 < 1e-24:
                continue
            if t == 0:
                fx, fy = x, y
            c2 = (x * x - y * y) / r2  # cos 2a, sin 2a
            s2 = 2.0 * x * y / r2
            zx += m[j] * (c2 * c2 - s2 * s2)  # cos 4a, sin 4a
            zy += m[j] * (2.0 * c2 * s2)
        r = np.sqrt(zx * zx + zy * zy)
        out_m[i] = r / k
        a = np.arctan2(zy, zx) / 4.0 if r > 1e-300 else np.arctan2(fy, fx)
        ca, sa = np.cos(a), np.sin(a)
        for q in range(3):
            out_u[i, q] = ca * e1[i, q] + sa * e2[i, q]


def smooth_cross_field(
    points: np.ndarray,
    normals: np.ndarray,
    u: np.ndarray,
    weights: np.ndarray | None = None,
    length: float = 0.05,
    neighbours: int = 16,
    max_points: int = 40_000,
    max_rounds: int = 64,
    seed: int = 0,
) -> np.ndarray:
    """Cross field ``u`` averaged over its points' nearest-neighbour graph.

    Each round averages over the ``neighbours`` nearest points (the point itself included),
    a step of mean square length ``s^2``; ``round((length / s)^2)`` rounds (at least 1, at
    most ``max_rounds``) average over a width of about ``length``, whatever the density.
    Above ``max_points`` points a random subset of that size is smoothed and every point
    then takes one round from its nearest subset points, so the cost stays bounded.

    Parameters
    ----------
    points : (n, 3) float, where the field is given (unit-cube frame for the default length)
    normals : (n, 3) float, normals there (their signs do not matter; rows of zeros are
        left out and keep their ``u``)
    u : (n, 3) float, one direction of the cross per point
    weights : (n,) float >= 0, confidence of each direction (default all 1)
    length : width of the averaging, in the units of ``points``; 0 returns ``u`` projected
        and normalised
    neighbours : k of the graph
    max_points, max_rounds : cost bounds (above)
    seed : seed of the subset

    Returns
    -------
    (n, 3) float64 unit directions tangent to ``normals``
    """
    p = np.asarray(points, dtype=np.float64)
    nrm = np.asarray(normals, dtype=np.float64)
    u = np.asarray(u, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or nrm.shape != p.shape or u.shape != p.shape:
        raise ValueError("points, normals and u must all be (n, 3) arrays of one length")
    m = np.ones(len(p)) if weights is None else np.asarray(weights, dtype=np.float64).copy()
    if m.shape != (len(p),) or not np.all(np.isfinite(m)) or (m < 0).any():
        raise ValueError("weights must be (n,) finite and >= 0")
    if not (np.isfinite(length) and length >= 0):
        raise ValueError(f"length must be a finite number >= 0, got {length}")
    size = np.linalg.norm(nrm, axis=1)
    if (size < 1e-12).any():  # zero normals (degenerate faces): left out, kept as given
        ok = size >= 1e-12
        out = tangent_unit(u, nrm)
        if ok.any():
            out[ok] = smooth_cross_field(
                p[ok], nrm[ok], u[ok], m[ok], length, neighbours, max_points, max_rounds, seed
            )
        return out
    nrm = nrm / size[:, None]
    cur = tangent_unit(u, nrm)
    k = min(int(neighbours), len(p))
    if length == 0 or k < 2:
        return cur
    from crossgen.quad.prepare import tangent_frames  # any frame: the result does not depend on it

    e1, e2 = tangent_frames(nrm)
    sub = np.arange(len(p))
    if len(p) > max_points:
        sub = np.sort(np.random.default_rng(seed).choice(len(p), max_points, replace=False))
    dist, nbr = cKDTree(p[sub]).query(p[sub], k, workers=-1)
    rounds = int(np.clip(np.rint(length**2 / max(float(np.mean(dist**2)), 1e-30)), 1, max_rounds))
    nbr = nbr.astype(np.int64)
    cu, cm = cur[sub], m[sub]
    out_u, out_m = np.empty_like(cu), np.empty_like(cm)
    args = (nrm[sub], nrm[sub], e1[sub], e2[sub])
    for _ in range(rounds):
        _round(nbr, cu, cm, *args, out_u, out_m)
        cu, out_u = out_u, cu
        cm, out_m = out_m, cm
    if len(sub) == len(p):
        return cu
    # every point: one round over its nearest subset points, in its own frame
    _, near = cKDTree(p[sub]).query(p, k, workers=-1)
    full_u, full_m = np.empty_like(cur), np.empty_like(m)
    _round(near.astype(np.int64), cu, cm, nrm[sub], nrm, e1, e2, full_u, full_m)
    return full_u
