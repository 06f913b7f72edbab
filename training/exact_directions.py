"""exact_directions.py: exact principal curvatures and directions of the procedural shapes.

The procedural training shapes (:mod:`training.shapes`) are zero sets of implicit functions,
so their principal directions are known without any mesh: a point is moved onto ``f = 0`` by
Newton steps, and the shape operator ``S = P H P / |grad f|`` (``P = I - n n^T``,
``n = grad f / |grad f|``) of central differences of ``f`` gives the principal curvatures
(positive for convex, as :mod:`crossgen.curvature` and :mod:`crossgen.analytic`) and
directions. This is the paper's reference for the cross-field AE ("relative to the principal
curvature directions" on smooth shapes), where the teacher (:mod:`crossgen.field` on the
72^3 marching-cubes mesh) is one discretisation of it (docs/MODEL.md, "The teacher's
tessellation (session 11)").

The shapes' functions are not smooth everywhere (the CSG's sharp edges, the blends' C1
seams): a point is ``valid`` only where the Newton steps converged and the shape operator
from steps :data:`FD_STEP` and ``FD_STEP / 2`` agree (:data:`SMOOTH_TOLERANCE`), that is,
where the stencil does not straddle a crease. The shared meshes have no implicit function:
:func:`has_implicit` is False for them and :func:`exact_shape` refuses them.

>>> shape = exact_shape("torus/9")          # doctest: +SKIP
>>> p = shape.principal(shape.V[:100])      # cached (normalised) frame in and out
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from training.shapes import FAMILIES, Implicit, ShapeFrame, make_shape_frame

#: central-difference step of the gradient and Hessian, in the implicit's own frame
#: (``[-0.5, 0.5]^3``, about 1 / 14 of the cache's marching-cubes cell)
FD_STEP = 1e-3
#: step of the Newton projection's gradient
NEWTON_FD_STEP = 1e-5
NEWTON_STEPS = 4
#: a projection has converged where ``|f| <`` this (implicit's frame; ``f`` is distance-like)
CONVERGED = 1e-7
#: the shape operators at ``FD_STEP`` and ``FD_STEP / 2`` agree where their difference's norm
#: is below this times ``max(|S|, 1)`` (implicit's frame): a smooth ``f`` differs by
#: ``O(FD_STEP^2)``, a crease inside the stencil by a factor of about 2
SMOOTH_TOLERANCE = 1e-2
#: ``|k1| + |k2|`` below this (implicit's frame) is a plane: the second differences of a
#: linear ``f`` are round-off, 1e-14 to 1e-8 on the CSG's faces, where the smallest real
#: curvature of the validation shapes is above 1e-4; both curvatures are set to 0 there, so
#: the point is not anisotropic (0 / 0)
FLAT_ROUNDOFF = 1e-6


@dataclass(frozen=True)
class Principal:
    """Exact principal curvatures and directions at points projected onto a surface.

    Attributes
    ----------
    k1, k2 : (n,) float64, ``k1 >= k2``, positive for convex; both 0 on planes
        (:data:`FLAT_ROUNDOFF`)
    d1, d2 : (n, 3) float64, unit principal directions, ``d2 = normal x d1``
    normal : (n, 3) float64, unit outward normal (``grad f`` direction)
    points : (n, 3) float64, the points moved onto ``f = 0``
    valid : (n,) bool, the projection converged and ``f`` is smooth around the point
    """

    k1: np.ndarray
    k2: np.ndarray
    d1: np.ndarray
    d2: np.ndarray
    normal: np.ndarray
    points: np.ndarray
    valid: np.ndarray


def _gradient(f: Implicit, x: np.ndarray, h: float) -> np.ndarray:
    """Central-difference gradient of ``f`` at ``x (n, 3)``: ``(n, 3)``."""
    return np.stack([(f(x + h * e) - f(x - h * e)) / (2 * h) for e in np.eye(3)], axis=1)


def _derivatives(f: Implicit, x: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Central-difference gradient ``(n, 3)`` and Hessian ``(n, 3, 3)`` of ``f`` at ``x``."""
    E = np.eye(3)
    f0 = f(x)
    plus = [f(x + h * e) for e in E]
    minus = [f(x - h * e) for e in E]
    g = np.stack([(p - m) / (2 * h) for p, m in zip(plus, minus, strict=True)], axis=1)
    H = np.zeros((len(x), 3, 3))
    for a in range(3):
        H[:, a, a] = (plus[a] - 2 * f0 + minus[a]) / h**2
        for b in range(a + 1, 3):
            s, t = E[a] + E[b], E[a] - E[b]
            mixed = f(x + h * s) - f(x + h * t) - f(x - h * t) + f(x - h * s)
            H[:, a, b] = H[:, b, a] = mixed / (4 * h * h)
    return g, H


def _shape_operator(g: np.ndarray, H: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals ``(n, 3)`` and shape operators ``P H P / |g|`` ``(n, 3, 3)``."""
    length = np.maximum(np.linalg.norm(g, axis=1), 1e-300)
    n = g / length[:, None]
    P = np.eye(3)[None] - n[:, :, None] * n[:, None, :]
    return n, P @ H @ P / length[:, None, None]


def implicit_principal(f: Implicit, points: np.ndarray, step: float = FD_STEP) -> Principal:
    """Exact principal curvatures and directions of the surface ``f = 0`` near ``points``.

    Parameters
    ----------
    f : implicit function ``(n, 3) -> (n,)``, negative inside, about a distance near ``0``
    points : (n, 3) float, points on or near the surface, in ``f``'s frame
    step : central-difference step of the gradient and Hessian

    Returns
    -------
    :class:`Principal` in ``f``'s frame
    """
    x = np.array(points, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"points must be (n, 3), got shape {x.shape}")
    for _ in range(NEWTON_STEPS):
        g = _gradient(f, x, NEWTON_FD_STEP)
        x -= (f(x) / np.maximum((g * g).sum(axis=1), 1e-20))[:, None] * g
    g, H = _derivatives(f, x, step)
    n, S = _shape_operator(g, H)
    _, S_half = _shape_operator(*_derivatives(f, x, step / 2))
    size = np.maximum(np.linalg.norm(S, axis=(1, 2)), 1.0)
    smooth = np.linalg.norm(S - S_half, axis=(1, 2)) < SMOOTH_TOLERANCE * size
    valid = (np.abs(f(x)) < CONVERGED) & (np.linalg.norm(g, axis=1) > 1e-6) & smooth
    k1, k2, d1 = _tangent_eigen(S, n, size)
    return Principal(k1, k2, d1, np.cross(n, d1), n, x, valid)


def _tangent_eigen(
    S: np.ndarray, n: np.ndarray, size: np.ndarray, flat: float = FLAT_ROUNDOFF
) -> tuple[np.ndarray, ...]:
    """Principal curvatures ``k1 >= k2 (m,)`` and unit direction ``d1 (m, 3)`` of tangent
    shape operators ``S (m, 3, 3)`` (``P S P = S`` for ``P = I - n n^T``, ``n (m, 3)`` unit),
    ``size (m,)`` at least ``|S|``; both curvatures 0 where ``|k1| + |k2| < flat``."""
    # the normal is an eigenvector of S with eigenvalue 0; shift it below every tangent one
    # so that eigh's ascending order puts it first and the tangent pair (k2, k1) after it
    shift = 2.0 * size + 1.0
    w, vec = np.linalg.eigh(S - shift[:, None, None] * n[:, :, None] * n[:, None, :])
    plane = np.abs(w[:, 1]) + np.abs(w[:, 2]) < flat
    k2, k1 = np.where(plane, 0.0, w[:, 1]), np.where(plane, 0.0, w[:, 2])
    d1 = vec[:, :, 2]
    d1 = d1 - (d1 * n).sum(axis=1, keepdims=True) * n
    d1 /= np.maximum(np.linalg.norm(d1, axis=1, keepdims=True), 1e-300)
    return k1, k2, d1


def has_implicit(shape_id: str) -> bool:
    """Whether ``shape_id`` is a procedural shape (``"family/seed"``) with an implicit
    function; the shared meshes (``"mesh/..."``) have none."""
    family, _, seed = shape_id.partition("/")
    return family in FAMILIES and seed.isdigit()


@dataclass(frozen=True)
class ExactShape:
    """A procedural shape in the cache's frame, with its implicit function.

    Attributes
    ----------
    shape_id : ``"family/seed"``
    V : (v, 3) float64, F : (f, 3) int64, the cached mesh (:func:`training.data.load_shape`
        before its weld, which merges coincident vertices only)
    frame : :class:`training.shapes.ShapeFrame` of :func:`training.shapes.make_shape`
    center, scale : :class:`crossgen.normalize.Normalization` of ``make_shape``'s mesh to the
        cache's frame, ``X_cache = (X_mesh - center) * scale``
    """

    shape_id: str
    V: np.ndarray
    F: np.ndarray
    frame: ShapeFrame
    center: np.ndarray
    scale: float

    def to_implicit(self, X: np.ndarray) -> np.ndarray:
        """Cache frame -> the implicit's frame, ``X (n, 3)`` -> ``(n, 3) float64``."""
        return self.frame.to_implicit(np.asarray(X, dtype=np.float64) / self.scale + self.center)

    def to_cache(self, X: np.ndarray) -> np.ndarray:
        """The implicit's frame -> the cache's (inverse of :meth:`to_implicit`), ``(n, 3)``."""
        return (self.frame.to_mesh(X) - self.center) * self.scale

    reference = "implicit"  # how the ``exact`` entry of training.evaluate marks its rows

    def mesh_distance(self, points: np.ndarray) -> np.ndarray:
        """Distance of ``points (n, 3)`` (cache frame) to the mesh ``V, F``: ``(n,) float64``;
        about 0 for the cache's own samples of this shape."""
        return _mesh_distance(self.V, self.F, points)

    def distance_and_principal(self, points: np.ndarray) -> tuple[np.ndarray, Principal]:
        """:meth:`mesh_distance` ``(n,)`` and :meth:`principal` of ``points (n, 3)``."""
        return self.mesh_distance(points), self.principal(points)

    def principal(self, points: np.ndarray, step: float = FD_STEP) -> Principal:
        """:func:`implicit_principal` at ``points (n, 3)`` of the cache's frame, returned in
        the cache's frame (curvatures in its units; the frames differ by a similarity
        without rotation, so directions and normals are unchanged)."""
        p = implicit_principal(self.frame.implicit, self.to_implicit(points), step)
        s = self.frame.scale * self.scale
        return Principal(p.k1 / s, p.k2 / s, p.d1, p.d2, p.normal, self.to_cache(p.points),
                         p.valid)  # fmt: skip


def exact_shape(shape_id: str, res: int = 72) -> ExactShape:
    """The procedural shape ``shape_id`` rebuilt with its implicit function and the affine
    chain to the cache's frame (``make_shape``, then the normalisation of
    :func:`training.data.load_shape`; ``res`` is the marching cubes', the cache's 72 by
    default). Raises ValueError for a shape without an implicit function
    (:func:`has_implicit`)."""
    from crossgen.normalize import Normalization

    if not has_implicit(shape_id):
        raise ValueError(f"{shape_id!r} has no implicit function (exact directions not available)")
    family, seed = shape_id.split("/")
    V, F, frame = make_shape_frame(family, int(seed), res)
    norm = Normalization.fit(V)
    return ExactShape(shape_id, norm.apply(V), F, frame, norm.center, float(norm.scale))


# ---------------------------------------------------------------- the shared meshes' reference

#: libigl ``principal_curvature``'s neighbourhood (rings) of the mesh reference, and a
#: second, wider one that a counted point's directions must agree with
MESH_RADIUS = 2
MESH_CHECK_RADIUS = 5
#: a point counts where the AE between the two radii's directions is below this
MESH_AGREEMENT = 0.01
#: ``|k1| + |k2|`` below this (the mesh's units, unit cube) is a plane: libigl's fit of a
#: flat patch is round-off, whose ratio would pass the anisotropy test (as the exact
#: directions' :data:`FLAT_ROUNDOFF`; the teacher's flat parts in training.evaluate are
#: ``FLAT_CURVATURE``, the same 0.1)
MESH_FLAT = 0.1
#: a mesh has a reference from this many faces (coarser ones are polyhedra)
MESH_MIN_FACES = 10_000
#: an edge whose faces' normals differ by more than this (degrees) is a crease; points on
#: faces within :data:`MESH_CHECK_RADIUS` rings of one do not count
CREASE_ANGLE = 30.0


class NoReference(ValueError):
    """A shape without principal directions to score against; the message is the reason."""


def _mesh_distance(V: np.ndarray, F: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Distance of ``points (n, 3)`` to the mesh ``V, F``: ``(n,) float64``."""
    import igl

    d2, _, _ = igl.point_mesh_squared_distance(np.asarray(points, np.float64), V, F)
    return np.sqrt(d2)


def vertex_tensors(V: np.ndarray, F: np.ndarray, radius: int) -> tuple[np.ndarray, np.ndarray]:
    """libigl ``principal_curvature`` (quadric fit over ``radius`` rings) as per-vertex
    curvature tensors ``k1 d1 d1^T + k2 d2 d2^T`` ``(v, 3, 3) float64`` and the vertices
    libigl could not fit ``(v,) bool``; a tensor is 0 (and its vertex failed) where it is not
    finite (on ForgeScan abc1, NaN curvatures at 30 vertices next to faces that are the same
    triangle twice with opposite orientations)."""
    import igl

    pd1, pd2, pv1, pv2, bad = igl.principal_curvature(V, F, radius)
    tensors = sum(
        k[:, None, None] * d[:, :, None] * d[:, None, :] for k, d in ((pv1, pd1), (pv2, pd2))
    )
    finite = np.isfinite(tensors).all(axis=(1, 2))
    failed = np.zeros(len(V), dtype=bool)
    failed[np.asarray(bad, dtype=np.int64)] = True
    return np.where(finite[:, None, None], tensors, 0.0), failed | ~finite


def crease_vertices(V: np.ndarray, F: np.ndarray, rings: int) -> np.ndarray:
    """Vertices within ``rings`` rings of a crease edge (dihedral angle above
    :data:`CREASE_ANGLE`, :func:`crossgen.mesh.dihedral_angles`): ``(v,) bool``."""
    import scipy.sparse as sp

    from crossgen import mesh

    edges, angle = mesh.dihedral_angles(V, F)
    near = np.zeros(len(V), dtype=bool)
    near[edges[np.nan_to_num(angle) > np.deg2rad(CREASE_ANGLE)].ravel()] = True
    indptr, nbr = mesh.vertex_neighbors(F, len(V))
    ring = sp.csr_matrix((np.ones(len(nbr)), nbr, indptr), shape=(len(V), len(V)))
    for _ in range(rings):
        near = near | (ring @ near.astype(np.float64) > 0)
    return near


def mesh_principal(
    V: np.ndarray, F: np.ndarray, points: np.ndarray, radius: int = MESH_RADIUS,
    check: int = MESH_CHECK_RADIUS,
) -> Principal:  # fmt: skip
    """Principal curvatures and directions of the mesh ``V (v, 3), F (f, 3)`` at ``points
    (n, 3)`` on it: libigl's vertex tensors (:func:`vertex_tensors`, ``radius`` rings)
    interpolated barycentrically in each point's nearest face and diagonalised in its plane.

    A point is ``valid`` where the directions at ``radius`` and ``check`` rings agree (AE
    below :data:`MESH_AGREEMENT`), libigl fitted its face's vertices, and no crease lies
    within ``check`` rings (:func:`crease_vertices`).
    ``points`` of the result are the nearest points on the mesh and ``normal`` the face
    normals. Curvatures in the mesh's units (both 0 below :data:`MESH_FLAT`), positive for
    convex on an outward-oriented mesh.
    """
    import igl

    from crossgen import mesh, metrics

    _, faces, on = igl.point_mesh_squared_distance(np.asarray(points, np.float64), V, F)
    faces = np.asarray(faces, dtype=np.int64)
    n = mesh.face_normals(V, F)[faces]
    bary = igl.barycentric_coordinates(on, *(V[F[faces, c]] for c in range(3)))
    P = np.eye(3)[None] - n[:, :, None] * n[:, None, :]
    out, ok = [], ~crease_vertices(V, F, check)[F[faces]].any(axis=1)
    for r in (radius, check):
        T, bad = vertex_tensors(V, F, r)
        S = P @ np.einsum("pk,pkij->pij", bary, T[F[faces]]) @ P
        size = np.maximum(np.linalg.norm(S, axis=(1, 2)), 1.0)
        out.append(_tangent_eigen(S, n, size, MESH_FLAT))
        ok &= ~bad[F[faces]].any(axis=1)
    (k1, k2, d1), (_, _, c1) = out
    ok &= metrics.angular_error(d1, c1, np.cross(n, c1)) < MESH_AGREEMENT
    return Principal(k1, k2, d1, np.cross(n, d1), n, on, ok)


def mesh_rule(V: np.ndarray, F: np.ndarray) -> str | None:
    """Why the mesh ``V, F`` has no principal-direction reference, None if it has one:
    fewer than :data:`MESH_MIN_FACES` faces (a coarse polyhedron, whose vertex fits are
    further from the surface it stands for than the AE being measured)."""
    if len(F) < MESH_MIN_FACES:
        return f"coarse polyhedron: {len(F)} faces"
    return None


@dataclass(frozen=True)
class MeshShape:
    """A shared mesh in the cache's frame with its estimated principal directions
    (:func:`mesh_principal`), the reference where no implicit function exists.

    Attributes
    ----------
    shape_id : ``"mesh/<rel path>"``
    V : (v, 3) float64, F : (f, 3) int64, :func:`training.data.load_shape`'s mesh
    """

    shape_id: str
    V: np.ndarray
    F: np.ndarray

    @property
    def reference(self) -> str:
        """The estimator, as the ``exact`` entry marks a mesh row."""
        return (f"mesh: libigl principal_curvature radius {MESH_RADIUS}, barycentric, "
                f"agreeing with radius {MESH_CHECK_RADIUS}")  # fmt: skip

    def distance_and_principal(self, points: np.ndarray) -> tuple[np.ndarray, Principal]:
        """Distance of ``points (n, 3)`` (cache frame) to the mesh ``(n,) float64`` and
        :meth:`principal` there, from one nearest-point query (the principal's ``points``
        are the nearest points on the mesh)."""
        p = self.principal(points)
        return np.linalg.norm(np.asarray(points, np.float64) - p.points, axis=1), p

    def principal(self, points: np.ndarray) -> Principal:
        """:func:`mesh_principal` at ``points (n, 3)`` of the cache's frame."""
        return mesh_principal(self.V, self.F, points)


def reference_shape(shape_id: str) -> ExactShape | MeshShape:
    """The principal-direction reference of a cached shape: its implicit function
    (:func:`exact_shape`) for a procedural shape, else its mesh's estimate
    (:class:`MeshShape`) where :func:`mesh_rule` allows. Raises :class:`NoReference`
    with the reason otherwise."""
    from training import data

    if has_implicit(shape_id):
        return exact_shape(shape_id)
    if not shape_id.startswith("mesh/") or not (data.MESHES / shape_id[5:]).is_file():
        raise NoReference(f"no implicit function and no mesh file: {shape_id}")
    V, F = data.load_shape(shape_id, data.MESHES)
    reason = mesh_rule(V, F)
    if reason is not None:
        raise NoReference(reason)
    return MeshShape(shape_id, V, F)
