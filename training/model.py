"""model.py: the CrossGen sparse autoencoder in torch: gather + matmul over crossgen.sparse tables.

Every module takes only tensors (features and int64 tables built by
:mod:`crossgen.sparse`), so each can be exported to its own ONNX graph and the runtime
builds the tables between graphs. A missing neighbour is the row index ``m``; the
modules append the all-zero row themselves (``cat(feats, zeros(1, c))``).

- :class:`Encoder` ``(feats0, nbr[l], down[l]) -> (mu, logvar)`` at the latent level
- :class:`DecoderLevel` ``(parent_feats (p, c_in), child_nbr (8p, 27)) -> (child_feats
  (8p, c_out), occ_logit (8p,))``
- :class:`SDFHead` ``(feats, idx, w) -> (n,)`` and :class:`CrossFieldHead`
  ``(feats, idx, w) -> (n, 3 | 6)``: trilinear gather, weighted sum, MLP
  (:mod:`training.cross_output` says what the cross-field output means)

:func:`build_model` rebuilds the whole model from ``ModelConfig.to_dict()`` alone.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn
from torch.nn import functional as Fn

from training.config import ModelConfig
from training.cross_output import definiteness, direction


def _pad(x: Tensor) -> Tensor:
    """``(m, c) -> (m + 1, c)``: append the all-zero row that missing indices point at."""
    return torch.cat([x, x.new_zeros(1, x.shape[1])], dim=0)


def gather_rows(x: Tensor, table: Tensor) -> Tensor:
    """``pad(x)[table]`` flattened per row: ``(m, c), (r, k) -> (r, k * c)``."""
    r, k = table.shape
    return _pad(x).index_select(0, table.reshape(-1)).reshape(r, k * x.shape[1])


class _SymmetricConv(torch.autograd.Function):
    """3x3x3 submanifold conv whose backward is a gather too, not a scatter.

    For a neighbour table over one voxel set, ``table[i, k] = j`` exactly when
    ``table[j, 26 - k] = i`` (offset ``o`` one way is ``-o`` the other), so

        dX[j] = sum_k dY[table[j, 26 - k]] @ W_k^T
              = pad(dY)[table[:, ::-1]].reshape(m, 27 c_out) @ stack_k(W_k^T)

    with ``W_k`` the ``(c_in, c_out)`` block of offset ``k``. The default backward of
    ``index_select`` is a ``scatter_add`` over ``27 m`` rows, the most expensive op of
    a CPU training step (docs/MODEL.md has the measurements).
    """

    @staticmethod
    def forward(ctx, x, table, weight, bias):
        m, k = table.shape
        g = gather_rows(x, table)  # (m, k c_in)
        ctx.save_for_backward(g, table, weight)
        return torch.addmm(bias, g, weight.t())  # (m, c_out)

    @staticmethod
    def backward(ctx, gy):
        g, table, weight = ctx.saved_tensors
        m, k = table.shape
        c_out, c_in = weight.shape[0], weight.shape[1] // k
        gx = None
        if ctx.needs_input_grad[0]:
            w_t = weight.reshape(c_out, k, c_in).transpose(0, 1).reshape(k * c_out, c_in)
            gx = gather_rows(gy.contiguous(), table.flip(1)) @ w_t  # (m, c_in)
        return gx, None, gy.t() @ g, gy.sum(0)


class SparseConv(nn.Module):
    """Sparse convolution over a ``(r, k)`` table: ``pad(x)[table].reshape(r, k c) @ W + b``.

    ``k = 27`` is the 3x3x3 submanifold conv over :func:`crossgen.sparse.neighbor_table`
    (the table maps a voxel set onto itself, which allows the gather-only backward
    of :class:`_SymmetricConv`), ``k = 8`` the 2x2x2 stride-2 conv
    over :func:`crossgen.sparse.downsample_table`. The weight is an ``nn.Linear`` of
    ``k * c_in -> c_out`` (input features ordered table column major, channel minor).
    """

    symmetric_backward = True  # class switch, for profiling against the scatter backward

    def __init__(self, c_in: int, c_out: int, k: int = 27) -> None:
        super().__init__()
        self.k, self.linear = k, nn.Linear(k * c_in, c_out)

    def forward(self, x: Tensor, table: Tensor) -> Tensor:
        """``x (m, c_in)``, ``table (r, k) int64`` -> ``(r, c_out)``."""
        fast = self.k == 27 and self.symmetric_backward and torch.is_grad_enabled()
        if fast and not torch.jit.is_tracing() and not torch.compiler.is_compiling():
            return _SymmetricConv.apply(x, table, self.linear.weight, self.linear.bias)
        return self.linear(gather_rows(x, table))


class ResBlock(nn.Module):
    """``x + conv(act(norm(conv(act(norm(x))))))`` at one level (pre-norm residual;
    ``norm`` is a per-voxel LayerNorm over channels, independent of the other voxels)."""

    def __init__(self, c: int) -> None:
        super().__init__()
        self.na, self.nb = nn.LayerNorm(c), nn.LayerNorm(c)
        self.a, self.b = SparseConv(c, c), SparseConv(c, c)

    def forward(self, x: Tensor, table: Tensor) -> Tensor:
        """``x (m, c)``, ``table (m, 27)`` -> ``(m, c)``."""
        h = self.a(Fn.silu(self.na(x)), table)
        return x + self.b(Fn.silu(self.nb(h)), table)


class Encoder(nn.Module):
    """Shallow local encoder: one 3x3x3 conv per level, one strided conv per step.

    ``forward(feats0 (m0, in_features), nbr: list of (m_l, 27), down: list of (m_{l+1}, 8))``
    returns ``mu, logvar (m_L, latent_dim)`` at the latent level (``L = len(down)``).
    """

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        ch = cfg.encoder_channels
        self.proj = nn.Linear(cfg.in_features, ch[0])
        self.norms = nn.ModuleList(nn.LayerNorm(c) for c in ch)
        self.down_norms = nn.ModuleList(nn.LayerNorm(c) for c in ch[:-1])
        self.out_norm = nn.LayerNorm(ch[-1])
        self.convs = nn.ModuleList(SparseConv(c, c) for c in ch)
        self.downs = nn.ModuleList(
            SparseConv(a, b, k=8) for a, b in zip(ch[:-1], ch[1:], strict=True)
        )
        self.to_latent = nn.Linear(ch[-1], 2 * cfg.latent_dim)

    def forward(self, feats0: Tensor, nbr: list[Tensor], down: list[Tensor]):
        x = self.proj(feats0)  # (m0, c0)
        for level, step in enumerate(self.downs):
            x = x + self.convs[level](Fn.silu(self.norms[level](x)), nbr[level])  # (m_l, c_l)
            x = step(Fn.silu(self.down_norms[level](x)), down[level])  # (m_{l+1}, c_{l+1})
        x = x + self.convs[-1](Fn.silu(self.norms[-1](x)), nbr[-1])  # (m_L, c_L)
        mu, logvar = self.to_latent(Fn.silu(self.out_norm(x))).chunk(2, dim=1)  # (m_L, d)
        return mu, logvar.clamp(-12.0, 8.0)


class DecoderLevel(nn.Module):
    """One decoder level: transposed conv (each parent spawns 8 children), residual
    blocks over all children, occupancy logit per child.

    ``forward(parent (p, c_in), child_nbr (8p, 27))`` -> ``(child (8p, c_out), logit (8p,))``.
    Child ``k`` of parent ``i`` is row ``8 i + k`` (:func:`crossgen.sparse.upsample_coords`).
    """

    def __init__(self, c_in: int, c_out: int, blocks: int, pre_act: bool) -> None:
        super().__init__()
        self.c_out, self.pre_act = c_out, pre_act
        self.norm_in = nn.LayerNorm(c_in) if pre_act else nn.Identity()
        self.norm_out = nn.LayerNorm(c_out)
        self.up = nn.Linear(c_in, 8 * c_out, bias=False)
        self.up_bias = nn.Parameter(torch.zeros(c_out))
        self.blocks = nn.ModuleList(ResBlock(c_out) for _ in range(blocks))
        self.occ = nn.Linear(c_out, 1)

    def forward(self, parent: Tensor, child_nbr: Tensor):
        x = Fn.silu(self.norm_in(parent)) if self.pre_act else parent
        x = self.up(x).reshape(-1, self.c_out) + self.up_bias  # (8p, c_out)
        for block in self.blocks:
            x = block(x, child_nbr)  # (8p, c_out)
        return x, self.occ(Fn.silu(self.norm_out(x))).squeeze(1)


def _mlp(c_in: int, hidden: int, layers: int, c_out: int) -> nn.Sequential:
    mods: list[nn.Module] = [nn.LayerNorm(c_in)]
    for i in range(layers):
        mods += [nn.Linear(c_in if i == 0 else hidden, hidden), nn.SiLU()]
    mods.append(nn.Linear(hidden if layers else c_in, c_out))
    return nn.Sequential(*mods)


def trilinear(feats: Tensor, idx: Tensor, w: Tensor) -> Tensor:
    """``sum_k w[:, k] * pad(feats)[idx[:, k]]``: ``(m, c), (n, 8), (n, 8) -> (n, c)``."""
    n = idx.shape[0]
    g = _pad(feats).index_select(0, idx.reshape(-1)).reshape(n, 8, feats.shape[1])
    return (g * w.unsqueeze(2)).sum(1)


class SDFHead(nn.Module):
    """SDF at query points: trilinear feature, MLP, times ``sdf_scale``. ``-> (n,)``."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.scale = cfg.sdf_scale
        self.mlp = _mlp(cfg.decoder_channels[-1], cfg.head_hidden, cfg.head_layers, 1)

    def forward(self, feats: Tensor, idx: Tensor, w: Tensor) -> Tensor:
        return self.mlp(trilinear(feats, idx, w)).squeeze(1) * self.scale


class CrossFieldHead(nn.Module):
    """Raw cross-field output per point: a vector ``(n, 3)`` or a tensor ``(n, 6)``
    (``cfg.cf_output``); :func:`training.cross_output.direction` turns it into the unit
    tangent direction."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.mlp = _mlp(cfg.decoder_channels[-1], cfg.head_hidden, cfg.head_layers, cfg.cf_channels)

    def forward(self, feats: Tensor, idx: Tensor, w: Tensor) -> Tensor:
        return self.mlp(trilinear(feats, idx, w))


class CrossFieldDirection(nn.Module):
    """The head followed by :func:`training.cross_output.direction` and
    :func:`~training.cross_output.definiteness`: ``(feats, idx, w, normals (n, 3)) ->
    (n, 3), (n,)`` unit tangent and how sharply the head defines it (what the ONNX graph
    exports; the runtime weighs its field smoothing by the second)."""

    def __init__(self, head: CrossFieldHead) -> None:
        super().__init__()
        self.head = head

    def forward(
        self, feats: Tensor, idx: Tensor, w: Tensor, normals: Tensor
    ) -> tuple[Tensor, Tensor]:
        raw = self.head(feats, idx, w)
        return direction(raw, normals), definiteness(raw, normals)


class CrossGen(nn.Module):
    """The whole autoencoder; :meth:`forward` is the training pass with given pruning."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.encoder = Encoder(cfg)
        ch = cfg.decoder_channels
        self.decoder = nn.ModuleList(
            DecoderLevel(a, b, cfg.decoder_blocks, pre_act=i > 0)
            for i, (a, b) in enumerate(zip(ch[:-1], ch[1:], strict=True))
        )
        self.sdf_head = SDFHead(cfg)
        self.cf_head = CrossFieldHead(cfg)

    def forward(self, batch: dict, sample_latent: bool = True) -> dict[str, Tensor | list]:
        """Training pass; ``batch`` holds the tensors of :func:`training.data.prepare`.

        Returns ``mu, logvar (m_L, d)``, ``occ_logits`` (one ``(8p,)`` per level),
        ``cf (n_cf, 3)`` raw, ``sdf (n_sdf,)``.
        """
        mu, logvar = self.encoder(batch["feats0"], batch["nbr"], batch["down"])
        x = mu
        if sample_latent and self.training:
            x = mu + torch.randn_like(mu) * torch.exp(0.5 * logvar)  # (m_L, d)
        logits = []
        for level, table, rows in zip(
            self.decoder, batch["child_nbr"], batch["keep_rows"], strict=True
        ):
            x, logit = level(x, table)  # (8p, c), (8p,)
            logits.append(logit)
            x = x.index_select(0, rows)  # ground-truth pruning while training
        cf = self.cf_head(x, batch["cf_idx"], batch["cf_w"])
        sdf = self.sdf_head(x, batch["sdf_idx"], batch["sdf_w"])
        return {"mu": mu, "logvar": logvar, "occ_logits": logits, "cf": cf, "sdf": sdf}


def build_model(config: dict | ModelConfig) -> CrossGen:
    """The model of a config dict (``ModelConfig.to_dict()``, as in a checkpoint)."""
    cfg = config if isinstance(config, ModelConfig) else ModelConfig.from_dict(config)
    return CrossGen(cfg)


def load_model(path: str | Path, device: str = "cpu") -> CrossGen:
    """Rebuild a model from a checkpoint file (full or fp16), float32, in eval mode."""
    ckpt = torch.load(path, map_location=device, weights_only=False)
    if not isinstance(ckpt, dict) or "config" not in ckpt or "model" not in ckpt:
        raise ValueError(f"{path} is not a CrossGen checkpoint (needs 'config' and 'model')")
    model = build_model(ckpt["config"])
    model.load_state_dict({k: v.float() for k, v in ckpt["model"].items()})
    return model.to(device).eval()


def to_tensors(item: dict, device: str | torch.device = "cpu") -> dict:
    """numpy arrays (and lists of them) of a draw -> tensors on ``device``."""

    def conv(v):
        if isinstance(v, np.ndarray):
            return torch.from_numpy(np.ascontiguousarray(v)).to(device)
        if isinstance(v, Tensor):
            return v.to(device)
        if isinstance(v, list):
            return [conv(x) for x in v]
        return v

    return {k: conv(v) for k, v in item.items()}


_CLIP = 0.5 - 1e-6  # inputs and queries are clipped into the cube's half-open extent


def _rotate_raw(raw: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """A cross-field head output of a pass on the cloud rotated by ``rotation (3, 3)``, in
    the unrotated frame: a vector ``(n, 3)`` as ``R^T m``, a tensor ``(n, 6)`` (xx, yy, zz,
    xy, xz, yz) as ``R^T T R``."""
    r = np.asarray(rotation, dtype=np.float64)
    raw = np.asarray(raw, dtype=np.float64)
    if raw.shape[1] == 3:
        return raw @ r
    xx, yy, zz, xy, xz, yz = raw.T
    t = np.stack([np.stack(row, -1) for row in ((xx, xy, xz), (xy, yy, yz), (xz, yz, zz))], 1)
    t = np.einsum("ji,njk,kl->nil", r, t, r)  # R^T T R, (n, 3, 3)
    return np.stack([t[:, 0, 0], t[:, 1, 1], t[:, 2, 2], t[:, 0, 1], t[:, 0, 2], t[:, 1, 2]], 1)


@torch.no_grad()
def reconstruct(
    model: CrossGen,
    points: np.ndarray,
    normals: np.ndarray,
    cf_points: np.ndarray,
    queries: np.ndarray,
    device: str = "cpu",
    rotations: int = 1,
    refine_normals: int = 0,
) -> dict[str, np.ndarray]:
    """Inference as the runtime does it: predicted pruning (logit > 0) per level.

    Parameters
    ----------
    points, normals : (n, 3) input cloud, unit-cube frame
    cf_points : (a, 3) points where the cross field is wanted
    queries : (b, 3) points where the SDF is wanted
    rotations : passes of the test-time rotation ensemble
        (:func:`crossgen.runtime.ensemble_rotations`; 1, the default, is the plain pass)
    refine_normals : rounds of SDF-guided sign correction of ``normals`` first
        (:func:`refine_normals_torch`, as ``crossgen.runtime.Predictor.encode(...,
        refine_normals=)``); 0, the default, uses them as given

    Returns
    -------
    dict: ``coords (k, 3) int32`` final occupied voxels, ``cf (a, 3 | 6)`` raw head output,
    ``sdf (b,)``, ``cf_missing (a,)`` / ``sdf_missing (b,)`` bool (no voxel corner). With
    ``rotations > 1``: ``coords`` are the cells the passes keep by
    :func:`crossgen.runtime.vote_occupancy`, ``sdf`` the mean over the passes with a corner
    (missing where none has one), ``cf`` the first (unrotated) pass's and ``cf_passes
    (r, a, 3 | 6)`` every pass's raw output, rotated back (:func:`_rotate_raw`). With
    ``refine_normals``: ``normals (n, 3)`` float64, the corrected normals, encoded as float32
    (the dtype of the cached clouds, and of every rotated pass's input).
    """
    from crossgen import runtime

    refined = None
    if refine_normals:
        refined = refine_normals_torch(model, points, normals, refine_normals, device)
        normals = refined.astype(np.float32)
    passes = [
        _reconstruct_pass(model, points, normals, cf_points, queries, device, rot)
        for rot in runtime.ensemble_rotations(rotations)
    ]
    if len(passes) == 1:
        out = {k: v for k, v in passes[0].items() if not k.startswith("_")}
        return out if refined is None else {**out, "normals": refined}
    coords = runtime.vote_occupancy([p["_spawned"] for p in passes], [p["_logits"] for p in passes])
    have = np.stack([~p["sdf_missing"] for p in passes])  # (r, b)
    mean, count = runtime.mean_over_passes(np.stack([p["sdf"] for p in passes]), have)
    sdf = mean.astype(np.float32)  # 0 where no pass has a corner
    return {
        "coords": coords.astype(np.int32),
        "cf": passes[0]["cf"],
        "cf_passes": np.stack([p["_cf_back"] for p in passes]),
        "cf_missing": np.logical_and.reduce([p["cf_missing"] for p in passes]),
        "sdf": sdf,
        "sdf_missing": count == 0,
        **({} if refined is None else {"normals": refined}),
    }


@torch.no_grad()
def refine_normals_torch(
    model: CrossGen, points: np.ndarray, normals: np.ndarray, rounds: int = 1, device: str = "cpu"
) -> np.ndarray:
    """SDF-guided normals in torch, as ``crossgen.runtime.Predictor.refine_normals``.

    Each round decodes the cloud with the current normals (one plain pass) and flips the
    normals along which the decoded SDF falls (:func:`crossgen.runtime.flip_by_sdf`, a
    step of one last-level voxel).

    Parameters
    ----------
    points, normals : (n, 3) input cloud, unit-cube frame (normals normalised here)
    rounds : passes of correction

    Returns
    -------
    normals : (n, 3) float64 unit normals, each ``+-`` the given one
    """
    from crossgen import runtime

    pts = np.asarray(points, dtype=np.float64)
    nrm = np.asarray(normals, dtype=np.float64)
    nrm = nrm / np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    for _ in range(int(rounds)):
        x, parent, res, _, _ = _decode_pass(model, pts, nrm, device)

        def sdf(q, x=x, parent=parent, res=res):
            val, miss = _head_at(model.sdf_head, x, parent, res, q, device)
            return np.where(miss, np.nan, val)

        nrm, _ = runtime.flip_by_sdf(pts, nrm, sdf, 1.0 / res)
    return nrm


def _decode_pass(model, points, normals, device):
    """Encoder and decoder with predicted pruning on a cloud: the last level's kept
    features ``x (m, c)``, cells ``(m, 3)``, resolution, spawned cells ``(k, 3)`` and
    their logits ``(k,)``."""
    from crossgen import sparse

    cfg = model.cfg

    def t(a):
        return torch.from_numpy(np.ascontiguousarray(a)).to(device)

    coords0, feats0, _ = sparse.voxelize(
        np.clip(points, -0.5, _CLIP), normals, cfg.input_res, cfg.voxel_moments
    )
    coords, nbr, down = sparse.encoder_pyramid(coords0, cfg.input_res, cfg.encoder_levels)
    x, _ = model.encoder(t(feats0), [t(a) for a in nbr], [t(a) for a in down])
    parent, res = coords[-1], cfg.latent_res
    for level in model.decoder:
        res *= 2
        child = sparse.upsample_coords(parent)
        x, logit = level(x, t(sparse.neighbor_table(child, res)))
        keep = (logit > 0).cpu().numpy()
        if not keep.any():
            keep[int(logit.argmax())] = True
        x, parent = x[t(keep)], child[keep]
    return x, parent, res, child, logit


def _head_at(head, x, parent, res, pts, device):
    """``head`` over the kept features at ``pts (k, 3)``: ``(k, ...)`` output and the
    ``(k,)`` flag of points with no voxel corner."""
    from crossgen import sparse

    idx, w, miss = sparse.trilinear_table(
        np.clip(pts, -0.5, _CLIP), parent, res, return_missing=True
    )
    out = head(x, torch.from_numpy(idx).to(device), torch.from_numpy(w).to(device))
    return out.cpu().numpy(), miss


def _reconstruct_pass(model, points, normals, cf_points, queries, device, rotation) -> dict:
    """One pass of :func:`reconstruct` on the cloud and points rotated by ``rotation (3, 3)``
    (not touched by the identity). Returns :func:`reconstruct`'s keys in the rotated frame
    plus ``_spawned`` (the last level's spawned cells in the unrotated frame), ``_logits``
    and ``_cf_back`` (the raw cross-field output rotated back)."""
    from crossgen import runtime

    turn = not np.array_equal(rotation, np.eye(3))
    if turn:
        points, normals, cf_points, queries = (
            (np.asarray(a, dtype=np.float64) @ rotation.T).astype(np.float32)
            for a in (points, normals, cf_points, queries)
        )
    x, parent, res, child, logit = _decode_pass(model, points, normals, device)
    out: dict[str, np.ndarray] = {"coords": parent}
    for name, pts, head in (("cf", cf_points, model.cf_head), ("sdf", queries, model.sdf_head)):
        out[name], out[f"{name}_missing"] = _head_at(head, x, parent, res, pts, device)
    out["_spawned"] = runtime.cells_back(child, res, rotation)
    out["_logits"] = logit.cpu().numpy()
    out["_cf_back"] = _rotate_raw(out["cf"], rotation) if turn else out["cf"]
    return out
