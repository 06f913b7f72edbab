"""The web page in headless Chromium against the real server (uvicorn, embedded backend).

Uploads a shared mesh through the page, waits for the job to succeed, checks the
WebGL viewer is drawn and reacts to a drag, that the page's own npz parser reads
the cross field exactly as numpy does, that a download works, and that the page
fits a phone screen. Screenshots go to ``$CROSSGEN_SCREENSHOT_DIR`` when set (the
docs use ``docs/images``), else to the test's temporary folder.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
]
BACKGROUND = np.array([246, 246, 244])  # the viewer's clear colour (0.965, 0.965, 0.957)
# start `crossgen serve` through its own module, independent of other subcommands
SERVE = (
    "import argparse, sys; from service import cli; p = argparse.ArgumentParser(); "
    "cli.add_arguments(p); sys.exit(cli.main(p.parse_args(sys.argv[1:])))"
)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def _serve(data: Path, **env_extra: str):
    """Run `crossgen serve` (embedded queue, one worker) on a free port; yields its base URL."""
    port = _free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("CROSSGEN_")}
    env.update(CROSSGEN_QUEUE="embedded", CROSSGEN_WORKERS="1", CROSSGEN_DATA_DIR=str(data))
    env.update(env_extra)
    log = open(data / "server.log", "wb")
    root = Path(__file__).resolve().parents[2]
    proc = subprocess.Popen(
        [sys.executable, "-c", SERVE, "--host", "127.0.0.1", "--port", str(port)],
        cwd=root,
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    base = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 60
    try:
        while True:
            try:
                with urllib.request.urlopen(base + "/healthz", timeout=2) as r:
                    if r.status == 200:
                        break
            except OSError:
                pass
            if proc.poll() is not None or time.monotonic() > deadline:
                pytest.fail(f"server did not start: {(data / 'server.log').read_text()[-2000:]}")
            time.sleep(0.3)
        yield base
    finally:
        proc.terminate()
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
        log.close()


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    """Base URL of a live server without API keys."""
    with _serve(tmp_path_factory.mktemp("service-data")) as base:
        yield base


@pytest.fixture(scope="module")
def small_torus(tmp_path_factory) -> Path:
    """A 480-triangle torus OBJ: a quick job."""
    from crossgen import io as cio

    a, b = np.meshgrid(
        np.linspace(0, 2 * np.pi, 24, endpoint=False),
        np.linspace(0, 2 * np.pi, 10, endpoint=False),
        indexing="ij",
    )
    V = np.stack(
        [(1 + 0.35 * np.cos(b)) * np.cos(a), 0.35 * np.sin(b), (1 + 0.35 * np.cos(b)) * np.sin(a)],
        -1,
    ).reshape(-1, 3)
    i, j = (x.ravel() for x in np.meshgrid(np.arange(24), np.arange(10), indexing="ij"))
    q = [
        (i % 24) * 10 + j % 10,
        ((i + 1) % 24) * 10 + j % 10,
        ((i + 1) % 24) * 10 + (j + 1) % 10,
        (i % 24) * 10 + (j + 1) % 10,
    ]
    F = np.concatenate([np.stack([q[0], q[1], q[2]], 1), np.stack([q[0], q[2], q[3]], 1)])
    path = tmp_path_factory.mktemp("inputs") / "ring.obj"
    cio.save_obj(path, V, F)
    return path


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    if not Path(CHROMIUM).is_file():
        pytest.fail(f"{CHROMIUM} not found: apt-get install -y chromium")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture
def shots(tmp_path) -> Path:
    folder = Path(os.environ.get("CROSSGEN_SCREENSHOT_DIR") or tmp_path)
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def _drawn_share(png: bytes) -> tuple[float, int]:
    """Share of pixels that differ from the background, and the number of distinct colours."""
    pixels = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).reshape(-1, 3).astype(int)
    drawn = np.abs(pixels - BACKGROUND).max(axis=1) > 8
    return float(drawn.mean()), len(np.unique(pixels[drawn] // 16, axis=0))


def test_upload_run_view_and_download(server, browser, meshes_dir, shots, tmp_path):
    mesh = meshes_dir / "cad" / "meshes__torus.obj"
    page = browser.new_page(viewport={"width": 1280, "height": 900})
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    external: list[str] = []
    # any network request must go to this server (blob: and data: URLs stay in the page)
    local = (server, "blob:", "data:")
    page.on("request", lambda r: None if r.url.startswith(local) else external.append(r.url))
    page.goto(server + "/")
    assert page.title().startswith("CrossGen")
    assert page.is_disabled("#submit")  # nothing chosen yet

    page.set_input_files("#file", str(mesh))
    page.fill("#target_faces", "600")
    page.select_option("#field", "classical")
    page.select_option("#surface", "input")
    page.click("#submit")
    page.wait_for_selector("body[data-job-status=succeeded]", timeout=180_000)
    page.wait_for_selector("body[data-viewer=ready]", timeout=30_000)
    page.wait_for_timeout(300)

    # the viewer canvas shows the mesh: a good share of non-background pixels, several colours
    canvas = page.locator("#viewer")
    before = canvas.screenshot()
    share, colours = _drawn_share(before)
    assert share > 0.05 and colours > 5, (share, colours)
    # dragging orbits the view: the picture changes
    box = canvas.bounding_box()
    x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.mouse.move(x, y)
    page.mouse.down()
    page.mouse.move(x + 120, y + 40, steps=6)
    page.mouse.up()
    page.wait_for_timeout(200)
    after = canvas.screenshot()
    assert (
        np.abs(
            np.asarray(Image.open(io.BytesIO(after)), dtype=int)
            - np.asarray(Image.open(io.BytesIO(before)), dtype=int)
        )
        .max(axis=-1)
        .mean()
        > 2
    )

    # previews were loaded into the page
    for img in ("#preview-field", "#preview-quad"):
        assert page.eval_on_selector(img, "el => el.complete && el.naturalWidth") > 100

    # every artifact is offered; downloading quad_mesh.obj gives the job's quad mesh
    job = page.evaluate("window.crossgenApp.job")
    links = page.eval_on_selector_all("[data-artifact]", "els => els.map(e => e.textContent)")
    names = sorted(links)
    assert names == sorted(a["name"] for a in job["artifacts"])
    assert {"quad_mesh.obj", "cross_field.npz", "preview_field.png", "report.json"} <= set(names)
    with page.expect_download() as info:
        page.click("[data-artifact='quad_mesh.obj']")
    saved = tmp_path / "quad_mesh.obj"
    info.value.save_as(saved)
    lines = saved.read_text().splitlines()
    faces = [ln for ln in lines if ln.startswith("f ")]
    assert len(faces) > 100 and all(len(f.split()) == 5 for f in faces)
    shown = page.evaluate("window.crossgenApp.viewer.meshStats")
    assert shown["polygons"] == len(faces)

    # the page's own zip + npy parser reads cross_field.npz exactly as numpy does
    url = next(a["url"] for a in job["artifacts"] if a["name"] == "cross_field.npz")
    with urllib.request.urlopen(server + url) as r:
        ref = np.load(io.BytesIO(r.read()))
    parsed = page.evaluate(
        """async (url) => {
        const npz = await CrossgenViewer.parseNPZ(await (await fetch(url)).arrayBuffer());
        const out = {};
        for (const [k, a] of Object.entries(npz)) {
            out[k] = {shape: a.shape, data: Array.from(a.data)};
        }
        return out;
    }""",
        url,
    )
    assert sorted(parsed) == sorted(ref.files)
    for key in ref.files:
        assert tuple(parsed[key]["shape"]) == ref[key].shape, key
        np.testing.assert_array_equal(np.array(parsed[key]["data"]), ref[key].ravel(), key)
    _check_crosses_sit_on_the_field_surface(page, ref)

    page.screenshot(path=str(shots / "web_laptop.png"), full_page=True)
    assert not errors, errors
    assert not external, external  # offline: no request leaves the server
    page.close()


def _check_crosses_sit_on_the_field_surface(page, ref) -> None:
    """The viewer shades the npz's own surface and puts each cross on its face, tangent."""
    V, F, N = ref["vertices"], ref["faces"], ref["normals"]
    got = page.evaluate(
        """() => { const v = window.crossgenApp.viewer; return {
            shaded: v.lastShaded, stats: v.fieldStats, triangles: v.buffers.fieldTriangles.count,
            stride: v.glyphs.stride, lift: v.glyphs.lift, sides: v.glyphs.sides,
            anchors: Array.from(v.glyphs.anchors),
            segments: Array.from(v.crossSegments)}; }"""
    )
    assert got["shaded"] == "field"  # not the quad mesh
    assert got["stats"] == {"vertices": len(V), "faces": len(F)}
    assert got["triangles"] == 3 * len(F)
    idx = np.arange(0, len(F), got["stride"])
    anchors = np.array(got["anchors"]).reshape(-1, 3)
    radius = np.linalg.norm(V.max(axis=0) - V.min(axis=0))
    # each cross is anchored at the centroid of its own triangle of the field surface ...
    np.testing.assert_allclose(anchors, V[F[idx]].mean(axis=1), atol=1e-5 * radius)
    # ... drawn a small lift above and below it along the face normal (one copy shows however
    # the faces are wound), with both arms in the face's plane
    assert got["sides"] == 2
    seg = np.array(got["segments"]).reshape(-1, 2, 4, 3)  # side, (u arm ends, v arm ends)
    assert len(seg) == len(idx) and 0 < got["lift"] < 0.01 * radius
    for side, sign in ((0, 1.0), (1, -1.0)):
        centres = seg[:, side].mean(axis=1)
        np.testing.assert_allclose(
            centres, anchors + sign * got["lift"] * N[idx], atol=1e-5 * radius
        )
        for a, b in ((0, 1), (2, 3)):
            arm = seg[:, side, b] - seg[:, side, a]
            cos = np.abs(np.sum(arm * N[idx], axis=1)) / np.linalg.norm(arm, axis=1)
            assert cos.max() < 1e-3
    # the crosses are visible on that surface: hiding them changes the picture
    assert _cross_pixels(page) > 0.01
    # the quad faces can be shaded instead
    page.select_option("#shade", "quads")
    page.wait_for_timeout(200)
    assert page.evaluate("window.crossgenApp.viewer.lastShaded") == "quads"
    page.select_option("#shade", "field")
    page.wait_for_timeout(200)


def _cross_pixels(page) -> float:
    """Share of the canvas's pixels that change when the cross-field layer is hidden."""
    canvas = page.locator("#viewer")
    with_crosses = np.asarray(Image.open(io.BytesIO(canvas.screenshot())), dtype=int)
    page.uncheck("[data-layer=crosses]")
    page.wait_for_timeout(200)
    without = np.asarray(Image.open(io.BytesIO(canvas.screenshot())), dtype=int)
    page.check("[data-layer=crosses]")
    page.wait_for_timeout(200)
    return float((np.abs(with_crosses - without).max(axis=-1) > 24).mean())


def test_page_fits_a_phone_and_follows_a_job_link(server, browser, small_torus, shots):
    import httpx

    mesh = small_torus
    with open(mesh, "rb") as f:
        r = httpx.post(
            server + "/v1/jobs",
            files={"file": (mesh.name, f)},
            data={"field": "classical", "surface": "input", "target_faces": "150"},
        )
    assert r.status_code == 202, r.text
    page = browser.new_page(
        viewport={"width": 390, "height": 844}, device_scale_factor=2, is_mobile=True
    )
    page.goto(f"{server}/?job={r.json()['id']}")
    page.wait_for_selector("body[data-viewer=ready]", timeout=180_000)
    assert page.evaluate("window.crossgenApp.job.status") == "succeeded"
    overflow = page.evaluate("document.documentElement.scrollWidth - window.innerWidth")
    assert overflow <= 0, f"page is {overflow}px wider than the phone"
    # one column: the viewer sits below the form and spans the width
    form, view = page.locator("#job-panel").bounding_box(), page.locator("#viewer").bounding_box()
    assert view["y"] > form["y"] + form["height"] - 1
    assert view["width"] > 0.85 * 390
    page.wait_for_timeout(300)
    page.locator("#view-panel").scroll_into_view_if_needed()
    # this torus is wound inward: its crosses still show on the side facing the camera
    share = _cross_pixels(page)
    assert share > 0.01, share
    page.screenshot(path=str(shots / "web_phone.png"))
    # a file dropped on the drop zone is chosen like one from the file dialog
    page.evaluate(
        """() => {
        const dt = new DataTransfer();
        dt.items.add(new File(["v 0 0 0\\n"], "dropped.obj"));
        document.getElementById("drop").dispatchEvent(
            new DragEvent("drop", {dataTransfer: dt, bubbles: true, cancelable: true}));
    }"""
    )
    assert page.text_content("#drop-text").startswith("dropped.obj")
    assert not page.is_disabled("#submit")
    page.close()


def test_api_key_is_asked_for_and_used_for_downloads(browser, small_torus, tmp_path):
    with _serve(tmp_path, CROSSGEN_API_KEYS="s3cret") as base:
        page = browser.new_page()
        page.goto(base + "/")
        page.set_input_files("#file", str(small_torus))
        page.fill("#target_faces", "100")
        page.select_option("#field", "classical")
        page.click("#submit")
        page.wait_for_selector("#error:not([hidden])")
        assert "API key" in page.text_content("#error")  # the server's 401 reason, readable
        page.fill("#api_key", "s3cret")
        page.click("#submit")
        page.wait_for_selector("body[data-job-status=succeeded]", timeout=120_000)
        page.wait_for_selector("body[data-viewer=ready]", timeout=30_000)
        with page.expect_download() as info:
            page.click("[data-artifact='report.json']")
        saved = tmp_path / "report.json"
        info.value.save_as(saved)
        report = json.loads(saved.read_text())
        assert report["counts"]["input_faces"] == 480
        page.close()


def test_cancel_a_job_from_the_page(server, browser, meshes_dir, small_torus):
    import httpx

    # a long job first keeps the single worker busy, so the page's job waits in the queue
    with open(meshes_dir / "cad" / "common-3d-test-models__fandisk.obj", "rb") as f:
        blocker = httpx.post(
            server + "/v1/jobs",
            files={"file": ("fandisk.obj", f)},
            data={"field": "classical", "surface": "input", "target_faces": "20000"},
        ).json()
    try:
        page = browser.new_page()
        page.goto(server + "/")
        page.set_input_files("#file", str(small_torus))
        page.select_option("#field", "classical")
        page.click("#submit")
        page.wait_for_selector("#cancel:not([hidden])", timeout=30_000)
        page.click("#cancel")
        page.wait_for_selector("body[data-job-status=cancelled]", timeout=60_000)
        assert page.is_hidden("#cancel")
        assert page.text_content("#error").startswith("cancelled")
        page.close()
    finally:
        httpx.post(f"{server}/v1/jobs/{blocker['id']}/cancel")
