"""diffusion.py: the diffusion checkpoint -> three ONNX graphs plus model.json.

Graphs (batch dynamic, standard ONNX ops, opset 17, TorchScript exporter like the
autoencoder's :mod:`export.onnx_export`):

- ``sketch_encoder.onnx``: ``ink (b, 1, s, s) -> cond (b, d)``
- ``occupancy_denoiser.onnx``: ``x (b, 1, g, g, g), t (b,), cond (b, d) -> x0 (b, 1, g, g, g)``
- ``latent_denoiser.onnx``: ``z (b, c, g, g, g), t (b,), occ (b, 1, g, g, g) -> z0 (b, c, g, g, g)``

``python -m export.diffusion runs/diffusion/checkpoint.pt -o models/diffusion`` writes
them and checks torch against onnxruntime on random inputs (:func:`parity`).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from crossgen.generate import GRAPHS, MODEL_FORMAT
from training.diffusion.model import DiffusionConfig

OPSET = 17
PARITY_ATOL = 1e-4  # max |torch - onnxruntime| accepted on the parity inputs

SIGNATURES = {
    "sketch_encoder": (["ink"], ["cond"]),
    "occupancy_denoiser": (["x", "t", "cond"], ["x0"]),
    "latent_denoiser": (["z", "t", "occ"], ["z0"]),
}


def example_inputs(cfg: DiffusionConfig, batch: int = 2, seed: int = 0) -> dict[str, tuple]:
    """Random inputs of each graph (numpy float32), also the parity test's inputs."""
    rng = np.random.default_rng(seed)
    g, s = cfg.grid, cfg.sketch_size

    def f(*shape):
        return rng.standard_normal(shape).astype(np.float32)

    occ = (rng.random((batch, 1, g, g, g)) < 0.2).astype(np.float32)
    t = rng.random(batch).astype(np.float32)
    return {
        "sketch_encoder": ((rng.random((batch, 1, s, s)) < 0.1).astype(np.float32),),
        "occupancy_denoiser": (f(batch, 1, g, g, g), t, f(batch, cfg.cond_dim)),
        "latent_denoiser": (f(batch, cfg.latent_channels, g, g, g) * occ, t, occ),
    }


def export_models(
    models: dict[str, nn.Module],
    cfg: DiffusionConfig,
    outdir: str | Path,
    *,
    name: str = "diffusion",
    version: str = "0",
    extra: dict | None = None,
) -> Path:
    """Write the three graphs and ``model.json`` into ``outdir``; returns its path."""
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    inputs = example_inputs(cfg)
    graphs = {}
    for graph in GRAPHS:
        module = models[graph].eval()
        names_in, names_out = SIGNATURES[graph]
        path = outdir / f"{graph}.onnx"
        axes = {n: {0: "batch"} for n in names_in + names_out}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the TorchScript exporter announces its deprecation
            torch.onnx.export(
                module,
                tuple(torch.from_numpy(a) for a in inputs[graph]),
                str(path),
                input_names=names_in,
                output_names=names_out,
                dynamic_axes=axes,
                opset_version=OPSET,
                dynamo=False,
                do_constant_folding=True,
            )
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
        graphs[graph] = {"file": path.name, "inputs": names_in, "outputs": names_out,
                         "sha256": digest}  # fmt: skip
    spec = {
        "format": MODEL_FORMAT,
        "name": name,
        "version": version,
        "opset": OPSET,
        "config": cfg.to_dict(),
        "autoencoder": None,
        "graphs": graphs,
        **(extra or {}),
    }
    path = outdir / "model.json"
    tmp = path.with_name(".model.json.tmp")
    tmp.write_text(json.dumps(spec, indent=2))
    tmp.replace(path)
    return path


def parity(models: dict[str, nn.Module], outdir: str | Path, batch: int = 3) -> dict[str, float]:
    """Max |torch - onnxruntime| per graph on fresh random inputs (another batch size)."""
    import onnxruntime as ort

    outdir = Path(outdir)
    spec = json.loads((outdir / "model.json").read_text())
    cfg = DiffusionConfig(**spec["config"])
    inputs = example_inputs(cfg, batch=batch, seed=1)
    result = {}
    for graph in GRAPHS:
        sess = ort.InferenceSession(str(outdir / spec["graphs"][graph]["file"]),
                                    providers=["CPUExecutionProvider"])  # fmt: skip
        names_in = spec["graphs"][graph]["inputs"]
        got = sess.run(None, dict(zip(names_in, inputs[graph], strict=True)))[0]
        with torch.no_grad():
            want = models[graph].eval()(*(torch.from_numpy(a) for a in inputs[graph])).numpy()
        result[graph] = float(np.abs(got - want).max())
    return result


def main(argv: list[str] | None = None) -> int:
    """``python -m export.diffusion CHECKPOINT -o OUTDIR``: export and check parity."""
    from training.diffusion.train import load_checkpoint

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint")
    p.add_argument(
        "--latent-checkpoint", default=None, help="latent denoiser from this run (--stages latent)"
    )
    p.add_argument("-o", "--outdir", default="models/diffusion")
    p.add_argument("--name", default="diffusion")
    p.add_argument("--version", default="0")
    args = p.parse_args(argv)
    models, cfg = load_checkpoint(args.checkpoint)
    if args.latent_checkpoint:
        latent, cfg_latent = load_checkpoint(args.latent_checkpoint)
        if cfg_latent.to_dict() != cfg.to_dict():
            raise ValueError("the two checkpoints were trained with different configs")
        models["latent_denoiser"] = latent["latent_denoiser"]
    export_models(models, cfg, args.outdir, name=args.name, version=args.version)
    diffs = parity(models, args.outdir)
    print(json.dumps(diffs))
    worst = max(diffs.values())
    if worst > PARITY_ATOL:
        print(f"parity failed: max difference {worst:.3g} > {PARITY_ATOL}")
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
