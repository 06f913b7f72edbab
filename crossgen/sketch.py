"""sketch.py: line-drawing "sketches" of triangle meshes, and the silhouette IoU metric.

A sketch is a white image with black lines: the outline of the shape's silhouette
plus its visible crease lines (normal or depth discontinuities), seen through an
orthographic camera from one of a few canonical views. Sketches condition the
latent diffusion of ``crossgen generate``; the silhouette IoU compares a render of
a generated shape with the input sketch's view. Torch-free (numpy, numba, scipy,
Pillow).

Frames: shapes live in the normalised unit-cube frame (longest side 0.9, centred),
y up, the front of an object facing +z. Image rows go top to bottom.
"""

from __future__ import annotations

import os

import numpy as np
from scipy import ndimage

# view name -> (azimuth, elevation) in degrees: the camera sits on the unit sphere at that
# direction (azimuth about +y from +z towards +x, elevation towards +y) and looks at the origin.
VIEWS: dict[str, tuple[float, float]] = {
    "front": (0.0, 0.0),
    "side": (90.0, 0.0),
    "three_quarter": (40.0, 25.0),
}
DEFAULT_SIZE = 128
HALF_EXTENT = 0.7  # half side of the square the image covers, unit-cube frame
INK, PAPER = 0, 255  # uint8 grey values of lines and background


def view_rotation(view: str) -> np.ndarray:
    """Rotation taking world points into camera coordinates for a canonical view.

    Returns
    -------
    R : (3, 3) float64
        Rows are the camera's right, up and towards-viewer axes: ``R @ p`` gives
        (screen x, screen y, depth), larger depth being closer to the camera.
    """
    if view not in VIEWS:
        raise ValueError(f"unknown view {view!r}; choose from {', '.join(VIEWS)}")
    az, el = np.radians(VIEWS[view])
    towards = np.array([np.sin(az) * np.cos(el), np.sin(el), np.cos(az) * np.cos(el)])
    right = np.cross([0.0, 1.0, 0.0], towards)
    right /= np.linalg.norm(right)
    up = np.cross(towards, right)
    return np.stack([right, up, towards])


def lift_table(view: str, grid: int, side: int) -> np.ndarray:
    """Pixel of a ``side`` x ``side`` image (of this view) that each cell centre projects to.

    The cells are those of a ``grid``^3 grid over [-0.5, 0.5]^3 (centre of cell ``(i, j,
    k)`` at ``((i, j, k) + 0.5) / grid - 0.5``, C order); the projection is the
    orthographic camera of :func:`render_buffers`, and centres outside the image take the
    nearest border pixel.

    Returns
    -------
    index : (grid**3,) int64, flat pixel indices ``row * side + column``
    """
    if grid < 1 or side < 1:
        raise ValueError(f"grid and side must be positive, not {grid} and {side}")
    axis = (np.arange(grid) + 0.5) / grid - 0.5
    centres = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3)
    cam = centres @ view_rotation(view).T
    scale = side / (2.0 * HALF_EXTENT)
    col = np.clip(np.floor((cam[:, 0] + HALF_EXTENT) * scale), 0, side - 1).astype(np.int64)
    row = np.clip(np.floor((HALF_EXTENT - cam[:, 1]) * scale), 0, side - 1).astype(np.int64)
    return row * side + col


def _rasterize(px: np.ndarray, F: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Z-buffer rasterisation of triangles given in pixel coordinates.

    ``px (n, 3)``: column, row (both in pixels) and depth per vertex, larger depth
    nearer. Returns the closest depth per pixel (``-inf`` where empty) and the face
    id there (-1 empty). The rasteriser is :func:`crossgen.preview.rasterize`
    (smaller depth nearer), so depth is negated on the way in and out.
    """
    from crossgen.preview import rasterize

    screen = np.array(px, dtype=np.float64)
    screen[:, 2] = -screen[:, 2]
    depth, face, _ = rasterize(screen, F, size, size)
    return -depth, face


def _validate_mesh(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    if V.ndim != 2 or V.shape[1] != 3:
        raise ValueError(f"vertices must be (n, 3), got shape {V.shape}")
    if F.ndim != 2 or F.shape[1] != 3:
        raise ValueError(f"faces must be (f, 3) triangles, got shape {F.shape}")
    if len(F) and (F.min() < 0 or F.max() >= len(V)):
        raise ValueError("face indices out of range of the vertices")
    if not np.isfinite(V).all():
        raise ValueError("vertices must be finite")
    return V, F


def render_buffers(
    V: np.ndarray, F: np.ndarray, view: str = "three_quarter", size: int = DEFAULT_SIZE
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Orthographic depth, face-id and normal buffers of a mesh.

    Parameters
    ----------
    V : (n, 3) float64
        Vertices in the unit-cube frame.
    F : (f, 3) int64
        Triangles.
    view : str
        A key of :data:`VIEWS`.
    size : int
        Image side in pixels.

    Returns
    -------
    depth : (size, size) float64
        Camera-space depth of the closest surface, ``-inf`` on background.
    face : (size, size) int64
        Face id seen at each pixel, -1 on background.
    normal : (size, size, 3) float64
        Camera-space unit face normal at each pixel, zero on background.
    """
    V, F = _validate_mesh(V, F)
    if not 8 <= size <= 2048:
        raise ValueError(f"sketch size must be between 8 and 2048 pixels, not {size}")
    R = view_rotation(view)
    cam = V @ R.T  # (n, 3): right, up, depth
    scale = size / (2.0 * HALF_EXTENT)
    px = np.stack(
        [(cam[:, 0] + HALF_EXTENT) * scale, (HALF_EXTENT - cam[:, 1]) * scale, cam[:, 2]], axis=1
    )
    depth, face = _rasterize(np.ascontiguousarray(px), np.ascontiguousarray(F), size)
    from crossgen.mesh import face_normals

    fn = face_normals(cam, F)  # (f, 3) camera frame
    normal = np.zeros((size, size, 3))
    hit = face >= 0
    normal[hit] = fn[face[hit]]
    # two-sided: a normal pointing away from the camera is flipped, so open sheets draw too
    normal[hit] *= np.where(normal[hit][:, 2:3] < 0, -1.0, 1.0)
    return depth, face, normal


def render_silhouette(
    V: np.ndarray, F: np.ndarray, view: str = "three_quarter", size: int = DEFAULT_SIZE
) -> np.ndarray:
    """Silhouette mask of a mesh from a canonical view, ``(size, size) bool``."""
    depth, _, _ = render_buffers(V, F, view, size)
    return np.isfinite(depth)


def render_sketch(
    V: np.ndarray,
    F: np.ndarray,
    view: str = "three_quarter",
    size: int = DEFAULT_SIZE,
    crease_deg: float = 40.0,
) -> np.ndarray:
    """Line drawing of a mesh: silhouette outline plus visible crease lines.

    A pixel is ink when it is on the silhouette's boundary, or when the surface
    normal seen there differs by more than ``crease_deg`` from the one seen two
    pixels right or below, or the depth jumps by more than 3 pixel widths there
    (an inner silhouette).

    Returns
    -------
    image : (size, size) uint8
        ``PAPER`` (255) background, ``INK`` (0) lines.
    """
    if not 0.0 < crease_deg < 180.0:
        raise ValueError(f"crease angle must be in (0, 180) degrees, not {crease_deg}")
    depth, _, normal = render_buffers(V, F, view, size)
    mask = np.isfinite(depth)
    lines = mask & ~ndimage.binary_erosion(mask, border_value=0)
    cos_thr = np.cos(np.radians(crease_deg))
    pixel = 2.0 * HALF_EXTENT / size
    nz = np.maximum(normal[..., 2], 0.2)
    # depth change a plane with this normal has over two pixels: down the rows screen y
    # decreases (dz = +n_y / n_z dy), along the columns screen x increases (dz = -n_x / n_z dx)
    slope = (normal[..., 1] / nz, -normal[..., 0] / nz)
    for axis in (0, 1):
        shifted_n = np.roll(normal, -2, axis=axis)
        shifted_d = np.roll(depth, -2, axis=axis)
        shifted_m = np.roll(mask, -2, axis=axis)
        both = mask & shifted_m
        dot = np.einsum("ijk,ijk->ij", normal, shifted_n)
        jump = np.zeros_like(mask)
        planar = depth[both] + 2.0 * pixel * slope[axis][both]
        jump[both] = np.abs(shifted_d[both] - planar) > 3.0 * pixel
        lines |= both & ((dot < cos_thr) | jump)
    image = np.full((size, size), PAPER, dtype=np.uint8)
    image[lines] = INK
    return image


def render_views(
    V: np.ndarray, F: np.ndarray, views: tuple[str, ...] | None = None, size: int = DEFAULT_SIZE
) -> dict[str, np.ndarray]:
    """:func:`render_sketch` from several canonical views (all by default)."""
    return {view: render_sketch(V, F, view, size) for view in (views or tuple(VIEWS))}


def save_sketch(path: str | os.PathLike, image: np.ndarray, view: str | None = None) -> None:
    """Write a sketch as an 8-bit grey PNG (atomically), the view name in a text chunk."""
    from PIL import Image, PngImagePlugin

    image = np.asarray(image)
    if image.ndim != 2 or image.dtype != np.uint8:
        raise ValueError(f"a sketch must be a (h, w) uint8 image, got {image.shape} {image.dtype}")
    from crossgen.io import atomic_write

    info = PngImagePlugin.PngInfo()
    if view is not None:
        info.add_text("crossgen-view", view)
    picture = Image.fromarray(image, mode="L")
    atomic_write(path, lambda f: picture.save(f, format="PNG", pnginfo=info))


def load_sketch(path: str | os.PathLike, size: int = DEFAULT_SIZE) -> tuple[np.ndarray, str | None]:
    """Read a sketch image (any Pillow format), as the models expect it.

    Colour images are converted to grey, transparency composited on white, and
    the image resized to ``size`` x ``size`` (not square: padded with paper first).

    Returns
    -------
    image : (size, size) uint8
        Grey levels, dark lines on a light background.
    view : str or None
        The view recorded by :func:`save_sketch`, if any and known.
    """
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            im.load()
            view = im.info.get("crossgen-view")
            if im.mode in ("RGBA", "LA", "PA") or "transparency" in im.info:
                rgba = im.convert("RGBA")
                white = Image.new("RGBA", rgba.size, (255, 255, 255, 255))
                im = Image.alpha_composite(white, rgba)
            grey = im.convert("L")
    except UnidentifiedImageError as exc:
        raise ValueError(f"{path}: not an image file Pillow can read") from exc
    w, h = grey.size
    if w < 8 or h < 8 or w > 8192 or h > 8192:
        raise ValueError(f"{path}: sketch must be between 8 and 8192 pixels a side, got {w}x{h}")
    side = max(w, h)
    square = Image.new("L", (side, side), PAPER)
    square.paste(grey, ((side - w) // 2, (side - h) // 2))
    if side != size:
        square = square.resize((size, size), Image.Resampling.BOX)
    arr = np.asarray(square, dtype=np.uint8)
    if (arr < 128).sum() == 0:
        raise ValueError(f"{path}: the sketch has no dark lines on it")
    return arr, (view if view in VIEWS else None)


def sketch_silhouette(image: np.ndarray) -> np.ndarray:
    """Filled region of a sketch: dark pixels plus everything they enclose.

    Parameters
    ----------
    image : (h, w) uint8
        Dark lines (< 128) on a light background.

    Returns
    -------
    mask : (h, w) bool
    """
    image = np.asarray(image)
    if image.ndim != 2:
        raise ValueError(f"a sketch must be a 2-D grey image, got shape {image.shape}")
    ink = ndimage.binary_closing(image < 128, iterations=1)
    return ndimage.binary_fill_holes(ink | (image < 128))


def silhouette_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two masks of the same shape (1.0 when both are empty)."""
    a, b = np.asarray(a, dtype=bool), np.asarray(b, dtype=bool)
    if a.shape != b.shape:
        raise ValueError(f"masks differ in shape: {a.shape} vs {b.shape}")
    union = np.logical_or(a, b).sum()
    return 1.0 if union == 0 else float(np.logical_and(a, b).sum() / union)


def sketch_iou(sketch: np.ndarray, V: np.ndarray, F: np.ndarray, view: str) -> float:
    """Silhouette IoU between a sketch and a mesh's sketch from the same view.

    Both are filled with :func:`sketch_silhouette`, so a hole that the sketch's
    lines enclose counts the same way on both sides.
    """
    sketch = np.asarray(sketch)
    rendered = render_sketch(V, F, view, size=sketch.shape[0])
    return silhouette_iou(sketch_silhouette(sketch), sketch_silhouette(rendered))


def main(argv: list[str] | None = None) -> int:
    """``python -m crossgen.sketch MESH -o SKETCH.png [--view V]``: a sketch for `generate`."""
    import argparse
    import sys

    from crossgen import io, normalize

    p = argparse.ArgumentParser(description="render a line sketch of a mesh")
    p.add_argument("mesh")
    p.add_argument("-o", "--output", required=True, help="PNG to write")
    p.add_argument("--view", default="three_quarter", choices=list(VIEWS))
    p.add_argument("--size", type=int, default=DEFAULT_SIZE)
    args = p.parse_args(argv)
    try:
        shape = io.load(args.mesh)
        if not shape.is_mesh:
            raise ValueError(f"{args.mesh} is a point cloud; a sketch needs a mesh")
        V = normalize.Normalization.fit(shape.vertices).apply(shape.vertices)
        save_sketch(args.output, render_sketch(V, shape.faces, args.view, args.size), args.view)
    except (ValueError, OSError) as exc:
        sys.stderr.write(f"crossgen.sketch: error: {' '.join(str(exc).split())}\n")
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
