"""metrics.py: the one definition of every reported metric (DESIGN.md, "Metrics").

Sections: cross field (angular error, anisotropy mask, singularity summary,
feature alignment) and, by the quad engineer, quad mesh quality with Chamfer distance.
"""

from __future__ import annotations

import numpy as np

# ---------------------------------------------------------------------------
# Cross field
# ---------------------------------------------------------------------------

ANISOTROPY_THRESHOLD = 0.1


def _unit_rows(name: str, x: np.ndarray, n: int | None = None) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"{name} must be (n, 3), got shape {x.shape}")
    if n is not None and len(x) != n:
        raise ValueError(f"{name} has {len(x)} rows, expected {n}")
    if not np.isfinite(x).all():
        raise ValueError(f"{name} contains NaN or inf")
    return x


def angular_error(a: np.ndarray, d1: np.ndarray, d2: np.ndarray) -> np.ndarray:
    """Angular error of a cross field against principal directions.

    ``AE = |a.d1| + |a.d2| - 1`` with ``a`` first projected onto the plane of
    ``d1, d2`` and normalised, so ``AE`` lies in ``[0, sqrt(2) - 1]``: 0 when the
    cross ``{a, n x a}`` matches ``{d1, d2}`` (any of the 4 directions), the maximum
    at 45 degrees. For a small angle ``t`` to the nearest direction ``AE ~ t``
    (radians); a uniformly random field averages ``4 / pi - 1 ~ 0.273``.

    Parameters
    ----------
    a : (n, 3) float
        Field direction (one representative of the cross).
    d1, d2 : (n, 3) float
        Orthonormal principal directions.

    Returns
    -------
    ae : (n,) float64
    """
    a = _unit_rows("a", a)
    d1 = _unit_rows("d1", d1, len(a))
    d2 = _unit_rows("d2", d2, len(a))
    c1 = np.einsum("ij,ij->i", a, d1)
    c2 = np.einsum("ij,ij->i", a, d2)
    r = np.hypot(c1, c2)
    ok = r > 1e-12
    ae = np.full(len(a), np.sqrt(2.0) - 1.0)  # a normal to the plane: no information
    ae[ok] = (np.abs(c1[ok]) + np.abs(c2[ok])) / r[ok] - 1.0
    return ae


def anisotropic_mask(
    k1: np.ndarray, k2: np.ndarray, threshold: float = ANISOTROPY_THRESHOLD
) -> np.ndarray:
    """Points where principal directions are well defined, ``(n,) bool``.

    ``|k1 - k2| / (|k1| + |k2|) > threshold`` (0 where both curvatures vanish).
    """
    from crossgen.curvature import anisotropy

    k1, k2 = np.asarray(k1, dtype=np.float64), np.asarray(k2, dtype=np.float64)
    if k1.shape != k2.shape or k1.ndim != 1:
        raise ValueError(f"k1 and k2 must be (n,) of equal length, got {k1.shape} and {k2.shape}")
    return anisotropy(k1, k2) > threshold


def ae_summary(
    a: np.ndarray, d1: np.ndarray, d2: np.ndarray, k1: np.ndarray, k2: np.ndarray
) -> dict:
    """Mean AE over all points and over anisotropic points, as a dict.

    Keys: ``ae_all``, ``ae_aniso`` (``nan`` when no point is anisotropic),
    ``n``, ``n_aniso``.
    """
    ae = angular_error(a, d1, d2)
    mask = anisotropic_mask(k1, k2)
    return {
        "ae_all": float(ae.mean()),
        "ae_aniso": float(ae[mask].mean()) if mask.any() else float("nan"),
        "n": int(len(ae)),
        "n_aniso": int(mask.sum()),
    }


def singularity_summary(index: np.ndarray, euler: int | None = None) -> dict:
    """Counts of a field's singularities.

    Parameters
    ----------
    index : (s,) int
        Indices in quarters (from :func:`crossgen.field.singularities`).
    euler : int, optional
        Euler characteristic; when given, ``sum_ok`` says whether the indices sum
        to ``4 * euler`` (Poincare-Hopf).

    Returns
    -------
    dict
        ``count``, ``positive``, ``negative``, ``sum_quarters``, ``by_index``
        (``{index: count}``) and, with ``euler``, ``sum_ok``.
    """
    index = np.asarray(index, dtype=np.int64).reshape(-1)
    values, counts = np.unique(index, return_counts=True)
    out = {
        "count": int(len(index)),
        "positive": int((index > 0).sum()),
        "negative": int((index < 0).sum()),
        "sum_quarters": int(index.sum()),
        "by_index": {int(v): int(c) for v, c in zip(values, counts, strict=True)},
    }
    if euler is not None:
        out["sum_ok"] = bool(index.sum() == 4 * int(euler))
    return out


def feature_alignment(u: np.ndarray, edge_dir: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """``|sin|`` of the angle between a cross and an edge direction, 4-fold symmetric.

    The angle ``t`` between ``u`` and the edge direction projected into the face
    plane is reduced modulo 90 degrees; returns ``|sin(t)|`` of the reduced angle,
    ``(n,)`` in ``[0, sin 45]``.

    Parameters
    ----------
    u : (n, 3) float
        Field per face.
    edge_dir : (n, 3) float
        Feature edge direction next to each face.
    normals : (n, 3) float
        Unit face normals.
    """
    u = _unit_rows("u", u)
    t = _unit_rows("edge_dir", edge_dir, len(u))
    n = _unit_rows("normals", normals, len(u))
    v = np.cross(n, u)
    c1 = np.abs(np.einsum("ij,ij->i", t, u))
    c2 = np.abs(np.einsum("ij,ij->i", t, v))
    r = np.maximum(np.hypot(c1, c2), 1e-300)
    return np.minimum(c1, c2) / r  # sin of the angle to the nearest cross direction


# ---------------------------------------------------------------------------
# Quad mesh quality (quad engineer)
#
# Corners k = 0..3 of a quad (p0, p1, p2, p3), edges L_k = p_{k+1} - p_k.
# Corner normal N_k = L_{k-1} x L_k, centre normal n_c = unit((L0 - L2) x (L1 - L3)),
# signed corner area alpha_k = N_k . n_c (twice the corner triangle's area).
# ---------------------------------------------------------------------------


def _quad_corners(QV: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Edge vectors ``L (q, 4, 3)`` and signed corner areas ``alpha (q, 4)``."""
    P = QV[Q]  # (q, 4, 3)
    L = np.roll(P, -1, axis=1) - P  # L_k = p_{k+1} - p_k
    Nk = np.cross(np.roll(L, 1, axis=1), L)  # corner k: L_{k-1} x L_k
    nc = np.cross(L[:, 0] - L[:, 2], L[:, 1] - L[:, 3])
    nc /= np.maximum(np.linalg.norm(nc, axis=1, keepdims=True), 1e-300)
    alpha = np.einsum("qkj,qj->qk", Nk, nc)
    return L, alpha


def quad_corner_angles(QV: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Interior corner angles in degrees, ``(q, 4)``; reflex (360 - t) where alpha < 0."""
    L, alpha = _quad_corners(QV, Q)
    a, b = -np.roll(L, 1, axis=1), L  # corner k: towards p_{k-1} and towards p_{k+1}
    cos = np.einsum("qkj,qkj->qk", a, b) / np.maximum(
        np.linalg.norm(a, axis=2) * np.linalg.norm(b, axis=2), 1e-300
    )
    theta = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    return np.where(alpha < 0, 360.0 - theta, theta)


def quad_valence_singularities(Q: np.ndarray, QV: np.ndarray) -> tuple[int, int]:
    """Irregular vertices of a quad mesh: ``(interior, boundary)`` counts.

    Interior vertices are irregular with valence != 4. Boundary vertices (on an open edge) are
    irregular with valence != 3, except valence 2 at a corner whose two boundary edges meet at
    45 to 135 degrees. Valence counts distinct edge neighbours.
    """
    E = np.sort(np.stack([Q, np.roll(Q, -1, axis=1)], axis=2).reshape(-1, 2), axis=1)
    E, count = np.unique(E, axis=0, return_counts=True)
    n = len(QV)
    val = np.bincount(E.ravel(), minlength=n)
    used = np.zeros(n, dtype=bool)
    used[Q.ravel()] = True
    open_e = E[count == 1]
    on_b = np.zeros(n, dtype=bool)
    on_b[open_e.ravel()] = True
    interior = int(np.sum(used & ~on_b & (val != 4)))
    corner = np.zeros(n, dtype=bool)
    bdeg = np.bincount(open_e.ravel(), minlength=n)
    two = np.flatnonzero(on_b & (val == 2) & (bdeg == 2))
    if len(two):
        own = np.concatenate([open_e[:, 0], open_e[:, 1]])
        other = np.concatenate([open_e[:, 1], open_e[:, 0]])
        order = np.argsort(own, kind="stable")
        own, other = own[order], other[order]
        start = np.searchsorted(own, two)
        a = QV[other[start]] - QV[two]
        b = QV[other[start + 1]] - QV[two]
        cos = np.einsum("ij,ij->i", a, b) / np.maximum(
            np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-300
        )
        corner[two] = np.abs(cos) < np.cos(np.radians(45.0))
    boundary = int(np.sum(on_b & (val != 3) & ~corner))
    return interior, boundary


def chamfer_distance(
    V_a: np.ndarray,
    F_a: np.ndarray,
    V_b: np.ndarray,
    F_b: np.ndarray,
    *,
    count: int = 20_000,
    seed: int = 0,
) -> float:
    """Symmetric Chamfer distance between two surfaces (DESIGN.md: mean point-to-surface
    distance both ways).

    ``count`` points are drawn area-uniformly on each surface; each is measured to the exact
    closest point of the other surface; the result is the mean of the two mean distances, in the
    units of the input (normalise both to the unit cube first to compare shapes).

    Parameters
    ----------
    V_a : (n, 3) float, F_a : (f, 3) or (f, 4) int
        First surface (quads are split into two triangles along the shorter diagonal).
    V_b : (m, 3) float, F_b : (g, 3) or (g, 4) int
        Second surface.
    count : int
        Samples per surface.
    seed : int
    """
    from crossgen.sample import sample_surface

    Ta, Tb = _triangles(V_a, F_a), _triangles(V_b, F_b)
    pa, _, _ = sample_surface(np.asarray(V_a, np.float64), Ta, count, seed=seed)
    pb, _, _ = sample_surface(np.asarray(V_b, np.float64), Tb, count, seed=seed + 1)
    d_ab = _point_to_surface(pa, np.asarray(V_b, np.float64), Tb)
    d_ba = _point_to_surface(pb, np.asarray(V_a, np.float64), Ta)
    return float(0.5 * (d_ab.mean() + d_ba.mean()))


def _triangles(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Triangles of a triangle or quad mesh; quads split along the shorter diagonal."""
    F = np.asarray(F, dtype=np.int64)
    if F.ndim != 2 or F.shape[1] not in (3, 4):
        raise ValueError(f"faces must be (f, 3) or (f, 4), got shape {F.shape}")
    if F.shape[1] == 3:
        return F
    V = np.asarray(V, dtype=np.float64)
    d02 = np.linalg.norm(V[F[:, 2]] - V[F[:, 0]], axis=1)
    d13 = np.linalg.norm(V[F[:, 3]] - V[F[:, 1]], axis=1)
    short02 = (d02 <= d13)[:, None]
    t1 = np.where(short02, F[:, [0, 1, 2]], F[:, [0, 1, 3]])
    t2 = np.where(short02, F[:, [0, 2, 3]], F[:, [1, 2, 3]])
    T = np.concatenate([t1, t2])
    return T[(T[:, 0] != T[:, 1]) & (T[:, 1] != T[:, 2]) & (T[:, 0] != T[:, 2])]


def _point_to_surface(points: np.ndarray, V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Exact distance from each point to the triangle mesh ``V, F``, ``(n,)``."""
    from crossgen.quad.prepare import refine_long_edges
    from crossgen.quad.smooth import SurfaceProjector

    diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    Vr, Fr, _, _ = refine_long_edges(V, F, diag / 64.0)  # short triangles: reliable candidates
    closest = SurfaceProjector(Vr, Fr, np.zeros((0, 2), np.int64), k=16).to_surface(points)
    return np.linalg.norm(points - closest, axis=1)


def quad_quality(
    QV: np.ndarray,
    Q: np.ndarray,
    ref_V: np.ndarray | None = None,
    ref_F: np.ndarray | None = None,
) -> dict:
    """Every quad mesh figure of DESIGN.md for ``QV (m, 3), Q (q, 4)``.

    Returns a dict with

    - ``faces``, ``vertices``: counts;
    - ``quad_share``: fraction of faces with four distinct corners;
    - ``area_distortion``: std / mean of the quad areas ``|(p2 - p0) x (p3 - p1)| / 2``;
    - ``angle_distortion_deg``: RMS over all corners of (corner angle - 90 degrees);
    - ``jacobian_ratio``: mean over quads of min_k alpha_k / max_k alpha_k (Verdict-style);
    - ``scaled_jacobian``: mean over quads of min_k alpha_k / (|L_{k-1}| |L_k|);
    - ``singular_vertices`` (and ``singular_interior``, ``singular_boundary``): see
      :func:`quad_valence_singularities`;
    - ``non_manifold_edges``: edges with more than two faces; ``open_edges``: with one;
    - ``orientation_consistency``: fraction of two-face edges traversed in opposite directions
      by their faces (1 for a consistently oriented mesh);
    - ``chamfer`` (only with ``ref_V, ref_F``): :func:`chamfer_distance` after normalising both
      with the reference's unit-cube transform.
    """
    QV = np.asarray(QV, dtype=np.float64)
    Q = np.asarray(Q)
    if QV.ndim != 2 or QV.shape[1] != 3:
        raise ValueError(f"quad vertices must be (m, 3), got shape {QV.shape}")
    if Q.ndim != 2 or Q.shape[1] != 4 or len(Q) == 0:
        raise ValueError(f"quads must be (q, 4) with q >= 1, got shape {Q.shape}")
    if Q.min() < 0 or Q.max() >= len(QV):
        raise ValueError("quad indices out of range")
    Q = Q.astype(np.int64)
    distinct = np.array([len(set(r)) for r in Q.tolist()]) == 4
    L, alpha = _quad_corners(QV, Q)
    P = QV[Q]
    area = 0.5 * np.linalg.norm(np.cross(P[:, 2] - P[:, 0], P[:, 3] - P[:, 1]), axis=1)
    theta = quad_corner_angles(QV, Q)
    amax = alpha.max(axis=1)
    jr = np.where(amax > 0, alpha.min(axis=1) / np.where(amax > 0, amax, 1.0), 0.0)
    lengths = np.linalg.norm(L, axis=2)
    sj = alpha / np.maximum(np.roll(lengths, 1, axis=1) * lengths, 1e-300)
    sj = np.nan_to_num(sj.min(axis=1), nan=0.0)
    he = np.stack([Q, np.roll(Q, -1, axis=1)], axis=2).reshape(-1, 2)
    key = np.sort(he, axis=1)
    E, inv, count = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    forward = (he[:, 0] < he[:, 1]).astype(np.int64)
    n_forward = np.bincount(inv, weights=forward, minlength=len(E))
    two = count == 2
    interior, boundary = quad_valence_singularities(Q, QV)
    out = {
        "faces": int(len(Q)),
        "vertices": int(len(np.unique(Q))),
        "quad_share": float(distinct.mean()),
        "area_distortion": float(area.std() / max(area.mean(), 1e-300)),
        "angle_distortion_deg": float(np.sqrt(np.mean((theta - 90.0) ** 2))),
        "jacobian_ratio": float(jr.mean()),
        "scaled_jacobian": float(sj.mean()),
        "singular_vertices": interior + boundary,
        "singular_interior": interior,
        "singular_boundary": boundary,
        "non_manifold_edges": int(np.sum(count > 2)),
        "open_edges": int(np.sum(count == 1)),
        "orientation_consistency": float(np.mean(n_forward[two] == 1)) if two.any() else 1.0,
    }
    if ref_V is not None and ref_F is not None:
        from crossgen.normalize import Normalization

        norm = Normalization.fit(np.asarray(ref_V, dtype=np.float64))
        out["chamfer"] = chamfer_distance(norm.apply(QV), Q, norm.apply(ref_V), ref_F)
    return out
