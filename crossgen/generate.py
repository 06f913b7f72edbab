"""generate.py: `crossgen generate`, a new shape with its cross field and quad mesh from a sketch.

Sketch-conditioned latent diffusion after the paper's section 4.4 (LAS-Diffusion
style, two stages), served torch-free through ONNX Runtime:

1. ``sketch``: the sketch PNG -> ``sketch_encoder`` graph -> embedding ``(1, cond_dim)``;
2. ``occupancy``: DDIM over the coarse latent grid (``grid``^3 cells, +1 occupied) with
   the ``occupancy_denoiser`` graph and classifier-free guidance;
3. ``latents``: DDIM over the codes of the occupied cells (``latent_denoiser`` graph,
   conditioned on the occupancy);
4. ``surface``: the codes are decoded to a closed surface. Codec ``sdf``: a code is the
   truncated signed distance at the 4^3 sub-cell centres of its cell (cell units,
   clipped to [-1, 1]), decoded by marching cubes; codec ``autoencoder``: the codes are
   latents of the trained autoencoder, decoded by its graphs (:mod:`crossgen.runtime`);
5. ``field``: the cross field on the surface (the autoencoder's cross-field head, or the
   classical field for the ``sdf`` codec), then ``quad`` and ``write`` as in
   :mod:`crossgen.pipeline`, whose writer this module reuses.

Diffusion time ``t`` runs over [0, 1]; :func:`alpha_bar` is the cosine schedule,
``x_t = sqrt(alpha_bar) x_0 + sqrt(1 - alpha_bar) eps``. The denoisers predict ``x_0``.
Outputs are in the unit-cube frame (generated shapes have no input frame).
"""

from __future__ import annotations

import argparse
import json
import os
import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from scipy import ndimage

MODEL_FORMAT = "crossgen-diffusion/1"
GRAPHS = ("sketch_encoder", "occupancy_denoiser", "latent_denoiser")
SUB = 4  # sub-cells per cell side of the sdf codec: codes have SUB**3 channels
ENV_MODEL_DIR = "CROSSGEN_DIFFUSION_DIR"
_DEFAULT_DIRS = (
    Path(__file__).resolve().parents[1] / "models" / "diffusion",  # source checkout
    Path(__file__).resolve().parent / "models" / "diffusion",  # inside the package
)
DEFAULT_VIEW = "three_quarter"  # the sketch's view when neither the PNG nor the options say
FIELD_POINTS = 30_000  # points sampled on a generated surface for the shipped model's field
STAGES = ("load", "sketch", "occupancy", "latents", "surface", "field", "quad", "write")

ProgressFn = Callable[[str, float], None]
PredictX0 = Callable[[np.ndarray, float], np.ndarray]


# ----------------------------------------------------------------------------- schedule
def alpha_bar(t: np.ndarray | float) -> np.ndarray:
    """Cosine noise schedule: signal fraction ``alpha_bar(t)`` for ``t`` in [0, 1].

    ``alpha_bar = cos(pi/2 (t + s) / (1 + s))^2 / cos(pi/2 s / (1 + s))^2`` with
    ``s = 0.008`` (Nichol and Dhariwal 2021), clipped to [1e-4, 0.9999] so that both
    ends stay invertible. Returns float64 of the shape of ``t``.
    """
    t = np.asarray(t, dtype=np.float64)
    if np.any((t < 0) | (t > 1)):
        raise ValueError("diffusion times must lie in [0, 1]")
    s = 0.008
    f = np.cos(0.5 * np.pi * (t + s) / (1 + s)) ** 2 / np.cos(0.5 * np.pi * s / (1 + s)) ** 2
    return np.clip(f, 1e-4, 0.9999)


def add_noise(x0: np.ndarray, t: np.ndarray, noise: np.ndarray) -> np.ndarray:
    """Forward process ``x_t`` for a batch: ``x0, noise (b, ...)``, ``t (b,)``."""
    ab = alpha_bar(t).reshape((-1,) + (1,) * (np.ndim(x0) - 1))
    return (np.sqrt(ab) * x0 + np.sqrt(1 - ab) * noise).astype(np.float32)


def ddim_sample(
    predict_x0: PredictX0,
    shape: tuple[int, ...],
    steps: int,
    seed: int | None = None,
    clip: float | None = None,
    mask: np.ndarray | None = None,
) -> np.ndarray:
    """Deterministic DDIM (eta = 0) from pure noise in ``steps`` steps.

    From ``x_t`` and the prediction ``x0``, the implied noise is
    ``eps = (x_t - sqrt(ab_t) x0) / sqrt(1 - ab_t)`` and the next sample
    ``x_s = sqrt(ab_s) x0 + sqrt(1 - ab_s) eps`` on the grid ``t = 1 .. 0``.

    Parameters
    ----------
    predict_x0 : callable ``(x_t (shape) float32, t float) -> x0 (shape)``
    shape : shape of one sample batch
    steps : number of denoiser calls, >= 1
    seed : seeds the starting noise (``numpy.random.default_rng``)
    clip : clamp predictions to ``[-clip, clip]`` (the data's range)
    mask : broadcastable to ``shape``; the noise and every prediction are multiplied by it

    Returns
    -------
    x0 : (shape) float32, the last prediction
    """
    if not 1 <= steps <= 1000:
        raise ValueError(f"steps must be between 1 and 1000, not {steps}")
    rng = np.random.default_rng(seed)
    x = rng.standard_normal(shape).astype(np.float32)
    if mask is not None:
        x *= mask
    times = np.linspace(1.0, 0.0, steps + 1)
    x0 = x
    for t, s in zip(times[:-1], times[1:], strict=True):
        x0 = np.asarray(predict_x0(x, float(t)), dtype=np.float32)
        if clip is not None:
            x0 = np.clip(x0, -clip, clip)
        if mask is not None:
            x0 = x0 * mask
        ab_t, ab_s = float(alpha_bar(t)), float(alpha_bar(s))
        eps = (x - np.sqrt(ab_t) * x0) / np.sqrt(1 - ab_t)
        x = (np.sqrt(ab_s) * x0 + np.sqrt(1 - ab_s) * eps).astype(np.float32)
    return x0


def guided(predict: Callable[..., np.ndarray], cond: np.ndarray | tuple[np.ndarray, ...],
           guidance: float) -> PredictX0:  # fmt: skip
    """Classifier-free guidance: ``x0_u + w (x0_c - x0_u)``, ``cond (1, ...)``, null = zeros.

    ``cond`` is one condition array or a tuple of them (the sketch vector and its lifted
    feature grid); ``predict(x (2, ...), t, *cond (2, ...))`` runs the conditional and
    the unconditional prediction as one batch of two. With ``w = 1`` this is the
    conditional model alone.
    """
    conds = cond if isinstance(cond, tuple) else (cond,)
    pairs = tuple(np.concatenate([c, np.zeros_like(c)]) for c in conds)

    def predict_x0(x: np.ndarray, t: float) -> np.ndarray:
        if guidance == 1.0:
            return predict(x, t, *conds)
        both = predict(np.concatenate([x, x]), t, *pairs)
        return both[1:] + guidance * (both[:1] - both[1:])

    return predict_x0


# ----------------------------------------------------------------------------- sdf codec
def cell_centers(grid: int, sub: int = 1) -> np.ndarray:
    """Centres of the ``(grid * sub)^3`` cells over [-0.5, 0.5]^3, ``(g s, g s, g s, 3)``.

    Cell ``(i, j, k)`` has centre ``((i, j, k) + 0.5) / res - 0.5`` (the convention of
    :mod:`crossgen.sparse`).
    """
    res = grid * sub
    axis = (np.arange(res) + 0.5) / res - 0.5
    return np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1)


def encode_sdf_cells(
    sdf: Callable[[np.ndarray], np.ndarray], grid: int = 16, sub: int = SUB
) -> tuple[np.ndarray, np.ndarray]:
    """Occupancy and sdf codes of a shape on the coarse grid.

    A cell is occupied when the surface may cross it: ``|sdf(centre)|`` below half
    the cell diagonal. Its code is the signed distance at its ``sub^3`` sub-cell
    centres (order ``i, j, k`` with ``k`` fastest) in cell units, clipped to [-1, 1].

    Parameters
    ----------
    sdf : callable ``(..., 3) -> (...)``, signed distance in the unit-cube frame

    Returns
    -------
    occ : (grid, grid, grid) bool
    codes : (grid, grid, grid, sub**3) float32, zero on empty cells
    """
    h = 1.0 / grid
    occ = np.abs(sdf(cell_centers(grid).reshape(-1, 3)).reshape(grid, grid, grid))
    occ = occ < 0.5 * np.sqrt(3.0) * h
    fine = sdf(cell_centers(grid, sub).reshape(-1, 3)).reshape((grid * sub,) * 3)
    codes = fine.reshape(grid, sub, grid, sub, grid, sub).transpose(0, 2, 4, 1, 3, 5)
    codes = np.clip(codes.reshape(grid, grid, grid, sub**3) / h, -1.0, 1.0).astype(np.float32)
    codes[~occ] = 0.0
    return occ, codes


def clean_occupancy(occ: np.ndarray, min_fraction: float = 0.05) -> np.ndarray:
    """Drop the specks of a sampled occupancy grid.

    Keeps the connected components (26-neighbours) of occupied cells with at least
    ``min_fraction`` of the largest one's cells; ``occ (g, g, g) bool`` -> same.
    """
    occ = np.asarray(occ, dtype=bool)
    labels, count = ndimage.label(occ, structure=np.ones((3, 3, 3), bool))
    if count <= 1:
        return occ
    sizes = np.bincount(labels.ravel())[1:]
    keep = np.flatnonzero(sizes >= min_fraction * sizes.max()) + 1
    return np.isin(labels, keep)


def inside_cells(occ: np.ndarray) -> np.ndarray:
    """Empty cells not connected (6-neighbours, through empty cells) to the grid's border."""
    empty = np.pad(~np.asarray(occ, dtype=bool), 1, constant_values=True)
    labels, _ = ndimage.label(empty)
    outside = labels == labels[0, 0, 0]
    return (empty & ~outside)[1:-1, 1:-1, 1:-1]


def decode_sdf_cells(occ: np.ndarray, codes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closed triangle mesh of sdf codes: marching cubes on the assembled fine grid.

    Empty cells get +1 (outside) or -1 (enclosed by occupied cells, see
    :func:`inside_cells`); the grid is padded with +1 so the surface is closed.

    Parameters
    ----------
    occ : (g, g, g) bool
    codes : (g, g, g, s**3) float

    Returns
    -------
    V : (n, 3) float64 in [-0.5, 0.5]^3
    F : (f, 3) int64, outward
    """
    from skimage.measure import marching_cubes

    occ = np.asarray(occ, dtype=bool)
    g = occ.shape[0]
    if occ.ndim != 3 or occ.shape != (g, g, g):
        raise ValueError(f"occupancy must be a cubic (g, g, g) grid, not {occ.shape}")
    sub = round(codes.shape[-1] ** (1 / 3))
    if codes.shape != (g, g, g, sub**3):
        raise ValueError(f"codes must be (g, g, g, s^3) for occupancy {occ.shape}: {codes.shape}")
    if not occ.any():
        raise ValueError("the occupancy grid is empty: there is no shape to decode")
    cells = np.where(occ[..., None], codes, np.where(inside_cells(occ), -1.0, 1.0)[..., None])
    fine = cells.reshape(g, g, g, sub, sub, sub).transpose(0, 3, 1, 4, 2, 5)
    fine = np.pad(fine.reshape((g * sub,) * 3), 1, constant_values=1.0)
    if fine.min() >= 0:
        raise ValueError("the decoded signed distances are all positive: no surface")
    step = 1.0 / (g * sub)
    V, F, _, _ = marching_cubes(fine, level=0.0, spacing=(step, step, step))
    V = V - 0.5 + 0.5 * step - step  # first fine centre at -0.5 + step / 2, one pad cell
    return V.astype(np.float64), np.ascontiguousarray(F, dtype=np.int64)


def closed_learned_surface(predictor, state, factor: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Closed zero level set of the autoencoder's SDF on a decoded feature grid.

    :meth:`crossgen.runtime.Predictor.extract_surface` meshes only inside the decoded
    shell, so its surface is open wherever the shell ends at a negative SDF. Here the SDF
    is sampled at the same fine vertices (the shell dilated by one cell, ``factor`` samples
    per cell edge) and every other vertex of the whole cube gets +1 (outside) or -1
    (enclosed by the shell, :func:`inside_cells`); marching cubes on that full grid,
    padded with +1, gives a closed surface.

    Parameters
    ----------
    predictor : a :class:`crossgen.runtime.Predictor`
    state : its :class:`~crossgen.runtime.EncodedState` (from ``decode_latent`` or ``encode``)
    factor : fine samples per final-level cell edge; 1 (the 64^3 grid of the shipped
        autoencoder) keeps the silhouette IoU of the held-out shapes' own latents (0.915 at
        1, 0.910 at 2 on 12 shapes) with a quarter of the faces and a third of the time

    Returns
    -------
    V : (n, 3) float64, unit-cube frame
    F : (f, 3) int64, outward
    """
    from skimage.measure import marching_cubes

    from crossgen import surface

    grid = state.shell or state
    res = int(grid.res)
    origin, vertex_mask, _, points = surface.shell_grid(grid.coords, res, factor, dilation=1)
    values = predictor.sdf(grid, points)
    occ = np.zeros((res, res, res), bool)
    i, j, k = surface.dilate(grid.coords, res, 1).T
    occ[i, j, k] = True
    n = res * factor + 1
    cell = np.minimum(np.arange(n) // factor, res - 1)
    fill = np.where(inside_cells(occ), -1.0, 1.0).astype(np.float32)
    volume = fill[np.ix_(cell, cell, cell)]
    idx = np.argwhere(vertex_mask) + origin
    idx_ok = (idx < n).all(axis=1)
    vals = np.where(np.isfinite(values), values, volume[tuple(idx.T.clip(0, n - 1))])
    volume[tuple(idx[idx_ok].T)] = vals[idx_ok]
    volume = np.pad(volume, 1, constant_values=1.0)
    if volume.min() >= 0:
        raise ValueError("the decoded signed distances are all positive: no surface")
    step = 1.0 / (res * factor)
    V, F, _, _ = marching_cubes(volume, level=0.0, spacing=(step, step, step))
    V = V - step - 0.5  # one pad vertex; fine vertex v sits at v / (res factor) - 0.5
    return V.astype(np.float64), np.ascontiguousarray(F, dtype=np.int64)


# ----------------------------------------------------------------------------- two stages
def sample_occupancy(
    occupancy: Callable[[np.ndarray, float, np.ndarray], np.ndarray],
    cond: np.ndarray,
    config: dict,
    *,
    seed: int = 0,
    steps: int = 20,
    guidance: float = 2.0,
) -> np.ndarray:
    """Stage 1: coarse occupancy for one sketch embedding.

    Parameters
    ----------
    occupancy : ``(occ_t (b, 1, g, g, g), t, *cond) -> occ_0`` (``t`` a float), any
        backend (ONNX here, torch in training)
    cond : (1, d) float32, the sketch embedding, or a tuple of the embedding and its
        lifted feature grid ``(1, spatial, g, g, g)``
    config : the diffusion config (``grid``)
    seed : the starting noise is ``default_rng(seed)``

    Returns
    -------
    occ : (g, g, g) bool
    """
    if not 0.0 <= guidance <= 20.0:
        raise ValueError(f"guidance must be between 0 and 20, not {guidance}")
    g = int(config["grid"])
    conds = cond if isinstance(cond, tuple) else (cond,)
    predict = guided(occupancy, tuple(np.asarray(c, np.float32) for c in conds), guidance)
    return ddim_sample(predict, (1, 1, g, g, g), steps, seed=seed, clip=1.0)[0, 0] > 0.0


def sample_codes(
    latent: Callable[[np.ndarray, float, np.ndarray], np.ndarray],
    occ: np.ndarray,
    config: dict,
    *,
    seed: int = 0,
    steps: int = 20,
) -> np.ndarray:
    """Stage 2: codes of the occupied cells.

    Parameters
    ----------
    latent : ``(z_t (b, c, g, g, g), t, occ (b, 1, g, g, g)) -> z_0``
    occ : (g, g, g) bool
    config : the diffusion config (``latent_channels``, ``code_clip``)
    seed : the starting noise is ``default_rng(seed + 1)`` (stage 1 uses ``seed``)

    Returns
    -------
    codes : (g, g, g, c) float32, zero on empty cells
    """
    g, c = occ.shape[0], int(config["latent_channels"])
    mask = np.asarray(occ, np.float32)[None, None]
    clip = float(config.get("code_clip", 1.0))
    z0 = ddim_sample(
        lambda z, t: latent(z, t, mask), (1, c, g, g, g), steps, seed=seed + 1, clip=clip,
        mask=mask,
    )  # fmt: skip
    return np.ascontiguousarray(z0[0].transpose(1, 2, 3, 0))


def sketch_ink(image: np.ndarray) -> np.ndarray:
    """Model input of a grey sketch image: ``(s, s) float32``, 1 on dark lines, 0 on paper."""
    return (1.0 - np.asarray(image, dtype=np.float32) / 255.0).astype(np.float32)


# ----------------------------------------------------------------------------- onnx model
def find_model_dir(model_dir: str | os.PathLike | None = None) -> Path | None:
    """The diffusion model folder: ``model_dir``, ``$CROSSGEN_DIFFUSION_DIR`` or the shipped one.

    Returns None when none of them holds a ``model.json``; raises ``ValueError`` when an
    explicitly named folder does not.
    """
    if model_dir is not None:
        path = Path(model_dir)
        if not (path / "model.json").is_file():
            raise ValueError(f"{path} is not a diffusion model folder (no model.json)")
        return path
    env = os.environ.get(ENV_MODEL_DIR)
    for path in ([Path(env)] if env else []) + list(_DEFAULT_DIRS):
        if (path / "model.json").is_file():
            return path
    return None


class DiffusionModel:
    """ONNX Runtime sessions of a diffusion model folder (``model.json`` + three graphs).

    ``model.json``: ``{format, name, version, config: {grid, latent_channels, sketch_size,
    cond_dim, code_clip, codec, ...}, autoencoder: model folder name or null,
    graphs: {sketch_encoder|occupancy_denoiser|latent_denoiser: {file, inputs, outputs}}}``.
    """

    def __init__(self, model_dir: str | os.PathLike, threads: int | None = None) -> None:
        import onnxruntime as ort

        self.model_dir = Path(model_dir)
        spec_path = self.model_dir / "model.json"
        try:
            spec = json.loads(spec_path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"cannot read {spec_path}: {exc}") from None
        if spec.get("format") != MODEL_FORMAT:
            raise ValueError(f"{spec_path}: format {spec.get('format')!r}, expected {MODEL_FORMAT}")
        self.spec, self.config = spec, spec["config"]
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads or max(1, len(os.sched_getaffinity(0)))
        opts.inter_op_num_threads = 1
        self._sessions = {}
        for name in GRAPHS:
            path = self.model_dir / spec["graphs"][name]["file"]
            if not path.is_file():
                raise ValueError(f"{spec_path}: graph file {path.name!r} is missing")
            self._sessions[name] = ort.InferenceSession(
                str(path), opts, providers=["CPUExecutionProvider"]
            )

    @property
    def info(self) -> dict:
        """Name, version and config of the model (for reports)."""
        s = self.spec
        return {"name": s.get("name", self.model_dir.name), "version": s.get("version", "0"),
                "format": s["format"], "codec": self.config.get("codec", "sdf"),
                "model_dir": str(self.model_dir)}  # fmt: skip

    def embed(self, ink: np.ndarray, view: str | None = None) -> tuple[np.ndarray, ...]:
        """``ink (b, 1, s, s) float32 -> (cond (b, cond_dim),)`` or ``(cond, cond_grid)``.

        A model with spatial conditioning (its graph takes ``lift``) also returns the
        sketch features lifted into the grid, ``cond_grid (b, spatial, g, g, g)``, for the
        sketch's ``view`` (default :data:`DEFAULT_VIEW`).
        """
        from crossgen.sketch import lift_table

        feeds = {"ink": ink.astype(np.float32)}
        if "lift" in self.spec["graphs"]["sketch_encoder"]["inputs"]:
            side = int(self.config["sketch_size"]) // 8
            table = lift_table(view or DEFAULT_VIEW, int(self.config["grid"]), side)
            feeds["lift"] = np.repeat(table[None], len(ink), axis=0)
        return tuple(self._sessions["sketch_encoder"].run(None, feeds))

    def occupancy(self, x: np.ndarray, t: float, *cond: np.ndarray) -> np.ndarray:
        """Stage-1 ``x0`` prediction for ``x (b, 1, g, g, g)``; ``cond`` as :meth:`embed`."""
        tt = np.full(len(x), t, np.float32)
        names = self.spec["graphs"]["occupancy_denoiser"]["inputs"][2:]
        if len(names) != len(cond):
            raise ValueError(f"the occupancy graph takes {names}, given {len(cond)} conditions")
        feeds = {"x": x.astype(np.float32), "t": tt}
        feeds.update({n: c.astype(np.float32) for n, c in zip(names, cond, strict=True)})
        return self._sessions["occupancy_denoiser"].run(None, feeds)[0]

    def latent(self, z: np.ndarray, t: float, occ: np.ndarray) -> np.ndarray:
        """Stage-2 ``z0`` prediction for a batch ``z (b, c, g, g, g)``."""
        tt = np.full(len(z), t, np.float32)
        feeds = {"z": z.astype(np.float32), "t": tt, "occ": occ.astype(np.float32)}
        return self._sessions["latent_denoiser"].run(None, feeds)[0]


# ----------------------------------------------------------------------------- the job
@dataclass
class GenerateOptions:
    """Options of one generation; the service's generate job maps onto these one to one."""

    seed: int = 0  # seeds both diffusion stages
    steps: int = 20  # DDIM steps per stage
    guidance: float = 2.0  # classifier-free guidance weight of stage 1 (1 = no guidance)
    target_faces: int = 4_000  # quads of quad_mesh.obj; 0 skips quad extraction
    model_dir: str | None = None  # diffusion model folder; None = the shipped one
    autoencoder_dir: str | None = None  # decoder for codec "autoencoder"; None = the model's
    view: str | None = None  # sketch's view for the IoU; None = from the PNG, else the best
    previews: bool = True  # write preview_field.png and preview_quad.png

    def validate(self) -> None:
        """Raise ValueError with a readable reason for an impossible option."""
        if not 1 <= self.steps <= 1000:
            raise ValueError(f"steps must be between 1 and 1000, not {self.steps}")
        if not 0.0 <= self.guidance <= 20.0:
            raise ValueError(f"guidance must be between 0 and 20, not {self.guidance}")
        if not 0 <= self.target_faces <= 1_000_000:
            raise ValueError("target faces must be between 0 and 1,000,000")
        if not 0 <= self.seed < 2**63 - 1:
            raise ValueError(f"seed must be a non-negative integer, not {self.seed}")
        from crossgen.sketch import VIEWS

        if self.view is not None and self.view not in VIEWS:
            raise ValueError(f"unknown view {self.view!r}; choose from {', '.join(VIEWS)}")


def load_model(model_dir: str | os.PathLike | None = None) -> DiffusionModel:
    """The diffusion model of ``model_dir`` (or the shipped one), cached per folder."""
    path = find_model_dir(model_dir)
    if path is None:
        raise ValueError(
            f"no diffusion model found: pass --model DIR or set {ENV_MODEL_DIR} "
            "(train one with python -m training.diffusion.train, export with "
            "python -m export.diffusion)"
        )
    return _load_cached(str(path.resolve()))


_CACHE: dict[str, DiffusionModel] = {}


def _load_cached(path: str) -> DiffusionModel:
    if path not in _CACHE:
        _CACHE[path] = DiffusionModel(path)
    return _CACHE[path]


def decode_surface(
    model: DiffusionModel, occ: np.ndarray, codes: np.ndarray, autoencoder_dir: str | None = None
) -> tuple[np.ndarray, np.ndarray, Callable[[np.ndarray, np.ndarray], np.ndarray] | None, dict]:
    """Stage 3: surface of the generated cells, and the learned field on it when there is one.

    Returns ``V (n, 3)``, ``F (f, 3)``, ``cross_field(points, normals) -> u`` or None (sdf
    codec: the classical field is used), and the decoder's info for the report.
    """
    codec = model.config.get("codec", "sdf")
    if codec == "sdf":
        V, F = decode_sdf_cells(occ, codes)
        return V, F, None, {"codec": "sdf"}
    if codec != "autoencoder":
        raise ValueError(f"{model.model_dir}: unknown codec {codec!r}")
    from crossgen import runtime

    predictor = runtime.load_predictor(autoencoder_dir or _own_autoencoder(model))
    coords = np.argwhere(occ).astype(np.int32)
    mu = codes[occ] * np.asarray(model.config.get("latent_scale", 1.0), np.float32)
    state = predictor.decode_latent(coords, mu.astype(np.float32))
    V, F = closed_learned_surface(predictor, state)
    shipped = runtime.find_model_dir()
    if shipped is None or Path(predictor.model_dir).resolve() == Path(shipped).resolve():
        return V, F, lambda p, n: predictor.cross_field(state, p, n), predictor.info
    return V, F, _shipped_field(V, F), {**predictor.info, "cross_field_model": str(shipped)}


def _own_autoencoder(model: DiffusionModel) -> str | None:
    """The autoencoder folder named by the diffusion model.json (relative to its folder)."""
    name = model.spec.get("autoencoder")
    if not name:
        return None
    path = Path(name)
    return str(path if path.is_absolute() else model.model_dir / path)


def _shipped_field(V: np.ndarray, F: np.ndarray) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """The shipped autoencoder's cross field on a generated surface ``V (n, 3), F (f, 3)``.

    Used when the latents belong to another autoencoder (the one the diffusion model was
    trained with): its decoder gives the surface, the shipped model, re-encoding points
    sampled on that surface, gives the field.
    """
    from crossgen import runtime
    from crossgen.sample import sample_surface

    predictor = runtime.load_predictor()
    pts, nrm, _ = sample_surface(V, F, FIELD_POINTS, seed=0)
    state = predictor.encode(np.clip(pts, -0.5, 0.5), nrm)
    return lambda p, n: predictor.cross_field(state, p, n)


def run(
    sketch_path: str | os.PathLike,
    outdir: str | os.PathLike,
    options: GenerateOptions | None = None,
    progress: ProgressFn | None = None,
) -> dict:
    """Generate a shape from the sketch at ``sketch_path`` and write the artifacts to ``outdir``.

    The artifacts are those of :func:`crossgen.pipeline.run` (``cross_field.npz``,
    ``sdf_mesh.ply``, ``quad_mesh.obj``, ``report.json``, previews) in the unit-cube
    frame; the report adds ``generation`` (seed, steps, guidance, occupied cells,
    closed surface, view and silhouette IoU against the sketch).
    Raises ``ValueError`` with a one-line reason for a bad sketch or options.
    """
    from crossgen import mesh, pipeline, sketch

    options = options or GenerateOptions()
    options.validate()
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    report = pipeline.Report(input=str(sketch_path), options=asdict(options))
    notify = progress or (lambda stage, fraction: None)
    clock = pipeline._StageClock(report, notify)
    gen: dict = {"seed": options.seed, "steps": options.steps, "guidance": options.guidance}

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with clock("load", 0.0):
            model = load_model(options.model_dir)
            size = int(model.config["sketch_size"])
            image, view = sketch.load_sketch(sketch_path, size=size)
        with clock("sketch", 0.05):
            cond = model.embed(sketch_ink(image)[None, None], options.view or view)
        with clock("occupancy", 0.1):
            occ = sample_occupancy(
                model.occupancy, cond, model.config, seed=options.seed, steps=options.steps,
                guidance=options.guidance,
            )  # fmt: skip
            gen["occupied_cells"] = int(occ.sum())
            occ = clean_occupancy(occ)
            gen["kept_cells"] = int(occ.sum())
            if not occ.any():
                raise ValueError("the sketch gave an empty occupancy grid; try another seed")
        with clock("latents", 0.3):
            codes = sample_codes(
                model.latent, occ, model.config, seed=options.seed, steps=options.steps
            )
        with clock("surface", 0.5):
            surf_v, surf_f, learned_field, decoder = decode_surface(
                model, occ, codes, options.autoencoder_dir
            )
            gen["closed_surface"] = is_closed(surf_f)
        with clock("field", 0.6):
            face_normals = mesh.face_normals(surf_v, surf_f)
            if learned_field is None:
                from crossgen import field as cfield

                u = cfield.classical_cross_field(surf_v, surf_f)
                field_name = "classical"
            else:
                u = learned_field(surf_v[surf_f].mean(axis=1), face_normals)
                field_name = "learned"
        with clock("quad", 0.7):
            quad_v, quads = pipeline.extract_quads(surf_v, surf_f, u, options, report)
        with clock("write", 0.9):
            sing_v, sing_idx = pipeline.write_artifacts(
                outdir, surf_v, surf_f, u, face_normals, quad_v, quads
            )
            report.counts["singularities"] = int(len(sing_v))
            view = options.view or view
            views = [view] if view else list(sketch.VIEWS)
            ious = {v: sketch.sketch_iou(image, surf_v, surf_f, v) for v in views}
            gen["view"] = max(ious, key=ious.get)
            gen["silhouette_iou"] = round(float(ious[gen["view"]]), 4)
        if options.previews:
            with clock("preview", 0.95):
                from crossgen import preview

                preview.write_previews(
                    outdir, surf_v, surf_f, u, singular_vertices=sing_v,
                    singular_index=sing_idx, QV=quad_v, Q=quads,
                    title=f"{Path(sketch_path).name}, seed {options.seed}",
                )  # fmt: skip
        report.warnings.extend(str(w.message) for w in caught)

    report.model = {**model.info, "decoder": decoder, "field": field_name}
    report.counts["surface_vertices"] = int(len(surf_v))
    report.counts["surface_faces"] = int(len(surf_f))
    out = {**asdict(report), "generation": gen}
    pipeline.write_report(outdir, out)
    notify("done", 1.0)
    return out


def is_closed(F: np.ndarray) -> bool:
    """Every undirected edge in exactly two faces."""
    from crossgen.mesh import edge_faces

    return len(F) > 0 and bool(np.all(edge_faces(F)[2] == 2))


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of `crossgen generate`."""
    p.add_argument("sketch", help="sketch image (PNG): dark lines on a light background")
    p.add_argument("-o", "--outdir", required=True, help="folder for the artifacts")
    p.add_argument("--seed", type=int, default=0, help="seed of both diffusion stages")
    p.add_argument("--steps", type=int, default=20, help="DDIM steps per stage")
    p.add_argument("--guidance", type=float, default=2.0, help="classifier-free guidance weight")
    p.add_argument("--target-faces", type=int, default=4_000, help="quad count; 0 skips quads")
    p.add_argument("--model", dest="model_dir", default=None, help="diffusion model folder")
    p.add_argument("--autoencoder", dest="autoencoder_dir", default=None,
                   help="autoencoder model folder (codec autoencoder)")  # fmt: skip
    p.add_argument("--view", default=None, help="the sketch's view, for the silhouette IoU")
    p.add_argument("--no-previews", dest="previews", action="store_false")


def main(args: argparse.Namespace) -> int:
    """`crossgen generate`: write the artifacts and say where they are."""
    import sys

    options = GenerateOptions(
        seed=args.seed, steps=args.steps, guidance=args.guidance, target_faces=args.target_faces,
        model_dir=args.model_dir, autoencoder_dir=args.autoencoder_dir, view=args.view,
        previews=args.previews,
    )  # fmt: skip
    t0 = time.perf_counter()
    report = run(args.sketch, args.outdir, options)
    gen = report["generation"]
    sys.stdout.write(
        f"wrote {args.outdir} ({gen['occupied_cells']} cells, silhouette IoU "
        f"{gen['silhouette_iou']:.2f}, {time.perf_counter() - t0:.2f} s)\n"
    )
    return 0
