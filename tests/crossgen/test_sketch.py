"""Tests of crossgen.sketch: renders of known shapes, PNG round trip, silhouette IoU."""

from __future__ import annotations

import numpy as np
import pytest

from crossgen import sketch


def _box(lo, hi):
    """Closed outward-oriented box mesh: V (8, 3), F (12, 3)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    V = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    V = lo + V * (hi - lo)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    F = [t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))]
    return V, np.array(F, np.int64)


def test_front_silhouette_of_a_box_is_its_rectangle():
    V, F = _box([-0.3, -0.2, -0.1], [0.3, 0.2, 0.1])
    mask = sketch.render_silhouette(V, F, "front", size=140)
    # the image covers [-0.7, 0.7]: 0.6 x 0.4 of it is 60 x 40 pixels at 100 px per unit
    assert abs(int(mask.sum()) - 60 * 40) <= 2 * (60 + 40)
    rows, cols = np.nonzero(mask)
    assert abs(cols.mean() - 70) < 1 and abs(rows.mean() - 70) < 1


def test_side_view_sees_the_depth_of_the_box():
    V, F = _box([-0.3, -0.2, -0.1], [0.3, 0.2, 0.1])
    mask = sketch.render_silhouette(V, F, "side", size=140)
    cols = np.nonzero(mask.any(axis=0))[0]
    assert abs(len(cols) - 20) <= 2  # depth 0.2 along z becomes the width


def test_sketch_draws_outline_and_the_visible_cube_edges():
    V, F = _box([-0.25] * 3, [0.25] * 3)
    img = sketch.render_sketch(V, F, "three_quarter", size=128)
    assert img.dtype == np.uint8 and set(np.unique(img)) <= {sketch.INK, sketch.PAPER}
    mask = sketch.render_silhouette(V, F, "three_quarter", size=128)
    ink = img == sketch.INK
    assert not (ink & ~mask).any()  # lines stay on the shape
    interior = mask & ~np.roll(mask, 3, 0) | mask & ~np.roll(mask, -3, 0)
    inner_ink = ink & ~interior
    assert inner_ink.sum() > 40  # the crease edges between the three visible faces
    assert ink.sum() < 0.5 * mask.sum()  # but faces themselves stay blank


def test_silhouette_of_a_sketch_fills_the_outline():
    V, F = _box([-0.3, -0.2, -0.1], [0.3, 0.2, 0.1])
    img = sketch.render_sketch(V, F, "front", size=140)
    filled = sketch.sketch_silhouette(img)
    mask = sketch.render_silhouette(V, F, "front", size=140)
    assert sketch.silhouette_iou(filled, mask) > 0.95


def test_iou_of_a_mesh_with_its_own_sketch_is_one_and_drops_for_another():
    V, F = _box([-0.3, -0.2, -0.1], [0.3, 0.2, 0.1])
    img = sketch.render_sketch(V, F, "front")
    assert sketch.sketch_iou(img, V, F, "front") == pytest.approx(1.0)
    V2, F2 = _box([-0.1, -0.2, -0.1], [0.1, 0.2, 0.1])
    assert sketch.sketch_iou(img, V2, F2, "front") == pytest.approx(1 / 3, abs=0.05)


def test_png_round_trip_keeps_pixels_and_view(tmp_path):
    V, F = _box([-0.3, -0.2, -0.1], [0.3, 0.2, 0.1])
    img = sketch.render_sketch(V, F, "side")
    path = tmp_path / "s.png"
    sketch.save_sketch(path, img, "side")
    back, view = sketch.load_sketch(path)
    assert view == "side"
    np.testing.assert_array_equal(back, img)


def test_load_pads_and_resizes_a_foreign_rgba_image(tmp_path):
    from PIL import Image

    rgba = np.zeros((50, 100, 4), np.uint8)  # fully transparent ...
    rgba[20:30, 10:90] = (0, 0, 0, 255)  # ... with an opaque black bar
    Image.fromarray(rgba, "RGBA").save(tmp_path / "bar.png")
    img, view = sketch.load_sketch(tmp_path / "bar.png", size=64)
    assert img.shape == (64, 64) and view is None
    assert img[0, 0] == sketch.PAPER and img[32, 32] < 128


@pytest.mark.parametrize(
    "content, message", [(b"not an image", "not an image"), (None, "no dark lines")]
)
def test_load_rejects_bad_sketches(tmp_path, content, message):
    from PIL import Image

    path = tmp_path / "bad.png"
    if content is None:
        Image.new("L", (32, 32), 255).save(path)
    else:
        path.write_bytes(content)
    with pytest.raises(ValueError, match=message):
        sketch.load_sketch(path)


def test_bad_arguments_raise_value_errors():
    V, F = _box([-0.3] * 3, [0.3] * 3)
    with pytest.raises(ValueError, match="unknown view"):
        sketch.render_sketch(V, F, "bottom")
    with pytest.raises(ValueError, match="out of range"):
        sketch.render_sketch(V, F + 10)
    with pytest.raises(ValueError, match="differ in shape"):
        sketch.silhouette_iou(np.zeros((4, 4)), np.zeros((5, 5)))


def test_command_line_renders_a_mesh_file_and_rejects_point_clouds(tmp_path, capsys):
    from crossgen import io

    V, F = _box([-1.0, -2.0, -1.0], [1.0, 2.0, 1.0])  # any frame: normalised first
    io.save_ply(tmp_path / "box.ply", V, F)
    assert sketch.main([str(tmp_path / "box.ply"), "-o", str(tmp_path / "s.png"), "--view",
                        "front"]) == 0  # fmt: skip
    img, view = sketch.load_sketch(tmp_path / "s.png")
    assert view == "front"
    rows = np.nonzero(sketch.sketch_silhouette(img).any(axis=1))[0]
    assert abs(len(rows) - 0.9 / 1.4 * 128) <= 3  # the longest side is 0.9 of the 1.4 view
    io.save_ply(tmp_path / "cloud.ply", V)
    assert sketch.main([str(tmp_path / "cloud.ply"), "-o", str(tmp_path / "c.png")]) == 2
    assert "point cloud" in capsys.readouterr().err
