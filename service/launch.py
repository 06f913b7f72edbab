"""launch.py: start a whole service stack as real processes (tests, load benchmark).

:class:`Stack` runs ``python -m service.cli`` (the API, with embedded workers)
and, for the redis backend, ``python -m service.cli_worker`` processes, all
configured by the ``CROSSGEN_*`` environment built from one :class:`Settings`.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

from service.config import Settings

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    """A TCP port on 127.0.0.1 nobody listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def env_of(settings: Settings) -> dict[str, str]:
    """The environment that reproduces ``settings`` in a child process."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("CROSSGEN_")}
    for name, value in settings.model_dump().items():
        if value is None:
            continue
        if isinstance(value, list):
            value = ",".join(value)
        env[f"CROSSGEN_{name.upper()}"] = str(value)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    return env


class Stack:
    """The API on a free loopback port plus ``rq_workers`` rq workers (redis backend)."""

    def __init__(self, settings: Settings, rq_workers: int = 1, log_dir: Path | None = None):
        self.settings, self.rq_workers = settings, rq_workers
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.log_dir = Path(log_dir or settings.data_dir)
        self.api: subprocess.Popen | None = None
        self.workers: list[subprocess.Popen] = []

    def _spawn(self, args: list[str], log_name: str) -> subprocess.Popen:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        with open(self.log_dir / log_name, "ab") as log:
            return subprocess.Popen(
                [sys.executable, "-m", *args],
                env=env_of(self.settings),
                cwd=ROOT,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )

    def start(self, timeout_s: float = 60.0) -> Stack:
        """Start the API (and workers); return once /readyz answers 200."""
        self.api = self._spawn(
            ["service.cli", "--port", str(self.port), "--log-level", "warning"], "api.log"
        )
        if self.settings.queue == "redis":
            for _ in range(self.rq_workers):
                self.start_worker()
        deadline = time.monotonic() + timeout_s
        while not self._ready():
            if self.api.poll() is not None:
                raise RuntimeError(f"server exited with {self.api.returncode}: {self.logs()}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"server not ready after {timeout_s} s: {self.logs()}")
            time.sleep(0.1)
        return self

    def start_worker(self) -> subprocess.Popen:
        """One more rq worker (redis backend)."""
        proc = self._spawn(["service.cli_worker"], f"worker{len(self.workers)}.log")
        self.workers.append(proc)
        return proc

    def _ready(self) -> bool:
        try:
            with urllib.request.urlopen(f"{self.url}/readyz", timeout=2) as r:
                return r.status == 200
        except (urllib.error.URLError, OSError):
            return False

    def logs(self) -> str:
        """The tail of every log of the stack."""
        parts = [p.read_text(errors="replace")[-3000:] for p in self.log_dir.glob("*.log")]
        return "\n".join(parts)

    def _procs(self) -> list[subprocess.Popen]:
        return [p for p in [self.api, *self.workers] if p is not None]

    def kill(self) -> None:
        """SIGKILL the API (its embedded workers follow) and the rq workers."""
        for proc in self._procs():
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(10)
        self.workers = []

    def stop(self, grace_s: float = 15.0) -> None:
        """SIGTERM everything, then SIGKILL what is still running after ``grace_s``."""
        procs = self._procs()
        for proc in procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for proc in procs:
            try:
                proc.wait(grace_s)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(10)
        self.workers = []


def start_redis(folder: Path, timeout_s: float = 10.0) -> tuple[subprocess.Popen, str]:
    """A private redis-server (no persistence) on a free loopback port; (process, URL)."""
    import shutil

    import redis

    exe = shutil.which("redis-server")
    if exe is None:
        raise RuntimeError("redis-server is not installed (apt-get install -y redis-server)")
    port = free_port()
    args = [exe, "--port", str(port), "--bind", "127.0.0.1", "--save", "", "--appendonly", "no"]
    proc = subprocess.Popen(args, cwd=folder, stdout=subprocess.DEVNULL)
    client, deadline = redis.Redis(port=port), time.monotonic() + timeout_s
    while True:
        try:
            client.ping()
            break
        except redis.ConnectionError:
            if proc.poll() is not None or time.monotonic() > deadline:
                proc.kill()
                raise RuntimeError("redis-server did not start") from None
            time.sleep(0.05)
    client.close()
    return proc, f"redis://127.0.0.1:{port}/0"
