"""Fixtures of the service tests: a real redis-server, settings per backend, live servers.

Every backend-facing test is parametrised over ``embedded`` and ``redis``. The
redis-server is started on a free loopback port for the session and flushed
before each test. Live servers are real processes (``python -m service.cli``
and, for redis, ``python -m service.cli_worker``) talking HTTP on loopback.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from service.config import Settings

ROOT = Path(__file__).resolve().parents[2]
SPHERE = "primitive/meshes__sphere.obj"  # 1280 faces, watertight
BUNNY = "organic/libigl-tests-data__bunny_small.off"


def free_port() -> int:
    """A TCP port on 127.0.0.1 nobody listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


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
    exe = shutil.which("redis-server")
    if exe is None:
        pytest.fail("redis-server is not installed (apt-get install -y redis-server)")
    port = free_port()
    folder = tmp_path_factory.mktemp("redis")
    proc = subprocess.Popen(
        [exe, "--port", str(port), "--bind", "127.0.0.1", "--save", "", "--appendonly", "no"],
        cwd=folder,
        stdout=subprocess.DEVNULL,
    )
    import redis

    client = redis.Redis(port=port)

    def up() -> bool:
        try:
            return bool(client.ping())
        except redis.ConnectionError:
            return False

    wait_until(up, 10, "redis-server")
    yield f"redis://127.0.0.1:{port}/0"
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


def env_of(settings: Settings) -> dict[str, str]:
    """The CROSSGEN_* environment that reproduces ``settings`` in a child process."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("CROSSGEN_")}
    for name, value in settings.model_dump().items():
        if value is None:
            continue
        if isinstance(value, list):
            value = ",".join(value)
        env[f"CROSSGEN_{name.upper()}"] = str(value)
    env["PYTHONPATH"] = str(ROOT)
    return env


class LiveServer:
    """`crossgen serve` (plus `crossgen worker` processes for redis) on a free port."""

    def __init__(self, settings: Settings, rq_workers: int = 1, log_dir: Path | None = None):
        self.settings, self.rq_workers = settings, rq_workers
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.log_dir = log_dir or settings.data_dir
        self.api: subprocess.Popen | None = None
        self.workers: list[subprocess.Popen] = []

    def _spawn(self, args: list[str], log_name: str) -> subprocess.Popen:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        log = open(self.log_dir / log_name, "ab")  # noqa: SIM115 - closed with the process
        return subprocess.Popen(
            [sys.executable, "-m", *args],
            env=env_of(self.settings),
            cwd=ROOT,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )

    def start(self) -> LiveServer:
        """Start the API (and workers) and wait for /readyz."""
        self.api = self._spawn(
            ["service.cli", "--port", str(self.port), "--log-level", "warning"], "api.log"
        )
        if self.settings.queue == "redis":
            for _ in range(self.rq_workers):
                self.start_worker()
        wait_until(self._ready, 60, f"{self.url}/readyz")
        return self

    def start_worker(self) -> subprocess.Popen:
        """One more rq worker (redis backend)."""
        proc = self._spawn(["service.cli_worker"], f"worker{len(self.workers)}.log")
        self.workers.append(proc)
        return proc

    def _ready(self) -> bool:
        if self.api.poll() is not None:
            pytest.fail(f"server exited with {self.api.returncode}: {self.logs()}")
        try:
            return httpx.get(f"{self.url}/readyz", timeout=2).status_code == 200
        except httpx.HTTPError:
            return False

    def logs(self) -> str:
        """The tail of the server's logs (for failure messages)."""
        parts = [p.read_text(errors="replace")[-3000:] for p in self.log_dir.glob("*.log")]
        return "\n".join(parts)

    def kill(self) -> None:
        """SIGKILL the API (its embedded workers follow) and the rq workers."""
        for proc in [self.api, *self.workers]:
            if proc is not None and proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(10)
        self.workers = []

    def stop(self) -> None:
        """Graceful stop (SIGTERM), then SIGKILL what is left."""
        for proc in [self.api, *self.workers]:
            if proc is not None and proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for proc in [self.api, *self.workers]:
            if proc is None:
                continue
            try:
                proc.wait(15)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(10)
        self.workers = []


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
