"""metrics.py: the one definition of every reported metric (DESIGN.md, "Metrics").

Sections: cross field (angular error, anisotropy mask, singularity summary),
surfaces (Chamfer distance), and, appended by the quad engineer, quad mesh quality.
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
