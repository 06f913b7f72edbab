"""evaluate.py: `crossgen eval`, angular error of cross fields on analytic shapes and meshes.

For every shape and every field method one row: AE over all faces and over
anisotropic faces (:func:`crossgen.metrics.ae_summary`), the field's singularities
and the seconds the method took.

* Analytic shapes (:mod:`crossgen.analytic`): the reference is exact, the
  principal directions of the implicit function at the (clean) face centroids.
* Shared meshes: the reference is :func:`crossgen.curvature.face_curvature`
  (``rings=2``) on the clean mesh; this is the estimator the classical field
  aligns to, so at zero noise its row flatters the classical field.

Every shape is first normalised to the unit cube (longest side 0.9). ``--noise s``
adds Gaussian noise of standard deviation ``s`` times the bounding-box diagonal
to every vertex coordinate; the methods see only the noisy mesh, the reference
stays clean (faces correspond one to one).

Methods: ``classical`` (:func:`crossgen.field.classical_cross_field`), ``igl``
(libigl ``principal_curvature`` on the vertices, combined per face as a cross;
needs the bench extra), ``learned`` (:mod:`crossgen.runtime`, needs a model).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from crossgen import analytic, curvature, field, mesh, metrics

METHODS = ("classical", "igl", "learned")
SHARED_MESHES = Path(__file__).resolve().parents[2] / "shared" / "meshes"
DEFAULT_MESHES = (
    "cad/libigl-tutorial-data__fandisk.off",
    "organic/pmp-data__bunny_uniform.off",
    "organic/libigl-tests-data__fertility.off",
)


def face_cross_from_vertices(V: np.ndarray, F: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Per-face cross from per-vertex directions (4-RoSy average of the three corners).

    Parameters
    ----------
    V : (n, 3) float
    F : (f, 3) int
    d : (n, 3) float
        A direction per vertex (e.g. a principal direction).

    Returns
    -------
    u : (f, 3) float64
        Unit, in the face plane: the angle of ``mean_k exp(4 i theta_k)`` / 4, with
        ``theta_k`` the angle of corner ``k``'s direction in the face frame.
    """
    e1, e2, _ = field.face_frames(V, F)
    z = np.zeros(len(F), dtype=np.complex128)
    for k in range(3):
        dk = d[F[:, k]]
        z += np.exp(4j * np.arctan2((dk * e2).sum(1), (dk * e1).sum(1)))
    alpha = np.angle(z) / 4.0
    return np.cos(alpha)[:, None] * e1 + np.sin(alpha)[:, None] * e2


def _unit_cube(V: np.ndarray) -> np.ndarray:
    from crossgen.normalize import Normalization

    return Normalization.fit(V).apply(V)


def add_noise(V: np.ndarray, noise: float, seed: int) -> np.ndarray:
    """``V`` plus Gaussian noise of std ``noise`` times the bounding-box diagonal, ``(n, 3)``."""
    if noise < 0 or not np.isfinite(noise):
        raise ValueError(f"noise must be a finite number >= 0, got {noise}")
    if noise == 0:
        return V
    diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    return V + np.random.default_rng(seed).normal(0.0, noise * diag, V.shape)


def run_method(
    method: str,
    V: np.ndarray,
    F: np.ndarray,
    model_dir: str | None = None,
    field_options: dict | None = None,
):
    """Field ``u (f, 3)`` of ``method`` on the mesh ``V, F`` (unit-cube frame).

    ``field_options`` are keyword arguments of the classical field.
    """
    if method == "classical":
        return field.classical_cross_field(V, F, **(field_options or {}))
    if method == "igl":
        _, _, d1, _ = curvature.igl_vertex_curvature(V, F)
        return face_cross_from_vertices(V, F, d1)
    if method == "learned":
        from crossgen import runtime, sample

        predictor = runtime.load_predictor(model_dir)
        points, normals, _ = sample.sample_surface(V, F, 150_000, seed=0)
        state = predictor.encode(points, normals)
        return predictor.cross_field(state, V[F].mean(axis=1), mesh.face_normals(V, F))
    raise ValueError(f"unknown field method {method!r}; choose from {', '.join(METHODS)}")


def evaluate_mesh(
    name: str,
    V: np.ndarray,
    F: np.ndarray,
    reference: tuple[np.ndarray, ...],
    methods: list[str],
    *,
    noise: float = 0.0,
    seed: int = 0,
    euler: int | None = None,
    model_dir: str | None = None,
    field_options: dict | None = None,
) -> list[dict]:
    """Rows for one shape: AE of each method against ``reference = (k1, k2, d1, d2)`` per face."""
    k1, k2, d1, d2 = reference
    Vn = add_noise(V, noise, seed)
    rows = []
    for method in methods:
        t0 = time.perf_counter()
        u = run_method(method, Vn, F, model_dir, field_options)
        seconds = time.perf_counter() - t0
        _, index = field.singularities(Vn, F, u)
        sing = metrics.singularity_summary(index, euler)
        ae = metrics.ae_summary(u, d1, d2, k1, k2)
        rows.append(
            {
                "shape": name,
                "faces": int(len(F)),
                "noise": noise,
                "field": method,
                "ae_all": round(ae["ae_all"], 4),
                "ae_aniso": round(ae["ae_aniso"], 4),
                "aniso_share": round(ae["n_aniso"] / max(ae["n"], 1), 3),
                "singularities": sing["count"],
                "index_sum": sing["sum_quarters"],
                "seconds": round(seconds, 3),
            }
        )
    return rows


def evaluate(
    shapes: list[str],
    meshes: list[Path],
    methods: list[str],
    *,
    faces: int = 60_000,
    noise: float = 0.0,
    seed: int = 0,
    model_dir: str | None = None,
    field_options: dict | None = None,
) -> list[dict]:
    """All rows: analytic ``shapes`` meshed at ``faces``, then the mesh files ``meshes``."""
    rows: list[dict] = []
    for name in shapes:
        s = analytic.make_shape(name, faces=faces, seed=seed)
        V = _unit_cube(s.V)  # similarity: directions are unchanged
        ref = s.principal(s.V[s.F].mean(axis=1))
        rows += evaluate_mesh(
            name,
            V,
            s.F,
            ref,
            methods,
            noise=noise,
            seed=seed,
            euler=s.euler,
            model_dir=model_dir,
            field_options=field_options,
        )
    for path in meshes:
        from crossgen import io

        shape = io.load(path)
        if not shape.is_mesh:
            raise ValueError(f"{path} is a point cloud; eval needs meshes")
        V = _unit_cube(shape.vertices)
        ref = curvature.face_curvature(V, shape.faces, rings=2)
        rows += evaluate_mesh(
            Path(path).stem,
            V,
            shape.faces,
            ref,
            methods,
            noise=noise,
            seed=seed,
            euler=mesh.euler_characteristic(shape.faces),
            model_dir=model_dir,
            field_options=field_options,
        )
    return rows


def _resolve_mesh(name: str) -> Path:
    p = Path(name)
    if p.exists():
        return p
    if (SHARED_MESHES / name).exists():
        return SHARED_MESHES / name
    raise FileNotFoundError(f"mesh not found: {name} (also looked in {SHARED_MESHES})")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of `crossgen eval`."""
    p.add_argument(
        "--shapes",
        default=",".join(analytic.SHAPES),
        help=f"comma-separated analytic shapes ({', '.join(analytic.SHAPES)}); '' for none",
    )
    p.add_argument(
        "--meshes",
        nargs="*",
        default=None,
        help="mesh files (or paths under ../shared/meshes); default: a fixed list of three",
    )
    p.add_argument("--field", default="classical,igl", help=f"comma list of {', '.join(METHODS)}")
    p.add_argument("--faces", type=int, default=60_000, help="faces of each analytic mesh")
    p.add_argument(
        "--noise",
        type=float,
        default=0.0,
        help="Gaussian vertex noise, std as a fraction of the bounding-box diagonal",
    )
    p.add_argument("--seed", type=int, default=0, help="rotation and noise seed")
    p.add_argument(
        "--curvature-weight",
        type=float,
        default=None,
        help="curvature_weight of the classical field (default: the library default)",
    )
    p.add_argument("--model", dest="model_dir", default=None, help="model folder (learned)")
    p.add_argument("--json", default=None, help="write the rows to this JSON file")


def main(args: argparse.Namespace) -> int:
    """`crossgen eval`: print the AE table (and write JSON with --json)."""
    from crossgen.bench import format_table

    methods = [m for m in args.field.split(",") if m]
    unknown = [m for m in methods if m not in METHODS]
    if unknown or not methods:
        raise ValueError(f"unknown field method {unknown[:1]}; choose from {', '.join(METHODS)}")
    shapes = [s for s in args.shapes.split(",") if s]
    for s in shapes:
        analytic.implicit(s)  # validates the name
    names = DEFAULT_MESHES if args.meshes is None else args.meshes
    meshes = [_resolve_mesh(m) for m in names]
    options = {}
    if args.curvature_weight is not None:
        options["curvature_weight"] = args.curvature_weight
    rows = evaluate(
        shapes,
        meshes,
        methods,
        faces=args.faces,
        noise=args.noise,
        seed=args.seed,
        model_dir=args.model_dir,
        field_options=options,
    )
    sys.stdout.write(format_table(rows))
    if args.json:
        out = {"command": "crossgen eval " + " ".join(sys.argv[2:]), "rows": rows}
        Path(args.json).write_text(json.dumps(out, indent=2))
    return 0
