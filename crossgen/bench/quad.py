"""bench/quad.py: `crossgen bench quad [--peers]`, our quad extraction against the peers.

Inputs: the analytic shapes of :mod:`crossgen.analytic` at 60k triangles, and ten shared meshes
of each category (organic, cad, 3dprint; chosen single-piece and welded, listed in
:data:`SHARED`). Every method gets the same input (normalised to the unit cube) and the same quad
count; each row is one timed run, with every figure of :func:`crossgen.metrics.quad_quality`.
Our method takes the quad mesher's field (:func:`crossgen.quad.quad_field`: the smoothest
classical field, ``QUAD_FIELD_OPTIONS``), and the ``field_sing`` column counts that field's own
singularities; its time is not part of the quad time (the field is computed once per input and
cached under the system temp folder).
"""

from __future__ import annotations

import argparse
import hashlib
import logging
import os
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

SHARED = {
    "organic": [
        "organic/common-3d-test-models__cow.obj",
        "organic/libigl-tests-data__arm.obj",
        "organic/libigl-tests-data__bunny_small.off",
        "organic/libigl-tests-data__fertility.off",
        "organic/libigl-tutorial-data__decimated-max.obj",
        "organic/libigl-tutorial-data__elephant.obj",
        "organic/meshes__goathead.obj",
        "organic/meshes__penguin.obj",
        "organic/pmp-data__bunny_adaptive.off",
        "organic/libigl-tests-data__camelhead.off",
    ],
    "cad": [
        "cad/ForgeScan__abc4.stl",
        "cad/ForgeScan__abc6.stl",
        "cad/ForgeScan__abc8.stl",
        "cad/ForgeScan__abc9.stl",
        "cad/common-3d-test-models__fandisk.obj",
        "cad/libigl-tutorial-data__screwdriver.off",
        "cad/pmp-data__fandisk_quads.off",
        "cad/meshes__torus.obj",
        "cad/meshes__hammer.obj",
        "cad/meshes__sword-quad-dominant.obj",
    ],
    "3dprint": [
        "3dprint/final_thesis__partitioning__bracket.stl",
        "3dprint/final_thesis__partitioning__gear_spur1.stl",
        "3dprint/final_thesis__partitioning__gear_spur2.stl",
        "3dprint/final_thesis__partitioning__gnome.stl",
        "3dprint/final_thesis__partitioning__nut.stl",
        "3dprint/final_thesis__partitioning__vase.stl",
        "3dprint/final_thesis__partitioning__yorkie.stl",
        "3dprint/final_thesis__partitioning__dog.stl",
        "3dprint/final_thesis__partitioning__logo.stl",
        "3dprint/final_thesis__partitioning__pikachu.stl",
    ],
}
MESHES = Path(__file__).resolve().parents[2].parent / "shared" / "meshes"


def _input_cache(V: np.ndarray, F: np.ndarray, options: dict | None = None) -> Path:
    """Cache file of the field of ``V, F``, keyed by the mesh, the field's source code and the
    ``classical_cross_field`` keyword ``options`` (none: the default field, the old key)."""
    from crossgen import field

    h = hashlib.sha1(np.ascontiguousarray(V).tobytes() + np.ascontiguousarray(F).tobytes())
    h.update(Path(field.__file__).read_bytes())
    if options:
        h.update(repr(sorted(options.items())).encode())
    folder = Path(tempfile.gettempdir()) / "crossgen-bench-fields"
    folder.mkdir(exist_ok=True)
    return folder / f"{h.hexdigest()[:20]}.npy"


def _cached(V: np.ndarray, F: np.ndarray, key: dict, compute) -> np.ndarray:
    """``compute() -> u (f, 3)`` for ``V, F``, cached on disk under :func:`_input_cache`'s
    file for ``key``."""
    path = _input_cache(V, F, key)
    if path.exists():
        return np.load(path)
    u = compute()
    np.save(path, u)
    return u


def _field(V: np.ndarray, F: np.ndarray, **options) -> np.ndarray:
    """``u (f, 3)``: ``classical_cross_field(V, F, **options)``, cached on disk."""
    from crossgen import field

    return _cached(V, F, options, lambda: field.classical_cross_field(V, F, **options))


def _quad_field(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """``u (f, 3)``: :func:`crossgen.quad.quad_field` of ``V, F``, cached on disk like
    :func:`_field` (keyed also by ``QUAD_FIELD_OPTIONS``)."""
    from crossgen.quad import QUAD_FIELD_OPTIONS, quad_field

    key = {"quad_field": repr(QUAD_FIELD_OPTIONS)}
    return _cached(V, F, key, lambda: quad_field(V, F))


@contextmanager
def _quiet_stdout():
    """Silence C-level stdout (Instant Meshes logs every step)."""
    fd = os.dup(1)
    with open(os.devnull, "w") as null:
        os.dup2(null.fileno(), 1)
        try:
            yield
        finally:
            os.dup2(fd, 1)
            os.close(fd)


def triangles_to_quads(F: np.ndarray) -> np.ndarray:
    """Quads from consecutive triangle pairs, as Instant Meshes writes ``(a, b, c), (d, a, c)``.

    Each pair shares one edge (the quad's diagonal); the quad follows the first triangle's
    orientation. Raises ``ValueError`` when a pair does not share an edge.
    """
    if len(F) % 2:
        raise ValueError("odd number of triangles: not a triangulated quad mesh")
    t1, t2 = F[0::2], F[1::2]
    Q = np.zeros((len(t1), 4), dtype=np.int64)
    for k in range(len(t1)):
        a, b = list(t1[k]), list(t2[k])
        extra = [x for x in b if x not in a]
        if len(extra) != 1:
            raise ValueError("triangle pair does not share an edge")
        x = next(i for i in range(3) if a[i] not in b)  # t1 = (.., s0, s1, x) cyclically
        s0, s1 = a[(x + 1) % 3], a[(x + 2) % 3]
        Q[k] = [a[x], s0, extra[0], s1]
    return Q


def _instant_meshes(V, F, target):
    import pyinstantmeshes

    with _quiet_stdout():
        QV, T = pyinstantmeshes.remesh(
            V.astype(np.float32),
            F.astype(np.int32),
            target_face_count=max(target // 4, 1),  # pure-quad output splits every quad in 4
            pure_quad=True,
            deterministic=True,
        )
    return np.asarray(QV, np.float64), triangles_to_quads(np.asarray(T, np.int64))


def _quadriflow(V, F, target):
    from pyQuadriFlow.pyQuadriFlow import pyquadriflow

    with _quiet_stdout():
        out = pyquadriflow(target, 0, V.tolist(), F.tolist(), False, False, False, False, False)
    return np.asarray(out["vertices"], np.float64), np.asarray(out["faces"], np.int64)


def _ours(V, F, target, u):
    from crossgen.quad import quad_mesh

    return quad_mesh(V, F, u, target_faces=target, seed=0)


def _inputs(quick: bool, which: str = "all"):
    """``(name, category, V, F)`` of the bench inputs; ``which``: all, analytic or shared."""
    from crossgen import analytic, io
    from crossgen.normalize import Normalization

    if which not in ("all", "analytic", "shared"):
        raise ValueError(f"inputs must be all, analytic or shared, got {which!r}")
    faces = 20_000 if quick else 60_000
    shapes = analytic.SHAPES[:2] if quick else analytic.SHAPES
    for name in shapes if which != "shared" else []:
        shape = analytic.make_shape(name, faces=faces, seed=0)
        V = Normalization.fit(shape.V).apply(shape.V)
        yield name, "analytic", V, shape.F
    for category, names in SHARED.items() if which != "analytic" else []:
        for name in names[:2] if quick else names:
            s = io.load(MESHES / name)
            V = Normalization.fit(s.vertices).apply(s.vertices)
            yield Path(name).stem, category, V, s.faces


def _row(shape, category, method, seconds, QV, Q, V, F, closed, field_sing=""):
    from crossgen import metrics

    q = metrics.quad_quality(QV, Q, V, F)
    return {
        "input": shape,
        "category": category,
        "method": method,
        "seconds": round(seconds, 3),
        "quads": q["faces"],
        "singular": q["singular_vertices"],
        "field_sing": field_sing,
        "angle_dist_deg": q["angle_distortion_deg"],
        "jacobian_ratio": q["jacobian_ratio"],
        "scaled_jac": q["scaled_jacobian"],
        "area_dist": q["area_distortion"],
        "chamfer": q["chamfer"],
        "quad_share": q["quad_share"],
        "non_manifold": q["non_manifold_edges"],
        "open_edges": q["open_edges"],
        "input_closed": closed,
        "orient": q["orientation_consistency"],
    }


def run(args: argparse.Namespace) -> list[dict]:
    """One row per (input, method): time and every quad quality figure."""
    from crossgen import field, mesh
    from crossgen.quad import quad_mesh

    target = 2_000 if getattr(args, "quick", False) else 10_000
    methods = [("crossgen", _ours)]
    if getattr(args, "peers", False):
        methods += [("instant-meshes", _instant_meshes), ("quadriflow", _quadriflow)]
    # warm the numba caches so that no row pays for loading compiled code
    from crossgen.analytic import make_shape

    warm = make_shape("torus", faces=2_000, seed=0)
    quad_mesh(warm.V, warm.F, field.classical_cross_field(warm.V, warm.F), target_faces=200)
    field_of = _field if getattr(args, "field", "quad") == "classical" else _quad_field
    rows = []
    which = getattr(args, "inputs", "all")
    for shape, category, V, F in _inputs(getattr(args, "quick", False), which):
        closed = bool(len(mesh.boundary_edges(F)) == 0)
        u = field_of(V, F)
        sing = len(field.singularities(V, F, u)[0])
        for method, fn in methods:
            t0 = time.perf_counter()
            try:
                QV, Q = fn(V, F, target, u) if method == "crossgen" else fn(V, F, target)
            except Exception as exc:  # a peer failing on an input is a result, not a crash
                log.warning("%s failed on %s: %s", method, shape, exc)
                rows.append({"input": shape, "category": category, "method": method,
                             "seconds": "failed"})  # fmt: skip
                continue
            seconds = time.perf_counter() - t0
            extra = sing if method == "crossgen" else ""
            rows.append(_row(shape, category, method, seconds, QV, Q, V, F, closed, extra))
    return rows
