"""analytic.py: analytic test shapes with exact principal curvature directions.

Each shape is an implicit function ``f`` (negative inside, roughly a distance near
the surface) with analytic gradient and Hessian. At a surface point with normal
``n = grad f / |grad f|`` the shape operator is ``S = P H P / |grad f|``
(``P = I - n n^T``); its two eigenpairs in the tangent plane are the principal
curvatures and directions (positive for convex, as in :mod:`crossgen.curvature`).

Shapes are meshed with scikit-image marching cubes at a requested face count,
their vertices are projected onto the surface by Newton steps, and the result is
rotated by a seeded random rotation so that no direction is axis aligned.

>>> shape = make_shape("ellipsoid", faces=20000, seed=0)
>>> k1, k2, d1, d2 = shape.principal(shape.V[shape.F].mean(axis=1))
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

SHAPES = ("ellipsoid", "torus", "blobs", "superquadric")
EULER = {"ellipsoid": 2, "torus": 0, "blobs": 2, "superquadric": 2}


class Ellipsoid:
    """``f = |A (x - c)| - 1`` with ``A = diag(1 / axes)``; also a building block of blobs."""

    def __init__(self, axes=(0.45, 0.32, 0.22), centre=(0.0, 0.0, 0.0)) -> None:
        self.inv = 1.0 / np.asarray(axes, dtype=np.float64)
        self.centre = np.asarray(centre, dtype=np.float64)

    def value(self, x: np.ndarray) -> np.ndarray:
        """``(m,)`` values at ``x (m, 3)``."""
        return np.linalg.norm((x - self.centre) * self.inv, axis=1) - 1.0

    def derivatives(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Value ``(m,)``, gradient ``(m,3)`` and Hessian ``(m,3,3)`` at ``x (m,3)``."""
        q = (x - self.centre) * self.inv  # (m, 3)
        r = np.maximum(np.linalg.norm(q, axis=1), 1e-300)
        qh = q / r[:, None]
        grad = qh * self.inv
        # H = A (I - qh qh^T) A / r
        H = (np.eye(3)[None] - qh[:, :, None] * qh[:, None, :]) * np.outer(self.inv, self.inv)
        return r - 1.0, grad, H / r[:, None, None]


class Torus:
    """Exact signed distance to a torus around z: ``sqrt((rho - R)^2 + z^2) - r``."""

    def __init__(self, R: float = 0.3, r: float = 0.13) -> None:
        self.R, self.r = R, r

    def value(self, x: np.ndarray) -> np.ndarray:
        rho = np.hypot(x[:, 0], x[:, 1])
        return np.hypot(rho - self.R, x[:, 2]) - self.r

    def derivatives(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Value, gradient, Hessian; ``H = (m m^T + k k^T - g g^T + (s/rho)(I_h - m m^T)) / d``."""
        rho = np.maximum(np.hypot(x[:, 0], x[:, 1]), 1e-300)
        s = rho - self.R
        d = np.maximum(np.hypot(s, x[:, 2]), 1e-300)
        m = np.stack([x[:, 0] / rho, x[:, 1] / rho, np.zeros(len(x))], axis=1)
        k = np.array([0.0, 0.0, 1.0])
        grad = (s[:, None] * m + x[:, 2:3] * k) / d[:, None]
        Ih = np.diag([1.0, 1.0, 0.0])
        mm = m[:, :, None] * m[:, None, :]
        H = mm + np.outer(k, k)[None] - grad[:, :, None] * grad[:, None, :]
        H += (s / rho)[:, None, None] * (Ih[None] - mm)
        return d - self.r, grad, H / d[:, None, None]


class Blobs:
    """Smooth union of ellipsoids: ``f = -log(sum_i exp(-k f_i)) / k``.

    With ``w = softmax(-k f_i)``: ``grad f = sum w_i grad f_i`` and
    ``H = sum w_i H_i - k (sum w_i g_i g_i^T - grad f grad f^T)``.
    """

    def __init__(self, k: float = 25.0) -> None:
        self.k = k
        self.parts = [
            (Ellipsoid((0.28, 0.2, 0.18), (-0.12, 0.0, 0.0)), 0.2),
            (Ellipsoid((0.16, 0.14, 0.2), (0.2, 0.08, 0.05)), 0.15),
            (Ellipsoid((0.2, 0.13, 0.12), (0.05, -0.17, -0.06)), 0.13),
            (Ellipsoid((0.12, 0.12, 0.12), (0.0, 0.1, 0.17)), 0.12),
        ]

    def value(self, x: np.ndarray) -> np.ndarray:
        """``(m,)`` values at ``x (m, 3)``."""
        vals = np.stack([p.value(x) * s for p, s in self.parts], axis=1)  # (m, p)
        lo = vals.min(axis=1)
        return lo - np.log(np.exp(-self.k * (vals - lo[:, None])).sum(axis=1)) / self.k

    def derivatives(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Value ``(m,)``, gradient ``(m,3)``, Hessian ``(m,3,3)``."""
        out = [p.derivatives(x) for p, _ in self.parts]
        scales = [s for _, s in self.parts]
        vals = np.stack([o[0] * s for o, s in zip(out, scales, strict=True)], axis=1)
        grads = np.stack([o[1] * s for o, s in zip(out, scales, strict=True)], axis=1)
        hess = np.stack([o[2] * s for o, s in zip(out, scales, strict=True)], axis=1)
        lo = vals.min(axis=1)
        e = np.exp(-self.k * (vals - lo[:, None]))  # (m, p)
        w = e / e.sum(axis=1, keepdims=True)
        value = lo - np.log(e.sum(axis=1)) / self.k
        grad = np.einsum("mp,mpi->mi", w, grads)
        gg = np.einsum("mp,mpi,mpj->mij", w, grads, grads)
        H = np.einsum("mp,mpij->mij", w, hess) - self.k * (gg - grad[:, :, None] * grad[:, None, :])
        return value, grad, H


class Superquadric:
    """Superellipsoid ``f = (sum_i |x_i / a_i|^p)^(1/p) - 1`` (degree-1 homogeneous).

    With ``t = |x / a|``, ``S = sum t^p``, ``g = sign(x) t^(p-1) / a``:
    ``grad f = S^(1/p - 1) g`` and
    ``H = (1 - p) S^(1/p - 2) g g^T + S^(1/p - 1) diag((p - 1) t^(p-2) / a^2)``.
    """

    def __init__(self, axes=(0.42, 0.33, 0.26), p: float = 3.0) -> None:
        self.a = np.asarray(axes, dtype=np.float64)
        self.p = p

    def value(self, x: np.ndarray) -> np.ndarray:
        """``(m,)`` values at ``x (m, 3)``."""
        t = np.abs(x / self.a)
        return (t**self.p).sum(axis=1) ** (1.0 / self.p) - 1.0

    def derivatives(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Value ``(m,)``, gradient ``(m,3)``, Hessian ``(m,3,3)``."""
        p, a = self.p, self.a
        t = np.abs(x / a)
        S = np.maximum((t**p).sum(axis=1), 1e-300)
        g = np.sign(x) * t ** (p - 1) / a
        grad = S[:, None] ** (1 / p - 1) * g
        H = (1 - p) * (S ** (1 / p - 2))[:, None, None] * g[:, :, None] * g[:, None, :]
        diag = (p - 1) * t ** (p - 2) / a**2
        H += (S ** (1 / p - 1))[:, None, None] * (diag[:, :, None] * np.eye(3)[None])
        return S ** (1 / p) - 1.0, grad, H


def implicit(name: str):
    """The implicit shape called ``name`` (one of :data:`SHAPES`), in its own frame."""
    makers = {"ellipsoid": Ellipsoid, "torus": Torus, "blobs": Blobs, "superquadric": Superquadric}
    if name not in makers:
        raise ValueError(f"unknown analytic shape {name!r}; choose from {', '.join(SHAPES)}")
    return makers[name]()


def random_rotation(seed: int | None) -> np.ndarray:
    """A uniformly random rotation matrix ``(3, 3)``, ``det = +1``."""
    rng = np.random.default_rng(seed)
    q, r = np.linalg.qr(rng.standard_normal((3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


@dataclass
class AnalyticMesh:
    """A meshed analytic shape.

    Attributes
    ----------
    name : str
    V : (n, 3) float64
        Vertices on the surface (rotated frame), outward-oriented faces.
    F : (f, 3) int64
    rotation : (3, 3) float64
        ``V = V_object @ rotation.T``.
    euler : int
        Euler characteristic of the surface.
    """

    name: str
    V: np.ndarray
    F: np.ndarray
    rotation: np.ndarray
    euler: int
    shape: object = field(repr=False, default=None)

    def project(self, points: np.ndarray, iters: int = 6) -> np.ndarray:
        """Closest-point-like projection onto the surface by Newton steps, ``(m, 3)``."""
        x = np.asarray(points, dtype=np.float64) @ self.rotation
        for _ in range(iters):
            f, g, _ = self.shape.derivatives(x)
            x = x - (f / np.maximum((g * g).sum(axis=1), 1e-300))[:, None] * g
        return x @ self.rotation.T

    def principal(
        self, points: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Exact principal curvatures and directions at (the projections of) ``points``.

        Parameters
        ----------
        points : (m, 3) float
            Points on or near the surface, rotated frame.

        Returns
        -------
        k1, k2 : (m,) float64
            ``k1 >= k2``, positive for convex (outward normals).
        d1, d2 : (m, 3) float64
            Unit principal directions (rotated frame), ``d2 = n x d1``.
        """
        points = np.asarray(points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"points must be (m, 3), got shape {points.shape}")
        x = self.project(points) @ self.rotation
        _, g, H = self.shape.derivatives(x)
        gl = np.maximum(np.linalg.norm(g, axis=1), 1e-300)
        n = g / gl[:, None]
        ref = np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
        b1 = np.cross(n, ref)
        b1 /= np.linalg.norm(b1, axis=1, keepdims=True)
        b2 = np.cross(n, b1)
        B = np.stack([b1, b2], axis=2)  # (m, 3, 2)
        S = np.einsum("mia,mij,mjb->mab", B, H, B) / gl[:, None, None]  # (m, 2, 2)
        evals, evecs = np.linalg.eigh(S)  # ascending
        k2, k1 = evals[:, 0], evals[:, 1]
        d1 = np.einsum("mia,ma->mi", B, evecs[:, :, 1])
        d1 /= np.linalg.norm(d1, axis=1, keepdims=True)
        d2 = np.cross(n, d1)
        R = self.rotation
        return k1, k2, d1 @ R.T, d2 @ R.T

    def normals(self, points: np.ndarray) -> np.ndarray:
        """Exact unit outward normals at the projections of ``points (m,3)``, ``(m,3)``."""
        x = self.project(points) @ self.rotation
        _, g, _ = self.shape.derivatives(x)
        return (g / np.linalg.norm(g, axis=1, keepdims=True)) @ self.rotation.T


def _mesh_grid(shape, res: int, half: float) -> tuple[np.ndarray, np.ndarray]:
    from skimage import measure

    ax = np.linspace(-half, half, res)
    X, Y, Z = np.meshgrid(ax, ax, ax, indexing="ij")
    vol = shape.value(np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)).reshape(X.shape)
    h = ax[1] - ax[0]
    verts, faces, _, _ = measure.marching_cubes(
        vol, level=0.0, spacing=(h, h, h), allow_degenerate=False
    )
    return verts - half, faces.astype(np.int64)


def make_shape(name: str, faces: int = 60_000, seed: int | None = 0) -> AnalyticMesh:
    """Mesh an analytic shape at about ``faces`` triangles, randomly rotated.

    Parameters
    ----------
    name : str
        One of :data:`SHAPES`.
    faces : int
        Target triangle count (the result is within a few percent).
    seed : int or None
        Seed of the random rotation.

    Returns
    -------
    AnalyticMesh
    """
    if not 500 <= faces <= 5_000_000:
        raise ValueError(f"faces must be between 500 and 5,000,000, got {faces}")
    shape = implicit(name)
    half = 0.5
    res = 48
    V, F = _mesh_grid(shape, res, half)
    for _ in range(2):  # face count scales with res^2
        res = int(round(1 + (res - 1) * np.sqrt(faces / max(len(F), 1))))
        V, F = _mesh_grid(shape, res, half)
    from crossgen import mesh

    F = F[mesh.face_areas(V, F) > 0]
    used = np.unique(F)
    remap = np.zeros(len(V), dtype=np.int64)
    remap[used] = np.arange(len(used))
    V, F = V[used], remap[F]
    for _ in range(3):  # Newton projection onto f = 0
        f, g, _ = shape.derivatives(V)
        V = V - (f / np.maximum((g * g).sum(axis=1), 1e-300))[:, None] * g
    _, g, _ = shape.derivatives(V[F].mean(axis=1))
    if np.einsum("ij,ij->i", mesh.face_normals(V, F), g).mean() < 0:
        F = F[:, ::-1].copy()
    R = random_rotation(seed)
    return AnalyticMesh(name, V @ R.T, F, R, EULER[name], shape)
