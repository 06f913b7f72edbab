"""Synthetic cached samples for the training tests (a sphere or an ellipsoid, no teacher solve)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from training import data


def ellipsoid_sample(n: int = 6000, axes=(0.4, 0.3, 0.2), seed: int = 0) -> dict:
    """A cached-sample dict of an ellipsoid: points, normals, a tangent field ``u``
    (along latitude circles), curvature, shell queries with their exact-enough SDF."""
    rng = np.random.default_rng(seed)
    axes = np.asarray(axes)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    p = d * axes
    nrm = p / axes**2
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    u = np.cross(np.array([0.0, 0.0, 1.0]), nrm)
    bad = np.linalg.norm(u, axis=1) < 1e-3
    u[bad] = np.cross(np.array([1.0, 0.0, 0.0]), nrm[bad])
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    t = rng.uniform(-data.SHELL, data.SHELL, n)
    q = p + t[:, None] * nrm
    k = np.stack([np.full(n, 1 / axes.min()), np.full(n, 1 / axes.max())], axis=1)
    return {
        "points": p.astype(np.float32),
        "normals": nrm.astype(np.float16),
        "u": u.astype(np.float16),
        "k": k.astype(np.float16),
        "pd1": u.astype(np.float16),
        "query": q.astype(np.float32),
        "sdf": t.astype(np.float32),
    }


def write_cache(root: Path, ids: list[str], **kw) -> Path:
    """Write one ellipsoid sample per id into the cache folder ``root``."""
    root.mkdir(parents=True, exist_ok=True)
    for i, sid in enumerate(ids):
        np.savez(data.cache_path(root, sid), **ellipsoid_sample(seed=i, **kw))
    return root


def coords_of(keys: np.ndarray) -> np.ndarray:
    """Voxel coordinates ``(k, 3) int64`` of linearised keys (inverse of ``sparse.keys``)."""
    mask = (1 << 21) - 1
    return np.stack([keys >> 42, (keys >> 21) & mask, keys & mask], axis=1)
