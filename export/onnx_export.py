"""onnx_export.py: a CrossGen checkpoint -> one ONNX graph per stage plus model.json.

Graphs (all voxel and point counts dynamic, standard ONNX ops only):

- ``encoder.onnx``: ``feats (m0, 6), nbr_0 .. nbr_L (m_l, 27), down_0 .. down_{L-1}
  (m_{l+1}, 8) -> mu, logvar (m_L, d)``
- ``decoder_<i>.onnx``: ``parent_feats (p, c_in), child_nbr (8p, 27) -> child_feats
  (8p, c_out), occ_logit (8p,)``
- ``sdf_head.onnx``: ``feats (m, c), idx (n, 8), w (n, 8) -> sdf (n,)``
- ``cross_field_head.onnx``: ``feats (m, c), idx (n, 8), w (n, 8), normals (n, 3) -> cf (n, 3),
  cf_weight (n,)`` unit tangent directions and their definiteness (the head,
  :func:`training.cross_output.direction` and :func:`~training.cross_output.definiteness`)

The runtime (:mod:`crossgen.runtime`) reads only ``model.json`` and the graphs.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

from crossgen import sparse
from crossgen.runtime import MODEL_FORMAT
from training import model as tmodel
from training.model import CrossFieldDirection, CrossGen, load_model

OPSET = 17

#: Op types the exported graphs may contain (checked after export and in the tests).
ALLOWED_OPS = frozenset(
    {
         "Add", "Cast", "Clip", "Concat", "Constant", "ConstantOfShape", "Div", "Exp", "Expand",
         "Gather", "Gemm", "GreaterOrEqual", "Identity", "LayerNormalization", "MatMul", "Max",
         "Min", "Mul", "Neg", "Pow", "Reciprocal", "ReduceL2", "ReduceMean", "ReduceSum", "Relu",
         "Reshape", "Shape", "Sigmoid", "Slice", "Split", "Sqrt", "Squeeze", "Sub", "Tanh",
         "Unsqueeze", "Where",
    }
)  # fmt: skip
# LayerNormalization is a standard operator of the default domain since opset 17.

#: Checkpoint entries copied into model.json when present and JSON-serialisable.
CHECKPOINT_FACTS = (
    "step", "seed", "info", "data", "split", "train_config", "validation", "metrics",
)  # fmt: skip


class EncoderGraph(nn.Module):
    """The encoder with flat tensor inputs: ``(feats, nbr_0..nbr_L, down_0..down_{L-1})``."""

    def __init__(self, model: CrossGen) -> None:
        super().__init__()
        self.encoder = model.encoder
        self.levels = model.cfg.encoder_levels

    def forward(self, feats: Tensor, *tables: Tensor) -> tuple[Tensor, Tensor]:
        nbr = list(tables[: self.levels + 1])  # (m_l, 27) each
        down = list(tables[self.levels + 1 :])  # (m_{l+1}, 8) each
        return self.encoder(feats, nbr, down)


@contextlib.contextmanager
def matmul_trilinear():
    """Trace the heads with the trilinear weighted sum as one batched MatMul.

    :func:`training.model.trilinear` sums ``w[:, k] * g[:, k]`` over the ``(n, 8, c)``
    corner features, which exports as a broadcast Mul + ReduceSum (57% of the
    cross-field head's ORT kernel time, profiled); ``(n, 1, 8) @ (n, 8, c)`` is the
    same sum and cuts the head graph from 0.175-0.204 to 0.141-0.152 CPU s per 150k
    points (docs/BENCHMARKS.md). The parity tests compare the exported heads with the
    unpatched torch heads. Without a ``training.model.trilinear`` nothing is patched.
    """

    def trilinear_bmm(feats: Tensor, idx: Tensor, w: Tensor) -> Tensor:
        n, c = idx.shape[0], feats.shape[1]
        padded = torch.cat([feats, feats.new_zeros(1, c)], dim=0)  # (m + 1, c)
        g = padded.index_select(0, idx.reshape(-1)).reshape(n, 8, c)  # (n, 8, c)
        return torch.bmm(w.unsqueeze(1), g).squeeze(1)  # (n, c)

    original = getattr(tmodel, "trilinear", None)
    if original is None:
        yield
        return
    tmodel.trilinear = trilinear_bmm
    try:
        yield
    finally:
        tmodel.trilinear = original


def example_inputs(model: CrossGen, points: int = 4000, seed: int = 0) -> dict:
    """Real tables of a sphere at the model's resolutions, for tracing and parity checks.

    Returns a dict of numpy arrays: ``encoder`` (the encoder's flat inputs),
    ``decoder`` (per level, the parent feats and child table of the torch pass),
    ``heads`` (``feats, idx, w`` at the last level).
    """
    cfg = model.cfg
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(points, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    coords0, feats0, _ = sparse.voxelize(0.35 * d, d, cfg.input_res, cfg.voxel_moments)
    coords, nbr, down = sparse.encoder_pyramid(coords0, cfg.input_res, cfg.encoder_levels)
    enc = [feats0, *nbr, *down]
    with torch.no_grad():
        x, _ = model.encoder(
            torch.from_numpy(feats0), [torch.from_numpy(a) for a in nbr],
            [torch.from_numpy(a) for a in down],
        )  # fmt: skip
        parent, res, dec = coords[-1], cfg.latent_res, []
        for level in model.decoder:
            res *= 2
            child = sparse.upsample_coords(parent)
            table = sparse.neighbor_table(child, res)
            dec.append((x.numpy().copy(), table))
            x, logit = level(x, torch.from_numpy(table))
            keep = logit.numpy() > 0
            keep[: max(1, len(keep) // 8)] |= ~keep.any()  # never empty
            x, parent = x[torch.from_numpy(keep)], child[keep]
    q = 0.35 * d[:500] + rng.normal(scale=0.5 / res, size=(500, 3))
    idx, w = sparse.trilinear_table(q, parent, res)
    heads = (x.numpy().copy(), idx, w)
    return {"encoder": enc, "decoder": dec, "heads": heads, "normals": d[:500].astype(np.float32)}


def export_graph(
    module: nn.Module,
    args: tuple,
    path: Path,
    inputs: list,
    outputs: list,
    axes: dict,
    allowed_ops: frozenset[str] = ALLOWED_OPS,
) -> dict:
    """Trace ``module`` on numpy ``args`` to ``path`` (TorchScript exporter, :data:`OPSET`).

    ``axes`` are the dynamic axes by input/output name. The ops are checked against
    ``allowed_ops`` (default :data:`ALLOWED_OPS`, the autoencoder's). Returns the
    graph's model.json entry ``{file, inputs, outputs, sha256}``.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the TorchScript exporter announces its deprecation
        torch.onnx.export(
            module,
            tuple(torch.from_numpy(np.ascontiguousarray(a)) for a in args),
            str(path),
            input_names=inputs,
            output_names=outputs,
            dynamic_axes=axes,
            opset_version=OPSET,
            dynamo=False,
            do_constant_folding=True,
        )
    check_ops(path, allowed_ops)
    return {"file": path.name, "inputs": inputs, "outputs": outputs, "sha256": _sha256(path)}


def graph_op_types(path: str | os.PathLike) -> set[str]:
    """Op types of every node of an ONNX file (including nested subgraphs)."""
    import onnx

    found: set[str] = set()

    def walk(graph) -> None:
        for node in graph.node:
            found.add(node.op_type)
            for attr in node.attribute:
                if attr.g is not None and attr.g.node:
                    walk(attr.g)

    walk(onnx.load(str(path)).graph)
    return found


def check_ops(path: str | os.PathLike, allowed_ops: frozenset[str] = ALLOWED_OPS) -> None:
    """Raise ``ValueError`` when ``path`` uses an op outside ``allowed_ops``."""
    bad = graph_op_types(path) - allowed_ops
    if bad:
        raise ValueError(f"{Path(path).name} uses non-standard ops: {sorted(bad)}")


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def export_model(
    model: CrossGen,
    outdir: str | os.PathLike,
    *,
    name: str,
    version: str,
    facts: dict | None = None,
) -> dict:
    """Write the ONNX graphs of ``model`` and ``model.json`` into ``outdir``.

    Parameters
    ----------
    model : the torch model (put in eval mode here)
    outdir : target folder (created); files are written to a temporary folder
        beside it first and moved in, so a failed export leaves no half model
    name, version : recorded in model.json
    facts : extra JSON entries (training data summary, validation figures)

    Returns
    -------
    spec : the model.json content
    """
    model = model.eval()
    cfg = model.cfg
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    tmp = outdir / f".export-{os.getpid()}"
    tmp.mkdir(exist_ok=True)
    ex = example_inputs(model)
    L = cfg.encoder_levels
    nbr_names = [f"nbr_{i}" for i in range(L + 1)]
    down_names = [f"down_{i}" for i in range(L)]
    axes = {"feats": {0: "m_0"}, "mu": {0: "m_latent"}, "logvar": {0: "m_latent"}}
    axes.update({n: {0: f"m_{i}"} for i, n in enumerate(nbr_names)})
    axes.update({n: {0: f"m_{i + 1}"} for i, n in enumerate(down_names)})
    graphs: dict = {}
    graphs["encoder"] = export_graph(
        EncoderGraph(model), tuple(ex["encoder"]), tmp / "encoder.onnx",
        ["feats", *nbr_names, *down_names], ["mu", "logvar"], axes,
    )  # fmt: skip
    graphs["decoder"] = []
    for i, (level, args) in enumerate(zip(model.decoder, ex["decoder"], strict=True)):
        spec = export_graph(
            level, args, tmp / f"decoder_{i}.onnx", ["parent_feats", "child_nbr"],
            ["child_feats", "occ_logit"],
            {"parent_feats": {0: "p"}, "child_nbr": {0: "c"}, "child_feats": {0: "c"},
             "occ_logit": {0: "c"}},
        )  # fmt: skip
        spec["res"] = cfg.latent_res << (i + 1)
        graphs["decoder"].append(spec)
    head_axes = {"feats": {0: "m"}, "idx": {0: "n"}, "w": {0: "n"}}
    with matmul_trilinear():
        graphs["sdf"] = export_graph(
            model.sdf_head, ex["heads"], tmp / "sdf_head.onnx", ["feats", "idx", "w"], ["sdf"],
            {**head_axes, "sdf": {0: "n"}},
        )  # fmt: skip
        graphs["cross_field"] = export_graph(
            CrossFieldDirection(model.cf_head), (*ex["heads"], ex["normals"]),
            tmp / "cross_field_head.onnx", ["feats", "idx", "w", "normals"],
            ["cf", "cf_weight"],
            {**head_axes, "normals": {0: "n"}, "cf": {0: "n"}, "cf_weight": {0: "n"}},
        )  # fmt: skip
    spec = {
        "format": MODEL_FORMAT,
        "name": name,
        "version": version,
        "opset": OPSET,
        "input_res": cfg.input_res,
        "latent_res": cfg.latent_res,
        "output_res": cfg.output_res,
        "encoder_levels": L,
        "config": cfg.to_dict(),
        "graphs": graphs,
        "torch_version": torch.__version__.split("+")[0],
        **_json_safe(facts or {}),
    }
    (tmp / "model.json").write_text(json.dumps(spec, indent=2) + "\n")
    for f in tmp.iterdir():
        os.replace(f, outdir / f.name)
    tmp.rmdir()
    return spec


def _json_safe(facts: dict) -> dict:
    """The entries of ``facts`` that survive ``json.dumps`` (numpy scalars converted)."""
    out = {}
    for k, v in facts.items():
        try:
            out[k] = json.loads(json.dumps(v, default=_plain))
        except (TypeError, ValueError):
            continue
    return out


def _plain(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray | Tensor):
        return x.tolist()
    raise TypeError(type(x).__name__)


def export_checkpoint(
    checkpoint: str | os.PathLike,
    outdir: str | os.PathLike,
    *,
    name: str | None = None,
    version: str | None = None,
) -> dict:
    """Export a training checkpoint (``{"config", "model", ...}``) to ``outdir``.

    The model is rebuilt from the checkpoint's saved config with
    :func:`training.model.load_model`; training facts present in the checkpoint
    (:data:`CHECKPOINT_FACTS`) are copied into model.json.
    """
    checkpoint = Path(checkpoint)
    if not checkpoint.is_file():
        raise ValueError(f"checkpoint {str(checkpoint)!r} does not exist")
    try:
        model = load_model(checkpoint)
    except (RuntimeError, KeyError, TypeError) as exc:  # weights of another model version
        first = " ".join(str(exc).split())[:300] or type(exc).__name__
        raise ValueError(
            f"checkpoint {checkpoint.name} does not fit training.model as it is now: {first}"
        ) from None
    ckpt = torch.load(checkpoint, map_location="cpu", weights_only=False)
    facts = {k: ckpt[k] for k in CHECKPOINT_FACTS if k in ckpt}
    facts["checkpoint"] = {"file": checkpoint.name, "sha256": _sha256(checkpoint)}
    name = name or Path(outdir).name
    version = version or str(ckpt.get("step", "0"))
    return export_model(model, outdir, name=name, version=version, facts=facts)
