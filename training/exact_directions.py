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
    # the normal is an eigenvector of S with eigenvalue 0; shift it below every tangent one
    # so that eigh's ascending order puts it first and the tangent pair (k2, k1) after it
    shift = 2.0 * size + 1.0
    w, vec = np.linalg.eigh(S - shift[:, None, None] * n[:, :, None] * n[:, None, :])
    flat = np.abs(w[:, 1]) + np.abs(w[:, 2]) < FLAT_ROUNDOFF
    k2, k1 = np.where(flat, 0.0, w[:, 1]), np.where(flat, 0.0, w[:, 2])
    d1 = vec[:, :, 2]
    d1 = d1 - (d1 * n).sum(axis=1, keepdims=True) * n
    d1 /= np.maximum(np.linalg.norm(d1, axis=1, keepdims=True), 1e-300)
    return Principal(k1, k2, d1, np.cross(n, d1), n, x, valid)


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

    def mesh_distance(self, points: np.ndarray) -> np.ndarray:
        """Distance of ``points (n, 3)`` (cache frame) to the mesh ``V, F``: ``(n,) float64``;
        about 0 for the cache's own samples of this shape."""
        import igl

        d2, _, _ = igl.point_mesh_squared_distance(np.asarray(points, np.float64), self.V, self.F)
        return np.sqrt(d2)

    def principal(self, points: np.ndarray, step: float = FD_STEP) -> Principal:
        """:func:`implicit_principal` at ``points (n, 3)`` of the cache's frame, returned in
        the cache's frame (curvatures in its units; the frames differ by a similarity
        without rotation, so directions and normals are unchanged)."""
        p = implicit_principal(self.frame.implicit, self.to_implicit(points), step)
        s = self.frame.scale * self.scale
        return Principal(p.k1 / s, p.k2 / s, p.d1, p.d2, p.normal, self.to_cache(p.points),
                         p.valid)  # fmt: skip


def exact_shape(shape_id: str) -> ExactShape:
    """The procedural shape ``shape_id`` rebuilt with its implicit function and the affine
    chain to the cache's frame (``make_shape``, then the normalisation of
    :func:`training.data.load_shape`). Raises ValueError for a shape without an implicit
    function (:func:`has_implicit`)."""
    from crossgen.normalize import Normalization

    if not has_implicit(shape_id):
        raise ValueError(f"{shape_id!r} has no implicit function (exact directions not available)")
    family, seed = shape_id.split("/")
    V, F, frame = make_shape_frame(family, int(seed))
    norm = Normalization.fit(V)
    return ExactShape(shape_id, norm.apply(V), F, frame, norm.center, float(norm.scale))
