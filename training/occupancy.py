"""occupancy.py: the decoder's ground-truth occupancy, a function of the geometry only.

The last level's target is the set of cells whose centre lies within ``tau`` voxels of
the clean surface; each coarser level's target is the set of parents of the finer
level's cells, so the levels nest. The surface is the shape's cached, oriented sample
(50,000 area-uniform points with normals): the distance of a cell centre to it is the
distance to the nearest sample's tangent disk of radius ``DISK`` voxels,
``sqrt(h^2 + max(0, t - r)^2)`` with ``h`` the normal and ``t`` the tangential offset
(docs/MODEL.md measures it against the exact distance to the mesh). The default ``tau``
of one voxel keeps every cell that meets the surface (a point of a cell is within
``sqrt(3) / 2`` voxels of its centre) and, for any surface point, trilinear corners on
both sides of the surface (docs/MODEL.md says why).

:func:`band_target` is the previous definition (cells holding a surface sample or a
cached shell query with ``|sdf| < 1 / res``), kept for the comparison of
``python -m training.occupancy compare --shapes N``.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from crossgen import sparse

TAU = 1.0  # half width of the last level's target, in voxels
DISK = 0.25  # radius of a sample's tangent disk, in voxels

# the 27 offsets of a 3x3x3 block: a centre within one voxel of a point lies in one of them
_BLOCK = np.stack(np.meshgrid(*[np.arange(-1, 2)] * 3, indexing="ij"), -1).reshape(-1, 3)


def _cells(points: np.ndarray, res: int) -> np.ndarray:
    """Cell of each point of the unit cube in ``res^3``: ``(n, 3) -> (n, 3) int64``."""
    return np.clip(np.floor((points + 0.5) * res), 0, res - 1).astype(np.int64)


def surface_distance(
    centres: np.ndarray, points: np.ndarray, normals: np.ndarray, disk: float
) -> np.ndarray:
    """Distance of ``centres (m, 3)`` to the surface sampled by ``points, normals (n, 3)``.

    Each sample stands for a tangent disk of radius ``disk`` (unit-cube units); the
    distance is the one to the nearest sample's disk. Returns ``(m,) float64``.
    """
    from scipy.spatial import cKDTree

    p = np.asarray(points, dtype=np.float64)
    dist, j = cKDTree(p, balanced_tree=False, compact_nodes=False).query(centres, k=1)
    n = np.asarray(normals, dtype=np.float64)[j]
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    h = np.abs(((centres - p[j]) * n).sum(1))
    t = np.sqrt(np.maximum(dist**2 - h**2, 0.0))
    return np.sqrt(h**2 + np.maximum(t - disk, 0.0) ** 2)


def surface_cells(
    points: np.ndarray, normals: np.ndarray, res: int, tau: float = TAU, disk: float = DISK
) -> np.ndarray:
    """Cells of ``res^3`` whose centre is within ``tau`` voxels of the sampled surface.

    Parameters
    ----------
    points : (n, 3) float, surface samples in the unit cube
    normals : (n, 3) float, their normals
    res : grid resolution
    tau : half width, in voxels (at most 1: the candidates are the 3x3x3 blocks around
        the samples' cells)
    disk : radius of a sample's tangent disk, in voxels

    Returns
    -------
    coords : (k, 3) int32, sorted by key; every cell holding a sample is among them
    """
    if not 0.0 < tau <= 1.0:
        raise ValueError(f"tau must be in (0, 1] voxels, not {tau}")
    own = _unique_rows(_cells(points, res))
    cand = (own[:, None, :] + _BLOCK[None]).reshape(-1, 3)
    cand = _unique_rows(cand[((cand >= 0) & (cand < res)).all(1)])
    keep = np.isin(sparse.keys(cand), sparse.keys(own))  # kept whatever the distance
    centres = sparse.voxel_centers(cand[~keep], res)
    keep[~keep] = surface_distance(centres, points, normals, disk / res) <= tau / res
    return cand[keep].astype(np.int32)


def _unique_rows(coords: np.ndarray) -> np.ndarray:
    """Distinct rows of ``coords (m, 3) int``, sorted by key (faster than ``axis=0``)."""
    _, first = np.unique(sparse.keys(coords), return_index=True)
    return coords[first]


def level_targets(
    points: np.ndarray, normals: np.ndarray, res: int, levels: int, tau: float = TAU
) -> list[np.ndarray]:
    """Nested ground-truth keys of ``levels`` decoder levels, coarse first, finest ``res``.

    Returns a list of sorted ``(k_l,) int64`` keys at ``res / 2**(levels - 1 - l)``;
    level ``l`` is exactly the set of parents of level ``l + 1``.
    """
    coords = surface_cells(points, normals, res, tau).astype(np.int64)
    out = [sparse.keys(coords)]
    for _ in range(levels - 1):
        coords = _unique_rows(coords // 2)
        out.insert(0, sparse.keys(coords))
    return out


def band_target(points: np.ndarray, query: np.ndarray, sdf: np.ndarray, res: int) -> np.ndarray:
    """The previous last-level target: sorted keys of the cells of ``res^3`` holding a
    surface sample ``points (n, 3)`` or a shell query ``query (q, 3)`` with
    ``|sdf (q,)| < 1 / res``."""
    band = query[np.abs(sdf) < 1.0 / res]
    pts = np.concatenate([points, band])
    return np.unique(sparse.keys(_cells(pts, res)))


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two sets of cell keys ``(k,) int64``."""
    inter = np.isin(a, b).sum()
    return float(inter / max(len(a) + len(b) - inter, 1))


def compare(ids: list[str], root: str, res: int = 64, seed: int = 0, other_seed: int = 1) -> dict:
    """Measure both target definitions on cached shapes against the mesh itself.

    Per shape, in the rotation :func:`training.evaluate.evaluate` gives it: the mesh is
    rotated and fitted like the cache, and sampled again (surface points and shell
    queries as :func:`training.data.build_sample` does, seed ``other_seed``); the exact
    band is the cells whose centre is within ``TAU`` voxels of the mesh (libigl
    distance). Returns per-shape and mean figures: ``band_repeat`` (IoU of the previous
    target from the cached and the re-drawn samples), ``band_cover`` (share of the exact
    band it holds), ``band_exact`` (its IoU with the exact band), the same three for the
    new target, and the cell counts.
    """
    import igl

    from training import data

    rows = {}
    for i, sid in enumerate(ids):
        cached = dict(np.load(data.cache_path(root, sid)))
        V, F = data.load_shape(sid)
        again = data.build_sample(V, F, len(cached["points"]), 32_768, other_seed, teacher=False)
        R = data.random_rotation(np.random.default_rng([seed, 7, i]))
        fit = data.fitting(cached["points"], R)
        a, b = data.orient(cached, R), data.orient(again, R, fit)
        Vr = data.apply_fit(V, R, fit)
        cand = np.unique(
            np.concatenate([surface_cells(o["points"], o["normals"], res) for o in (a, b)]),
            axis=0,
        )  # every cell within one voxel of either sample; a superset of the exact band
        d2, _, _ = igl.point_mesh_squared_distance(sparse.voxel_centers(cand, res), Vr, F)
        exact = np.sort(sparse.keys(cand)[np.sqrt(d2) <= TAU / res])
        old = [band_target(o["points"], o["query"], o["sdf"], res) for o in (a, b)]
        new = [sparse.keys(surface_cells(o["points"], o["normals"], res)) for o in (a, b)]
        row = {"exact_cells": len(exact)}
        for name, (x, y) in (("band", old), ("new", new)):
            row.update({
                f"{name}_cells": len(x), f"{name}_repeat": iou(x, y),
                f"{name}_cover": float(np.isin(exact, x).mean()), f"{name}_exact": iou(x, exact),
            })  # fmt: skip
        rows[sid] = row
    keys = next(iter(rows.values())).keys()
    rows["mean"] = {k: float(np.mean([r[k] for r in rows.values()])) for k in keys}
    return rows


def main(argv: list[str] | None = None) -> int:
    """``python -m training.occupancy compare [--shapes 24] [--data cache/dataset]``."""
    from training import data

    p = argparse.ArgumentParser(prog="python -m training.occupancy")
    sub = p.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("compare", help="previous and new targets against the mesh")
    c.add_argument("--data", default="cache/dataset")
    c.add_argument("--shapes", type=int, default=24, help="first N validation shapes")
    c.add_argument("--res", type=int, default=64)
    args = p.parse_args(argv)
    val = json.loads(data.SPLIT_FILE.read_text())["validation"]
    val = [s for s in val if data.cache_path(args.data, s).is_file()][: args.shapes]
    print(json.dumps(compare(val, args.data, args.res), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
