"""Tests of crossgen.generate end to end: a tiny diffusion model trained and exported in a
temporary folder, then `crossgen generate` from a sketch to the artifacts, torch-free."""

from __future__ import annotations

import json

import numpy as np
import pytest

from crossgen import cli, generate, io, sketch


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    """A diffusion model overfitted to one chair (grid 8), exported to ONNX, and its sketch."""
    import torch

    from export.diffusion import export_models
    from training.diffusion.latents import build_dataset, load_dataset
    from training.diffusion.model import DiffusionConfig
    from training.diffusion.train import TrainConfig, load_checkpoint, train

    before = torch.get_num_threads()
    root = tmp_path_factory.mktemp("generate")
    build_dataset(root / "data.npz", 1, grid=8, size=64, res=40, categories=("chair",))
    cfg = DiffusionConfig(occ_width=4, latent_width=4, cond_dim=8, time_dim=8)
    tcfg = TrainConfig(steps=60, batch=1, lr=1e-2, save_every=60, threads=1)
    train(root / "data.npz", root / "run", cfg, tcfg)
    torch.set_num_threads(before)
    models, cfg = load_checkpoint(root / "run" / "checkpoint.pt")
    export_models(models, cfg, root / "model", name="tiny", version="t1")
    data = load_dataset(root / "data.npz")
    view = list(data["views"]).index("front")
    sketch_path = root / "chair_front.png"
    sketch.save_sketch(sketch_path, data["sketches"][0, view], "front")
    return root / "model", sketch_path


def _generate(tiny_model, out, *extra):
    model_dir, sketch_path = tiny_model
    argv = ["generate", str(sketch_path), "-o", str(out), "--model", str(model_dir),
            "--steps", "6", "--target-faces", "200", "--no-previews", *extra]  # fmt: skip
    return cli.main(argv)


def test_generate_writes_the_run_artifacts(tiny_model, tmp_path, capsys):
    assert _generate(tiny_model, tmp_path / "out") == 0
    assert "silhouette IoU" in capsys.readouterr().out
    out = tmp_path / "out"
    report = json.loads((out / "report.json").read_text())
    assert report["model"]["name"] == "tiny" and report["model"]["field"] == "classical"
    gen = report["generation"]
    assert gen["closed_surface"] is True and gen["occupied_cells"] > 0
    assert gen["view"] == "front"  # read from the PNG's text chunk
    assert gen["silhouette_iou"] > 0.5  # the model was overfitted to this very chair
    for stage in ("sketch", "occupancy", "latents", "surface", "field", "quad", "write"):
        assert stage in report["seconds"]
    with np.load(out / "cross_field.npz") as npz:
        f = len(npz["faces"])
        assert npz["points"].shape == npz["u"].shape == npz["v"].shape == (f, 3)
        np.testing.assert_allclose(np.einsum("ij,ij->i", npz["u"], npz["normals"]), 0, atol=1e-4)
        index_sum = int(npz["index"].sum())
    surf = io.load(out / "sdf_mesh.ply")
    edges = np.unique(np.sort(surf.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1), axis=0)
    euler = len(surf.vertices) - len(edges) + len(surf.faces)
    assert index_sum == 4 * euler  # Poincare-Hopf, in quarter turns
    assert len(surf.faces) == report["counts"]["surface_faces"] == f
    assert np.abs(surf.vertices).max() <= 0.5
    quads = (out / "quad_mesh.obj").read_text().count("\nf ")
    assert quads == report["counts"]["quads"] > 0


def test_same_seed_same_shape_other_seed_other_codes(tiny_model, tmp_path):
    for name, seed in (("a", "3"), ("b", "3"), ("c", "4")):
        assert _generate(tiny_model, tmp_path / name, "--seed", seed, "--target-faces", "0") == 0
    a, b, c = (io.load(tmp_path / n / "sdf_mesh.ply").vertices for n in "abc")
    np.testing.assert_array_equal(a, b)
    assert a.shape != c.shape or not np.array_equal(a, c)


def test_run_reports_progress_in_stage_order(tiny_model, tmp_path):
    model_dir, sketch_path = tiny_model
    seen = []
    options = generate.GenerateOptions(model_dir=str(model_dir), steps=3, target_faces=0,
                                       previews=False)  # fmt: skip
    report = generate.run(sketch_path, tmp_path, options, progress=lambda s, f: seen.append(s))
    assert seen[0] == "load" and seen[-1] == "done"
    assert seen.index("occupancy") < seen.index("latents") < seen.index("surface")
    assert report["options"]["steps"] == 3 and "quads" not in report["counts"]


def test_bad_inputs_give_one_line_errors(tiny_model, tmp_path, capsys):
    model_dir, sketch_path = tiny_model
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"\x89PNG but not really")
    assert (
        cli.main(["generate", str(bad), "-o", str(tmp_path / "o"), "--model", str(model_dir)]) == 2
    )
    err = capsys.readouterr().err
    assert "not an image" in err and len(err.strip().splitlines()) == 1
    assert _generate(tiny_model, tmp_path / "o", "--guidance", "50") == 2
    assert "guidance" in capsys.readouterr().err
    with pytest.raises(ValueError, match="not a diffusion model folder"):
        generate.run(sketch_path, tmp_path / "o", generate.GenerateOptions(model_dir=str(tmp_path)))
    with pytest.raises(ValueError, match="unknown view"):
        generate.GenerateOptions(view="bottom").validate()


def test_generate_imports_no_torch():
    import subprocess
    import sys

    code = "import sys, crossgen.generate, crossgen.sketch; sys.exit('torch' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0
