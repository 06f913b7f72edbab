"""data.py: the training set: shape list, split, per-shape cache, and the on-the-fly Dataset.

The cache holds each distinct shape once, in its canonical orientation (``<out>/<id>.npz``):

- ``points (n, 3) float32``, ``normals (n, 3) float16``: area-uniform surface samples
- ``u (n, 3) float16``: ground-truth cross-field direction (the classical field of
  :mod:`crossgen.field` on the mesh face under each point)
- ``k (n, 2) float16``: principal curvatures (k1, k2) and ``pd1 (n, 3) float16`` the
  maximal principal direction (:mod:`crossgen.curvature`), for the anisotropic-point metric
- ``query (q, 3) float32``, ``sdf (q,) float32``: thin-shell points, ``|sdf| < 0.02``,
  unsigned distance to the mesh signed by the generalised winding number, so open or
  non-watertight meshes get sensible signs

Rotations, re-fitting into the unit box, augmentation, the occupancy targets of every
decoder level and all sparse tables are computed per draw in :class:`CrossGenDataset`
(:mod:`training.occupancy`; occupancy depends on the rotation, so it cannot be cached
per shape).

CLI: ``python -m training.data build [--out DIR] --shapes N [--curvature-floor F]`` (``--out``
defaults to :data:`DEFAULT_CACHE`, which training and evaluation read by default);
``python -m training.data refresh-teacher --src cache/dataset --out DIR --curvature-floor F``
recomputes only the teacher of an existing cache into a copy (:func:`refresh_teacher`).
Both default to the teacher's :data:`TEACHER_CURVATURE_FLOOR`.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import os
import sys
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np

from crossgen.io import atomic_write
from crossgen.mesh import weld_vertices
from crossgen.normals import estimate_normals
from training import occupancy, shapes

log = logging.getLogger(__name__)

ROOT = Path(__file__).resolve().parents[1]
MESHES = ROOT.parent / "shared" / "meshes"
SPLIT_FILE = Path(__file__).with_name("split.json")
SHELL = 0.02  # thin-shell half width of the SDF queries (paper: epsilon = 0.02)
#: The documented teacher's ``classical_cross_field(curvature_floor=)`` since model 0.6
#: (docs/MODEL.md, "Stage F" and "Stage G"; model 0.5 was trained on the teacher with 0).
TEACHER_CURVATURE_FLOOR = 0.15
#: The one default cache folder: ``build`` writes it and ``training.train`` /
#: ``training.evaluate`` read it. It holds the documented teacher (the floor above);
#: ``cache/dataset`` is the older cache of the teacher without the floor (models <= 0.5).
DEFAULT_CACHE = "cache/dataset_flat"

# Suffixes and prefixes that make one distinct shape look like several files.
_VARIANT_TAGS = (
    "_control_mesh", "_low_resolution", "-low-resolution", "-lowres", "_hr", "_adaptive",
    "_uniform", "_small", "-alt", "_low", "_quads", "_quad", "-quad-dominant", "_b",
    "stanford-", "decimated-", "bumpy-",
)  # fmt: skip


# ---------------------------------------------------------------- shape list and split


def mesh_group(rel_path: str) -> str:
    """The distinct-shape key of a shared mesh path, e.g. ``organic/meshes__bunny_hr.obj``
    and ``organic/pmp-data__bunny.off`` are both ``bunny``."""
    stem = Path(rel_path).stem.split("__")[-1].lower()
    for tag in _VARIANT_TAGS:
        stem = stem.replace(tag, "")
    return stem


def shape_ids(n_procedural: int, meshes_dir: Path = MESHES) -> list[str]:
    """All shape ids: the shared meshes (``mesh/<rel path>``) then ``n_procedural``
    procedural shapes (``<family>/<seed>``, families round robin)."""
    ids = []
    src = meshes_dir / "SOURCES.csv"
    if src.is_file():
        rows = src.read_text().splitlines()[1:]
        ids += [f"mesh/{r.split(',')[0]}" for r in rows if r]
    fams = shapes.FAMILIES
    proc = [f"{fams[i % len(fams)]}/{i // len(fams)}" for i in range(n_procedural)]
    # interleave, so that a partly built cache already holds both kinds
    step = max(1, len(proc) // max(len(ids), 1))
    merged = []
    for j, sid in enumerate(ids):
        merged += proc[j * step : (j + 1) * step] + [sid]
    return merged + proc[len(ids) * step :]


def shape_seed(shape_id: str) -> int:
    """Sampling seed of a shape id (stable whatever the list around it)."""
    return int.from_bytes(hashlib.sha1(shape_id.encode()).digest()[:4], "little")


def group_of(shape_id: str) -> str:
    """Distinct-shape group of a shape id (split unit)."""
    if shape_id.startswith("mesh/"):
        return "mesh:" + mesh_group(shape_id[5:])
    return shape_id


def family(shape_id: str) -> str:
    """The family of a shape id: ``"torus/19"`` -> ``"torus"``, any ``"mesh/..."`` ->
    ``"mesh"`` (the shared meshes)."""
    return shape_id.split("/", 1)[0]


def is_validation(shape_id: str) -> bool:
    """Split rule: procedural seeds ending in 9 and shared-mesh groups whose SHA-1 is 0 mod 10."""
    if shape_id.startswith("mesh/"):
        digest = hashlib.sha1(group_of(shape_id).encode()).digest()
        return digest[0] % 10 == 0
    return int(shape_id.split("/")[1]) % 10 == 9


def write_split(ids: list[str], path: Path = SPLIT_FILE) -> dict:
    """Write ``{"train": [...], "validation": [...], "rule": ...}`` and return it."""
    split = {
        "rule": "by distinct shape: procedural seed % 10 == 9, shared-mesh name group "
        "(variants such as bunny/bunny_hr/stanford-bunny together) sha1[0] % 10 == 0",
        "train": [s for s in ids if not is_validation(s)],
        "validation": [s for s in ids if is_validation(s)],
    }
    path.write_text(json.dumps(split, indent=1) + "\n")
    return split


# ---------------------------------------------------------------- per-shape build


def _weld(V: np.ndarray, F: np.ndarray, tol: float = 1e-7) -> tuple[np.ndarray, np.ndarray]:
    """Merge coincident vertices (triangle soups) and drop degenerate faces."""
    first, inverse = weld_vertices(V, tol)
    F = inverse[F]
    ok = (F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 0] != F[:, 2])
    return V[first], F[ok]


def load_shape(shape_id: str, meshes_dir: Path = MESHES) -> tuple[np.ndarray, np.ndarray]:
    """Mesh of a shape id in the unit-cube frame (bbox centred, longest side 0.9).

    Returns ``V (n, 3) float64, F (f, 3) int64``.
    """
    from crossgen import io, normalize

    if shape_id.startswith("mesh/"):
        shape = io.load(meshes_dir / shape_id[5:])
        if not shape.is_mesh:
            raise ValueError(f"{shape_id} is not a triangle mesh")
        V, F = shape.vertices, np.asarray(shape.faces, dtype=np.int64)
    else:
        family, seed = shape_id.split("/")
        V, F = shapes.make_shape(family, int(seed))
    V = normalize.Normalization.fit(V).apply(V)
    V, F = _weld(V, F)
    return V, F


def signed_distance(V: np.ndarray, F: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Distance to the mesh, negative where the winding number exceeds 1/2. ``(q,) float64``."""
    import igl

    d2, _, _ = igl.point_mesh_squared_distance(q, V, F)
    w = igl.fast_winding_number(V, F, q)
    return np.sqrt(d2) * np.where(w > 0.5, -1.0, 1.0)


def _face_curvature(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-face principal curvatures ``(f, 2)`` and maximal direction ``(f, 3)``."""
    from crossgen import curvature

    k1, k2, d1, _ = curvature.face_curvature(V, F)
    return np.stack([k1, k2], axis=1), d1


def build_sample(
    V: np.ndarray,
    F: np.ndarray,
    n_points: int = 50_000,
    n_queries: int = 32_768,
    seed: int = 0,
    teacher: bool = True,
    curvature_floor: float = 0.0,
) -> dict[str, np.ndarray]:
    """Points, normals, teacher cross field, curvature and thin-shell SDF of one mesh.

    Parameters
    ----------
    V : (v, 3) float64, unit-cube frame
    F : (f, 3) int64
    n_points : surface samples
    n_queries : shell queries (before keeping those with ``|sdf| < SHELL``)
    seed : sampling seed
    teacher : also the teacher field and curvature (``u``, ``k``, ``pd1``); without
        them the sample holds only the geometry (same points and queries)
    curvature_floor : the teacher's ``classical_cross_field(curvature_floor=)``

    Returns
    -------
    dict with the arrays listed in the module docstring
    """
    from crossgen import sample

    rng = np.random.default_rng(seed)
    pts, nrm, fi = sample.sample_surface(V, F, n_points, seed=seed)
    qp, qn, _ = sample.sample_surface(V, F, n_queries, seed=seed + 1)
    t = rng.uniform(-SHELL, SHELL, n_queries)
    t[: n_queries // 8] = 0.0  # the input points are part of the query set (paper: P in Q)
    q = qp + t[:, None] * qn + rng.normal(scale=0.002, size=qp.shape)
    sdf = signed_distance(V, F, q)
    keep = np.abs(sdf) < SHELL
    out = {
        "points": pts.astype(np.float32),
        "normals": nrm.astype(np.float16),
        "query": q[keep].astype(np.float32),
        "sdf": sdf[keep].astype(np.float32),
    }
    if teacher:
        out.update(_teacher(V, F, fi, nrm, curvature_floor))
    return out


def _teacher(
    V: np.ndarray, F: np.ndarray, fi: np.ndarray, nrm: np.ndarray, curvature_floor: float = 0.0
) -> dict:
    """Teacher cross field ``u``, curvature ``k`` and direction ``pd1`` at the samples on
    faces ``fi (n,)`` with normals ``nrm (n, 3)``; ``curvature_floor`` as in
    :func:`crossgen.field.classical_cross_field`."""
    from crossgen import field

    u_face = field.classical_cross_field(V, F, curvature_floor=curvature_floor)
    k_face, pd_face = _face_curvature(V, F)
    u = u_face[fi]
    u = u - (u * nrm).sum(1, keepdims=True) * nrm
    u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-12)
    return {
        "u": u.astype(np.float16),
        "k": np.clip(k_face[fi], -6e4, 6e4).astype(np.float16),
        "pd1": pd_face[fi].astype(np.float16),
    }


def cache_path(out: Path, shape_id: str) -> Path:
    """The npz file of a shape id inside the cache folder ``out``."""
    return Path(out) / (shape_id.replace("/", "__") + ".npz")


def _build_one(out: Path, sid: str, n_points: int, n_queries: int, floor: float) -> None:
    V, F = load_shape(sid)
    sample = build_sample(V, F, n_points, n_queries, shape_seed(sid), curvature_floor=floor)
    atomic_write(cache_path(out, sid), lambda f: np.savez(f, **sample))


def build(
    out: Path,
    n_procedural: int,
    n_points: int = 50_000,
    n_queries: int = 32_768,
    timeout_s: float = 300.0,
    curvature_floor: float | None = None,
) -> dict[str, int]:
    """Build (or resume building) the cache; shapes already on disk are skipped.

    Each shape is built in a worker process with a time limit of ``timeout_s`` (one
    stuck shape once blocked the build for 20+ minutes). Returns counts ``{"built",
    "skipped", "failed"}``. Failures (an error or the time limit) are logged to
    ``<out>/failed.json`` and not retried. ``curvature_floor`` is the teacher's
    (:func:`crossgen.field.classical_cross_field`; None: :data:`TEACHER_CURVATURE_FLOOR`).
    """
    if curvature_floor is None:
        curvature_floor = TEACHER_CURVATURE_FLOOR
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ids = shape_ids(n_procedural)
    write_split(ids)
    job = partial(_build_one, n_points=n_points, n_queries=n_queries, floor=curvature_floor)
    return _each_shape(out, ids, job, timeout_s)


def _refresh_one(src: Path, out: Path, sid: str, floor: float) -> None:
    """Copy of the cached shape ``sid`` from ``src`` to ``out`` with the teacher recomputed
    at its cached points (their faces regenerated by the build's sampling, checked)."""
    from crossgen import sample

    with np.load(cache_path(src, sid)) as z:
        cached = {k: z[k] for k in z.files}
    V, F = load_shape(sid)
    pts, nrm, fi = sample.sample_surface(V, F, len(cached["points"]), seed=shape_seed(sid))
    if not np.array_equal(pts.astype(np.float32), cached["points"]):
        raise ValueError(f"{sid}: the mesh's samples are not the cached points")
    cached.update(_teacher(V, F, fi, nrm, floor))
    atomic_write(cache_path(out, sid), lambda f: np.savez(f, **cached))


def refresh_teacher(
    src: Path,
    out: Path,
    curvature_floor: float,
    timeout_s: float = 300.0,
    ids: list[str] | None = None,
) -> dict[str, int]:
    """Copy the cache ``src`` to ``out`` with the teacher (``u``, ``k``, ``pd1``) recomputed
    by ``classical_cross_field(curvature_floor=)``; the other arrays are copied unchanged.

    The same as :func:`build` with that floor into an empty folder (the meshes are
    regenerated or loaded as it does, and their samples must equal the cached points),
    without the SDF queries' cost. Resumable like :func:`build`; the shapes are ``ids``
    (default: those of ``training/split.json``) that ``src`` holds. Returns the counts of
    :func:`build`.
    """
    src, out = Path(src), Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if ids is None:
        split = json.loads(SPLIT_FILE.read_text())
        ids = split["train"] + split["validation"]
    ids = [s for s in ids if cache_path(src, s).is_file()]
    return _each_shape(out, ids, partial(_refresh_one, src, floor=curvature_floor), timeout_s)


def _each_shape(out: Path, ids: list[str], job, timeout_s: float) -> dict[str, int]:
    """Run ``job(out, sid)`` for every id not yet in the cache ``out``, each in a worker
    process with a time limit; failures go to ``<out>/failed.json`` and are not retried."""
    import multiprocessing

    from tqdm import tqdm

    failed_file = out / "failed.json"
    failed = json.loads(failed_file.read_text()) if failed_file.is_file() else {}
    counts = {"built": 0, "skipped": 0, "failed": 0}
    ctx = multiprocessing.get_context("fork")
    pool = ctx.Pool(1, maxtasksperchild=100)
    try:
        for sid in tqdm(ids, desc="shapes", file=sys.stderr):
            if cache_path(out, sid).is_file() or sid in failed:
                counts["skipped"] += 1
                continue
            task = pool.apply_async(job, (out, sid))
            try:
                task.get(timeout=timeout_s)
                counts["built"] += 1
                continue
            except multiprocessing.TimeoutError:
                pool.terminate()
                pool = ctx.Pool(1, maxtasksperchild=100)
                reason = f"timeout after {timeout_s:.0f} s"
            except Exception as exc:  # noqa: BLE001 - one bad shape must not stop the build
                reason = f"{type(exc).__name__}: {exc}"
            log.warning("shape %s failed: %s", sid, reason)
            failed[sid] = reason
            failed_file.write_text(json.dumps(failed, indent=1))
            counts["failed"] += 1
    finally:
        pool.terminate()
    return counts


# ---------------------------------------------------------------- augmentation


@dataclass
class Augment:
    """On-the-fly augmentation of one draw (probabilities and ranges)."""

    rotate: bool = True
    min_points: int = 8_000  # input points kept after random dropping
    max_points: int = 30_000
    p_noise: float = 0.5  # chance of Gaussian noise on the input points
    max_noise: float = 0.02  # noise std up to 2% of the unit cube
    p_uneven: float = 0.3  # chance of a density gradient along a random direction
    p_patches: float = 0.3  # chance of 1-3 missing patches
    max_patch_radius: float = 0.08
    # chance that the input normals are re-estimated from the augmented points the way the
    # runtime does for a cloud without normals (crossgen.pipeline: estimate_normals of the
    # unit-cube points, k 16, noise-adaptive); 0 draws no extra random number, so the draws
    # of the runs before it are unchanged
    p_estimated_normals: float = 0.0


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """Uniform random rotation ``(3, 3)``."""
    return shapes.random_rotation(rng)


def fitting(points: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre ``(3,)`` and scale that fit ``points (n, 3)`` rotated by ``R`` into the
    unit box (bounding box centred, longest side 0.9)."""
    pts = np.asarray(points, dtype=np.float64) @ R.T
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    return 0.5 * (lo + hi), float(0.9 / (hi - lo).max())


def apply_fit(X: np.ndarray, R: np.ndarray, fit: tuple[np.ndarray, float]) -> np.ndarray:
    """Positions ``X (n, 3)`` rotated by ``R`` and fitted by ``fit`` (:func:`fitting`)."""
    centre, scale = fit
    return (np.asarray(X, dtype=np.float64) @ R.T - centre) * scale


def orient(sample: dict, R: np.ndarray, fit=None) -> dict[str, np.ndarray]:
    """Rotate a cached sample by ``R (3, 3)`` and re-fit it into the unit box.

    Positions are rotated, re-centred and scaled so the longest bounding-box side of the
    rotated points is 0.9 (or by ``fit``, :func:`fitting`, when given); the SDF is scaled
    by the same factor; directions are rotated only. Returns float32 arrays of the keys
    the sample has.
    """
    fit = fit or fitting(sample["points"], R)
    scale = fit[1]
    out = {
        "points": apply_fit(sample["points"], R, fit),
        "query": apply_fit(sample["query"], R, fit),
        "sdf": sample["sdf"].astype(np.float64) * scale,
    }
    if "k" in sample:
        out["k"] = sample["k"].astype(np.float64) / scale
    for name in ("normals", "u", "pd1"):
        if name in sample:
            out[name] = sample[name].astype(np.float64) @ R.T
    return {k: v.astype(np.float32) for k, v in out.items()}


def augment_points(
    points: np.ndarray, normals: np.ndarray, aug: Augment, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Drop, thin unevenly, cut patches and add noise to an input point cloud.

    Parameters
    ----------
    points, normals : (n, 3) float32, clean
    aug : augmentation settings
    rng : random generator

    Returns
    -------
    keep : (k,) int64, indices of the kept points into ``points``
    noisy_points : (k, 3) float32
    noisy_normals : (k, 3) float32, unit; with chance ``aug.p_estimated_normals`` those of
        :func:`crossgen.normals.estimate_normals` of ``noisy_points`` instead of the clean
        ones with noise
    """
    n = len(points)
    alive = np.ones(n, dtype=bool)
    if rng.random() < aug.p_patches:
        for _ in range(int(rng.integers(1, 4))):
            c = points[rng.integers(n)]
            r = rng.uniform(0.02, aug.max_patch_radius)
            alive &= np.linalg.norm(points - c, axis=1) > r
    if rng.random() < aug.p_uneven:
        d = shapes._unit(rng)
        s = points @ d
        s = (s - s.min()) / max(np.ptp(s), 1e-9)
        alive &= rng.random(n) < 0.15 + 0.85 * s
    idx = np.flatnonzero(alive)
    if len(idx) < 0.2 * n:  # augmentation removed too much: fall back to the full cloud
        idx = np.arange(n)
    count = int(rng.integers(aug.min_points, aug.max_points + 1))
    if len(idx) > count:
        idx = np.sort(rng.choice(idx, count, replace=False))
    p, nr = points[idx].astype(np.float64), normals[idx].astype(np.float64)
    if rng.random() < aug.p_noise:
        sigma = aug.max_noise * rng.random() ** 2
        p = p + rng.normal(scale=sigma, size=p.shape)
        nr = nr + rng.normal(scale=min(10 * sigma, 0.3), size=nr.shape)
    p = np.clip(p, -0.5, 0.5 - 1e-6)
    if aug.p_estimated_normals > 0 and rng.random() < aug.p_estimated_normals:
        # the runtime's normals of a cloud uploaded without them (crossgen.pipeline._learned)
        nr = estimate_normals(p)
    nr /= np.maximum(np.linalg.norm(nr, axis=1, keepdims=True), 1e-12)
    return idx.astype(np.int64), p.astype(np.float32), nr.astype(np.float32)


# ---------------------------------------------------------------- tables per draw


def prepare(
    oriented: dict, keep: np.ndarray, pts: np.ndarray, nrm: np.ndarray, cfg, rng, n_cf: int,
    n_sdf: int,
) -> dict[str, np.ndarray | list]:  # fmt: skip
    """All tensors of one training draw, with ground-truth pruning in the decoder.

    Parameters
    ----------
    oriented : output of :func:`orient` (clean, rotated)
    keep, pts, nrm : output of :func:`augment_points` (input cloud)
    cfg : :class:`training.config.ModelConfig`
    n_cf, n_sdf : cross-field and SDF supervision points per draw

    Returns
    -------
    dict: ``feats0 (m0, cfg.in_features)``, ``nbr`` / ``down`` lists of encoder tables,
    per decoder level ``child_nbr (8p, 27)``, ``occ_target (8p,)`` and ``keep_rows (k,)``,
    then ``cf_idx, cf_w (n_cf, 8)``, ``cf_points, cf_normals, cf_u, cf_pd1 (n_cf, 3)``,
    ``cf_k (n_cf, 2)``,
    ``sdf_idx, sdf_w (n_sdf, 8)``, ``sdf_points (n_sdf, 3)``, ``sdf (n_sdf,)``, ``sdf_valid`` /
    ``cf_valid`` bool masks, ``gt_keys`` the ground-truth keys of the last level.
    """
    from crossgen import sparse

    coords0, feats0, _ = sparse.voxelize(pts, nrm, cfg.input_res, cfg.voxel_moments)
    coords, nbr, down = sparse.encoder_pyramid(coords0, cfg.input_res, cfg.encoder_levels)
    out: dict = {"feats0": feats0, "nbr": nbr, "down": down}
    parent = coords[-1]
    res = cfg.latent_res
    child_nbr, occ_target, keep_rows = [], [], []
    # ground truth: the cells within one voxel of the clean surface and their parents
    # (training.occupancy), the same for every input subset of a rotation
    targets = occupancy.level_targets(
        oriented["points"], oriented["normals"], cfg.output_res, len(cfg.decoder_channels) - 1
    )
    for gt in targets:
        res *= 2
        child = sparse.upsample_coords(parent)
        target = np.isin(sparse.keys(child), gt)
        child_nbr.append(sparse.neighbor_table(child, res))
        occ_target.append(target.astype(np.float32))
        rows = np.flatnonzero(target)
        keep_rows.append(rows)
        parent = child[rows]
    out.update(child_nbr=child_nbr, occ_target=occ_target, keep_rows=keep_rows, gt_keys=gt)
    sel = rng.choice(len(keep), min(n_cf, len(keep)), replace=False)
    cf_idx, cf_w, cf_miss = sparse.trilinear_table(pts[sel], parent, res, return_missing=True)
    src = keep[sel]
    out.update(
        cf_idx=cf_idx, cf_w=cf_w, cf_valid=~cf_miss, cf_points=pts[sel],
        cf_normals=oriented["normals"][src],
        cf_u=oriented["u"][src], cf_pd1=oriented["pd1"][src], cf_k=oriented["k"][src],
    )  # fmt: skip
    q = oriented["query"]
    qsel = rng.choice(len(q), min(n_sdf, len(q)), replace=False)
    qp = np.clip(q[qsel], -0.5, 0.5 - 1e-6)
    sdf_idx, sdf_w, sdf_miss = sparse.trilinear_table(qp, parent, res, return_missing=True)
    out.update(sdf_idx=sdf_idx, sdf_w=sdf_w, sdf_valid=~sdf_miss, sdf=oriented["sdf"][qsel],
               sdf_points=qp)  # fmt: skip
    return out


class CrossGenDataset:
    """Draws from the cache: a random rotation, augmentation and all tables per item.

    Parameters
    ----------
    root : cache folder of :func:`build`
    ids : shape ids to use (must be in the cache)
    cfg : model config (input resolution, levels)
    aug : augmentation settings; ``None`` for clean, un-augmented draws
    seed : base seed; item ``i`` of epoch ``e`` uses ``(seed, e, i)``
    n_cf, n_sdf : supervision points per draw
    """

    def __init__(self, root, ids, cfg, aug: Augment | None = Augment(), seed: int = 0,
                 n_cf: int = 8192, n_sdf: int = 8192):  # fmt: skip
        self.root, self.cfg, self.aug, self.seed = Path(root), cfg, aug, seed
        self.wanted = list(ids)
        self.refresh()
        if not self.ids:
            raise ValueError(f"no cached shapes of the requested ids in {self.root}")
        self.n_cf, self.n_sdf, self.epoch = n_cf, n_sdf, 0

    def __len__(self) -> int:
        return len(self.ids)

    def load(self, i: int) -> dict[str, np.ndarray]:
        """The cached arrays of item ``i``."""
        with np.load(cache_path(self.root, self.ids[i])) as z:
            return {k: z[k] for k in z.files}

    def refresh(self) -> None:
        """Pick up shapes the builder has added to the cache since the last call."""
        self.ids = [s for s in self.wanted if cache_path(self.root, s).is_file()]

    def __getitem__(self, i: int) -> dict:
        """Draw ``i``: shape ``i`` in a rotation (and augmentation) seeded by ``(seed, i)``."""
        return self.draw(i, np.random.default_rng([self.seed, self.epoch, i]))

    def draw(self, i: int, rng: np.random.Generator, noise: float = 0.0) -> dict:
        """Shape ``i`` with the randomness of ``rng``; ``noise`` adds fixed Gaussian noise
        (std, unit cube) to the input points of an un-augmented draw (validation)."""
        sample = self.load(i)
        rotate = self.aug is None or self.aug.rotate
        R = random_rotation(rng) if rotate else np.eye(3)
        oriented = orient(sample, R)
        if self.aug is None:
            count = min(len(oriented["points"]), 30_000)
            keep = np.sort(rng.choice(len(oriented["points"]), count, replace=False))
            pts = oriented["points"][keep] + rng.normal(scale=noise, size=(count, 3))
            pts = np.clip(pts, -0.5, 0.5 - 1e-6).astype(np.float32)
            nrm = oriented["normals"][keep]
        else:
            keep, pts, nrm = augment_points(oriented["points"], oriented["normals"], self.aug, rng)
        item = prepare(oriented, keep, pts, nrm, self.cfg, rng, self.n_cf, self.n_sdf)
        item["id"] = self.ids[i]
        item["input_points"], item["input_normals"] = pts, nrm
        return item


class StepDraws:
    """Map-style view for the train loop: item ``step`` is a random shape in a random
    augmentation, both seeded by ``(seed, step)``, so a resumed run draws the same items
    (as long as the cache holds the same shapes). The cache is re-scanned every
    ``refresh_every`` steps, so shapes built in the background join the training set.

    ``family_weights`` (``{family: w}``, :func:`family`; unlisted families weigh 1) draws
    each shape with probability proportional to its family's weight; empty draws all
    shapes alike (the same draws as before the option existed).
    """

    def __init__(self, dataset: CrossGenDataset, refresh_every: int = 200,
                 family_weights: dict[str, float] | None = None) -> None:  # fmt: skip
        self.dataset, self.refresh_every = dataset, refresh_every
        self.family_weights = dict(family_weights or {})
        if any(w < 0 for w in self.family_weights.values()):
            raise ValueError(f"family weights must be >= 0: {self.family_weights}")
        self._last, self._p = -1, None

    def __len__(self) -> int:
        return 1 << 40

    def shape_probabilities(self) -> np.ndarray | None:
        """``(len(dataset),)`` draw probability of each cached shape, None when uniform."""
        if not self.family_weights:
            return None
        w = np.array([self.family_weights.get(family(s), 1.0) for s in self.dataset.ids])
        if w.sum() <= 0:
            raise ValueError("family weights leave no shape to draw")
        return w / w.sum()

    def __getitem__(self, step: int) -> dict:
        block = step // self.refresh_every
        if block != self._last:
            self.dataset.refresh()
            self._last, self._p = block, self.shape_probabilities()
        rng = np.random.default_rng([self.dataset.seed, 1, step])
        n = len(self.dataset)
        i = rng.integers(n) if self._p is None else rng.choice(n, p=self._p)
        return self.dataset.draw(int(i), rng)


# ---------------------------------------------------------------- CLI


def _single_threaded_blas(argv: list[str] | None) -> None:
    """Re-run this command with one BLAS thread: SuperLU inside the teacher field is up
    to 50x slower with several OpenBLAS threads on a loaded 2-core machine (measured,
    docs/MODEL.md)."""
    if os.environ.get("OPENBLAS_NUM_THREADS") == "1" or argv is not None:
        return
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    os.execve(sys.executable, [sys.executable, "-m", "training.data", *sys.argv[1:]], env)


def parser() -> argparse.ArgumentParser:
    """The command line of :func:`main`."""
    p = argparse.ArgumentParser(prog="python -m training.data")
    sub = p.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("build", help="build or resume the dataset cache")
    b.add_argument("--out", default=DEFAULT_CACHE)
    b.add_argument("--shapes", type=int, default=1000, help="procedural shapes to add")
    b.add_argument("--points", type=int, default=50_000, help="surface samples per shape")
    b.add_argument("--queries", type=int, default=32_768, help="shell queries per shape")
    r = sub.add_parser("refresh-teacher", help="copy a cache with the teacher recomputed")
    r.add_argument("--src", default="cache/dataset")
    r.add_argument("--out", required=True)
    for q in (b, r):
        q.add_argument("--timeout", type=float, default=300.0, help="seconds per shape at most")
        q.add_argument(
            "--curvature-floor", type=float, default=TEACHER_CURVATURE_FLOOR,
            help="the teacher's classical_cross_field(curvature_floor=)",
        )  # fmt: skip
    return p


def main(argv: list[str] | None = None) -> int:
    """``python -m training.data build ...`` or ``refresh-teacher ...`` (module docstring)."""
    _single_threaded_blas(argv)
    args = parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")
    if args.cmd == "refresh-teacher":
        counts = refresh_teacher(Path(args.src), Path(args.out), args.curvature_floor, args.timeout)
    else:
        counts = build(
            Path(args.out), args.shapes, args.points, args.queries, args.timeout,
            args.curvature_floor,
        )  # fmt: skip
    print(json.dumps(counts))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
