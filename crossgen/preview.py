"""preview.py: CPU preview images of cross fields and quad meshes, no display needed.

A small numba z-buffer rasteriser with two-sided Lambert shading draws a mesh from a
few orthographic views, tiled side by side, with a caption strip underneath:

* :func:`render_field_preview` -- the surface, the cross field as short crosses in the
  tangent plane of the visible faces (one per screen cell), and the field
  singularities as discs coloured by index (+1/4, -1/4, other).
* :func:`render_quad_preview` -- the quad mesh shaded, its edges drawn, and its
  irregular vertices marked with the same colours (valence 3 ~ +1/4, valence 5 ~ -1/4).

Images are rendered at ``SUPERSAMPLE`` times the output size and box-filtered down,
which anti-aliases the edges and lines. PNGs are written atomically via Pillow.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numba
import numpy as np
from PIL import Image, ImageDraw, ImageFont

from crossgen.mesh import face_normals, vertex_normals

# (azimuth, elevation) in degrees of the default views: front-left, front-right, from above-behind
DEFAULT_VIEWS: tuple[tuple[float, float], ...] = ((-35.0, 20.0), (55.0, 15.0), (150.0, 55.0))
SUPERSAMPLE = 2
BACKGROUND = (246, 246, 244)
SURFACE_FIELD = (178, 196, 214)  # pale steel blue
SURFACE_QUAD = (222, 208, 184)  # pale sand
CROSS_COLOR = (24, 34, 64)
EDGE_COLOR = (48, 48, 52)
# singularity / irregular-vertex colours: +1/4 (valence 3), -1/4 (valence 5), any other index
COLOR_POS = (214, 40, 40)
COLOR_NEG = (30, 90, 220)
COLOR_OTHER = (240, 170, 0)
_LIGHT = np.array([0.35, 0.55, 1.0]) / np.linalg.norm([0.35, 0.55, 1.0])


@dataclass(frozen=True)
class Camera:
    """Orthographic camera looking at ``centre`` from (azimuth, elevation).

    View space: x right, y up, the camera on +z looking towards -z; screen pixel
    ``(col, row) = (W/2 + scale * x, H/2 - scale * y)`` and depth ``-z`` (smaller is nearer).
    """

    centre: np.ndarray  # (3,) float64
    rotation: np.ndarray  # (3, 3) float64 world -> view
    scale: float  # pixels per world unit
    width: int
    height: int

    @classmethod
    def fit(
        cls, points: np.ndarray, azimuth: float, elevation: float, width: int, height: int
    ) -> Camera:
        """Frame ``points (n, 3)`` so its bounding sphere fills 92% of the smaller side."""
        lo, hi = points.min(axis=0), points.max(axis=0)
        centre = 0.5 * (lo + hi)
        radius = float(np.linalg.norm(points - centre, axis=1).max()) or 1.0
        a, e = np.radians(azimuth), np.radians(elevation)
        ry = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
        rx = np.array([[1, 0, 0], [0, np.cos(e), -np.sin(e)], [0, np.sin(e), np.cos(e)]])
        scale = 0.46 * min(width, height) / radius
        return cls(centre, rx @ ry, scale, width, height)

    def project(self, points: np.ndarray) -> np.ndarray:
        """Screen coordinates ``(n, 3) float64``: column, row, depth (smaller = nearer)."""
        q = (points - self.centre) @ self.rotation.T  # (n, 3) view space
        out = np.zeros_like(q)
        out[:, 0] = 0.5 * self.width + self.scale * q[:, 0]
        out[:, 1] = 0.5 * self.height - self.scale * q[:, 1]
        out[:, 2] = -q[:, 2]
        return out


@numba.njit(cache=True)
def _rasterize(screen, faces, depth, face_id, bary):  # pragma: no cover - numba
    """Z-buffer ``faces (f, 3)`` at ``screen (n, 3)`` into depth, face_id and bary (h, w, 3)."""
    h, w = depth.shape
    for f in range(faces.shape[0]):
        i0, i1, i2 = faces[f, 0], faces[f, 1], faces[f, 2]
        x0, y0, z0 = screen[i0, 0], screen[i0, 1], screen[i0, 2]
        x1, y1, z1 = screen[i1, 0], screen[i1, 1], screen[i1, 2]
        x2, y2, z2 = screen[i2, 0], screen[i2, 1], screen[i2, 2]
        area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        if abs(area) < 1e-12:
            continue
        c0 = max(int(np.floor(min(x0, x1, x2))), 0)
        c1 = min(int(np.ceil(max(x0, x1, x2))), w - 1)
        r0 = max(int(np.floor(min(y0, y1, y2))), 0)
        r1 = min(int(np.ceil(max(y0, y1, y2))), h - 1)
        for r in range(r0, r1 + 1):
            py = r + 0.5
            for c in range(c0, c1 + 1):
                px = c + 0.5
                w0 = ((x1 - px) * (y2 - py) - (x2 - px) * (y1 - py)) / area
                w1 = ((x2 - px) * (y0 - py) - (x0 - px) * (y2 - py)) / area
                w2 = 1.0 - w0 - w1
                if w0 < -1e-9 or w1 < -1e-9 or w2 < -1e-9:
                    continue
                z = w0 * z0 + w1 * z1 + w2 * z2
                if z < depth[r, c]:
                    depth[r, c] = z
                    face_id[r, c] = f
                    bary[r, c, 0] = w0
                    bary[r, c, 1] = w1
                    bary[r, c, 2] = w2


@numba.njit(cache=True)
def _draw_segments(p0, p1, colors, depth, image, radius, bias):  # pragma: no cover - numba
    """Depth-tested segments ``p0 -> p1 (k, 3)`` (screen), ``radius`` px thick, into image."""
    h, w = depth.shape
    for k in range(p0.shape[0]):
        dx, dy, dz = p1[k, 0] - p0[k, 0], p1[k, 1] - p0[k, 1], p1[k, 2] - p0[k, 2]
        steps = int(max(abs(dx), abs(dy)) * 1.5) + 1
        for s in range(steps + 1):
            t = s / steps
            cx, cy, cz = p0[k, 0] + t * dx, p0[k, 1] + t * dy, p0[k, 2] + t * dz
            for r in range(int(cy - radius), int(cy + radius) + 1):
                for c in range(int(cx - radius), int(cx + radius) + 1):
                    if r < 0 or c < 0 or r >= h or c >= w:
                        continue
                    if (r + 0.5 - cy) ** 2 + (c + 0.5 - cx) ** 2 > radius * radius:
                        continue
                    if cz <= depth[r, c] + bias:
                        image[r, c, 0] = colors[k, 0]
                        image[r, c, 1] = colors[k, 1]
                        image[r, c, 2] = colors[k, 2]


@numba.njit(cache=True)
def _draw_discs(centres, colors, depth, image, radius, bias):  # pragma: no cover - numba
    """Depth-tested filled discs with a dark rim at ``centres (k, 3)`` (screen)."""
    h, w = depth.shape
    rim = radius * 0.78
    for k in range(centres.shape[0]):
        cx, cy, cz = centres[k, 0], centres[k, 1], centres[k, 2]
        # visible when the surface around the centre is not much nearer than the point
        rc, cc = int(cy), int(cx)
        if rc < 0 or cc < 0 or rc >= h or cc >= w or cz > depth[rc, cc] + bias:
            continue
        for r in range(int(cy - radius), int(cy + radius) + 1):
            for c in range(int(cx - radius), int(cx + radius) + 1):
                if r < 0 or c < 0 or r >= h or c >= w:
                    continue
                d2 = (r + 0.5 - cy) ** 2 + (c + 0.5 - cx) ** 2
                if d2 > radius * radius:
                    continue
                if d2 > rim * rim:
                    image[r, c, 0], image[r, c, 1], image[r, c, 2] = 20, 20, 20
                else:
                    image[r, c, 0] = colors[k, 0]
                    image[r, c, 1] = colors[k, 1]
                    image[r, c, 2] = colors[k, 2]


@numba.njit(cache=True)
def _shade_pixels(face_id, bary, faces, vn, fn, light, rgb, image):  # pragma: no cover - numba
    """Two-sided Lambert shading of covered pixels with interpolated vertex normals."""
    h, w = face_id.shape
    for r in range(h):
        for c in range(w):
            f = face_id[r, c]
            if f < 0:
                continue
            nx = ny = nz = 0.0
            for j in range(3):
                b, v = bary[r, c, j], faces[f, j]
                nx += b * vn[v, 0]
                ny += b * vn[v, 1]
                nz += b * vn[v, 2]
            length = np.sqrt(nx * nx + ny * ny + nz * nz)
            if length < 1e-6:  # normals cancel (a crease vertex): use the face normal
                nx, ny, nz, length = fn[f, 0], fn[f, 1], fn[f, 2], 1.0
            lambert = abs(nx * light[0] + ny * light[1] + nz * light[2]) / length
            intensity = 0.28 + 0.72 * lambert
            for k in range(3):
                image[r, c, k] = min(255.0, intensity * rgb[k])


@dataclass
class _View:
    """One rendered view: camera, buffers and the shaded image, all supersampled."""

    camera: Camera
    screen: np.ndarray  # (n, 3) projected vertices
    depth: np.ndarray  # (h, w) float64, inf = background
    face_id: np.ndarray  # (h, w) int64, -1 = background
    image: np.ndarray  # (h, w, 3) uint8

    @property
    def bias(self) -> float:
        """Depth tolerance for lines lying on the surface: 1% of the framed diameter."""
        return 0.0092 * min(self.camera.width, self.camera.height) / self.camera.scale


def rasterize(
    screen: np.ndarray, F: np.ndarray, width: int, height: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Z-buffer triangles given in screen space.

    Parameters
    ----------
    screen : (n, 3) float64
        Column, row (pixels, pixel centres at +0.5) and depth (smaller is nearer) per vertex,
        e.g. from :meth:`Camera.project`.
    F : (f, 3) int64
    width, height : int

    Returns
    -------
    depth : (height, width) float64, inf where no face covers the pixel centre
    face_id : (height, width) int64, -1 where empty
    bary : (height, width, 3) float64, barycentric weights of the face's corners
    """
    depth = np.full((height, width), np.inf)
    face_id = np.full((height, width), -1, dtype=np.int64)
    bary = np.zeros((height, width, 3))
    _rasterize(np.asarray(screen, np.float64), np.asarray(F, np.int64), depth, face_id, bary)
    return depth, face_id, bary


def _shade(V, F, camera: Camera, color: Sequence[int]) -> _View:
    h, w = camera.height, camera.width
    screen = camera.project(V)
    depth, face_id, bary = rasterize(screen, F, w, h)
    image = np.zeros((h, w, 3), dtype=np.uint8)
    image[:] = BACKGROUND
    vn = vertex_normals(V, F) @ camera.rotation.T  # (n, 3) view space
    flat = face_normals(V, F) @ camera.rotation.T  # (f, 3) view space
    rgb = np.asarray(color, dtype=np.float64)
    _shade_pixels(face_id, bary, F, vn, flat, _LIGHT, rgb, image)
    return _View(camera, screen, depth, face_id, image)


def _check_mesh(V: np.ndarray, F: np.ndarray, what: str, min_corners: int = 3):
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F)
    if V.ndim != 2 or V.shape[1] != 3 or len(V) == 0:
        raise ValueError(f"{what} vertices must be a non-empty (n, 3) array, got {V.shape}")
    if not np.isfinite(V).all():
        raise ValueError(f"{what} vertices contain NaN or infinite coordinates")
    if F.ndim != 2 or F.shape[1] < min_corners or len(F) == 0:
        shape = F.shape
        raise ValueError(f"{what} faces must be a non-empty (f, {min_corners}+) array, not {shape}")
    if not np.issubdtype(F.dtype, np.integer):
        raise ValueError(f"{what} faces must be integer indices, got {F.dtype}")
    if F.min() < 0 or F.max() >= len(V):
        raise ValueError(f"{what} face indices must lie in [0, {len(V)})")
    return V, F.astype(np.int64)


def _index_colors(index: np.ndarray) -> np.ndarray:
    """Colours ``(k, 3) uint8`` for singularity indices in quarters (+1, -1, other)."""
    colors = np.tile(np.array(COLOR_OTHER, dtype=np.uint8), (len(index), 1))
    colors[index == 1] = COLOR_POS
    colors[index == -1] = COLOR_NEG
    return colors


def _cross_segments(view: _View, V, F, u, cell: int) -> tuple[np.ndarray, np.ndarray]:
    """World-space segments ``(2k, 3)`` of crosses on faces seen at a grid of screen cells."""
    h, w = view.face_id.shape
    rows = np.arange(cell // 2, h, cell)
    cols = np.arange(cell // 2, w, cell)
    picked = view.face_id[np.ix_(rows, cols)].ravel()
    faces = np.unique(picked[picked >= 0])
    if len(faces) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    n = face_normals(V, F)[faces]
    a = u[faces] - np.sum(u[faces] * n, axis=1, keepdims=True) * n  # project to tangent plane
    a /= np.maximum(np.linalg.norm(a, axis=1, keepdims=True), 1e-12)
    b = np.cross(n, a)
    centre = V[F[faces]].mean(axis=1)
    half = 0.36 * cell / view.camera.scale  # world units
    starts = np.concatenate([centre - half * a, centre - half * b])
    ends = np.concatenate([centre + half * a, centre + half * b])
    return starts, ends


def _draw_world_segments(view: _View, starts, ends, color, thickness: float) -> None:
    if len(starts) == 0:
        return
    colors = np.tile(np.array(color, dtype=np.uint8), (len(starts), 1))
    p0, p1 = view.camera.project(starts), view.camera.project(ends)
    _draw_segments(p0, p1, colors, view.depth, view.image, thickness, view.bias)


def _draw_markers(view: _View, points, colors, radius: float) -> None:
    if len(points) == 0:
        return
    _draw_discs(view.camera.project(points), colors, view.depth, view.image, radius, view.bias)


def _font(size: int):
    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow without FreeType
        return ImageFont.load_default()


def _compose(views: list[np.ndarray], caption: str, legend: Sequence[tuple[str, tuple]]):
    """Tile the (downsampled) view images side by side and add a caption strip."""
    tiles = [Image.fromarray(v).reduce(SUPERSAMPLE) for v in views]
    tw, th = tiles[0].size
    font = _font(15)
    measure = ImageDraw.Draw(Image.new("RGB", (1, 1)))
    lines = _wrap(caption, font, tw * len(tiles) - 20, measure)
    strip = 12 + 20 * (len(lines) + (1 if legend else 0))
    sheet = Image.new("RGB", (tw * len(tiles), th + strip), BACKGROUND)
    for i, tile in enumerate(tiles):
        sheet.paste(tile, (i * tw, 0))
    draw = ImageDraw.Draw(sheet)
    draw.line([(0, th), (sheet.width, th)], fill=(200, 200, 196), width=1)
    y = th + 6
    for line in lines:
        draw.text((10, y), line, fill=(30, 30, 30), font=font)
        y += 20
    x = 10
    for label, color in legend:
        draw.ellipse([x, y + 3, x + 12, y + 15], fill=color, outline=(20, 20, 20))
        draw.text((x + 17, y), label, fill=(30, 30, 30), font=font)
        x += 30 + int(draw.textlength(label, font=font))
    return np.asarray(sheet)


def _wrap(text: str, font, width: int, draw) -> list[str]:
    """Lines of ``text`` broken at spaces to fit ``width`` pixels (a long word stays whole)."""
    lines = []
    for paragraph in text.splitlines() or [""]:
        line = ""
        for word in paragraph.split(" "):
            candidate = f"{line} {word}" if line else word
            if line and draw.textlength(candidate, font=font) > width:
                lines.append(line)
                line = word
            else:
                line = candidate
        lines.append(line)
    return lines


def save_png(path: str | os.PathLike, image: np.ndarray) -> None:
    """Write ``image (h, w, 3) uint8`` as a PNG atomically (:func:`crossgen.io.atomic_write`)."""
    from crossgen.io import atomic_write

    picture = Image.fromarray(np.asarray(image, dtype=np.uint8))
    atomic_write(path, lambda f: picture.save(f, format="PNG", optimize=True))


def _check_views(views, size: int):
    if not 32 <= size <= 4096:
        raise ValueError(f"preview size must be between 32 and 4096 pixels, got {size}")
    views = [tuple(map(float, v)) for v in views]
    if not views or any(len(v) != 2 for v in views):
        raise ValueError("views must be a non-empty list of (azimuth, elevation) pairs")
    return views


def render_field_preview(
    V: np.ndarray,
    F: np.ndarray,
    u: np.ndarray,
    *,
    singular_vertices: np.ndarray | None = None,
    singular_index: np.ndarray | None = None,
    caption: str = "",
    views: Sequence[tuple[float, float]] = DEFAULT_VIEWS,
    size: int = 420,
    cross_spacing: int = 14,
    path: str | os.PathLike | None = None,
) -> np.ndarray:
    """Render the surface with its cross field and singularities from a few views.

    Parameters
    ----------
    V : (n, 3) float64
        Surface vertices.
    F : (f, 3) int64
        Surface triangles.
    u : (f, 3) float64
        One direction of the cross per face (projected to the face's plane here);
        the other is ``n x u``.
    singular_vertices : (s,) int64, optional
        Vertex ids of the field singularities.
    singular_index : (s,) int64, optional
        Their index in quarters (+1 for +1/4); coloured red (+1), blue (-1), amber (other).
    caption : str
        Text under the views (lines separated by newlines).
    views : sequence of (azimuth, elevation) degrees
    size : int
        Side of each square view in pixels.
    cross_spacing : int
        Screen distance between crosses in output pixels.
    path : path-like, optional
        Where to write the PNG.

    Returns
    -------
    image : (size + caption, size * len(views), 3) uint8
    """
    V, F = _check_mesh(V, F, "surface")
    views = _check_views(views, size)
    if F.shape[1] != 3:
        raise ValueError(f"surface faces must be triangles (f, 3), got {F.shape}")
    u = np.asarray(u, dtype=np.float64)
    if u.shape != F.shape or not np.isfinite(u).all():
        raise ValueError(f"cross field u must be finite and (f, 3) = {F.shape}, got {u.shape}")
    sing = np.zeros(0, dtype=np.int64) if singular_vertices is None else singular_vertices
    sing = np.asarray(sing, dtype=np.int64).reshape(-1)
    index = np.ones(len(sing), dtype=np.int64) if singular_index is None else singular_index
    index = np.asarray(index, dtype=np.int64).reshape(-1)
    if len(index) != len(sing):
        raise ValueError(f"{len(sing)} singular vertices but {len(index)} indices")
    if len(sing) and (sing.min() < 0 or sing.max() >= len(V)):
        raise ValueError(f"singular vertex ids must lie in [0, {len(V)})")

    side = size * SUPERSAMPLE
    rendered = []
    for azimuth, elevation in views:
        view = _shade(V, F, Camera.fit(V, azimuth, elevation, side, side), SURFACE_FIELD)
        starts, ends = _cross_segments(view, V, F, u, cross_spacing * SUPERSAMPLE)
        _draw_world_segments(view, starts, ends, CROSS_COLOR, 0.6 * SUPERSAMPLE)
        _draw_markers(view, V[sing], _index_colors(index), 4.5 * SUPERSAMPLE)
        rendered.append(view.image)
    legend = [("+1/4", COLOR_POS), ("-1/4", COLOR_NEG), ("other index", COLOR_OTHER)]
    image = _compose(rendered, caption, legend)
    if path is not None:
        save_png(path, image)
    return image


def polygon_edges(Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`crossgen.quad.edges.quad_edges` of polygons ``Q (q, k)`` whose corners may repeat
    (a triangle stored as a quad): without the edges from a corner to itself.

    Returns
    -------
    edges : (e, 2) int64
        Each edge once, ``edges[:, 0] < edges[:, 1]``, sorted lexicographically.
    count : (e,) int64
        Polygons on each edge: 1 on a boundary.
    """
    from crossgen.quad.edges import quad_edges  # not at the top: crossgen.quad is heavy

    edges, count = quad_edges(np.asarray(Q, dtype=np.int64))
    keep = edges[:, 0] != edges[:, 1]
    return edges[keep], count[keep]


def irregular_vertices(QV: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Irregular vertices of a quad mesh and their index in quarters.

    A vertex is irregular when its valence (edges at it) differs from 4 inside, or
    from 3 on the boundary (boundary corners of valence 2 count as regular). The
    index in quarters is ``4 - valence`` inside and ``3 - valence`` on the boundary,
    so valence 3 inside reads as +1 (+1/4), valence 5 as -1. These are the markers of
    :func:`render_quad_preview`; their count is the one of
    :func:`crossgen.metrics.quad_valence_singularities` (the figure in captions), except
    that every valence-2 boundary vertex is taken as a corner here.

    Parameters
    ----------
    QV : (m, 3) float64
    Q : (q, k) int64

    Returns
    -------
    vertex_ids : (s,) int64
    index : (s,) int64
    """
    _, Q = _check_mesh(QV, Q, "quad mesh")
    edges, count = polygon_edges(Q)
    valence = np.bincount(edges.ravel(), minlength=len(QV))
    on_boundary = np.zeros(len(QV), dtype=bool)
    on_boundary[edges[count == 1].ravel()] = True
    used = valence > 0
    regular = np.where(on_boundary, (valence == 3) | (valence == 2), valence == 4)
    ids = np.flatnonzero(used & ~regular)
    index = np.where(on_boundary[ids], 3 - valence[ids], 4 - valence[ids])
    return ids.astype(np.int64), index.astype(np.int64)


def _triangulate(Q: np.ndarray) -> np.ndarray:
    """Fan triangulation ``(t <= q * (k - 2), 3)`` of polygons ``Q (q, k)``."""
    tris = np.concatenate([Q[:, [0, j, j + 1]] for j in range(1, Q.shape[1] - 1)], axis=0)
    keep = (tris[:, 0] != tris[:, 1]) & (tris[:, 1] != tris[:, 2]) & (tris[:, 0] != tris[:, 2])
    return tris[keep]  # repeated corners (a triangle stored as a quad) give no triangle


def render_quad_preview(
    QV: np.ndarray,
    Q: np.ndarray,
    *,
    caption: str = "",
    views: Sequence[tuple[float, float]] = DEFAULT_VIEWS,
    size: int = 420,
    mark_irregular: bool = True,
    path: str | os.PathLike | None = None,
) -> np.ndarray:
    """Render a quad mesh with its edges and irregular vertices from a few views.

    Parameters
    ----------
    QV : (m, 3) float64
        Quad mesh vertices.
    Q : (q, k) int64
        Polygons (``k = 4`` for quads; a repeated last corner makes a triangle).
    caption : str
        Text under the views.
    views : sequence of (azimuth, elevation) degrees
    size : int
        Side of each square view in pixels.
    mark_irregular : bool
        Draw discs on the vertices :func:`irregular_vertices` finds.
    path : path-like, optional
        Where to write the PNG.

    Returns
    -------
    image : (size + caption, size * len(views), 3) uint8
    """
    QV, Q = _check_mesh(QV, Q, "quad mesh")
    views = _check_views(views, size)
    tris = _triangulate(Q)
    edges = polygon_edges(Q)[0]
    ids, index = irregular_vertices(QV, Q) if mark_irregular else (np.zeros(0, np.int64),) * 2
    side = size * SUPERSAMPLE
    # thinner edges when there are many quads on screen
    thickness = SUPERSAMPLE * (0.6 if len(Q) < 3000 else 0.45)
    rendered = []
    for azimuth, elevation in views:
        view = _shade(QV, tris, Camera.fit(QV, azimuth, elevation, side, side), SURFACE_QUAD)
        _draw_world_segments(view, QV[edges[:, 0]], QV[edges[:, 1]], EDGE_COLOR, thickness)
        _draw_markers(view, QV[ids], _index_colors(index), 3.5 * SUPERSAMPLE)
        rendered.append(view.image)
    legend = [("valence 3", COLOR_POS), ("valence 5", COLOR_NEG), ("other", COLOR_OTHER)]
    image = _compose(rendered, caption, legend if mark_irregular else [])
    if path is not None:
        save_png(path, image)
    return image


def field_caption(index: np.ndarray, faces: int, title: str = "", euler: int | None = None) -> str:
    """Key figures of a cross field: faces and singularities by index (crossgen.metrics).

    Parameters
    ----------
    index : (s,) int64
        Singularity indices in quarters.
    faces : int
        Triangles of the surface.
    title : str
        Leading words (input name, method).
    euler : int, optional
        Euler characteristic of the surface; the caption then says whether the
        indices sum to it (Poincare-Hopf).
    """
    from crossgen.metrics import singularity_summary

    s = singularity_summary(index, euler)
    by = s["by_index"]
    other = s["count"] - by.get(1, 0) - by.get(-1, 0)
    text = (
        f"{faces:,} triangles, {s['count']} field singularities ({by.get(1, 0)} at +1/4, "
        f"{by.get(-1, 0)} at -1/4, {other} other; index sum {s['sum_quarters']}/4"
    )
    if euler is not None:
        text += f", Euler characteristic {euler}{'' if s['sum_ok'] else ' (mismatch)'}"
    return (f"{title}: " if title else "") + text + ")"


def quad_caption(QV: np.ndarray, Q: np.ndarray, title: str = "", seconds: float | None = None):
    """Key figures of a quad mesh from :func:`crossgen.metrics.quad_quality`.

    Parameters
    ----------
    QV : (m, 3) float64
    Q : (q, 4) int64
    title : str
        Leading words (input name, method).
    seconds : float, optional
        Extraction time to show.
    """
    from crossgen.metrics import quad_quality

    m = quad_quality(QV, Q)
    text = (
        f"{m['faces']:,} quads, {m['singular_vertices']} singular vertices, "
        f"Jacobian ratio {m['jacobian_ratio']:.2f}, angle distortion "
        f"{m['angle_distortion_deg']:.1f} deg, area std/mean {m['area_distortion']:.2f}"
    )
    if m["open_edges"] or m["non_manifold_edges"]:
        text += f", {m['open_edges']} open / {m['non_manifold_edges']} non-manifold edges"
    if seconds is not None:
        text += f", {seconds:.1f} s"
    return (f"{title}: " if title else "") + text


def write_previews(
    outdir: str | os.PathLike,
    V: np.ndarray,
    F: np.ndarray,
    u: np.ndarray,
    *,
    singular_vertices: np.ndarray,
    singular_index: np.ndarray,
    QV: np.ndarray | None = None,
    Q: np.ndarray | None = None,
    title: str = "",
    quad_seconds: float | None = None,
    size: int = 420,
) -> list[str]:
    """Write ``preview_field.png`` (and ``preview_quad.png`` when quads are given) to outdir.

    Parameters
    ----------
    outdir : path-like
    V : (n, 3) float64
        Surface vertices.
    F : (f, 3) int64
        Surface triangles.
    u : (f, 3) float64
        Cross field per face.
    singular_vertices : (s,) int64
    singular_index : (s,) int64
        Field singularities and their index in quarters.
    QV : (m, 3) float64, optional
    Q : (q, 4) int64, optional
        The quad mesh.
    title : str
        First words of both captions (input name, field method).
    quad_seconds : float, optional
        Quad extraction time for the caption.
    size : int
        Side of each view in pixels.

    Returns
    -------
    names : list of str, the files written
    """
    from crossgen.mesh import euler_characteristic

    outdir = Path(outdir)
    F = np.asarray(F)
    index = np.asarray(singular_index, dtype=np.int64).reshape(-1)
    render_field_preview(
        V,
        F,
        u,
        singular_vertices=singular_vertices,
        singular_index=index,
        caption=field_caption(index, len(F), title, euler_characteristic(F)),
        size=size,
        path=outdir / "preview_field.png",
    )
    names = ["preview_field.png"]
    if QV is not None and Q is not None and len(Q) > 0:
        caption = quad_caption(QV, Q, title, quad_seconds)
        render_quad_preview(QV, Q, caption=caption, size=size, path=outdir / "preview_quad.png")
        names.append("preview_quad.png")
    return names
