"""The HTTP API in process (no workers): validation, limits, auth, idempotency, pagination.

One app per backend, with API keys on, a small queue and small upload limits.
Jobs stay queued (no workers), which makes capacity and listing deterministic.
"""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from service.app import create_app
from tests.service.badinputs import BAD_UPLOADS
from tests.service.conftest import SPHERE, make_settings

A = {"Authorization": "Bearer key-a"}
B = {"Authorization": "Bearer key-b"}
ORIGIN = "https://app.example"


@pytest.fixture(scope="module", params=["embedded", "redis"])
def client(request, tmp_path_factory):
    url = request.getfixturevalue("redis_url") if request.param == "redis" else None
    settings = make_settings(
        request.param,
        tmp_path_factory.mktemp(f"api-{request.param}"),
        url,
        api_keys=["key-a", "key-b"],
        cors_origins=[ORIGIN],
        max_active_jobs=4,
        max_upload_bytes=200_000,
        max_elements=20_000,
        inspect_timeout_s=5,
    )
    with TestClient(create_app(settings)) as c:
        yield c


@pytest.fixture(autouse=True)
def empty_queue(client):
    yield
    backend = client.app.state.backend
    for job in backend.list(None, 100, 0)[0]:
        backend.delete(job.id)


def post(client, name: str, data: bytes, headers=A, **form):
    form.setdefault("target_faces", "100")
    return client.post("/v1/jobs", files={"file": (name, data)}, data=form, headers=headers)


@pytest.fixture(scope="module")
def sphere(meshes_dir) -> bytes:
    return (meshes_dir / SPHERE).read_bytes()


def test_health_ready_metrics(client):
    assert client.get("/healthz").json() == {"status": "ok"}
    ready = client.get("/readyz")
    assert ready.status_code == 200 and ready.json()["checks"]["queue"] == "ok"
    text = client.get("/metrics").text
    assert 'crossgen_jobs{state="queued"}' in text and "crossgen_queue_depth" in text


def test_create_get_list_cancel_delete(client, sphere):
    r = post(client, "sphere.obj", sphere, field="classical")
    assert r.status_code == 202, r.text
    job = r.json()
    assert r.headers["Location"] == f"/v1/jobs/{job['id']}"
    assert job["status"] == "queued" and job["input"] == {
        "name": "sphere.obj",
        "format": "obj",
        "bytes": len(sphere),
    }
    assert job["options"]["target_faces"] == 100 and job["options"]["field"] == "classical"
    assert client.get(job["links"]["self"], headers=A).json()["id"] == job["id"]
    ids = [post(client, "s.obj", sphere).json()["id"] for _ in range(2)]
    page = client.get("/v1/jobs?limit=2&offset=0", headers=A).json()
    assert page["total"] == 3 and [j["id"] for j in page["items"]] == ids[::-1]
    rest = client.get("/v1/jobs?limit=2&offset=2", headers=A).json()["items"]
    assert [j["id"] for j in rest] == [job["id"]]
    cancelled = client.post(f"/v1/jobs/{job['id']}/cancel", headers=A).json()
    assert cancelled["status"] == "cancelled" and cancelled["error"]["code"] == "cancelled"
    assert client.post(f"/v1/jobs/{job['id']}/cancel", headers=A).status_code == 409
    assert client.get("/v1/jobs?status=cancelled", headers=A).json()["total"] == 1
    assert client.delete(f"/v1/jobs/{job['id']}", headers=A).status_code == 204
    assert client.get(f"/v1/jobs/{job['id']}", headers=A).status_code == 404


def test_api_keys_isolate_owners(client, sphere):
    assert post(client, "s.obj", sphere, headers={}).status_code == 401
    r = post(client, "s.obj", sphere, headers={"Authorization": "Bearer wrong"})
    assert r.status_code == 401 and r.headers["WWW-Authenticate"] == "Bearer"
    job = post(client, "s.obj", sphere, headers=A).json()
    assert client.get(f"/v1/jobs/{job['id']}", headers=B).status_code == 404
    assert client.delete(f"/v1/jobs/{job['id']}", headers=B).status_code == 404
    assert client.get("/v1/jobs", headers=B).json()["total"] == 0
    assert client.get("/v1/jobs", headers=A).json()["total"] == 1
    assert client.get("/v1/jobs").status_code == 401


def test_idempotency_key_replays_and_conflicts(client, sphere):
    key = {**A, "Idempotency-Key": "retry-1"}
    first = post(client, "s.obj", sphere, headers=key)
    again = post(client, "s.obj", sphere, headers=key)
    assert first.status_code == again.status_code == 202
    assert again.json()["id"] == first.json()["id"]
    assert again.headers["Idempotent-Replayed"] == "true"
    other = post(client, "s.obj", sphere, headers=key, target_faces="200")
    assert other.status_code == 409
    assert client.get("/v1/jobs", headers=A).json()["total"] == 1


def test_queue_capacity_answers_429_with_retry_after(client, sphere):
    for _ in range(4):
        assert post(client, "s.obj", sphere).status_code == 202
    full = post(client, "s.obj", sphere)
    assert full.status_code == 429 and int(full.headers["Retry-After"]) >= 1
    assert "retry" in full.json()["detail"]


@pytest.mark.parametrize("case", sorted(BAD_UPLOADS))
def test_bad_uploads_are_refused_with_a_reason(client, case):
    name, make = BAD_UPLOADS[case]
    r = post(client, name, make())
    assert r.status_code in (415, 422), r.text
    assert isinstance(r.json()["detail"], str) and len(r.json()["detail"]) > 10
    assert client.get("/healthz").status_code == 200
    assert client.get("/v1/jobs", headers=A).json()["total"] == 0


def test_element_limit_and_options_give_422_with_reason(client):
    many = b"".join(b"v %d 0 0\n" % (i % 10) for i in range(21_000))  # 21k points > 20k limit
    r = post(client, "cloud.obj", many)
    assert r.status_code == 422 and "20000" in r.json()["detail"].replace(",", "")
    ply = b"ply\nformat ascii 1.0\nelement vertex 60000\nproperty float x\n"
    r = post(client, "big.ply", ply + b"property float y\nproperty float z\nend_header\n")
    assert r.status_code == 422 and "limit" in r.json()["detail"]
    r = post(client, "s.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", field="magic")
    assert r.status_code == 422


def test_point_cloud_with_the_classical_field_is_refused_at_once(client):
    cloud = b"".join(b"%d %d %d\n" % (i % 7, i % 5, i % 3) for i in range(200))
    r = post(client, "cloud.xyz", cloud, field="classical")
    assert r.status_code == 422 and "point cloud" in r.json()["detail"]
    assert client.get("/v1/jobs", headers=A).json()["total"] == 0


def test_oversize_upload_is_413_declared_or_streamed(client):
    big = b"v 0 0 0\n" * 40_000  # 320 kB > 200 kB cap
    assert post(client, "big.obj", big).status_code == 413

    def chunks():  # a multipart body without Content-Length, cut off by the server
        yield b'--bnd\r\nContent-Disposition: form-data; name="file"; filename="x.obj"\r\n\r\n'
        for _ in range(40):
            yield b"v 0 0 0\n" * 1250
        yield b"\r\n--bnd--\r\n"

    kind = {"Content-Type": "multipart/form-data; boundary=bnd"}
    r = client.post("/v1/jobs", content=chunks(), headers={**A, **kind})
    assert r.status_code == 413 and "limit" in r.json()["detail"]


def test_wrong_content_type_is_4xx(client, sphere):
    r = client.post("/v1/jobs", json={"file": "sphere.obj"}, headers=A)
    assert r.status_code == 422
    picture = BAD_UPLOADS["png_as_mesh"][1]()
    r = post(client, "picture.png", picture)
    assert r.status_code == 415 and "unsupported" in r.json()["detail"]
    r = post(client, "picture.obj", picture)  # the extension lies: the content is checked
    assert r.status_code in (415, 422) and r.json()["detail"]


def test_artifact_names_and_ids_are_checked(client, sphere):
    job = post(client, "s.obj", sphere).json()
    base = f"/v1/jobs/{job['id']}/artifacts"
    assert client.get(f"{base}/report.json", headers=A).status_code == 404  # not yet produced
    assert client.get(f"{base}/..%2F..%2Fjobs.sqlite", headers=A).status_code in (404, 422)
    assert client.get(f"{base}/secret.txt", headers=A).status_code == 422
    assert client.get("/v1/jobs/../../etc/passwd", headers=A).status_code == 404
    assert client.get("/v1/jobs/not-an-id", headers=A).status_code == 422
    assert client.get("/v1/jobs/j" + "0" * 24, headers=A).status_code == 404


def test_cors_allows_only_configured_origins(client):
    ok = client.options(
        "/v1/jobs", headers={"Origin": ORIGIN, "Access-Control-Request-Method": "POST"}
    )
    assert ok.headers.get("access-control-allow-origin") == ORIGIN
    evil = {"Origin": "https://evil.example", "Access-Control-Request-Method": "POST"}
    bad = client.options("/v1/jobs", headers=evil)
    assert "access-control-allow-origin" not in bad.headers


def test_generate_queues_a_sketch_job_and_refuses_non_images(client):
    r = client.post("/v1/generate", files={"file": ("s.txt", b"not an image")}, headers=A)
    assert r.status_code == 415 and "PNG" in r.json()["detail"]
    sketch = BAD_UPLOADS["png_as_mesh"][1]()
    r = client.post("/v1/generate", files={"file": ("s.png", sketch)}, headers=A)
    assert r.status_code == 202, r.text
    assert r.json()["kind"] == "generate" and r.json()["input"]["format"] == "png"
    r = client.post(
        "/v1/generate", files={"file": ("s.png", sketch)}, data={"steps": "0"}, headers=A
    )
    assert r.status_code == 422


def test_index_page_is_served(client):
    r = client.get("/")
    assert r.status_code == 200


def test_a_purged_job_is_404_with_the_reason(client, sphere):
    backend = client.app.state.backend
    job = post(client, "s.obj", sphere).json()
    assert client.post(f"/v1/jobs/{job['id']}/cancel", headers=A).status_code == 200
    finished = backend.get(job["id"]).finished_at
    keep = backend.settings.job_retention_s
    assert backend.purge_expired(now=finished + keep + 1) == [job["id"]]
    for url in (f"/v1/jobs/{job['id']}", f"/v1/jobs/{job['id']}/artifacts/report.json"):
        r = client.get(url, headers=A)
        assert r.status_code == 404, r.text
        assert f"purged {keep} s after it finished" in r.text
    assert client.post(f"/v1/jobs/{job['id']}/cancel", headers=A).status_code == 404
    assert client.delete(f"/v1/jobs/{job['id']}", headers=A).status_code == 404
    assert job["id"] not in {j["id"] for j in client.get("/v1/jobs", headers=A).json()["items"]}
