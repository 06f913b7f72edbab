"""shapes.py: procedural training shapes, as implicit functions meshed by marching cubes.

Every generator takes a ``numpy.random.Generator`` and returns an implicit function
``f(points (n, 3)) -> (n,)``, negative inside. The functions are signed-distance-like,
not exact distances: the ground-truth SDF of the training data is computed later from
the extracted mesh, so only the zero level set matters here.

Families (the issue's list): smooth organic blends, superquadrics, tori, CAD-like CSG
with fillets and sharp edges, thin parts, and open surfaces (a closed shape cut by a
plane, its cap removed). A shape is identified by ``(family, seed)``; the same pair
always gives the same mesh.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from skimage.measure import marching_cubes

Implicit = Callable[[np.ndarray], np.ndarray]

FAMILIES = ("organic", "superquadric", "torus", "cad", "thin", "open")


# ---------------------------------------------------------------- primitives


def _sphere(p: np.ndarray, c: np.ndarray, r: float) -> np.ndarray:
    return np.linalg.norm(p - c, axis=1) - r


def _box(p: np.ndarray, c: np.ndarray, half: np.ndarray, rot: np.ndarray, round_r=0.0):
    """Rounded box: ``half`` (3,) half extents, ``rot`` (3, 3) world-from-box rotation."""
    q = np.abs((p - c) @ rot) - (half - round_r)
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    inside = np.minimum(q.max(axis=1), 0.0)
    return outside + inside - round_r


def _cylinder(p: np.ndarray, c: np.ndarray, axis: np.ndarray, r: float, h: float):
    """Capped cylinder of radius ``r`` and half height ``h`` along unit ``axis``."""
    d = p - c
    t = d @ axis
    radial = np.linalg.norm(d - t[:, None] * axis, axis=1) - r
    cap = np.abs(t) - h
    q = np.stack([radial, cap], axis=1)
    return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)


def _capsule(p: np.ndarray, a: np.ndarray, b: np.ndarray, r: float) -> np.ndarray:
    ab = b - a
    t = np.clip(((p - a) @ ab) / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(p - a - t[:, None] * ab, axis=1) - r


def _ellipsoid(p: np.ndarray, c: np.ndarray, radii: np.ndarray, rot: np.ndarray):
    q = ((p - c) @ rot) / radii
    return (np.linalg.norm(q, axis=1) - 1.0) * radii.min()


def _smin(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum (blend radius ``k``); ``k = 0`` is the hard union."""
    if k <= 0:
        return np.minimum(a, b)
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b * (1 - h) + a * h - k * h * (1 - h)


def _smax(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    return -_smin(-a, -b, k)


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random rotation matrix, ``(3, 3) float64`` (QR of a Gaussian matrix)."""
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


# ---------------------------------------------------------------- families


def organic(rng: np.random.Generator) -> Implicit:
    """Smooth blend of 3-8 ellipsoids and capsules, with a low-frequency bump field."""
    parts = []
    for _ in range(int(rng.integers(3, 9))):
        c = rng.uniform(-0.25, 0.25, 3)
        if rng.random() < 0.6:
            radii = rng.uniform(0.06, 0.2, 3)
            rot = random_rotation(rng)
            parts.append(lambda p, c=c, r=radii, R=rot: _ellipsoid(p, c, r, R))
        else:
            b = c + _unit(rng) * rng.uniform(0.1, 0.3)
            r = rng.uniform(0.03, 0.08)
            parts.append(lambda p, a=c, b=b, r=r: _capsule(p, a, b, r))
    k = rng.uniform(0.03, 0.1)
    freq = rng.uniform(4, 10, 3)
    phase = rng.uniform(0, 2 * np.pi, 3)
    amp = rng.uniform(0.0, 0.012)

    def f(p: np.ndarray) -> np.ndarray:
        d = parts[0](p)
        for part in parts[1:]:
            d = _smin(d, part(p), k)
        return d + amp * np.sin(p * freq + phase).prod(axis=1)

    return f


def superquadric(rng: np.random.Generator) -> Implicit:
    """Superellipsoid with exponents from pinched to boxy."""
    e1, e2 = rng.uniform(0.3, 2.0, 2)
    radii = rng.uniform(0.15, 0.4, 3)
    rot = random_rotation(rng)

    def f(p: np.ndarray) -> np.ndarray:
        q = np.abs(p @ rot) / radii + 1e-12
        xy = (q[:, 0] ** (2 / e2) + q[:, 1] ** (2 / e2)) ** (e2 / e1)
        g = (xy + q[:, 2] ** (2 / e1)) ** (e1 / 2)
        return (g - 1.0) * radii.min()

    return f


def torus(rng: np.random.Generator) -> Implicit:
    """Torus with an elliptic tube, sometimes two linked or blended tori."""
    tori = []
    for _ in range(1 if rng.random() < 0.7 else 2):
        big = rng.uniform(0.15, 0.3)
        small = rng.uniform(0.04, 0.12) * np.array([1.0, rng.uniform(0.6, 1.6)])
        rot = random_rotation(rng)
        c = rng.uniform(-0.1, 0.1, 3)
        tori.append((big, small, rot, c))

    def one(p, big, small, rot, c):
        q = (p - c) @ rot
        ring = np.linalg.norm(q[:, :2], axis=1) - big
        e = np.stack([ring / small[0], q[:, 2] / small[1]], axis=1)
        return (np.linalg.norm(e, axis=1) - 1.0) * small.min()

    def f(p: np.ndarray) -> np.ndarray:
        d = one(p, *tori[0])
        for t in tori[1:]:
            d = _smin(d, one(p, *t), 0.03)
        return d

    return f


def cad(rng: np.random.Generator) -> Implicit:
    """CSG of boxes and cylinders: unions, drilled holes, fillets or sharp edges."""
    axes = np.eye(3)
    rot = random_rotation(rng) if rng.random() < 0.3 else np.eye(3)
    fillet = rng.choice([0.0, 0.0, rng.uniform(0.01, 0.05)])
    base_half = rng.uniform(0.12, 0.35, 3)
    solids, holes = [], []
    solids.append(lambda p, h=base_half: _box(p, np.zeros(3), h, rot, fillet * 0.5))
    for _ in range(int(rng.integers(0, 4))):
        c = rng.uniform(-0.2, 0.2, 3)
        if rng.random() < 0.5:
            h = rng.uniform(0.05, 0.2, 3)
            solids.append(lambda p, c=c, h=h: _box(p, c @ rot.T, h, rot, fillet * 0.5))
        else:
            ax = axes[int(rng.integers(3))] @ rot.T
            r, hh = rng.uniform(0.04, 0.15), rng.uniform(0.05, 0.3)
            solids.append(lambda p, c=c, ax=ax, r=r, hh=hh: _cylinder(p, c @ rot.T, ax, r, hh))
    for _ in range(int(rng.integers(0, 4))):
        c = rng.uniform(-0.2, 0.2, 3)
        ax = axes[int(rng.integers(3))] @ rot.T
        r = rng.uniform(0.03, 0.08)
        holes.append(lambda p, c=c, ax=ax, r=r: _cylinder(p, c @ rot.T, ax, r, 1.0))

    def f(p: np.ndarray) -> np.ndarray:
        d = solids[0](p)
        for s in solids[1:]:
            d = _smin(d, s(p), fillet)
        for h in holes:
            d = _smax(d, -h(p), fillet * 0.5)
        return d

    return f


def thin(rng: np.random.Generator) -> Implicit:
    """Thin parts: a plate or shell with rods or fins, thickness 0.02-0.05."""
    t = rng.uniform(0.012, 0.025)
    rot = random_rotation(rng)
    kind = rng.integers(3)
    rods = []
    for _ in range(int(rng.integers(1, 5))):
        a = rng.uniform(-0.3, 0.3, 3)
        b = rng.uniform(-0.3, 0.3, 3)
        rods.append((a, b, rng.uniform(0.015, 0.03)))

    def f(p: np.ndarray) -> np.ndarray:
        q = p @ rot
        if kind == 0:  # flat plate
            d = _box(q, np.zeros(3), np.array([0.35, 0.3, t]), np.eye(3), 0.005)
        elif kind == 1:  # spherical shell, cut open
            shell = np.abs(np.linalg.norm(q, axis=1) - 0.3) - t
            d = np.maximum(shell, q[:, 2] - 0.1)
        else:  # wavy sheet
            z = q[:, 2] - 0.08 * np.sin(6 * q[:, 0]) * np.cos(5 * q[:, 1])
            sheet = np.abs(z) - t
            d = np.maximum(sheet, np.maximum(np.abs(q[:, 0]) - 0.35, np.abs(q[:, 1]) - 0.3))
        for a, b, r in rods:
            d = _smin(d, _capsule(p, a, b, r), 0.01)
        return d

    return f


CLOSED = {
    "organic": organic,
    "superquadric": superquadric,
    "torus": torus,
    "cad": cad,
    "thin": thin,
}


# ---------------------------------------------------------------- meshing


def mesh_implicit(f: Implicit, res: int = 72) -> tuple[np.ndarray, np.ndarray]:
    """Marching cubes of the zero level set of ``f`` on ``[-0.5, 0.5]^3``.

    Parameters
    ----------
    f : implicit function, ``(n, 3) -> (n,)``, negative inside
    res : grid samples per axis

    Returns
    -------
    V : (n, 3) float64
    F : (f, 3) int64, outward orientation
    """
    g = np.linspace(-0.5, 0.5, res)
    grid = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
    vol = f(grid).reshape(res, res, res)
    vol[[0, -1], :, :] = vol[:, [0, -1], :] = vol[:, :, [0, -1]] = 1.0  # close the box
    if not (vol.min() < 0 < vol.max()):
        raise ValueError("implicit shape has no zero level set inside the unit cube")
    V, F, _, _ = marching_cubes(vol, 0.0, spacing=(g[1] - g[0],) * 3)
    V = V.astype(np.float64) - 0.5
    F = F.astype(np.int64)  # skimage orders faces outward for a negative-inside volume
    return V, F


def _largest_component(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = len(V)
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]]])
    adj = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    _, label = connected_components(adj, directed=False)
    keep_label = np.bincount(label[F[:, 0]]).argmax()
    keep_f = label[F[:, 0]] == keep_label
    return _compact(V, F[keep_f])


def _compact(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    used = np.unique(F)
    remap = np.zeros(len(V), dtype=np.int64)
    remap[used] = np.arange(len(used))
    return V[used], remap[F]


def _unit_box_fit(V: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre ``(3,)`` and scale of the fit ``(V - centre) * scale``: bounding box centred,
    longest side 0.9."""
    lo, hi = V.min(axis=0), V.max(axis=0)
    return 0.5 * (lo + hi), 0.9 / (hi - lo).max()


@dataclass(frozen=True)
class ShapeFrame:
    """How :func:`make_shape`'s mesh sits relative to its implicit function.

    The marching-cubes mesh of ``implicit`` (its own frame, ``[-0.5, 0.5]^3``) becomes the
    returned mesh by the unit-box fits in ``fits``, applied in order as
    ``X <- (X - centre) * scale`` (one fit; two for ``"open"``, before and after its cut).
    The cut of an open shape only removes faces, so the surface left is still on
    ``implicit = 0``.

    Attributes
    ----------
    implicit : the shape's implicit function, ``(n, 3) -> (n,)``, negative inside
    fits : ``((centre (3,), scale), ...)``
    """

    implicit: Implicit
    fits: tuple[tuple[np.ndarray, float], ...]

    @property
    def scale(self) -> float:
        """Length factor from the implicit's frame to the mesh's (curvatures divide by it)."""
        return float(np.prod([s for _, s in self.fits]))

    def to_mesh(self, X: np.ndarray) -> np.ndarray:
        """Implicit's frame -> the mesh's: ``X (n, 3)`` -> ``(n, 3) float64``."""
        X = np.asarray(X, dtype=np.float64)
        for centre, scale in self.fits:
            X = (X - centre) * scale
        return X

    def to_implicit(self, X: np.ndarray) -> np.ndarray:
        """The mesh's frame -> the implicit's (inverse of :meth:`to_mesh`), ``(n, 3) float64``."""
        X = np.asarray(X, dtype=np.float64)
        for centre, scale in reversed(self.fits):
            X = X / scale + centre
        return X


def make_shape_frame(
    family: str, seed: int, res: int = 72
) -> tuple[np.ndarray, np.ndarray, ShapeFrame]:
    """:func:`make_shape` with its :class:`ShapeFrame` (implicit function and fits).

    Returns
    -------
    V : (n, 3) float64, as :func:`make_shape`
    F : (f, 3) int64, as :func:`make_shape`
    frame : :class:`ShapeFrame`, ``V`` is ``frame.to_mesh`` of the raw marching-cubes
        vertices, which lie on ``frame.implicit = 0`` up to the mesh's interpolation
    """
    if family not in FAMILIES:
        raise ValueError(f"unknown shape family {family!r}; expected one of {FAMILIES}")
    rng = np.random.default_rng([FAMILIES.index(family), seed])
    fits = []
    if family == "open":
        f = CLOSED[str(rng.choice(["organic", "superquadric", "torus", "cad"]))](rng)
        V, F = _largest_component(*mesh_implicit(f, res))
        fits.append(_unit_box_fit(V))
        V = (V - fits[0][0]) * fits[0][1]
        normal = _unit(rng)
        cut = np.quantile(V @ normal, rng.uniform(0.6, 0.85))
        keep = (V[F] @ normal).max(axis=1) < cut
        V, F = _largest_component(V, F[keep])
    else:
        f = CLOSED[family](rng)
        V, F = _largest_component(*mesh_implicit(f, res))
    if len(F) < 100:
        raise ValueError(f"shape {family}/{seed} is degenerate ({len(F)} faces)")
    fits.append(_unit_box_fit(V))
    V = (V - fits[-1][0]) * fits[-1][1]
    return V, F, ShapeFrame(f, tuple(fits))


def make_shape(family: str, seed: int, res: int = 72) -> tuple[np.ndarray, np.ndarray]:
    """One procedural mesh, normalised so its bounding box is centred, longest side 0.9.

    Parameters
    ----------
    family : one of :data:`FAMILIES`
    seed : shape seed; ``(family, seed)`` identifies the shape
    res : marching-cubes samples per axis

    Returns
    -------
    V : (n, 3) float64
    F : (f, 3) int64, the largest connected component (open for family ``"open"``)
    """
    V, F, _ = make_shape_frame(family, seed, res)
    return V, F
