"""latents.py: the diffusion training set: shapes -> (sketches, coarse occupancy, cell codes).

For each generated shape (:mod:`training.diffusion.shapes`) one record holds its
sketches from every canonical view (:mod:`crossgen.sketch`), its occupancy on the
coarse latent grid and the codes of the occupied cells. Codec ``sdf``
(:func:`crossgen.generate.encode_sdf_cells`): 4^3 truncated signed distances per cell,
taken from the shape's exact implicit function. Codec ``autoencoder``
(:func:`predictor_cells`): the trained autoencoder's latent mean at its latent cells,
from the exported encoder (``models/default`` or any ``--autoencoder`` folder, through
:meth:`crossgen.runtime.Predictor.encode_latent`), so the latents are exactly those the
runtime's decoder expects; :func:`autoencoder_cells` does the same with a torch model.

Split: a shape whose seed is ``9 mod 10`` is held out (test); the rest trains.
The dataset is one ``.npz``; codes are stored sparsely (occupied cells only), float16.
Torch-free.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from crossgen.generate import encode_sdf_cells
from crossgen.sketch import VIEWS, render_views
from training.diffusion.shapes import CATEGORIES, generate_shape

log = logging.getLogger(__name__)


def is_test(seed: int) -> bool:
    """The held-out split: seeds 9 mod 10."""
    return seed % 10 == 9


def shape_record(
    category: str,
    seed: int,
    *,
    grid: int = 16,
    size: int = 128,
    res: int = 80,
    autoencoder: str | None = None,
) -> dict:
    """One training record.

    ``autoencoder`` None: codec ``sdf``; else the autoencoder model folder of codec
    ``autoencoder`` (its latent resolution must be ``grid``).

    Returns
    -------
    dict with ``sketches (v, size, size) uint8`` (views in :data:`crossgen.sketch.VIEWS`
    order), ``occ (grid, grid, grid) bool``, ``cells (m,) int32`` flat indices of the
    occupied cells, ``codes (m, c) float16`` (c = 64 or the latent width), ``category``,
    ``seed``.
    """
    shape = generate_shape(category, seed, res=res)
    sketches = render_views(shape.vertices, shape.faces, size=size)
    if autoencoder is None:
        occ, codes = encode_sdf_cells(shape.sdf, grid=grid)
    else:
        occ, codes = predictor_cells(_predictor(autoencoder), shape.vertices, shape.faces)
        if occ.shape[0] != grid:
            raise ValueError(f"the autoencoder's latent grid is {occ.shape[0]}, not {grid}")
    cells = np.flatnonzero(occ.reshape(-1)).astype(np.int32)
    return {
        "sketches": np.stack([sketches[v] for v in VIEWS]),
        "occ": occ,
        "cells": cells,
        "codes": codes.reshape(-1, codes.shape[-1])[cells].astype(np.float16),
        "category": category,
        "seed": seed,
    }


def autoencoder_cells(
    model, V: np.ndarray, F: np.ndarray, *, points: int = 50_000, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Codec ``autoencoder``: the trained encoder's latent mean at its occupied latent cells.

    Parameters
    ----------
    model : a :class:`training.model.CrossGen` in eval mode (torch)
    V, F : (n, 3), (f, 3) the shape in the unit-cube frame

    Returns
    -------
    occ : (r, r, r) bool, ``r = model.cfg.latent_res``
    codes : (r, r, r, latent_dim) float32, ``mu``, zero on empty cells
    """
    import torch

    from crossgen import sparse
    from crossgen.sample import sample_surface

    cfg = model.cfg
    pts, nrm, _ = sample_surface(V, F, points, seed=seed)
    coords0, feats0, _ = sparse.voxelize(
        np.clip(pts, -0.5, 0.5 - 1e-6), nrm, cfg.input_res, cfg.voxel_moments
    )
    coords, nbr, down = sparse.encoder_pyramid(coords0, cfg.input_res, cfg.encoder_levels)
    with torch.no_grad():
        mu, _ = model.encoder(torch.from_numpy(feats0), [torch.from_numpy(a) for a in nbr],
                              [torch.from_numpy(a) for a in down])  # fmt: skip
    r = cfg.latent_res
    occ = np.zeros((r, r, r), bool)
    codes = np.zeros((r, r, r, mu.shape[1]), np.float32)
    i, j, k = coords[-1].T
    occ[i, j, k] = True
    codes[i, j, k] = mu.numpy()
    return occ, codes


def predictor_cells(
    predictor, V: np.ndarray, F: np.ndarray, *, points: int = 50_000, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Codec ``autoencoder`` through the exported encoder (torch-free).

    Parameters
    ----------
    predictor : a :class:`crossgen.runtime.Predictor`
    V, F : (n, 3), (f, 3) the shape in the unit-cube frame

    Returns
    -------
    occ : (r, r, r) bool, ``r = predictor.latent_res``
    codes : (r, r, r, d) float32, the encoder's ``mu``, zero on empty cells
    """
    from crossgen.sample import sample_surface

    pts, nrm, _ = sample_surface(V, F, points, seed=seed)
    coords, mu, _, _ = predictor.encode_latent(np.clip(pts, -0.5, 0.5 - 1e-6), nrm)
    r = predictor.latent_res
    occ = np.zeros((r, r, r), bool)
    codes = np.zeros((r, r, r, mu.shape[1]), np.float32)
    i, j, k = coords.T
    occ[i, j, k] = True
    codes[i, j, k] = mu
    return occ, codes


def _predictor(model_dir: str):
    from crossgen import runtime

    return runtime.load_predictor(None if model_dir == "default" else model_dir)


def latent_scale(data: dict) -> np.ndarray:
    """Per-channel standard deviation of the training codes: ``(c,) float32``, at least 1e-3.

    Codec ``autoencoder`` trains on ``codes / latent_scale`` (unit variance per channel,
    as latent diffusion does); generation multiplies back (``latent_scale`` in the config).
    """
    train = ~data["test"][data["cell_shape"]]
    codes = data["codes"][train].astype(np.float64)
    return np.maximum(codes.std(axis=0), 1e-3).astype(np.float32)


def _record(args: tuple) -> dict:
    category, seed, grid, size, res, autoencoder = args
    return shape_record(category, seed, grid=grid, size=size, res=res, autoencoder=autoencoder)


def build_dataset(
    path: str | os.PathLike,
    per_category: int,
    *,
    grid: int = 16,
    size: int = 128,
    res: int = 80,
    workers: int = 1,
    categories: tuple[str, ...] = CATEGORIES,
    autoencoder: str | None = None,
) -> Path:
    """Generate ``per_category`` shapes of each category (seeds 0..n-1) into ``path`` (.npz).

    ``categories`` picks a subset of :data:`~training.diffusion.shapes.CATEGORIES`.
    ``autoencoder`` None writes codec ``sdf``; a model folder (or ``"default"``, the
    shipped one) writes codec ``autoencoder`` with that encoder's latents.

    Arrays: ``sketches (n, v, s, s) uint8``, ``occ (n, g, g, g) bool``, ``cell_shape (M,)
    int32`` and ``cell_index (M,) int32`` (shape and flat cell of each code row), ``codes
    (M, c) float16``, ``category (n,) str``, ``seed (n,) int64``, ``test (n,) bool``,
    ``views (v,) str``.
    """
    if per_category < 1:
        raise ValueError(f"per_category must be at least 1, not {per_category}")
    if autoencoder is not None:
        autoencoder = "default" if autoencoder == "default" else str(Path(autoencoder).resolve())
        model_info = _predictor(autoencoder).info
    jobs = [(c, s, grid, size, res, autoencoder) for c in categories for s in range(per_category)]
    if workers > 1:
        with ProcessPoolExecutor(workers) as pool:
            records = list(pool.map(_record, jobs, chunksize=4))
    else:
        records = [_record(j) for j in jobs]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    from crossgen import io

    io.save_npz(
        path,
        sketches=np.stack([r["sketches"] for r in records]),
        occ=np.stack([r["occ"] for r in records]),
        cell_shape=np.concatenate(
            [np.full(len(r["cells"]), i, np.int32) for i, r in enumerate(records)]
        ),
        cell_index=np.concatenate([r["cells"] for r in records]),
        codes=np.concatenate([r["codes"] for r in records]),
        category=np.array([r["category"] for r in records]),
        seed=np.array([r["seed"] for r in records], np.int64),
        test=np.array([is_test(r["seed"]) for r in records]),
        views=np.array(list(VIEWS)),
        codec=np.array("sdf" if autoencoder is None else "autoencoder"),
        autoencoder=np.array("" if autoencoder is None else json.dumps(model_info)),
    )
    log.info("wrote %d shapes to %s", len(records), path)
    return path


def load_dataset(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """The arrays of a dataset written by :func:`build_dataset`."""
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def dense_codes(data: dict, index: np.ndarray) -> np.ndarray:
    """Codes of the shapes ``index (b,)`` on the dense grid: ``(b, c, g, g, g) float32``."""
    g = data["occ"].shape[1]
    c = data["codes"].shape[1]
    out = np.zeros((len(index), g**3, c), np.float32)
    for row, i in enumerate(index):
        sel = data["cell_shape"] == i
        out[row, data["cell_index"][sel]] = data["codes"][sel]
    return out.transpose(0, 2, 1).reshape(len(index), c, g, g, g)


def main(argv: list[str] | None = None) -> int:
    """``python -m training.diffusion.latents OUT.npz --per-category N``."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out", help="dataset file (.npz)")
    p.add_argument("--per-category", type=int, default=200)
    p.add_argument("--grid", type=int, default=16)
    p.add_argument("--size", type=int, default=128, help="sketch side in pixels")
    p.add_argument("--res", type=int, default=80, help="marching-cubes grid of the shapes")
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--codec", choices=("sdf", "autoencoder"), default="sdf")
    p.add_argument("--autoencoder", default="default",
                   help="model folder of codec autoencoder (default: the shipped one)")  # fmt: skip
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO)
    autoencoder = args.autoencoder if args.codec == "autoencoder" else None
    build_dataset(args.out, args.per_category, grid=args.grid, size=args.size, res=args.res,
                  workers=args.workers, autoencoder=autoencoder)  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
