"""evaluate.py: the issue's must-show numbers for a diffusion model, on held-out sketches.

``python -m training.diffusion.evaluate MODEL_DIR DATA.npz --out runs/diffusion_eval``

For each held-out shape of the dataset (the test split of
:mod:`training.diffusion.latents`, categories alternating) one sketch view is taken
(views in turn) and written as a PNG; ``crossgen generate`` (:func:`crossgen.generate.run`,
ONNX, torch-free) runs on it with several seeds. Reported: the share of samples with a
closed surface and a non-empty quad mesh, the mean silhouette IoU against the sketch's
view, the mean pairwise Chamfer distance between the seeds of one sketch (diversity,
unit-cube frame), the same Chamfer to the held-out ground truth, and seconds per
generation (wall clock, sketch to quad mesh). ``--ceiling`` instead decodes the
held-out shapes' own codes (:func:`codec_ceiling`): what the codec alone allows. Torch-free.
"""

from __future__ import annotations

import argparse
import itertools
import json
import logging
import time
from pathlib import Path

import numpy as np

from crossgen import generate, io, sketch
from crossgen.metrics import chamfer_distance
from training.diffusion.latents import load_dataset
from training.diffusion.shapes import generate_shape

log = logging.getLogger(__name__)


def evaluate(
    model_dir: str | Path,
    data_path: str | Path,
    out: str | Path,
    *,
    sketches: int = 20,
    seeds: int = 3,
    steps: int = 20,
    guidance: float = 2.0,
    target_faces: int = 2_000,
    split: str = "test",
) -> dict:
    """Generate from held-out sketches and summarise; writes ``out/summary.json``.

    ``split`` "train" evaluates on training shapes instead (a check of fitting).
    """
    if split not in ("test", "train"):
        raise ValueError(f"split must be test or train, not {split!r}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    data = load_dataset(data_path)
    views = [str(v) for v in data["views"]]
    order = _held_out_order(data, split)
    rows = []
    for k, i in enumerate(order[:sketches]):
        view = views[k % len(views)]
        name = f"{data['category'][i]}_{int(data['seed'][i])}_{view}"
        png = out / f"{name}.png"
        sketch.save_sketch(png, data["sketches"][i, views.index(view)], view)
        truth = generate_shape(str(data["category"][i]), int(data["seed"][i]), res=64)
        meshes = []
        for seed in range(seeds):
            options = generate.GenerateOptions(seed=seed, steps=steps, guidance=guidance,
                                               target_faces=target_faces, model_dir=str(model_dir),
                                               previews=False)  # fmt: skip
            row = {"sketch": name, "category": str(data["category"][i]), "seed": seed}
            t0 = time.perf_counter()
            try:
                report = generate.run(png, out / name / str(seed), options)
            except ValueError as exc:  # an empty occupancy or surface: a failed sample
                row.update(ok=False, error=str(exc), seconds=time.perf_counter() - t0)
                rows.append(row)
                continue
            row["seconds"] = time.perf_counter() - t0
            gen = report["generation"]
            row.update(closed=gen["closed_surface"], quads=report["counts"].get("quads", 0),
                       iou=gen["silhouette_iou"])  # fmt: skip
            row["ok"] = bool(row["closed"] and row["quads"] > 0)
            surf = io.load(out / name / str(seed) / "sdf_mesh.ply")
            meshes.append((surf.vertices, surf.faces))
            row["chamfer_truth"] = chamfer_distance(surf.vertices, surf.faces, truth.vertices,
                                                    truth.faces, count=5_000)  # fmt: skip
            rows.append(row)
            log.info("%s seed %d: %s", name, seed, {k: row[k] for k in row if k != "sketch"})
        pairs = [
            chamfer_distance(*a, *b, count=5_000) for a, b in itertools.combinations(meshes, 2)
        ]
        for row in rows[-seeds:]:
            row["pairwise_chamfer"] = float(np.mean(pairs)) if pairs else None
    summary = summarise(rows)
    summary.update(model_dir=str(model_dir), steps=steps, guidance=guidance, seeds=seeds,
                   target_faces=target_faces)  # fmt: skip
    (out / "summary.json").write_text(json.dumps({"summary": summary, "rows": rows}, indent=2))
    return summary


def codec_ceiling(model_dir: str | Path, data_path: str | Path, *, sketches: int = 20) -> dict:
    """The codec alone: the held-out shapes' own codes decoded, no diffusion.

    For the same held-out shapes and views as :func:`evaluate`, the dataset's codes
    (divided by the model's ``latent_scale``, as the denoiser produces them) go through
    :func:`crossgen.generate.decode_surface`; reported are the closed-surface share and
    the mean silhouette IoU against the sketch's view (the most any denoiser can reach
    with this codec), and seconds per decode.
    """
    model = generate.load_model(model_dir)
    data = load_dataset(data_path)
    views = [str(v) for v in data["views"]]
    order = _held_out_order(data, "test")[:sketches]
    scale = np.asarray(model.config.get("latent_scale") or 1.0, np.float32)
    rows = []
    for k, i in enumerate(order):
        view = views[k % len(views)]
        occ = data["occ"][i]
        codes = np.zeros(occ.shape + (data["codes"].shape[1],), np.float32)
        sel = data["cell_shape"] == i
        codes.reshape(-1, codes.shape[-1])[data["cell_index"][sel]] = data["codes"][sel]
        t0 = time.perf_counter()
        V, F, _, _ = generate.decode_surface(model, occ, codes / scale)
        seconds = time.perf_counter() - t0
        iou = sketch.sketch_iou(data["sketches"][i, views.index(view)], V, F, view)
        rows.append({"closed": generate.is_closed(F), "iou": iou, "seconds": seconds})
    return {
        "shapes": len(rows),
        "codec": model.config.get("codec", "sdf"),
        "closed_share": float(np.mean([r["closed"] for r in rows])),
        "mean_silhouette_iou": float(np.mean([r["iou"] for r in rows])),
        "seconds_median": float(np.median([r["seconds"] for r in rows])),
    }


def _held_out_order(data: dict, split: str) -> list[int]:
    """Shapes of ``split``, categories alternating."""
    test = np.flatnonzero(data["test"] == (split == "test"))
    by_cat = [test[data["category"][test] == c] for c in np.unique(data["category"][test])]
    return [i for pair in itertools.zip_longest(*by_cat) for i in pair if i is not None]


def summarise(rows: list[dict]) -> dict:
    """Aggregate the per-sample rows of :func:`evaluate`."""
    ok = [r for r in rows if r.get("closed") is not None]
    secs = np.array([r["seconds"] for r in rows])
    pair = [r["pairwise_chamfer"] for r in rows if r.get("pairwise_chamfer") is not None]
    return {
        "samples": len(rows),
        "sketches": len({r["sketch"] for r in rows}),
        "closed_and_quad_share": float(np.mean([r["ok"] for r in rows])) if rows else 0.0,
        "mean_silhouette_iou": float(np.mean([r["iou"] for r in ok])) if ok else 0.0,
        "mean_pairwise_chamfer": float(np.mean(pair)) if pair else None,
        "mean_chamfer_to_truth": float(np.mean([r["chamfer_truth"] for r in ok])) if ok else None,
        "seconds_median": float(np.median(secs)) if len(secs) else None,
        "seconds_max": float(secs.max()) if len(secs) else None,
    }


def main(argv: list[str] | None = None) -> int:
    """Command line of :func:`evaluate`."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("model_dir")
    p.add_argument("data")
    p.add_argument("--out", default="runs/diffusion_eval")
    p.add_argument("--sketches", type=int, default=20)
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--guidance", type=float, default=2.0)
    p.add_argument("--target-faces", type=int, default=2_000)
    p.add_argument("--ceiling", action="store_true",
                   help="decode the held-out shapes' own codes (the codec alone)")  # fmt: skip
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    if args.ceiling:
        print(json.dumps(codec_ceiling(args.model_dir, args.data, sketches=args.sketches)))
        return 0
    summary = evaluate(args.model_dir, args.data, args.out, sketches=args.sketches,
                       seeds=args.seeds, steps=args.steps, guidance=args.guidance,
                       target_faces=args.target_faces)  # fmt: skip
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
