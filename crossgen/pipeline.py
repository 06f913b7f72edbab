"""pipeline.py: `crossgen run`, the main job from an input file to the artifacts.

One function, :func:`run`, is shared by the CLI and the service workers, so a job
gives the same files whichever way it is started. Stages (names used in reports,
progress callbacks and the service's metrics): ``load``, ``normalize``,
``points``, ``field``, ``surface``, ``quad``, ``write``, ``preview``.

Artifacts written to ``outdir`` (the file contract of DESIGN.md, input coordinates):
``cross_field.npz``, ``sdf_mesh.ply`` (when a surface is extracted),
``quad_mesh.obj``, ``report.json``, and the pictures ``preview_field.png`` and
``preview_quad.png`` (unless previews are off).

`crossgen run FOLDER -o OUTDIR` runs every mesh or point cloud in FOLDER into
``OUTDIR/<stem>/`` (:func:`run_folder`), with a progress bar, past bad files.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

STAGES = ("load", "normalize", "points", "field", "surface", "quad", "write", "preview")
ARTIFACTS = (
    "cross_field.npz",
    "sdf_mesh.ply",
    "quad_mesh.obj",
    "report.json",
    "preview_field.png",
    "preview_quad.png",
)
# file suffixes `crossgen run FOLDER` picks up
INPUT_SUFFIXES = (".obj", ".ply", ".off", ".stl", ".glb", ".xyz", ".npy", ".npz")
#: the learned field: below this noise estimate of the encoded cloud (``EncodedState.noise``;
#: ``crossgen.field_smoothing.CURVATURE_NOISE_OFF``, 0.006, where the solve's curvature
#: targets switch off) the field is solved on the cloud and carried to the output faces
#: (``crossgen.field_transfer.transfer_crosses``; docs/MODEL.md, "The product path carries
#: the cloud's field (session 11)"); from it on, on the cloud moved onto the output surface
#: (:func:`onto_faces`), whose smooth surface gives the solve its curvature targets, with the
#: faces' normals in place of estimated ones; given normals keep a thin wall's far side off
#: the near side's faces (docs/MODEL.md, "The noisy product path (session 12)")
CLOUD_FIELD_NOISE = 0.006

ProgressFn = Callable[[str, float], None]


@dataclass
class RunOptions:
    """Options of one run; the service's job options map onto these one to one."""

    field: str = "auto"  # "learned", "classical", or "auto" (see resolve_field)
    surface: str = "auto"  # "sdf", "input", or "auto" (input for meshes, sdf for point clouds)
    target_faces: int = 10_000  # quad count of quad_mesh.obj; 0 skips quad extraction
    points: int = 150_000  # surface samples for the learned model
    model_dir: str | None = None  # learned model folder; None = the shipped default
    max_elements: int = 5_000_000  # vertices + faces accepted on input
    seed: int = 0
    previews: bool = True  # write preview_field.png and preview_quad.png

    def validate(self) -> None:
        """Raise ValueError with a readable reason for an impossible option."""
        if self.field not in ("auto", "learned", "classical"):
            raise ValueError(f"field must be learned, classical or auto, not {self.field!r}")
        if self.surface not in ("auto", "sdf", "input"):
            raise ValueError(f"surface must be sdf, input or auto, not {self.surface!r}")
        if not 0 <= self.target_faces <= 1_000_000:
            raise ValueError("target faces must be between 0 and 1,000,000")
        if not 1_000 <= self.points <= 2_000_000:
            raise ValueError("points must be between 1,000 and 2,000,000")


@dataclass
class Report:
    """What report.json holds."""

    input: str
    options: dict
    seconds: dict = field(default_factory=dict)
    counts: dict = field(default_factory=dict)
    model: dict | None = None
    warnings: list = field(default_factory=list)


def resolve_field(options: RunOptions, is_mesh: bool = False) -> str:
    """The field method actually used for ``options`` ("learned" or "classical").

    ``auto`` takes the classical field for a mesh input and the learned field for a
    point cloud (which has no mesh for the classical solve). The shipped model is
    still far less accurate than the classical field on clean meshes (docs/MODEL.md),
    so it is used for meshes only when asked for with ``field="learned"``.
    """
    if options.field != "auto":
        return options.field
    if is_mesh:
        return "classical"
    from crossgen import runtime

    return "learned" if runtime.find_model_dir(options.model_dir) is not None else "classical"


def run(
    input_path: str | os.PathLike,
    outdir: str | os.PathLike,
    options: RunOptions | None = None,
    progress: ProgressFn | None = None,
) -> dict:
    """Run the whole job on ``input_path`` and write the artifacts into ``outdir``.

    Returns the report (also written as ``report.json``). Raises ``ValueError``
    with a one-line reason for bad input, before any expensive stage runs.
    """
    from crossgen import io, normalize

    options = options or RunOptions()
    options.validate()
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    report = Report(input=str(input_path), options=asdict(options))
    notify = progress or (lambda stage, fraction: None)
    clock = _StageClock(report, notify)

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with clock("load", 0.0):
            shape = io.load(input_path, max_elements=options.max_elements)
        method = resolve_field(options, shape.is_mesh)
        surface = options.surface
        if surface == "auto":
            surface = "input" if shape.is_mesh else "sdf"
        if surface == "input" and not shape.is_mesh:
            raise ValueError("surface 'input' needs a mesh input; this input is a point cloud")
        if method == "classical" and surface == "sdf":
            raise ValueError("the classical field needs a mesh surface: use --surface input")
        report.counts["input_vertices"] = int(len(shape.vertices))
        report.counts["input_faces"] = 0 if shape.faces is None else int(len(shape.faces))

        with clock("normalize", 0.1):
            norm = normalize.Normalization.fit(shape.vertices)
            verts = norm.apply(shape.vertices)

        if method == "classical":
            surf_v, surf_f, u, face_normals = _classical(verts, shape.faces, clock)
            report.model = {"name": "classical", "version": _crossgen_version()}
        else:
            surf_v, surf_f, u, face_normals, model_info = _learned(
                shape, verts, surface, options, clock
            )
            report.model = model_info

        with clock("quad", 0.7):
            # meshes: the quad mesher's own field (the smoothest classical one, whose field lines
            # bend least: squarer quads, fewer singularities), not the written curvature field
            uq = u
            if method == "classical" and options.target_faces > 0:
                from crossgen.quad import quad_field

                uq = quad_field(surf_v, surf_f, default=u)
            quad_v, quads = extract_quads(surf_v, surf_f, uq, options, report)

        with clock("write", 0.9):
            sing_v, sing_idx = write_artifacts(
                outdir, surf_v, surf_f, u, face_normals, quad_v, quads,
                invert=norm.invert, sdf_mesh=surface == "sdf",
            )  # fmt: skip
            report.counts["singularities"] = int(len(sing_v))
        if options.previews:
            with clock("preview", 0.95):
                from crossgen import preview

                title = f"{Path(input_path).name}, {report.model['name']} field"
                preview.write_previews(
                    outdir, surf_v, surf_f, u, singular_vertices=sing_v,
                    singular_index=sing_idx, QV=quad_v, Q=quads, title=title,
                    quad_seconds=report.seconds.get("quad"),
                )  # fmt: skip
        report.warnings.extend(str(w.message) for w in caught)

    report.counts["surface_vertices"] = int(len(surf_v))
    report.counts["surface_faces"] = int(len(surf_f))
    write_report(outdir, asdict(report))
    notify("done", 1.0)
    return asdict(report)


def extract_quads(
    V: np.ndarray, F: np.ndarray, u: np.ndarray, options, report: Report
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The ``quad`` stage: ``quad_mesh`` at ``options.target_faces`` (``(None, None)`` at 0).

    ``options`` is any object with ``target_faces`` and ``seed`` (RunOptions, or the
    generate job's options); the quad count goes into ``report.counts["quads"]``.
    Returns ``QV (m, 3) float64`` and ``Q (q, 4) int64``.
    """
    if options.target_faces <= 0:
        return None, None
    from crossgen import quad

    QV, Q = quad.quad_mesh(V, F, u, target_faces=options.target_faces, seed=options.seed)
    report.counts["quads"] = int(len(Q))
    return QV, Q


def write_artifacts(
    outdir: Path,
    surf_v: np.ndarray,
    surf_f: np.ndarray,
    u: np.ndarray,
    face_normals: np.ndarray,
    quad_v: np.ndarray | None = None,
    quads: np.ndarray | None = None,
    *,
    invert: Callable[[np.ndarray], np.ndarray] | None = None,
    sdf_mesh: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Write ``cross_field.npz``, ``sdf_mesh.ply`` and ``quad_mesh.obj`` (the file contract).

    ``surf_v (n, 3)``, ``surf_f (f, 3)``, per-face ``u`` and ``face_normals (f, 3)`` in the
    unit-cube frame; ``invert`` maps points back to the input's frame (identity if None).
    ``sdf_mesh.ply`` is written when ``sdf_mesh``, ``quad_mesh.obj`` when ``quads`` is given.
    Returns the field's singularities ``(vertex_ids (s,), index (s,))``.

    ``cross_field.npz`` holds the contract's keys (``points`` = face centroids,
    ``normals``, ``u``, ``v``, ``faces``, ``singularities``, ``index``) plus
    ``vertices (n, 3)`` float32: the surface's vertices, which ``faces`` index, so a
    reader can draw the surface the crosses live on (``points`` are the centroids of
    ``vertices[faces]``).
    """
    from crossgen import field as cfield
    from crossgen import io

    invert = invert or (lambda p: p)
    sing_v, sing_idx = cfield.singularities(surf_v, surf_f, u)
    centroids = surf_v[surf_f].mean(axis=1)
    v = np.cross(face_normals, u)
    io.save_npz(
        outdir / "cross_field.npz",
        points=invert(centroids).astype(np.float32),
        normals=face_normals.astype(np.float32),
        u=u.astype(np.float32),
        v=v.astype(np.float32),
        faces=surf_f.astype(np.int32),
        vertices=invert(surf_v).astype(np.float32),
        singularities=invert(surf_v[sing_v]).astype(np.float32).reshape(-1, 3),
        index=sing_idx.astype(np.int32),
    )
    if sdf_mesh:
        io.save_ply(outdir / "sdf_mesh.ply", invert(surf_v), surf_f)
    if quads is not None:
        io.save_obj(outdir / "quad_mesh.obj", invert(quad_v), quads)
    return sing_v, sing_idx


def write_report(outdir: Path, report: dict) -> None:
    """Write ``report.json`` atomically."""
    from crossgen import io

    text = json.dumps(report, indent=2).encode()
    io.atomic_write(Path(outdir) / "report.json", lambda f: f.write(text))


def _classical(verts: np.ndarray, faces: np.ndarray, clock: _StageClock):
    from crossgen import field as cfield
    from crossgen import mesh

    with clock("field", 0.2):
        u = cfield.classical_cross_field(verts, faces)
        n = mesh.face_normals(verts, faces)
    return verts, faces, u, n


def _learned(shape, verts: np.ndarray, surface: str, options: RunOptions, clock: _StageClock):
    from crossgen import mesh, normals, runtime, sample
    from crossgen.field_transfer import transfer_crosses

    predictor = runtime.load_predictor(options.model_dir)
    # a cloud without normals: they are estimated, and their signs corrected by the model's
    # own SDF (docs/MODEL.md, "SDF-guided normals (session 11)")
    estimated = not shape.is_mesh and shape.normals is None
    with clock("points", 0.15):
        if shape.is_mesh:
            pts, nrm, _ = sample.sample_surface(
                verts, shape.faces, options.points, seed=options.seed
            )
        else:
            pts = verts
            nrm = normals.estimate_normals(pts) if estimated else shape.normals
    with clock("field", 0.3):
        state = predictor.encode(pts, nrm, refine_normals=runtime.REFINE_ROUNDS if estimated else 0)
        # a clean cloud's field is solved on the cloud, as the headline AE measures it, and
        # carried to the output surface's faces; a noisy one's on the cloud moved onto that
        # surface (CLOUD_FIELD_NOISE)
        on_cloud = state.noise < CLOUD_FIELD_NOISE
        if state.normals is not None:
            nrm = state.normals
        if on_cloud:  # the encoded cloud itself: its noise estimate is the state's
            u_pts = predictor.cross_field(state, pts, nrm, noise=state.noise)
    with clock("surface", 0.5):
        if surface == "input":
            surf_v, surf_f = verts, shape.faces
        else:
            surf_v, surf_f = predictor.extract_surface(state)
        n = mesh.face_normals(surf_v, surf_f)
        centroids = surf_v[surf_f].mean(axis=1)
        if not on_cloud:
            # given normals tell which side of a thin wall a point is on, estimated ones not
            pts, face = onto_faces(pts, centroids, n, None if estimated else nrm)
            if estimated:  # the faces' normals are better than ones estimated from noise
                nrm = _signed_like(n[face], nrm)
            u_pts = predictor.cross_field(state, pts, nrm)
        u = transfer_crosses(pts, nrm, u_pts, centroids, n)
    return surf_v, surf_f, u, n, predictor.info


def onto_faces(
    points: np.ndarray,
    centroids: np.ndarray,
    face_normals: np.ndarray,
    normals: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Points moved along their nearest face's normal onto that face's plane.

    The nearest face is the one with the nearest centroid. A noisy cloud's points land on the
    smooth surface extracted from it, so a solve there sees its curvature (the noise estimate
    of the moved points is that of the surface), while each point keeps its place along it.
    With ``normals``, a point whose nearest face's normal points against its own (a noisy
    thin wall's far side, nearer the near side's faces) stays where it is.

    Parameters
    ----------
    points : (n, 3) float, unit-cube frame
    centroids : (m, 3) float, m >= 1, the faces' centroids
    face_normals : (m, 3) float, the faces' unit normals, oriented alike (a zero row, a
        degenerate face, leaves its points where they are)
    normals : (n, 3) float or None, the points' normals, oriented as the faces'

    Returns
    -------
    moved : (n, 3) float64, clipped to the unit cube [-0.5, 0.5]^3
    face : (n,) int64, each moved point's nearest face; -1 where a point stays for its normal
    """
    from scipy.spatial import cKDTree

    p = np.asarray(points, dtype=np.float64)
    c = np.asarray(centroids, dtype=np.float64)
    fn = np.asarray(face_normals, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or c.ndim != 2 or c.shape[1] != 3 or fn.shape != c.shape:
        raise ValueError("points (n, 3), centroids and face normals (m, 3) of one length expected")
    if normals is not None and np.shape(normals) != p.shape:
        raise ValueError("normals must be (n, 3), one per point")
    if len(c) == 0:
        raise ValueError("no faces to move the points onto")
    _, face = cKDTree(c).query(p, workers=1)
    face = np.asarray(face, dtype=np.int64)
    nf = fn[face]
    if normals is not None:
        stay = np.einsum("ij,ij->i", nf, np.asarray(normals, dtype=np.float64)) < 0.0
        nf[stay] = 0.0
        face[stay] = -1
    moved = p - np.einsum("ij,ij->i", p - c[np.maximum(face, 0)], nf)[:, None] * nf
    return np.clip(moved, -0.5, 0.5), face


def _signed_like(normals: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """``normals (n, 3)`` flipped where they point away from ``reference (n, 3)``; zero rows
    take the reference's."""
    out = normals * np.where(np.einsum("ij,ij->i", normals, reference) < 0.0, -1.0, 1.0)[:, None]
    zero = ~np.any(out, axis=1)
    out[zero] = reference[zero]
    return out


def _crossgen_version() -> str:
    from crossgen import __version__

    return __version__


class _StageClock:
    """Context manager factory timing each stage into ``report.seconds``."""

    def __init__(self, report: Report, notify: ProgressFn) -> None:
        self.report, self.notify = report, notify

    def __call__(self, stage: str, fraction: float) -> _StageClock:
        self.stage, self.fraction = stage, fraction
        return self

    def __enter__(self) -> _StageClock:
        self.notify(self.stage, self.fraction)
        self.t0 = time.perf_counter()
        return self

    def __exit__(self, *exc) -> None:
        dt = time.perf_counter() - self.t0
        self.report.seconds[self.stage] = self.report.seconds.get(self.stage, 0.0) + round(dt, 4)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of `crossgen run`."""
    p.add_argument(
        "input",
        help="mesh (OBJ PLY OFF STL GLB) or point cloud (PLY XYZ NPY NPZ), or a folder of them",
    )
    p.add_argument("-o", "--outdir", required=True, help="folder for the artifacts")
    p.add_argument("--no-previews", dest="previews", action="store_false", help="skip the PNGs")
    p.add_argument("--field", default="auto", choices=["auto", "learned", "classical"])
    p.add_argument("--surface", default="auto", choices=["auto", "sdf", "input"])
    p.add_argument("--target-faces", type=int, default=10_000, help="quad count; 0 skips quads")
    p.add_argument("--points", type=int, default=150_000, help="surface samples (learned field)")
    p.add_argument("--model", dest="model_dir", default=None, help="model folder (models/NAME)")
    p.add_argument("--max-elements", type=int, default=5_000_000)
    p.add_argument("--seed", type=int, default=0)


def main(args: argparse.Namespace) -> int:
    """`crossgen run`: write the artifacts and print where they are."""
    options = RunOptions(
        field=args.field,
        surface=args.surface,
        target_faces=args.target_faces,
        points=args.points,
        model_dir=args.model_dir,
        max_elements=args.max_elements,
        seed=args.seed,
        previews=args.previews,
    )
    if Path(args.input).is_dir():
        summary = run_folder(args.input, args.outdir, options)
        for name, message in summary["failed"].items():
            sys.stderr.write(f"crossgen run: {name}: {message}\n")
        done, failed = len(summary["succeeded"]), len(summary["failed"])
        sys.stdout.write(f"wrote {args.outdir}: {done} of {done + failed} inputs succeeded\n")
        return 0 if not summary["failed"] else 1
    report = run(args.input, args.outdir, options)
    secs = sum(report["seconds"].values())
    print(f"wrote {args.outdir} ({report['model']['name']} field, {secs:.2f} s)")  # noqa: T201
    return 0


def run_folder(
    folder: str | os.PathLike,
    outdir: str | os.PathLike,
    options: RunOptions | None = None,
    progress_bar: bool = True,
) -> dict:
    """Run :func:`run` on every input file of ``folder``, each into ``outdir/<stem>/``.

    A file that fails is recorded and skipped; the others still run. Files are
    taken in name order, non-recursively, by suffix (``INPUT_SUFFIXES``); two inputs
    with one stem get ``<stem>_<suffix>`` folders.

    Returns
    -------
    summary : dict
        ``succeeded``: {file name: output folder}, ``failed``: {file name: one-line reason}.
    """
    from tqdm import tqdm

    options = options or RunOptions()
    options.validate()
    files = sorted(
        p for p in Path(folder).iterdir() if p.is_file() and p.suffix.lower() in INPUT_SUFFIXES
    )
    if not files:
        raise ValueError(f"no mesh or point cloud files ({' '.join(INPUT_SUFFIXES)}) in {folder}")
    stems = [p.stem for p in files]
    summary: dict = {"succeeded": {}, "failed": {}}
    bar = tqdm(files, desc="crossgen run", unit="file", disable=not progress_bar)
    for path in bar:
        bar.set_postfix_str(path.name)
        name = path.stem if stems.count(path.stem) == 1 else f"{path.stem}_{path.suffix[1:]}"
        target = Path(outdir) / name
        try:
            run(path, target, options)
        except Exception as exc:  # a bad file must not stop the batch
            summary["failed"][path.name] = " ".join((str(exc) or type(exc).__name__).split())
            if target.is_dir() and not any(target.iterdir()):
                target.rmdir()  # no empty folder for an input that failed before any output
        else:
            summary["succeeded"][path.name] = str(target)
    return summary
