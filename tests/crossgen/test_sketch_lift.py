"""crossgen.sketch.lift_table: the sketch pixel each coarse cell projects to."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from crossgen import sketch
from training.diffusion import shapes


def test_front_view_lift_ignores_depth_and_follows_the_axes() -> None:
    g, side = 8, 16
    table = sketch.lift_table("front", g, side).reshape(g, g, g)
    assert (table == table[:, :, :1]).all()  # the front camera looks along z
    rows, cols = np.divmod(table[:, :, 0], side)
    assert (np.diff(cols, axis=0) > 0).all()  # x grows to the right
    assert (np.diff(rows, axis=1) < 0).all()  # y grows upwards, rows downwards
    assert table.min() >= 0 and table.max() < side * side


@pytest.mark.parametrize("view", list(sketch.VIEWS))
def test_cells_of_a_shape_lift_into_its_silhouette(view: str) -> None:
    shape = shapes.generate_shape("chair", 1, res=48)
    g, side = 16, 64
    centres = (np.argwhere(np.ones((g, g, g), bool)) + 0.5) / g - 0.5
    inside = shape.sdf(centres) < 0.0  # cells whose centre is inside the chair
    mask = sketch.render_silhouette(shape.vertices, shape.faces, view, size=side)
    mask = ndimage.binary_dilation(mask)  # a centre on a pixel edge may land one pixel out
    hit = mask.reshape(-1)[sketch.lift_table(view, g, side)]
    assert inside.sum() > 5 and hit[inside].mean() > 0.95
    assert hit.mean() < 0.9  # and not every cell lands on the shape


def test_lift_table_rejects_bad_arguments() -> None:
    with pytest.raises(ValueError, match="unknown view"):
        sketch.lift_table("top", 4, 8)
    with pytest.raises(ValueError, match="positive"):
        sketch.lift_table("front", 0, 8)
