"""Tests of crossgen.pipeline option handling: which field `auto` takes, refusals."""

from __future__ import annotations

import numpy as np
import pytest

from crossgen import io, pipeline, runtime
from crossgen.pipeline import RunOptions, resolve_field


def test_auto_takes_classical_for_meshes_and_learned_for_point_clouds():
    assert resolve_field(RunOptions(), is_mesh=True) == "classical"
    expected = "learned" if runtime.find_model_dir() is not None else "classical"
    assert resolve_field(RunOptions(), is_mesh=False) == expected
    assert resolve_field(RunOptions(field="learned"), is_mesh=True) == "learned"


def test_classical_field_on_a_point_cloud_is_refused(tmp_path):
    points = np.random.default_rng(0).normal(size=(2000, 3))
    path = tmp_path / "cloud.xyz"
    path.write_text("\n".join(" ".join(f"{x:.6f}" for x in p) for p in points))
    assert not io.load(path).is_mesh
    with pytest.raises(ValueError, match="classical field needs a mesh"):
        pipeline.run(path, tmp_path / "out", RunOptions(field="classical", target_faces=0))


@pytest.mark.parametrize(
    ("options", "match"),
    [
        (RunOptions(field="magic"), "field must be"),
        (RunOptions(surface="cloud"), "surface must be"),
        (RunOptions(target_faces=-1), "target faces"),
        (RunOptions(points=10), "points must be"),
    ],
)
def test_impossible_options_are_refused(options, match):
    with pytest.raises(ValueError, match=match):
        options.validate()
