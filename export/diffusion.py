"""diffusion.py: the diffusion checkpoint -> three ONNX graphs plus model.json.

Graphs (batch dynamic, standard ONNX ops, opset 17, through the autoencoder's
:func:`export.onnx_export.export_graph`):

- ``sketch_encoder.onnx``: ``ink (b, 1, s, s)[, lift (b, g^3) int64] -> cond (b, d)[,
  cond_grid (b, spatial, g, g, g)]`` (the bracketed ones with spatial conditioning)
- ``occupancy_denoiser.onnx``: ``x (b, 1, g, g, g), t (b,), cond (b, d)[, cond_grid] -> x0
  (b, 1, g, g, g)``
- ``latent_denoiser.onnx``: ``z (b, c, g, g, g), t (b,), occ (b, 1, g, g, g) -> z0 (b, c, g, g, g)``

``python -m export.diffusion runs/diffusion/checkpoint.pt -o models/diffusion`` writes
them and checks torch against onnxruntime on random inputs (:func:`parity`).
"""

from __future__ import annotations

import argparse
import hashlib
import json
from pathlib import Path

import numpy as np
import torch
from torch import nn

from crossgen.generate import GRAPHS, MODEL_FORMAT
from crossgen.io import atomic_write
from export.onnx_export import ALLOWED_OPS, OPSET, export_graph
from training.diffusion.model import DiffusionConfig

PARITY_ATOL = 1e-4  # max |torch - onnxruntime| accepted on the parity inputs
PARITY_ATOL_HALF = 5e-3  # the same with float16 weights (--half; measured 9.4e-4)

#: Op types the diffusion graphs may contain: the autoencoder's list plus the 2-D/3-D
#: convolutions, group norm (exported as InstanceNormalization with an affine), the
#: sinusoidal time embedding and the gather of the lifted sketch features.
DIFFUSION_OPS = ALLOWED_OPS | frozenset(
    {
        "Conv", "ConvTranspose", "InstanceNormalization", "Sin", "Cos", "Flatten", "Range",
        "GatherElements", "Equal", "Where", "Mod",
    }
)  # fmt: skip


def signatures(cfg: DiffusionConfig) -> dict[str, tuple[list[str], list[str]]]:
    """Input and output names of each graph (``lift`` and ``cond_grid`` with ``cfg.spatial``)."""
    if cfg.spatial:
        return {
            "sketch_encoder": (["ink", "lift"], ["cond", "cond_grid"]),
            "occupancy_denoiser": (["x", "t", "cond", "cond_grid"], ["x0"]),
            "latent_denoiser": (["z", "t", "occ"], ["z0"]),
        }
    return {
        "sketch_encoder": (["ink"], ["cond"]),
        "occupancy_denoiser": (["x", "t", "cond"], ["x0"]),
        "latent_denoiser": (["z", "t", "occ"], ["z0"]),
    }


def example_inputs(cfg: DiffusionConfig, batch: int = 2, seed: int = 0) -> dict[str, tuple]:
    """Random inputs of each graph (numpy), also the parity test's inputs."""
    rng = np.random.default_rng(seed)
    g, s = cfg.grid, cfg.sketch_size

    def f(*shape):
        return rng.standard_normal(shape).astype(np.float32)

    occ = (rng.random((batch, 1, g, g, g)) < 0.2).astype(np.float32)
    t = rng.random(batch).astype(np.float32)
    ink = (rng.random((batch, 1, s, s)) < 0.1).astype(np.float32)
    if not cfg.spatial:
        return {
            "sketch_encoder": (ink,),
            "occupancy_denoiser": (f(batch, 1, g, g, g), t, f(batch, cfg.cond_dim)),
            "latent_denoiser": (f(batch, cfg.latent_channels, g, g, g) * occ, t, occ),
        }
    lift = rng.integers(0, (s // 8) ** 2, (batch, g**3)).astype(np.int64)
    return {
        "sketch_encoder": (ink, lift),
        "occupancy_denoiser": (
            f(batch, 1, g, g, g), t, f(batch, cfg.cond_dim), f(batch, cfg.spatial, g, g, g),
        ),
        "latent_denoiser": (f(batch, cfg.latent_channels, g, g, g) * occ, t, occ),
    }  # fmt: skip


def store_half(path: str | Path, min_size: int = 1024) -> str:
    """Store the float32 weights of an ONNX file as float16, cast back to float32 on load.

    Every float32 initializer of at least ``min_size`` values becomes a float16 initializer
    followed by a ``Cast`` to float32 under the original name, so the graph still computes
    in float32 (half the file; weights rounded to 11 significant bits). Returns the new
    sha256 of the file.
    """
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    model = onnx.load(str(path))
    graph = model.graph
    casts, kept = [], []
    for init in graph.initializer:
        size = int(np.prod(init.dims)) if init.dims else 1
        if init.data_type != TensorProto.FLOAT or size < min_size:
            kept.append(init)
            continue
        half = numpy_helper.from_array(
            numpy_helper.to_array(init).astype(np.float16), init.name + "__fp16"
        )
        kept.append(half)
        casts.append(
            helper.make_node("Cast", [half.name], [init.name], to=TensorProto.FLOAT,
                             name=init.name + "__cast")
        )  # fmt: skip
    del graph.initializer[:]
    graph.initializer.extend(kept)
    nodes = casts + list(graph.node)
    del graph.node[:]
    graph.node.extend(nodes)
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def export_models(
    models: dict[str, nn.Module],
    cfg: DiffusionConfig,
    outdir: str | Path,
    *,
    name: str = "diffusion",
    version: str = "0",
    extra: dict | None = None,
    half: bool = False,
) -> Path:
    """Write the three graphs and ``model.json`` into ``outdir``; returns its path.

    Each graph goes through :func:`export.onnx_export.export_graph` (ops checked against
    :data:`DIFFUSION_OPS`); ``half`` stores the weights as float16 (:func:`store_half`).
    """
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    inputs = example_inputs(cfg)
    graphs = {}
    for graph, (names_in, names_out) in signatures(cfg).items():
        axes = {n: {0: "batch"} for n in names_in + names_out}
        graphs[graph] = export_graph(models[graph].eval(), inputs[graph],
                                     outdir / f"{graph}.onnx", names_in, names_out, axes,
                                     allowed_ops=DIFFUSION_OPS)  # fmt: skip
        if half:
            graphs[graph]["sha256"] = store_half(outdir / f"{graph}.onnx")
            graphs[graph]["weights"] = "float16"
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
    atomic_write(path, lambda f: f.write(json.dumps(spec, indent=2).encode()))
    return path


#: Config fields both stages must agree on when they come from two checkpoints.
SHARED_FIELDS = ("grid", "latent_channels", "sketch_size", "time_dim", "code_clip", "codec",
                 "latent_scale")  # fmt: skip


def merge_configs(occupancy: DiffusionConfig, latent: DiffusionConfig) -> DiffusionConfig:
    """The config of stage 1 from one run and stage 2 from another (``latent_width`` of the second).

    Raises ``ValueError`` when a field of :data:`SHARED_FIELDS` differs.
    """
    a, b = occupancy.to_dict(), latent.to_dict()
    differ = [k for k in SHARED_FIELDS if a[k] != b[k]]
    if differ:
        raise ValueError(f"the two checkpoints disagree on {', '.join(differ)}")
    return DiffusionConfig(**{**a, "latent_width": b["latent_width"]})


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
        got = sess.run(None, dict(zip(names_in, inputs[graph], strict=True)))
        with torch.no_grad():
            want = models[graph].eval()(*(torch.from_numpy(a) for a in inputs[graph]))
        want = want if isinstance(want, tuple) else (want,)
        result[graph] = max(
            float(np.abs(a - b.numpy()).max()) for a, b in zip(got, want, strict=True)
        )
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
    p.add_argument("--half", action="store_true", help="store the weights as float16")
    p.add_argument("--autoencoder", default=None,
                   help="autoencoder model folder the codes belong to (codec autoencoder; "
                        "required: the codes decode only with their own autoencoder)")  # fmt: skip
    args = p.parse_args(argv)
    models, cfg = load_checkpoint(args.checkpoint)
    if cfg.codec == "autoencoder" and not args.autoencoder:
        print("codec autoencoder: name the autoencoder folder the latents were encoded with "
              "(--autoencoder DIR, relative to the output folder or absolute)")  # fmt: skip
        return 2
    if args.latent_checkpoint:
        latent, cfg_latent = load_checkpoint(args.latent_checkpoint)
        cfg = merge_configs(cfg, cfg_latent)
        models["latent_denoiser"] = latent["latent_denoiser"]
    extra = {"autoencoder": args.autoencoder} if args.autoencoder else None
    export_models(models, cfg, args.outdir, name=args.name, version=args.version, extra=extra,
                  half=args.half)  # fmt: skip
    diffs = parity(models, args.outdir)
    print(json.dumps(diffs))
    worst, atol = max(diffs.values()), PARITY_ATOL_HALF if args.half else PARITY_ATOL
    if worst > atol:
        print(f"parity failed: max difference {worst:.3g} > {atol}")
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
