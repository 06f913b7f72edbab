"""End to end over real HTTP: live `crossgen serve` (+ `crossgen worker` for redis).

Uploads a shared mesh and a point cloud, polls to the end, downloads every
artifact and compares it with `crossgen.pipeline.run` on the same input and
options; bad uploads are refused while a good job still finishes.
"""

from __future__ import annotations

import io
import json

import httpx
import numpy as np
import pytest
from PIL import Image

from crossgen.pipeline import RunOptions, run
from tests.service.badinputs import BAD_UPLOADS
from tests.service.conftest import SPHERE, LiveServer, make_settings, submit, wait_job, wait_until


@pytest.fixture(scope="module", params=["embedded", "redis"])
def live(request, tmp_path_factory):
    url = request.getfixturevalue("redis_url") if request.param == "redis" else None
    data = tmp_path_factory.mktemp(f"live-{request.param}")
    settings = make_settings(request.param, data, url, workers=1, inspect_timeout_s=2)
    server = LiveServer(settings).start()
    yield server
    server.stop()


@pytest.fixture(scope="module")
def sphere_local(meshes_dir, tmp_path_factory):
    """`crossgen run` on the sphere once, the reference for both backends."""
    out = tmp_path_factory.mktemp("sphere-local")
    run(meshes_dir / SPHERE, out, RunOptions(field="classical", target_faces=100, previews=True))
    return out


def download_all(url: str, job: dict) -> dict[str, bytes]:
    out = {}
    for art in job["artifacts"]:
        r = httpx.get(url + art["url"], timeout=30)
        assert r.status_code == 200 and len(r.content) == art["bytes"]
        out[art["name"]] = r.content
    return out


def assert_same_artifacts(served: dict[str, bytes], local_dir, exact: bool = True) -> None:
    """Served artifacts equal the files `crossgen run` wrote (report: all but timings).

    With ``exact=False`` (learned field: ONNX Runtime may sum in another order in another
    process) only the names and the report's counts (within 2%) must agree.
    """
    local = {p.name: p.read_bytes() for p in local_dir.iterdir()}
    assert set(served) == set(local)
    if not exact:
        ca, cb = (
            json.loads(served["report.json"])["counts"],
            json.loads(local["report.json"])["counts"],
        )
        assert set(ca) == set(cb)
        for key in ca:
            assert abs(ca[key] - cb[key]) <= 0.02 * max(abs(cb[key]), 1), (key, ca[key], cb[key])
        return
    # meshes and arrays first: a picture differs only if they do (or the renderer changed)
    for name, data in sorted(served.items(), key=lambda kv: kv[0].endswith(".png")):
        if name.endswith(".npz"):
            a, b = np.load(io.BytesIO(data)), np.load(io.BytesIO(local[name]))
            assert sorted(a.files) == sorted(b.files)
            for key in a.files:
                np.testing.assert_array_equal(a[key], b[key], err_msg=key)
        elif name.endswith(".png"):  # the quad caption states seconds: only it may differ
            pa = np.asarray(Image.open(io.BytesIO(data)))
            pb = np.asarray(Image.open(io.BytesIO(local[name])))
            assert pa.shape == pb.shape
            rows = np.nonzero((pa != pb).any(axis=(1, 2)))[0]
            assert len(rows) == 0 or rows.min() > 0.8 * len(pa), (name, rows.min())
        elif name == "report.json":
            ra, rb = json.loads(data), json.loads(local[name])
            assert ra["counts"] == rb["counts"] and ra["model"] == rb["model"]
            assert set(ra["seconds"]) == set(rb["seconds"])
        else:
            assert data == local[name], name


def test_mesh_upload_matches_crossgen_run(live, meshes_dir, sphere_local):
    path = meshes_dir / SPHERE
    r = submit(live.url, path, field="classical", target_faces=100, previews=True)
    assert r.status_code == 202, r.text
    job = wait_job(live.url, r.json()["id"])
    assert job["status"] == "succeeded", job
    assert job["progress"] == 1.0 and job["attempts"] == 1 and job["timings"]["quad"] >= 0, job
    names = {a["name"] for a in job["artifacts"]}
    assert {"cross_field.npz", "quad_mesh.obj", "report.json", "preview_field.png"} <= names
    assert_same_artifacts(download_all(live.url, job), sphere_local)
    metrics = httpx.get(f"{live.url}/metrics").text
    assert 'crossgen_stage_duration_seconds_count{stage="quad"}' in metrics


def test_point_cloud_upload_matches_crossgen_run(live, meshes_dir, tmp_path):
    from crossgen import io as cio
    from crossgen import sample

    shape = cio.load(meshes_dir / SPHERE)
    pts, nrm, _ = sample.sample_surface(shape.vertices, shape.faces, 3000, seed=1)
    cloud = tmp_path / "cloud.ply"
    cio.save_ply(cloud, pts, None, nrm)
    r = submit(live.url, cloud, target_faces=100, previews=False)
    try:  # the same job through the library: the service must agree, success or refusal
        run(cloud, tmp_path / "local", RunOptions(target_faces=100, previews=False))
    except ValueError:
        # no learned model installed: refused at once with the reason, nothing queued
        assert r.status_code == 422 and "point cloud" in r.json()["detail"], r.text
        return
    assert r.status_code == 202, r.text
    assert r.json()["input"]["format"] == "ply"
    job = wait_job(live.url, r.json()["id"])
    assert job["status"] == "succeeded", job["error"]
    assert "sdf_mesh.ply" in {a["name"] for a in job["artifacts"]}
    assert_same_artifacts(download_all(live.url, job), tmp_path / "local", exact=False)


def test_bad_uploads_refused_while_good_job_finishes(live, meshes_dir):
    good = submit(live.url, meshes_dir / SPHERE, field="classical", target_faces=100)
    assert good.status_code == 202
    for case, (name, make) in sorted(BAD_UPLOADS.items()):
        r = httpx.post(f"{live.url}/v1/jobs", files={"file": (name, make())}, timeout=60)
        assert 400 <= r.status_code < 500, (case, r.status_code, r.text)
        assert r.json()["detail"], case
        assert httpx.get(f"{live.url}/healthz").status_code == 200
    assert wait_job(live.url, good.json()["id"])["status"] == "succeeded"


def test_cancel_a_running_job_then_keep_serving(live, meshes_dir):
    path = meshes_dir / SPHERE
    # long enough (100k faces, 50k quads) to be still running when the cancel arrives
    big = meshes_dir / "organic/meshes__skull.obj"
    job = submit(live.url, big, field="classical", target_faces=50_000, previews=True).json()

    def running():
        body = httpx.get(f"{live.url}/v1/jobs/{job['id']}").json()
        return body["status"] == "running" and body["stage"] not in ("starting", "load")

    wait_until(running, 60, "the job to run")
    r = httpx.post(f"{live.url}/v1/jobs/{job['id']}/cancel")
    assert r.status_code == 200 and r.json()["cancel_requested"]
    done = wait_job(live.url, job["id"], timeout=30)
    assert done["status"] == "cancelled" and done["artifacts"] == []
    after = submit(live.url, path, field="classical", target_faces=60, previews=False).json()
    assert wait_job(live.url, after["id"])["status"] == "succeeded"
