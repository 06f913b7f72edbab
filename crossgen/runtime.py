"""runtime.py: the learned model served torch-free through ONNX Runtime.

A model folder (``models/NAME``, written by ``python -m export``) holds one ONNX
graph per stage and a ``model.json`` describing them. The graphs only ever see
dense tensors; every sparse lookup (voxelisation, neighbour tables, child
tables, trilinear tables, occupancy pruning) happens here in numpy/numba
(:mod:`crossgen.sparse`) between the graphs:

1. ``voxelize`` the points at the input resolution and build the encoder pyramid;
2. encoder graph -> latent mean ``mu`` at the latent cells (no sampling at inference);
3. per decoder level: spawn the 8 children of every cell, build their neighbour
   table, run the level's graph, keep children with occupancy logit > 0;
4. heads: trilinear table of query points over the final cells, SDF head or
   cross-field head; the cross field is then smoothed over the query points' neighbour
   graph by one global solve (:func:`crossgen.field_smoothing.smooth_learned_field`:
   a pull to the head's cross weighted by its definiteness where the graph gives it, to
   sharp edges found in the normals and, on clean clouds, to the principal curvature
   directions fitted to the points), which removes the part of the error that changes
   from point to point and fills the parts where the head is unsure.

Points are in the normalised unit-cube frame (:mod:`crossgen.normalize`).
This module never imports torch.
"""

from __future__ import annotations

import functools
import json
import os
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from crossgen import sparse

MODEL_FORMAT = "crossgen-onnx/1"
MAX_POINTS = 5_000_000  # points accepted by encode and cross_field in one call
MAX_QUERIES = 1 << 24  # SDF queries accepted in one call (the marching-cubes grid included)
CHUNK = 32_768  # head queries per graph run: bounds the (chunk, 8, c) gather and ORT's arena
# (measured on a 150k-point full pass: 131072 -> 1310 MiB peak RSS, 32768 -> 902 MiB at
# the same CPU time; arena off: 514 MiB but 40% more CPU)
SMOOTHING_LENGTH = 0.05  # cross-field averaging width on clean clouds, unit cube (docs/MODEL.md)
ENV_MODEL_DIR = "CROSSGEN_MODEL_DIR"
# SDF-guided normals: rounds of sign correction where the pipeline estimated the normals
# (docs/MODEL.md, "SDF-guided normals (session 11)")
REFINE_ROUNDS = 2
# test-time rotation ensemble (opt-in): proper rotations that permute and flip the axes, so
# they map every voxel grid of the unit cube onto itself and the passes' cells line up; the
# first is the identity, so one rotation is the plain pass (docs/MODEL.md, "Occupancy with
# estimated normals (session 9)")
ENSEMBLE_ROTATIONS = np.array(
    [
        [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
        [[0, 1, 0], [0, 0, 1], [1, 0, 0]],
        [[-1, 0, 0], [0, -1, 0], [0, 0, 1]],
        [[0, 0, -1], [0, -1, 0], [-1, 0, 0]],
    ],
    dtype=np.float64,
)
_DEFAULT_DIRS = (
    Path(__file__).resolve().parents[1] / "models" / "default",  # source checkout
    Path(__file__).resolve().parent / "models" / "default",  # inside the package
)


# ---------------------------------------------------------------------------- finding


def find_model_dir(model_dir: str | os.PathLike | None = None) -> Path | None:
    """The model folder to use, or None when there is none.

    Order: ``model_dir`` when given, else the environment variable
    ``CROSSGEN_MODEL_DIR``, else the shipped ``models/default`` when it holds a
    ``model.json``. An explicitly named folder without ``model.json`` is an error.

    Raises
    ------
    ValueError
        When ``model_dir`` (or the environment variable) names a folder that
        holds no ``model.json``.
    """
    for explicit, source in (
        (model_dir, "model folder"),
        (os.environ.get(ENV_MODEL_DIR), ENV_MODEL_DIR),
    ):
        if explicit:
            path = Path(explicit)
            if not (path / "model.json").is_file():
                raise ValueError(f"{source} {str(path)!r} holds no model.json")
            return path.resolve()
    for path in _DEFAULT_DIRS:
        if (path / "model.json").is_file():
            return path
    return None


def load_predictor(model_dir: str | os.PathLike | None = None) -> Predictor:
    """The :class:`Predictor` of :func:`find_model_dir` (``model_dir``), loaded once.

    Raises
    ------
    ValueError
        When no model is found.
    """
    path = find_model_dir(model_dir)
    if path is None:
        raise ValueError(
            f"no learned model found: pass a model folder, set {ENV_MODEL_DIR}, "
            "or use the classical field (--field classical)"
        )
    return _load_cached(str(path))


def predict_cross_field(
    points: np.ndarray, normals: np.ndarray, model_dir: str | os.PathLike | None = None
) -> np.ndarray:
    """One-shot: the learned cross field at a point cloud's own points.

    Parameters
    ----------
    points : (n, 3) float, unit-cube frame
    normals : (n, 3) float, outward normals
    model_dir : model folder (default: :func:`find_model_dir`)

    Returns
    -------
    u : (n, 3) float64, unit, tangent to ``normals``
    """
    pred = load_predictor(model_dir)
    return pred.cross_field(pred.encode(points, normals), points, normals)


@functools.lru_cache(maxsize=4)
def _load_cached(path: str) -> Predictor:
    return Predictor(path)


def _cores() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()


def read_spec(model_dir: str | os.PathLike, expected_format: str) -> dict:
    """``model_dir/model.json`` as a dict, checked to declare ``expected_format``.

    Raises
    ------
    ValueError
        When the file is unreadable, not JSON, or of another format.
    """
    spec_path = Path(model_dir) / "model.json"
    try:
        spec = json.loads(spec_path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"cannot read {spec_path}: {exc}") from None
    if not isinstance(spec, dict) or spec.get("format") != expected_format:
        found = spec.get("format") if isinstance(spec, dict) else None
        raise ValueError(f"{spec_path}: format {found!r}, expected {expected_format}")
    return spec


def session_options(threads: int | None = None):
    """ONNX Runtime session options used for every crossgen graph.

    ``threads`` intra-op threads (default: the usable cores), one inter-op thread,
    all graph optimisations, and no busy-waiting between ops: on the shared 2-core
    machine 2 spinning threads cost 0.298 CPU-s / 0.745 s wall per 5 x 32k head
    runs, 2 idle-waiting ones 0.197 / 0.505 (docs/BENCHMARKS.md).
    """
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads or _cores()
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return opts


# ---------------------------------------------------------------------------- validation


def _check_points(points: np.ndarray, name: str = "points", limit: int = MAX_POINTS) -> np.ndarray:
    """``points`` as a C-contiguous (n, 3) float64 array, or a ValueError naming the problem."""
    arr = np.asarray(points)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must be an (n, 3) array, not shape {arr.shape}")
    if not np.issubdtype(arr.dtype, np.number) or np.issubdtype(arr.dtype, np.complexfloating):
        raise ValueError(f"{name} must be real numbers, not {arr.dtype}")
    if len(arr) == 0:
        raise ValueError(f"{name} are empty")
    if len(arr) > limit:
        raise ValueError(f"{name}: {len(arr)} rows, more than the limit of {limit}")
    arr = np.ascontiguousarray(arr, dtype=np.float64)
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contain NaN or infinite values")
    return arr


def _check_normals(normals: np.ndarray, n: int) -> np.ndarray:
    """Unit ``normals`` for ``n`` points; zero rows (degenerate faces) stay zero."""
    nrm = _check_points(normals, "normals")
    if len(nrm) != n:
        raise ValueError(f"normals have {len(nrm)} rows but points have {n}")
    length = np.linalg.norm(nrm, axis=1, keepdims=True)
    if (length < 1e-12).all():
        raise ValueError("normals are all zero")
    return np.divide(nrm, length, out=np.zeros_like(nrm), where=length >= 1e-12)


# ---------------------------------------------------------------------------- predictor


@dataclass
class EncodedState:
    """What :meth:`Predictor.encode` keeps: the final sparse feature grid.

    Attributes
    ----------
    coords : (m, 3) int32, kept cells of the last decoder level, in [0, res)
    feats : (m, c) float32, their features (the head graphs append the zero pad row)
    res : resolution of ``coords``
    counts : cells per stage (input voxels, latent cells, kept cells per level)
    seconds : wall time per stage of the encode
    shell : the grid :meth:`Predictor.extract_surface` samples: the kept cells plus the
        spawned (decoded, then pruned) cells next to them, so that a cell the occupancy
        head missed does not punch a hole in the SDF mesh; None means ``coords`` itself
    noise : estimated noise of the encoded cloud
        (:func:`crossgen.field_smoothing.noise_level`; 0 for decoded latent codes), which
        sets :meth:`Predictor.cross_field`'s default smoothing width
    spawned : the last level's spawned cells ``(k, 3)`` and their occupancy logits ``(k,)``
        (what the rotation ensemble votes on)
    members : for a rotation ensemble (``Predictor.encode(..., rotations=r)``), the states
        of its passes, each on the cloud rotated by its entry of ``rotations (r, 3, 3)``;
        ``coords`` are then the cells they keep together (:func:`vote_occupancy`),
        ``feats`` is empty and the heads average over the members
    normals : ``(n, 3)`` float64, the normals the cloud was encoded with when
        :meth:`Predictor.encode` corrected them (``refine_normals > 0``), else None
    """

    coords: np.ndarray
    feats: np.ndarray
    res: int
    counts: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=dict)
    shell: EncodedState | None = None
    noise: float = 0.0
    spawned: tuple[np.ndarray, np.ndarray] | None = None
    members: list[EncodedState] | None = None
    rotations: np.ndarray | None = None
    normals: np.ndarray | None = None


class Predictor:
    """ONNX Runtime sessions of one model folder, and the table building between them.

    Parameters
    ----------
    model_dir : folder holding ``model.json`` and the graphs it names
    threads : intra-op threads per session (default: the usable cores)
    """

    def __init__(self, model_dir: str | os.PathLike, threads: int | None = None) -> None:
        import onnxruntime as ort

        self.model_dir = Path(model_dir)
        spec = self.spec = read_spec(self.model_dir, MODEL_FORMAT)
        spec_path = self.model_dir / "model.json"
        try:
            self.input_res = int(spec["input_res"])
            self.voxel_moments = int(spec.get("config", {}).get("in_features", 6)) == 12
            self.latent_res = int(spec["latent_res"])
            self.encoder_levels = int(spec["encoder_levels"])
            graphs = spec["graphs"]
            for key in ("encoder", "decoder", "sdf", "cross_field"):
                graphs[key]
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{spec_path}: missing or malformed entry {exc}") from None
        opts = session_options(threads)

        def session(g: dict) -> ort.InferenceSession:
            path = self.model_dir / g["file"]
            if not path.is_file():
                raise ValueError(f"{spec_path}: graph file {g['file']!r} is missing")
            return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])

        self._encoder = session(graphs["encoder"])
        self._decoders = [session(g) for g in graphs["decoder"]]
        self._sdf = session(graphs["sdf"])
        self._cross = session(graphs["cross_field"])
        self._graphs = graphs

    @property
    def info(self) -> dict:
        """Name, version and shape facts of the model (for reports)."""
        s = self.spec
        return {
            "name": s.get("name", self.model_dir.name),
            "version": s.get("version", "0"),
            "format": s["format"],
            "input_res": self.input_res,
            "latent_res": self.latent_res,
            "output_res": self.latent_res << len(self._decoders),
            "opset": s.get("opset"),
            "model_dir": str(self.model_dir),
        }

    # ------------------------------------------------------------------ encode

    def encode(
        self,
        points: np.ndarray,
        normals: np.ndarray,
        rotations: int = 1,
        refine_normals: int = 0,
    ) -> EncodedState:
        """Encode a point cloud and decode it to the final sparse feature grid.

        :meth:`encode_latent` followed by :meth:`decode_latent`.

        Parameters
        ----------
        points : (n, 3) float, unit-cube frame [-0.5, 0.5]^3
        normals : (n, 3) float, outward normals at the points (normalised here)
        rotations : passes of the test-time rotation ensemble (opt-in, at most 4): the cloud
            is also encoded turned by the next entries of :data:`ENSEMBLE_ROTATIONS`, the
            last level keeps the cells whose mean occupancy probability exceeds 1/2, the
            SDF is the passes' mean and the cross field their mean in the power
            representation (:func:`combine_crosses`); about ``rotations`` times the CPU of
            the model's stages. 1 (the default) is the plain pass
        refine_normals : rounds of SDF-guided sign correction before the final encode
            (:meth:`refine_normals`; for estimated normals, :data:`REFINE_ROUNDS`); each
            round costs one more plain pass. 0 (the default) uses ``normals`` as given

        Returns
        -------
        state : :class:`EncodedState` for :meth:`sdf`, :meth:`cross_field`, :meth:`extract_surface`
        """
        from crossgen.field_smoothing import noise_level

        rots = ensemble_rotations(rotations)
        refined = None
        tables = _Tables()  # the rounds and the plain pass encode one cloud: one set of tables
        if refine_normals:
            t = time.perf_counter()
            normals = refined = self._refine_normals(points, normals, refine_normals, tables)
            refine_seconds = time.perf_counter() - t
        if len(rots) > 1:
            state = self._encode_ensemble(points, normals, rots)
        else:
            coords, mu, counts, seconds = self._encode_latent(points, normals, tables)
            state = self._decode_latent(coords, mu, tables)
            state.counts = {**counts, **state.counts}
            t = time.perf_counter()
            state.noise = noise_level(points)
            state.seconds = {**seconds, **state.seconds, "noise": time.perf_counter() - t}
        if refined is not None:
            state.normals = refined
            state.seconds["refine_normals"] = refine_seconds
        return state

    def refine_normals(
        self, points: np.ndarray, normals: np.ndarray, rounds: int = 1
    ) -> np.ndarray:
        """Normals whose signs the model's own SDF corrected (SDF-guided normals).

        Each round encodes the cloud with the current normals (one plain pass) and flips
        the normals along which the decoded SDF falls (:func:`flip_by_sdf`, a step of one
        last-level voxel): the SDF sees the learned shape around a point, and its outward
        side is unambiguous where the estimated sign is not (thin walls).

        Parameters
        ----------
        points : (n, 3) float, unit-cube frame [-0.5, 0.5]^3
        normals : (n, 3) float, normals at the points (normalised here), e.g.
            :func:`crossgen.normals.estimate_normals`
        rounds : passes of correction, each on the previous round's normals

        Returns
        -------
        normals : (n, 3) float64 unit normals, each ``+-`` the given one
        """
        return self._refine_normals(points, normals, rounds, _Tables())

    def _refine_normals(self, points, normals, rounds: int, tables: _Tables) -> np.ndarray:
        """:meth:`refine_normals` with the tables of ``tables`` (reused from round to round)."""
        pts = _check_points(points).astype(np.float64)
        nrm = _check_normals(normals, len(pts)).astype(np.float64)
        for _ in range(int(rounds)):
            coords, mu, _, _ = self._encode_latent(pts, nrm, tables)
            state = self._decode_latent(coords, mu, tables)
            nrm, _ = flip_by_sdf(pts, nrm, lambda q, s=state: self.sdf(s, q), 1.0 / state.res)
        return nrm

    def encode_latent(
        self, points: np.ndarray, normals: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, dict, dict]:
        """The encoder half of :meth:`encode`: latent cells and their latent means.

        Parameters
        ----------
        points : (n, 3) float, unit-cube frame [-0.5, 0.5]^3
        normals : (n, 3) float, outward normals at the points (normalised here)

        Returns
        -------
        coords : (m, 3) int32, occupied latent cells in ``[0, latent_res)``
        mu : (m, d) float32, the encoder's latent mean there (no sampling)
        counts, seconds : cells and wall time per stage, as in :class:`EncodedState`
        """
        return self._encode_latent(points, normals, _Tables())

    def _encode_latent(self, points, normals, tables: _Tables):
        """:meth:`encode_latent`, with the encoder pyramid of ``tables`` where it is the same
        grid (the pyramid depends on the occupied voxels only, not on the normals)."""
        pts = _check_points(points)
        nrm = _check_normals(normals, len(pts))
        if np.abs(pts).max() > 0.5:
            raise ValueError(
                "points must lie in the unit-cube frame [-0.5, 0.5]^3 (normalise them first); "
                f"the largest coordinate is {np.abs(pts).max():.3g}"
            )
        seconds: dict[str, float] = {}
        counts: dict[str, int] = {}
        t = time.perf_counter()
        coords, feats, _ = sparse.voxelize(pts, nrm, self.input_res, self.voxel_moments)
        levels, nbr, down = tables.get(
            "encoder", coords, sparse.encoder_pyramid, coords, self.input_res, self.encoder_levels
        )
        seconds["tables_encoder"] = time.perf_counter() - t
        counts["input_voxels"] = len(coords)

        t = time.perf_counter()
        available = {"feats": feats}
        available.update({f"nbr_{i}": a for i, a in enumerate(nbr)})
        available.update({f"down_{i}": a for i, a in enumerate(down)})
        mu = self._run(self._encoder, self._graphs["encoder"], available)[0]
        seconds["encoder"] = time.perf_counter() - t
        counts["latent_cells"] = len(levels[-1])
        return levels[-1], mu, counts, seconds

    def decode_latent(self, coords: np.ndarray, mu: np.ndarray) -> EncodedState:
        """Decode latent codes on the latent grid to the final sparse feature grid.

        The decoder half of :meth:`encode`: per level, spawn the 8 children of every
        cell, run the level's graph, keep the children with occupancy logit > 0.

        Parameters
        ----------
        coords : (m, 3) int, distinct latent cells in ``[0, latent_res)``
        mu : (m, d) float32, their latent codes (the encoder's ``mu``, or generated ones)

        Returns
        -------
        state : :class:`EncodedState` for :meth:`sdf`, :meth:`cross_field`, :meth:`extract_surface`
        """
        return self._decode_latent(coords, mu, _Tables())

    def _decode_latent(self, coords, mu, tables: _Tables) -> EncodedState:
        """:meth:`decode_latent`, with the neighbour tables of ``tables`` for the levels whose
        spawned cells are the same as there."""
        coords = np.asarray(coords)
        mu = np.asarray(mu)
        if coords.ndim != 2 or coords.shape[1] != 3 or len(coords) == 0:
            raise ValueError(f"latent cells must be a non-empty (m, 3) array, not {coords.shape}")
        if not np.issubdtype(coords.dtype, np.integer):
            raise ValueError(f"latent cells must be integers, not {coords.dtype}")
        if coords.min() < 0 or coords.max() >= self.latent_res:
            raise ValueError(f"latent cells must lie in [0, {self.latent_res}) on every axis")
        if mu.ndim != 2 or len(mu) != len(coords):
            raise ValueError(f"latents must be (m, d) for {len(coords)} cells, not {mu.shape}")
        if not np.isfinite(mu).all():
            raise ValueError("latents contain NaN or infinite values")
        coords = np.ascontiguousarray(coords, dtype=np.int32)
        if len(np.unique(coords, axis=0)) != len(coords):
            raise ValueError("latent cells must be distinct")
        seconds: dict[str, float] = {}
        counts: dict[str, int] = {"latent_cells": len(coords)}
        res = self.latent_res
        feats_l = np.ascontiguousarray(mu, dtype=np.float32)
        for i, (sess, g) in enumerate(zip(self._decoders, self._graphs["decoder"], strict=True)):
            t = time.perf_counter()
            child = sparse.upsample_coords(coords)
            res *= 2
            table = tables.get(f"decoder_{i}", child, sparse.neighbor_table, child, res)
            seconds[f"tables_decoder_{i}"] = time.perf_counter() - t
            t = time.perf_counter()
            child_feats, logit = self._run(sess, g, {"parent_feats": feats_l, "child_nbr": table})
            keep = logit.reshape(-1) > 0.0
            if not keep.any():  # as training.model.reconstruct: keep the likeliest cell
                warnings.warn(
                    f"decoder level {i} predicted no occupied cell; kept the likeliest one",
                    stacklevel=2,
                )
                keep[int(np.argmax(logit))] = True
            coords, feats_l = child[keep], child_feats[keep]
            seconds[f"decoder_{i}"] = time.perf_counter() - t
            counts[f"cells_level_{i}"] = int(keep.sum())
        # last level: the spawned cells next to a kept one (measured on a step-160 model's
        # sphere: 24,540 -> 11,909 open edges in the SDF mesh)
        near = keep | np.concatenate([keep, [False]])[table].any(axis=1)
        counts["shell_cells"] = int(near.sum())
        shell = EncodedState(
            coords=child[near], feats=np.ascontiguousarray(child_feats[near]), res=res
        )
        return EncodedState(
            coords=coords,
            feats=np.ascontiguousarray(feats_l, dtype=np.float32),
            res=res,
            counts=counts,
            seconds=seconds,
            shell=shell,
            spawned=(child, logit.reshape(-1)),
        )

    def _encode_ensemble(self, points, normals, rots: np.ndarray) -> EncodedState:
        """:meth:`encode` with more than one rotation (``rots (r, 3, 3)``, the first the
        identity): one plain pass per rotation, combined as :class:`EncodedState` says."""
        from crossgen.field_smoothing import noise_level

        pts = _check_points(points).astype(np.float64)
        nrm = _check_normals(normals, len(pts)).astype(np.float64)
        members = []
        for i, r in enumerate(rots):  # signed permutations: the cube maps onto itself
            cloud = (points, normals) if i == 0 else (np.clip(pts @ r.T, -0.5, 0.5), nrm @ r.T)
            coords, mu, counts, seconds = self.encode_latent(*cloud)
            member = self.decode_latent(coords, mu)
            member.counts = {**counts, **member.counts}
            member.seconds = {**seconds, **member.seconds}
            members.append(member)
        res = members[0].res
        coords = vote_occupancy(
            [cells_back(m.spawned[0], res, r) for m, r in zip(members, rots, strict=True)],
            [m.spawned[1] for m in members],
        ).astype(np.int32)
        shells = [m.shell or m for m in members]
        shell_cells = np.concatenate(
            [cells_back(s.coords, res, r) for s, r in zip(shells, rots, strict=True)]
        )
        _, first = np.unique(sparse.keys(shell_cells), return_index=True)
        empty = np.zeros((0, members[0].feats.shape[1]), dtype=np.float32)
        seconds: dict[str, float] = {}
        for m in members:
            for k, v in m.seconds.items():
                seconds[k] = seconds.get(k, 0.0) + v
        counts = {**members[0].counts, "rotations": len(rots), "cells_voted": len(coords)}
        shell = EncodedState(
            coords=shell_cells[first].astype(np.int32), feats=empty, res=res,
            members=shells, rotations=rots,
        )  # fmt: skip
        return EncodedState(
            coords=coords, feats=empty, res=res, counts=counts, seconds=seconds, shell=shell,
            noise=noise_level(points), members=members, rotations=rots,
        )  # fmt: skip

    # ------------------------------------------------------------------ heads

    def sdf(self, state: EncodedState, points: np.ndarray) -> np.ndarray:
        """Signed distance (unit-cube frame, negative inside) at ``points``.

        Parameters
        ----------
        state : from :meth:`encode`
        points : (n, 3) float, unit-cube frame

        Returns
        -------
        sdf : (n,) float32, NaN where no cell of the feature grid is near the point
        """
        pts = _check_points(points, limit=MAX_QUERIES)
        if state.members:  # the mean over the passes that have a cell near the point
            vals = np.stack([
                self.sdf(m, np.clip(pts @ r.T, -0.5, 0.5))
                for m, r in zip(state.members, state.rotations, strict=True)
            ])  # fmt: skip
            mean, count = mean_over_passes(vals, np.isfinite(vals))
            return np.where(count > 0, mean, np.nan).astype(np.float32)
        out = np.zeros(len(pts), dtype=np.float32)
        for lo in range(0, len(pts), CHUNK):
            chunk = pts[lo : lo + CHUNK]
            idx, w, missing = sparse.trilinear_table(
                chunk, state.coords, state.res, return_missing=True
            )
            val = np.full(len(chunk), np.nan, dtype=np.float32)
            if not missing.all():  # the head runs only where some corner exists
                ok = ~missing
                val[ok] = self._head(self._sdf, self._graphs["sdf"], state, idx[ok], w[ok])
            out[lo : lo + len(chunk)] = val
        return out

    def cross_field(
        self,
        state: EncodedState,
        points: np.ndarray,
        normals: np.ndarray,
        smoothing: float | None = None,
        *,
        noise: float | None = None,
    ) -> np.ndarray:
        """Cross-field direction at ``points``, tangent to ``normals``.

        Points with no cell of the feature grid around them use the nearest cell. The
        head's directions are then smoothed over the points' nearest-neighbour graph by one
        global solve (:func:`crossgen.field_smoothing.smooth_learned_field`): smoothness
        over a screened length tied to ``smoothing``, a pull to the head's cross weighted by
        its definiteness when the graph outputs it, a pull to the sharp edges found in
        the points' normals and, on clouds with little noise, to the principal curvature
        directions fitted to the points. Points where the head is unsure take the field of
        confident points around them, however far.

        Parameters
        ----------
        state : from :meth:`encode`
        points : (n, 3) float, unit-cube frame
        normals : (n, 3) float, surface normals at the points
        smoothing : smoothing width in the unit cube; 0 gives the head's own directions;
            None (the default) a width from the encoded cloud's estimated noise,
            :func:`crossgen.field_smoothing.smoothing_length` of ``state.noise``
            (:data:`SMOOTHING_LENGTH` for a clean cloud, wider for a noisy one)
        noise : :func:`crossgen.field_smoothing.noise_level` of ``points`` when the caller
            has it (``state.noise`` where ``points`` are the encoded cloud itself); None (the
            default) estimates it from ``points`` for the solve's noise fades

        Returns
        -------
        u : (n, 3) float64, unit vectors with ``u . n = 0``; ``v = n x u``
        """
        pts = _check_points(points)
        nrm = _check_normals(normals, len(pts))
        if state.members:
            dirs, weights = [], []
            for m, r in zip(state.members, state.rotations, strict=True):
                u_r, w_r = self._cross_head(m, np.clip(pts @ r.T, -0.5, 0.5), nrm @ r.T)
                dirs.append(u_r @ r)  # back to the input frame
                weights.append(w_r)
            u, weight = combine_crosses(np.stack(dirs), np.stack(weights), nrm)
        else:
            u, weight = self._cross_head(state, pts, nrm)
        if smoothing is None:
            from crossgen.field_smoothing import smoothing_length

            smoothing = smoothing_length(state.noise)
        if smoothing and len(pts) > 1:
            from crossgen.field_smoothing import smooth_learned_field

            u = smooth_learned_field(pts, nrm, u, weight, smoothing, noise=noise)
        return u

    def _cross_head(self, state: EncodedState, pts: np.ndarray, nrm: np.ndarray):
        """The cross-field graph at ``pts (n, 3)`` with unit normals ``nrm (n, 3)`` over one
        pass's grid: unit tangents ``(n, 3)`` and the head's definiteness ``(n,)`` (ones for
        models exported before 0.4)."""
        raw = np.zeros((len(pts), 3), dtype=np.float64)
        weight = np.ones(len(pts))
        g = self._graphs["cross_field"]
        for lo in range(0, len(pts), CHUNK):
            chunk = pts[lo : lo + CHUNK]
            idx, w, missing = sparse.trilinear_table(
                chunk, state.coords, state.res, return_missing=True
            )
            if missing.any():
                idx[missing], w[missing] = _nearest_cell(chunk[missing], state)
            n_chunk = nrm[lo : lo + len(chunk)].astype(np.float32)
            feeds = {"feats": state.feats, "idx": idx, "w": w, "normals": n_chunk}
            outs = self._run(self._cross, g, feeds)
            raw[lo : lo + len(chunk)] = outs[0]
            if len(outs) > 1:  # models exported before 0.4 give directions only
                weight[lo : lo + len(chunk)] = outs[1]
        return tangent_unit(raw, nrm), weight

    def extract_surface(
        self, state: EncodedState, factor: int = 2
    ) -> tuple[np.ndarray, np.ndarray]:
        """SDF zero level set inside the occupied shell (marching cubes).

        The SDF is sampled on ``state.shell`` (kept cells and their decoded neighbours),
        on a grid ``factor`` times finer than the last level, inside those cells dilated
        by one; marching cubes runs only there.

        Parameters
        ----------
        state : from :meth:`encode`
        factor : fine samples per final-level voxel edge

        Returns
        -------
        V : (v, 3) float64, unit-cube frame
        F : (f, 3) int64, outward-facing triangles
        """
        from crossgen import surface

        grid = state.shell or state
        V, F = surface.extract_shell_surface(
            lambda p: self.sdf(grid, p), grid.coords, grid.res, factor=factor, dilation=1
        )
        if len(F) == 0:
            raise ValueError(
                "the model's SDF has no zero crossing inside the occupied shell: "
                "no surface to extract (try --surface input for a mesh)"
            )
        return V, F

    # ------------------------------------------------------------------ plumbing

    def _head(self, sess, g: dict, state: EncodedState, idx: np.ndarray, w: np.ndarray):
        return self._run(sess, g, {"feats": state.feats, "idx": idx, "w": w})[0]

    @staticmethod
    def _run(sess, g: dict, available: dict) -> list[np.ndarray]:
        feeds = {}
        for name in g["inputs"]:
            if name not in available:
                raise ValueError(f"graph {g['file']} needs input {name!r}, which the runtime lacks")
            feeds[name] = available[name]
        return sess.run(None, feeds)


class _Tables:
    """Sparse tables kept between encodes of one cloud (SDF-guided normals encode it
    ``rounds + 1`` times with other normals): per stage, the cells ``(m, 3)`` they were built
    for and the tables. :meth:`get` reuses them only for exactly the same cells, so a reused
    table is the one :mod:`crossgen.sparse` would build again (measured: session 12)."""

    def __init__(self) -> None:
        self._kept: dict[str, tuple[np.ndarray, object]] = {}

    def get(self, stage: str, cells: np.ndarray, build, *args):
        """The tables of ``stage`` for ``cells (m, 3)``: the kept ones where they were built
        for the same cells, else ``build(*args)`` (kept for the next call)."""
        kept = self._kept.get(stage)
        if kept is None or not np.array_equal(kept[0], cells):
            kept = self._kept[stage] = (cells.copy(), build(*args))
        return kept[1]


def _nearest_cell(points: np.ndarray, state: EncodedState) -> tuple[np.ndarray, np.ndarray]:
    """Trilinear rows that put all weight on the nearest cell: ``(idx (k, 8), w (k, 8))``."""
    from scipy.spatial import cKDTree

    centers = sparse.voxel_centers(state.coords, state.res)
    _, nearest = cKDTree(centers).query(points)
    idx = np.full((len(points), 8), len(state.coords), dtype=np.int64)
    idx[:, 0] = nearest
    w = np.zeros((len(points), 8), dtype=np.float32)
    w[:, 0] = 1.0
    return idx, w


def tangent_unit(a: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Project ``a`` into the planes normal to ``normals`` and normalise.

    Parameters
    ----------
    a : (n, 3) float, raw directions
    normals : (n, 3) float, unit normals

    Returns
    -------
    u : (n, 3) float64, unit and tangent; where ``a`` is (nearly) parallel to the
        normal, the coordinate axis least aligned with the normal, projected, is used
        instead (a zero normal leaves ``a`` unprojected)
    """
    a = np.asarray(a, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    u = a - np.einsum("ij,ij->i", a, n)[:, None] * n
    length = np.linalg.norm(u, axis=1)
    bad = length < 1e-8
    if bad.any():
        nb = n[bad]
        axis = np.eye(3)[np.argmin(np.abs(nb), axis=1)]
        u[bad] = axis - np.einsum("ij,ij->i", axis, nb)[:, None] * nb
        length[bad] = np.linalg.norm(u[bad], axis=1)
    return u / length[:, None]


# ---------------------------------------------------------------------------- normals


def flip_by_sdf(
    points: np.ndarray, normals: np.ndarray, sdf, step: float
) -> tuple[np.ndarray, np.ndarray]:
    """Flip the normals along which a decoded SDF falls (the sign rule of SDF-guided normals).

    A normal is flipped where ``sdf(p + step n) < sdf(p - step n)``; where one end has no
    feature cell around it (NaN), the other end against ``sdf(p)``; where neither
    difference exists the normal stays.

    Parameters
    ----------
    points : (n, 3) float, unit-cube frame
    normals : (n, 3) float, unit normals
    sdf : callable ``(k, 3) -> (k,)`` signed distance, NaN where undefined (as
        :meth:`Predictor.sdf` of an encoded state)
    step : the finite-difference step (one last-level voxel, ``1 / res``)

    Returns
    -------
    normals : (n, 3) float64, ``-n`` where flipped, else ``n``
    flipped : (n,) bool
    """
    p = np.asarray(points, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    vals = np.asarray(sdf(np.concatenate([p + step * n, p - step * n])), dtype=np.float64)
    up, down = vals[: len(p)], vals[len(p) :]
    diff = up - down
    one = np.isnan(diff) & (np.isfinite(up) | np.isfinite(down))
    if one.any():
        mid = np.asarray(sdf(p[one]), dtype=np.float64)
        diff[one] = np.where(np.isfinite(up[one]), up[one] - mid, mid - down[one])
    flipped = diff < 0  # NaN: no difference, no flip
    return np.where(flipped[:, None], -n, n), flipped


# ---------------------------------------------------------------------------- ensemble


def ensemble_rotations(count: int) -> np.ndarray:
    """The first ``count`` of :data:`ENSEMBLE_ROTATIONS`: ``(count, 3, 3)`` float64.

    A pass of the ensemble runs on the cloud rotated by ``R`` (``points @ R.T``);
    ``count = 1`` is the identity alone, the plain pass.
    """
    if not 1 <= int(count) <= len(ENSEMBLE_ROTATIONS):
        raise ValueError(f"rotations must lie in [1, {len(ENSEMBLE_ROTATIONS)}], not {count}")
    return ENSEMBLE_ROTATIONS[: int(count)]


def cells_back(coords: np.ndarray, res: int, rotation: np.ndarray) -> np.ndarray:
    """Cells ``coords (m, 3)`` of a pass on the cloud rotated by ``rotation (3, 3)`` (one of
    :data:`ENSEMBLE_ROTATIONS`), as cells of the unrotated ``res^3`` grid: ``(m, 3) int64``.

    The rotation permutes and flips the axes about the cube's centre, so every cell centre
    lands exactly on a cell centre.
    """
    centred = np.asarray(coords, dtype=np.float64) + 0.5 - 0.5 * res  # (m, 3)
    return np.rint(centred @ rotation + 0.5 * res - 0.5).astype(np.int64)


def mean_over_passes(vals: np.ndarray, have: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per point, the mean of an ensemble's values over the passes that have one.

    Parameters
    ----------
    vals : (r, n) float, each pass's value (anything where ``have`` is False)
    have : (r, n) bool, where a pass has a value (a feature cell near the point)

    Returns
    -------
    mean : (n,) float64, accumulated in float64 (0 where no pass has a value)
    count : (n,) int, the passes that have one
    """
    count = have.sum(0)
    total = np.where(have, vals, 0.0).sum(0, dtype=np.float64)
    return total / np.maximum(count, 1), count


def vote_occupancy(cells: list[np.ndarray], logits: list[np.ndarray]) -> np.ndarray:
    """Cells the passes of an ensemble keep together.

    Parameters
    ----------
    cells : per pass, ``(k_r, 3)`` int, its spawned cells of the last level in the
        unrotated frame (:func:`cells_back`)
    logits : per pass, ``(k_r,)`` their occupancy logits

    Returns
    -------
    kept : ``(m, 3) int64`` cells, in :func:`crossgen.sparse.keys` order, whose occupancy
        probability averaged over the passes (0 in a pass that did not spawn the cell)
        exceeds 1/2
    """
    every = np.concatenate([np.asarray(c, dtype=np.int64) for c in cells])
    union, first, where = np.unique(sparse.keys(every), return_index=True, return_inverse=True)
    lg = np.concatenate([np.asarray(v, dtype=np.float64).reshape(-1) for v in logits])
    prob = np.bincount(where.reshape(-1), 0.5 * (1.0 + np.tanh(0.5 * lg)), len(union))
    return every[first[prob > 0.5 * len(cells)]]


def combine_crosses(
    u: np.ndarray, weight: np.ndarray, normals: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Average the crosses of an ensemble's passes in their power representation.

    Parameters
    ----------
    u : (r, n, 3) unit tangent directions of the passes, rotated back to the input frame
    weight : (r, n) their definiteness (how sharply each pass's head defines it)
    normals : (n, 3) unit normals

    Returns
    -------
    u : (n, 3) float64 unit tangents, the cross of ``sum_r w_r exp(4 i theta_r)`` (theta
        in any tangent frame: the result does not depend on it)
    weight : (n,) ``|sum_r w_r exp(4 i theta_r)| / r``: the passes' mean definiteness where
        they agree, less where they do not
    """
    from crossgen.quad.prepare import tangent_frames

    nrm = np.asarray(normals, dtype=np.float64)
    e1, e2 = tangent_frames(nrm)
    u = np.asarray(u, dtype=np.float64)
    w = np.asarray(weight, dtype=np.float64)
    theta = np.arctan2(np.einsum("rij,ij->ri", u, e2), np.einsum("rij,ij->ri", u, e1))
    z = (w * np.exp(4j * theta)).sum(0) / len(u)  # (n,)
    phi = np.angle(z)[:, None] / 4.0
    out = tangent_unit(np.cos(phi) * e1 + np.sin(phi) * e2, nrm)
    return out, np.abs(z)
