"""Tests of crossgen.preview: rasteriser, field and quad previews, irregular vertices."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from crossgen import preview


def _torus(nu: int = 40, nv: int = 16, R: float = 1.0, r: float = 0.35):
    """Torus grid: vertices (nu*nv, 3), triangles (2*nu*nv, 3), quads (nu*nv, 4)."""
    a, b = np.meshgrid(
        np.linspace(0, 2 * np.pi, nu, endpoint=False),
        np.linspace(0, 2 * np.pi, nv, endpoint=False),
        indexing="ij",
    )
    V = np.stack(
        [(R + r * np.cos(b)) * np.cos(a), (R + r * np.cos(b)) * np.sin(a), r * np.sin(b)], -1
    ).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    i, j = i.ravel(), j.ravel()

    def idx(ii, jj):
        return (ii % nu) * nv + (jj % nv)

    Q = np.stack([idx(i, j), idx(i + 1, j), idx(i + 1, j + 1), idx(i, j + 1)], axis=1)
    F = np.concatenate([Q[:, [0, 1, 2]], Q[:, [0, 2, 3]]])
    return V, F, Q


def _cube_quads():
    """Unit cube as 6 quads: 8 vertices of valence 3."""
    V = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=float)
    Q = np.array(
        [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]
    )
    return V, Q


def _circumferential(V, F):
    c = V[F].mean(axis=1)
    ang = np.arctan2(c[:, 1], c[:, 0])
    return np.stack([-np.sin(ang), np.cos(ang), np.zeros_like(ang)], axis=1)


def _is_color(image, color, tol=30):
    return np.abs(image.astype(int) - np.array(color)).max(axis=-1) <= tol


def test_rasterize_square_covers_its_area_and_nearer_face_wins():
    # two squares facing the camera (view along -z): z=0.5 in front of z=0 half-overlapping
    V = np.array(
        [
            [-1, -1, 0],
            [1, -1, 0],
            [1, 1, 0],
            [-1, 1, 0],
            [0, -1, 0.5],
            [1, -1, 0.5],
            [1, 1, 0.5],
            [0, 1, 0.5],
        ],
        dtype=float,
    )
    F = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    cam = preview.Camera.fit(V, 0.0, 0.0, 200, 200)
    view = preview._shade(V, F, cam, (200, 200, 200))
    covered = (view.face_id >= 0).sum()
    side = 2 * cam.scale  # pixels per side of the big square
    assert abs(covered - side * side) / (side * side) < 0.03
    # right half shows the nearer square (faces 2, 3), left half the far one (faces 0, 1)
    row = view.face_id[100]
    assert set(np.unique(row[row >= 0][:5])) <= {0, 1}
    assert set(np.unique(row[row >= 0][-5:])) <= {2, 3}
    # the near square's depth is smaller (nearer) than the far square's
    assert view.depth[100, 150] < view.depth[100, 50]


def test_rasterize_interpolates_depth_and_barycentrics():
    # one triangle in screen space, depth = column: barycentrics reproduce the pixel centre
    screen = np.array([[2.0, 2.0, 2.0], [30.0, 4.0, 30.0], [6.0, 28.0, 6.0]])
    depth, face_id, bary = preview.rasterize(screen, np.array([[0, 1, 2]]), 32, 32)
    rows, cols = np.nonzero(face_id == 0)
    assert len(rows) > 200 and np.isinf(depth[face_id < 0]).all()
    centre = bary[rows, cols] @ screen[:, :2]  # (k, 2) column, row
    np.testing.assert_allclose(centre, np.stack([cols + 0.5, rows + 0.5], 1), atol=1e-9)
    np.testing.assert_allclose(depth[rows, cols], cols + 0.5, atol=1e-9)


def test_field_preview_draws_surface_crosses_and_tiles_views(tmp_path):
    V, F, _ = _torus()
    u = _circumferential(V, F)
    path = tmp_path / "field.png"
    image = preview.render_field_preview(
        V, F, u, caption="torus", views=[(0, 30), (90, 10)], size=96, path=path
    )
    assert image.shape[1] == 2 * 96 and image.shape[0] > 96 and image.dtype == np.uint8
    body = image[:96]
    background = _is_color(body, preview.BACKGROUND, tol=2)
    assert 0.15 < 1 - background.mean() < 0.9  # the torus fills part of each view
    crosses = _is_color(body, preview.CROSS_COLOR, tol=40)
    assert crosses.sum() > 50
    # the saved PNG is the returned image
    assert np.array_equal(np.asarray(Image.open(path).convert("RGB")), image)


def test_crosses_follow_the_field_direction():
    # a flat square seen face on, field along x: cross arms run along rows and columns only
    g = np.linspace(-1, 1, 9)
    x, y = np.meshgrid(g, g, indexing="ij")
    V = np.stack([x.ravel(), y.ravel(), np.zeros(81)], axis=1)
    i, j = np.meshgrid(np.arange(8), np.arange(8), indexing="ij")
    a = (i * 9 + j).ravel()
    F = np.concatenate([np.stack([a, a + 9, a + 10], 1), np.stack([a, a + 10, a + 1], 1)])
    u = np.tile([1.0, 0.0, 0.0], (len(F), 1))
    straight = preview.render_field_preview(V, F, u, views=[(0, 0)], size=128)[:128]
    u45 = np.tile([1.0, 1.0, 0.0], (len(F), 1)) / np.sqrt(2)
    diagonal = preview.render_field_preview(V, F, u45, views=[(0, 0)], size=128)[:128]

    def longest_horizontal_run(img):
        dark = _is_color(img, preview.CROSS_COLOR, tol=60)
        best = 0
        for row in dark:
            run = 0
            for d in row:
                run = run + 1 if d else 0
                best = max(best, run)
        return best

    # arms along x give long dark runs along image rows; diagonal arms give short ones
    assert longest_horizontal_run(straight) >= 8
    assert longest_horizontal_run(diagonal) <= 4


def test_singularities_coloured_by_index_and_hidden_ones_not_drawn():
    V, F, _ = _torus()
    u = _circumferential(V, F)
    # the default camera (azimuth 0, elevation 0) looks from +z: the top of the tube faces it
    top = int(np.argmax(V[:, 2] * (V[:, 0] > 0.5)))
    other = int(np.argmax(V[:, 2] * (V[:, 0] < -0.5)))
    bottom = int(np.argmin(V[:, 2] * (V[:, 1] > 0.5)))
    image = preview.render_field_preview(
        V,
        F,
        u,
        singular_vertices=np.array([top, other, bottom]),
        singular_index=np.array([1, -1, 2]),
        views=[(0, 0)],
        size=160,
    )[:160]
    assert _is_color(image, preview.COLOR_POS, tol=25).sum() > 10
    assert _is_color(image, preview.COLOR_NEG, tol=25).sum() > 10
    # the index-2 singularity sits on the underside, hidden from above
    assert _is_color(image, preview.COLOR_OTHER, tol=25).sum() == 0


def test_irregular_vertices_of_cube_torus_and_open_grid():
    V, Q = _cube_quads()
    ids, index = preview.irregular_vertices(V, Q)
    assert sorted(ids.tolist()) == list(range(8)) and (index == 1).all()
    TV, _, TQ = _torus()
    assert len(preview.irregular_vertices(TV, TQ)[0]) == 0  # a torus grid is regular
    # an open 3x3 grid of quads: boundary valence 3, corners 2, interior 4 -> all regular
    g = np.arange(4)
    x, y = np.meshgrid(g, g, indexing="ij")
    GV = np.stack([x.ravel(), y.ravel(), np.zeros(16)], 1).astype(float)
    a = (x[:3, :3] * 4 + y[:3, :3]).ravel()
    GQ = np.stack([a, a + 4, a + 5, a + 1], 1)
    assert len(preview.irregular_vertices(GV, GQ)[0]) == 0
    # removing one interior quad makes an inner boundary: its 4 corners get valence 4 on a boundary
    ids, index = preview.irregular_vertices(GV, np.delete(GQ, 4, axis=0))
    assert sorted(ids.tolist()) == [5, 6, 9, 10] and (index == -1).all()
    # the markers agree in number with the metric's singular vertices on all of these
    from crossgen.metrics import quad_valence_singularities

    for MV, MQ in [(V, Q), (TV, TQ), (GV, GQ), (GV, np.delete(GQ, 4, axis=0))]:
        assert len(preview.irregular_vertices(MV, MQ)[0]) == sum(quad_valence_singularities(MQ, MV))


def test_polygon_edges_drop_repeated_corners_and_count_boundaries():
    from crossgen.quad.edges import quad_edges

    # a quad and a triangle stored as a quad (repeated last corner) sharing the edge 1-2
    Q = np.array([[0, 1, 2, 3], [1, 4, 2, 2]])
    edges, count = preview.polygon_edges(Q)
    assert edges.tolist() == [[0, 1], [0, 3], [1, 2], [1, 4], [2, 3], [2, 4]]
    assert count.tolist() == [1, 1, 2, 1, 1, 1]
    # the quad mesher's edges are the same plus the self-edge 2-2 of the repeated corner
    E, C = quad_edges(Q)
    assert E.tolist() == edges.tolist()[:4] + [[2, 2]] + edges.tolist()[4:]
    assert C.tolist() == count.tolist()[:4] + [1] + count.tolist()[4:]
    assert np.array_equal(preview.polygon_edges(Q[:1])[0], quad_edges(Q[:1])[0])
    # all five vertices are on the boundary with valence 2 or 3: regular (the self-edge would
    # give 2 a fourth edge)
    assert len(preview.irregular_vertices(np.eye(5, 3), Q)[0]) == 0


def test_long_captions_wrap_inside_the_image():
    V, Q = _cube_quads()
    short = preview.render_quad_preview(V, Q, views=[(0, 0)], size=64, caption="a")
    long = preview.render_quad_preview(V, Q, views=[(0, 0)], size=64, caption="word " * 40)
    assert long.shape[1] == short.shape[1] and long.shape[0] > short.shape[0] + 60
    lines = preview._wrap(
        "word " * 40, preview._font(15), 44, preview.ImageDraw.Draw(Image.new("RGB", (1, 1)))
    )
    assert len(lines) > 10 and all(ln.strip() for ln in lines[:-1])


def test_captions_state_the_key_figures():
    V, Q = _cube_quads()
    text = preview.quad_caption(V, Q, "cube", seconds=1.25)
    assert text.startswith("cube: 6 quads, 8 singular vertices") and text.endswith("1.2 s")
    text = preview.field_caption(np.array([1, 1, -1, 2]), 100, "x", euler=0)
    assert "4 field singularities (2 at +1/4, 1 at -1/4, 1 other; index sum 3/4" in text
    assert "(mismatch)" in text
    assert "mismatch" not in preview.field_caption(np.ones(8, int), 100, euler=2)


def test_quad_preview_marks_irregular_vertices_and_draws_edges(tmp_path):
    V, Q = _cube_quads()
    image = preview.render_quad_preview(
        V, Q, views=[(-35, 25)], size=128, caption="cube", path=tmp_path / "q.png"
    )[:128]
    assert _is_color(image, preview.COLOR_POS, tol=25).sum() > 20
    assert _is_color(image, preview.EDGE_COLOR, tol=30).sum() > 100
    assert (tmp_path / "q.png").stat().st_size > 0
    plain = preview.render_quad_preview(V, Q, views=[(-35, 25)], size=128, mark_irregular=False)
    assert _is_color(plain[:128], preview.COLOR_POS, tol=25).sum() == 0


@pytest.mark.parametrize(
    "change, message",
    [
        ({"u": np.zeros((3, 3))}, "cross field u"),
        ({"F": np.array([[0, 1, 99]])}, "face indices"),
        ({"V": np.full((4, 3), np.nan)}, "NaN"),
        ({"size": 4}, "preview size"),
        ({"singular_vertices": np.array([0, 1]), "singular_index": np.array([1])}, "indices"),
    ],
)
def test_field_preview_rejects_bad_input(change, message):
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], dtype=float)
    args = {"V": V, "F": np.array([[0, 1, 2], [1, 3, 2]]), "u": np.tile([1.0, 0, 0], (2, 1))}
    args.update(change)
    with pytest.raises(ValueError, match=message):
        preview.render_field_preview(**args)


# ---------------------------------------------------------------- pipeline: preview stage, batch


@pytest.fixture(scope="module")
def small_torus_obj(tmp_path_factory):
    from crossgen import io

    V, F, _ = _torus(24, 10)
    path = tmp_path_factory.mktemp("inputs") / "torus.obj"
    io.save_obj(path, V, F)
    return path


def test_run_writes_previews_and_no_previews_skips_them(small_torus_obj, tmp_path):
    from crossgen import pipeline

    options = pipeline.RunOptions(field="classical", target_faces=120)
    report = pipeline.run(small_torus_obj, tmp_path / "a", options)
    for name in ("preview_field.png", "preview_quad.png"):
        assert name in pipeline.ARTIFACTS
        image = np.asarray(Image.open(tmp_path / "a" / name).convert("RGB"))
        views = len(preview.DEFAULT_VIEWS)
        assert image.shape[1] == views * 420 and image.shape[0] > 420  # default size + caption
        assert (~_is_color(image, preview.BACKGROUND, tol=2)).mean() > 0.05
    assert report["seconds"]["preview"] > 0
    options.previews = False
    pipeline.run(small_torus_obj, tmp_path / "b", options)
    assert not list((tmp_path / "b").glob("preview_*.png"))
    assert (tmp_path / "b" / "cross_field.npz").is_file()


def test_batch_run_continues_past_bad_files(small_torus_obj, tmp_path, capsys):
    import shutil

    from crossgen import pipeline

    folder = tmp_path / "in"
    folder.mkdir()
    shutil.copy(small_torus_obj, folder / "ring.obj")
    (folder / "broken.obj").write_text("v 0 0 nan\nf 1 2 3\n")
    (folder / "notes.txt").write_text("not an input")  # ignored: not a shape suffix
    args = pipeline_args(folder, tmp_path / "out")
    code = pipeline.main(args)
    assert code == 1  # one input failed
    assert (tmp_path / "out" / "ring" / "quad_mesh.obj").is_file()
    assert (tmp_path / "out" / "ring" / "preview_quad.png").is_file()
    assert not (tmp_path / "out" / "notes").exists()
    assert not (tmp_path / "out" / "broken").exists()  # failed before writing anything
    err = capsys.readouterr().err
    assert "broken.obj:" in err and "ring.obj:" not in err
    only_bad = tmp_path / "bad"
    only_bad.mkdir()
    shutil.copy(folder / "broken.obj", only_bad / "broken.obj")
    summary = pipeline.run_folder(only_bad, tmp_path / "out2", progress_bar=False)
    assert summary["succeeded"] == {} and list(summary["failed"]) == ["broken.obj"]
    message = summary["failed"]["broken.obj"]  # the reader's one-line reason
    assert message and "\n" not in message and "Traceback" not in message
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no mesh or point cloud"):
        pipeline.run_folder(tmp_path / "empty", tmp_path / "x")


def pipeline_args(input_path, outdir):
    """Parsed `crossgen run` arguments for a fast classical run."""
    import argparse

    from crossgen import pipeline

    parser = argparse.ArgumentParser()
    pipeline.add_arguments(parser)
    return parser.parse_args(
        [str(input_path), "-o", str(outdir), "--field", "classical", "--target-faces", "120"]
    )
