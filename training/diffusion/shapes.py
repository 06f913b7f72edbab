"""shapes.py: parametric chairs and airplanes as implicit CSG shapes, meshed by marching cubes.

Each generator draws random proportions from a seeded ``numpy`` generator, builds the
shape as a union (``min``) of primitive signed distances (boxes, capsules, extruded
convex polygons) and meshes the zero level set with scikit-image's marching cubes on a
padded grid, so every mesh is closed. The result is normalised like every input of the
project (bounding-box centre at the origin, longest side 0.9) and keeps its implicit
function in that frame, so training can sample signed distances exactly.

Frame: y up, the front of a chair (the side without a back) faces +z, an airplane
flies towards +z.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

CATEGORIES = ("chair", "airplane")
SdfFn = Callable[[np.ndarray], np.ndarray]


# ----------------------------------------------------------------------------- primitives
def box(center, half) -> SdfFn:
    """Signed distance to an axis-aligned box, ``half`` its half sides."""
    c, h = np.asarray(center, float), np.asarray(half, float)

    def sdf(p: np.ndarray) -> np.ndarray:
        q = np.abs(p - c) - h
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
        return outside + np.minimum(q.max(axis=-1), 0.0)

    return sdf


def capsule(a, b, radius: float) -> SdfFn:
    """Signed distance to the segment ``a``-``b`` thickened by ``radius``."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    ab = b - a
    denom = float(ab @ ab)

    def sdf(p: np.ndarray) -> np.ndarray:
        t = np.clip(((p - a) @ ab) / denom, 0.0, 1.0)
        return np.linalg.norm(p - a - t[..., None] * ab, axis=-1) - radius

    return sdf


def ellipsoid(center, radii) -> SdfFn:
    """Approximate signed distance to an axis-aligned ellipsoid (exact zero set)."""
    c, r = np.asarray(center, float), np.asarray(radii, float)

    def sdf(p: np.ndarray) -> np.ndarray:
        k = np.linalg.norm((p - c) / r, axis=-1)
        return (k - 1.0) * r.min()

    return sdf


def slab_polygon(polygon, axis: int, lo: float, hi: float) -> SdfFn:
    """A convex polygon extruded along ``axis`` from ``lo`` to ``hi``.

    ``polygon (k, 2)`` lists the corners counter-clockwise in the plane of the two other
    axes (in increasing axis order). The value is the max over the half-space
    distances: exact on the faces, a bound elsewhere; the zero set is exact.
    """
    poly = np.asarray(polygon, float)
    other = [i for i in range(3) if i != axis]
    edges = np.roll(poly, -1, axis=0) - poly
    normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    offsets = np.einsum("ij,ij->i", normals, poly)
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)

    def sdf(p: np.ndarray) -> np.ndarray:
        d2 = p[..., other] @ normals.T - offsets  # (..., k)
        d_axis = np.abs(p[..., axis] - mid) - half
        return np.maximum(d2.max(axis=-1), d_axis)

    return sdf


def union(*parts: SdfFn) -> SdfFn:
    """Union of shapes: the minimum of their signed distances."""

    def sdf(p: np.ndarray) -> np.ndarray:
        out = parts[0](p)
        for part in parts[1:]:
            out = np.minimum(out, part(p))
        return out

    return sdf


# ----------------------------------------------------------------------------- generators
def chair_sdf(rng: np.random.Generator) -> tuple[SdfFn, dict]:
    """A random chair: four legs, a seat, a back (solid or slats), optional arms."""
    w = rng.uniform(0.35, 0.6)  # seat width (x)
    d = rng.uniform(0.35, 0.55)  # seat depth (z)
    t = rng.uniform(0.03, 0.07)  # seat thickness
    h = rng.uniform(0.3, 0.5)  # height of the seat's underside
    leg = rng.uniform(0.025, 0.05)  # leg half width or radius
    round_legs = bool(rng.random() < 0.5)
    back_h = rng.uniform(0.3, 0.6)
    back_t = rng.uniform(0.03, 0.06)
    slats = int(rng.integers(0, 4))  # 0: solid back, else vertical slats
    arms = bool(rng.random() < 0.35)
    parts: list[SdfFn] = [box([0, h + t / 2, 0], [w / 2, t / 2, d / 2])]
    inset = leg * 1.2
    for sx in (-1, 1):
        for sz in (-1, 1):
            x, z = sx * (w / 2 - inset), sz * (d / 2 - inset)
            if round_legs:
                parts.append(capsule([x, leg, z], [x, h + t / 2, z], leg))
            else:
                parts.append(box([x, h / 2, z], [leg, h / 2, leg]))
    z_back = -d / 2 + back_t / 2
    y0, y1 = h + t, h + t + back_h
    if slats == 0:
        parts.append(box([0, (y0 + y1) / 2, z_back], [w / 2, back_h / 2, back_t / 2]))
    else:
        rail = 0.12 * back_h
        parts.append(box([0, y1 - rail / 2, z_back], [w / 2, rail / 2, back_t / 2]))
        xs = np.linspace(-w / 2 + leg, w / 2 - leg, slats + 2)
        for x in xs:
            parts.append(box([x, (y0 + y1) / 2, z_back], [leg * 0.8, back_h / 2, back_t / 2]))
    if arms:
        arm_h = rng.uniform(0.15, 0.25)
        for sx in (-1, 1):
            x = sx * (w / 2 - leg)
            parts.append(box([x, y0 + arm_h, 0], [leg, leg * 0.8, d / 2]))
            parts.append(box([x, y0 + arm_h / 2, d / 2 - leg], [leg * 0.8, arm_h / 2, leg * 0.8]))
    params = dict(
        width=w, depth=d, seat_thickness=t, seat_height=h, leg=leg, round_legs=round_legs,
        back_height=back_h, back_thickness=back_t, slats=slats, arms=arms,
    )  # fmt: skip
    return union(*parts), params


def _wing(z_root: float, span: float, chord: float, taper: float, sweep: float, y: float,
          thick: float) -> SdfFn:  # fmt: skip
    """Both halves of a swept, tapered wing in the xz plane (one convex polygon each)."""
    tip = chord * taper
    halves = []
    for s in (-1, 1):
        # corners in (x, z): root leading edge, root trailing, tip trailing, tip leading
        root_le, root_te = (0.0, z_root + chord / 2), (0.0, z_root - chord / 2)
        tip_le = (s * span, z_root + chord / 2 - sweep)
        tip_te = (s * span, z_root + chord / 2 - sweep - tip)
        poly = [root_te, tip_te, tip_le, root_le] if s > 0 else [root_te, root_le, tip_le, tip_te]
        halves.append(slab_polygon(poly, axis=1, lo=y - thick / 2, hi=y + thick / 2))
    return union(*halves)


def airplane_sdf(rng: np.random.Generator) -> tuple[SdfFn, dict]:
    """A random airplane: fuselage, swept wings, tailplane, fin, optional engines."""
    length = rng.uniform(0.8, 1.1)
    radius = rng.uniform(0.04, 0.07)
    span = rng.uniform(0.3, 0.55)  # half span
    chord = rng.uniform(0.15, 0.3)
    taper = rng.uniform(0.3, 0.8)
    sweep = rng.uniform(0.0, 0.25)
    wing_z = rng.uniform(-0.05, 0.1)
    wing_y = rng.uniform(-0.6, 0.3) * radius
    thick = rng.uniform(0.03, 0.045)
    tail_span = rng.uniform(0.3, 0.45) * span
    fin_h = rng.uniform(0.1, 0.2)
    engines = int(rng.choice([0, 2]))
    z_tail = -length / 2 + radius
    parts: list[SdfFn] = [
        capsule([0, 0, -length / 2 + radius], [0, 0, length / 2 - radius], radius),
        ellipsoid([0, 0, length / 2 - radius], [radius, radius, 2.0 * radius]),
        _wing(wing_z, span, chord, taper, sweep, wing_y, thick),
        _wing(z_tail + 0.08, tail_span, 0.4 * chord + 0.04, 0.6, 0.3 * sweep, 0.0, thick * 0.8),
    ]
    # vertical fin: polygon in the yz plane (axis order y, z), extruded along x
    fin = [(0.0, z_tail), (0.0, z_tail + 0.25 * length), (fin_h, z_tail + 0.05), (fin_h, z_tail)]
    fin_ccw = [(y, z) for y, z in fin]
    if _signed_area(fin_ccw) < 0:
        fin_ccw = fin_ccw[::-1]
    parts.append(slab_polygon(fin_ccw, axis=0, lo=-thick / 2, hi=thick / 2))
    if engines:
        r_e = 0.5 * radius
        for s in (-1, 1):
            x = s * 0.45 * span
            z = wing_z + chord / 2 - sweep * 0.45 + 0.05
            parts.append(capsule([x, wing_y - r_e - thick / 2, z - 0.12],
                                 [x, wing_y - r_e - thick / 2, z + 0.02], r_e))  # fmt: skip
    params = dict(
        length=length, radius=radius, half_span=span, chord=chord, taper=taper, sweep=sweep,
        wing_z=wing_z, tail_span=tail_span, fin_height=fin_h, engines=engines,
    )  # fmt: skip
    return union(*parts), params


def _signed_area(poly) -> float:
    p = np.asarray(poly, float)
    return 0.5 * float(np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]))


GENERATORS = {"chair": chair_sdf, "airplane": airplane_sdf}


# ----------------------------------------------------------------------------- meshing
@dataclass
class GeneratedShape:
    """A generated shape, normalised into the unit cube.

    Attributes
    ----------
    category : str
    params : dict  the drawn proportions
    vertices : (n, 3) float64  closed marching-cubes mesh, longest side 0.9, centred
    faces : (f, 3) int64  outward oriented
    sdf : callable  ``(..., 3) -> (...)`` signed distance in the same normalised frame
    """

    category: str
    params: dict
    vertices: np.ndarray
    faces: np.ndarray
    sdf: SdfFn = field(repr=False)


def mesh_sdf(sdf: SdfFn, lo: float, hi: float, res: int) -> tuple[np.ndarray, np.ndarray]:
    """Marching cubes of ``sdf`` on a ``res``^3 grid over ``[lo, hi]^3``, padded to close it.

    Returns ``V (n, 3) float64`` and outward ``F (f, 3) int64``.
    """
    from skimage.measure import marching_cubes

    axis = np.linspace(lo, hi, res)
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1)
    values = sdf(grid.reshape(-1, 3)).reshape(res, res, res)
    values = np.pad(values, 1, constant_values=max(float(values.max()), 1e-3))
    if values.min() >= 0:
        raise ValueError("the implicit shape is empty on this grid")
    step = (hi - lo) / (res - 1)
    V, F, _, _ = marching_cubes(values, level=0.0, spacing=(step, step, step))
    V = V + (lo - step)
    return V.astype(np.float64), np.ascontiguousarray(F, dtype=np.int64)


def generate_shape(category: str, seed: int, res: int = 80) -> GeneratedShape:
    """One random shape of ``category`` ("chair" or "airplane"), reproducible by ``seed``."""
    if category not in GENERATORS:
        raise ValueError(f"unknown category {category!r}; choose from {', '.join(CATEGORIES)}")
    if not 16 <= res <= 256:
        raise ValueError(f"grid resolution must be between 16 and 256, not {res}")
    rng = np.random.default_rng(seed)
    raw_sdf, params = GENERATORS[category](rng)
    lo, hi = _inside_bounds(raw_sdf)
    side = float((hi - lo).max())
    mid = 0.5 * (lo + hi)
    V, F = mesh_sdf(lambda p: raw_sdf(p + mid), -0.55 * side, 0.55 * side, res)
    V += mid
    lo, hi = V.min(axis=0), V.max(axis=0)
    center, scale = 0.5 * (lo + hi), 0.9 / float((hi - lo).max())

    def sdf(p: np.ndarray) -> np.ndarray:
        return scale * raw_sdf(np.asarray(p, float) / scale + center)

    return GeneratedShape(category, params, (V - center) * scale, F, sdf)


def _inside_bounds(sdf: SdfFn, extent: float = 1.5, res: int = 48):
    """Bounds of the shape from a coarse grid: the points closer than a half cell diagonal.

    The primitives' values never exceed the true distance, so no thin part is missed.
    """
    axis = np.linspace(-extent, extent, res)
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3)
    step = 2 * extent / (res - 1)
    near = grid[sdf(grid) < 0.87 * step]
    if len(near) == 0:
        raise ValueError("the implicit shape is empty on this grid")
    return near.min(axis=0) - step, near.max(axis=0) + step


def closed_manifold(F: np.ndarray) -> bool:
    """True when every undirected edge of ``F (f, 3)`` is shared by exactly two faces."""
    F = np.asarray(F, dtype=np.int64)
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    return bool(len(F)) and bool(np.all(counts == 2))
