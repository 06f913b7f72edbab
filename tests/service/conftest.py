"""Fixtures of the service tests: a real redis-server, settings per backend, live servers.

Every backend-facing test is parametrised over ``embedded`` and ``redis``. The
redis-server is started on a free loopback port for the session and flushed
before each test. Live servers are real processes (``python -m service.cli``
and, for redis, ``python -m service.cli_worker``) talking HTTP on loopback.
"""

from __future__ import annotations

import time
from pathlib import Path

import httpx
import pytest

from service.config import Settings
from service.launch import Stack, start_redis

ROOT = Path(__file__).resolve().parents[2]
SPHERE = "primitive/meshes__sphere.obj"  # 1280 faces, watertight
BUNNY = "organic/libigl-tests-data__bunny_small.off"


def wait_until(predicate, timeout: float, what: str, every: float = 0.1):
    """Poll ``predicate`` until it returns a truthy value; fail the test after ``timeout``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(every)
    pytest.fail(f"timed out after {timeout} s waiting for {what}")


@pytest.fixture(scope="session")
def redis_url(tmp_path_factory) -> str:
    """URL of a redis-server started for this test session."""
    try:
        proc, url = start_redis(tmp_path_factory.mktemp("redis"))
    except RuntimeError as exc:
        pytest.fail(str(exc))
    yield url
    proc.terminate()
    proc.wait(10)


@pytest.fixture(params=["embedded", "redis"])
def backend_name(request) -> str:
    """Each backend-facing test runs once per queue backend."""
    return request.param


def make_settings(backend_name: str, data_dir: Path, redis_url: str | None, **kw) -> Settings:
    """Settings for ``backend_name`` with a private data folder (redis: flushed database)."""
    if backend_name == "redis":
        import redis

        redis.Redis.from_url(redis_url).flushdb()
        kw.setdefault("redis_url", redis_url)
    return Settings(queue=backend_name, data_dir=data_dir, warmup=False, **kw)


@pytest.fixture
def settings(backend_name, tmp_path, request) -> Settings:
    """Settings of the backend under test (redis URL resolved lazily)."""
    url = request.getfixturevalue("redis_url") if backend_name == "redis" else None
    return make_settings(backend_name, tmp_path / "data", url, lease_s=1.0, max_active_jobs=5)


class LiveServer(Stack):
    """A :class:`service.launch.Stack` whose start failure fails the test with its logs."""

    def start(self, timeout_s: float = 90.0) -> LiveServer:
        try:
            return super().start(timeout_s)
        except RuntimeError as exc:
            pytest.fail(str(exc))


@pytest.fixture
def live_factory(backend_name, tmp_path, request):
    """Build live servers for the backend under test; all are stopped at teardown."""
    servers: list[LiveServer] = []
    url = request.getfixturevalue("redis_url") if backend_name == "redis" else None

    def make(rq_workers: int = 1, share: LiveServer | None = None, **kw) -> LiveServer:
        """A server; with ``share``, on the same job table (folder, or Redis unflushed)."""
        kw.setdefault("workers", 1)
        if share is not None:
            settings = share.settings.model_copy(update=kw)
        else:
            settings = make_settings(backend_name, tmp_path / f"data{len(servers)}", url, **kw)
        server = LiveServer(
            settings, rq_workers=rq_workers, log_dir=tmp_path / f"logs{len(servers)}"
        )
        servers.append(server)
        return server

    yield make
    for server in servers:
        server.kill()


def submit(url: str, path: Path, headers: dict | None = None, **options) -> httpx.Response:
    """POST one upload to /v1/jobs with form options."""
    data = {k: str(v).lower() if isinstance(v, bool) else str(v) for k, v in options.items()}
    with open(path, "rb") as fh:
        return httpx.post(
            f"{url}/v1/jobs",
            files={"file": (Path(path).name, fh)},
            data=data,
            headers=headers or {},
            timeout=60,
        )


def wait_job(url: str, job_id: str, timeout: float = 120, headers: dict | None = None) -> dict:
    """Poll a job until it reaches a final state; its JSON."""

    def final():
        body = httpx.get(f"{url}/v1/jobs/{job_id}", headers=headers or {}, timeout=10).json()
        return body if body["status"] in ("succeeded", "failed", "cancelled") else None

    return wait_until(final, timeout, f"job {job_id}", every=0.2)
