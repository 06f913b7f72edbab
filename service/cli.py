"""cli.py: ``crossgen serve``, the API plus (embedded backend) its worker processes.

Command-line flags override the matching ``CROSSGEN_*`` variables and are
passed on to the workers through the environment. Workers are separate
processes (``python -m service.worker``) watched by a thread of the server: one
that dies has its jobs re-queued at once and is started again, so neither a
crashing job nor a killed worker takes the API down.
"""

from __future__ import annotations

import argparse
import logging
import os
import subprocess
import sys
import threading
import time

log = logging.getLogger("crossgen.service.serve")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``crossgen serve``."""
    p.add_argument("--host", default=os.environ.get("CROSSGEN_HOST", "127.0.0.1"))
    p.add_argument("--port", type=int, default=int(os.environ.get("CROSSGEN_PORT", "8000")))
    p.add_argument("--queue", choices=["embedded", "redis"], help="overrides CROSSGEN_QUEUE")
    p.add_argument("--data-dir", help="overrides CROSSGEN_DATA_DIR")
    p.add_argument("--redis-url", help="overrides CROSSGEN_REDIS_URL")
    p.add_argument("--workers", type=int, help="embedded worker processes (CROSSGEN_WORKERS)")
    p.add_argument("--log-level", default="info")


class WorkerPool:
    """Keeps ``count`` embedded worker processes alive; re-queues the jobs of dead ones."""

    def __init__(self, count: int, backend) -> None:
        self.count, self.backend = count, backend
        self.procs: list[subprocess.Popen] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._watch, name="workers", daemon=True)

    def _spawn(self) -> subprocess.Popen:
        return subprocess.Popen([sys.executable, "-m", "service.worker"], env=os.environ.copy())

    def start(self) -> None:
        """Start the workers and the watcher thread."""
        self.procs = [self._spawn() for _ in range(self.count)]
        self._thread.start()

    def _watch(self) -> None:
        import socket

        while not self._stop.wait(0.5):
            for i, proc in enumerate(self.procs):
                if proc.poll() is None or self._stop.is_set():
                    continue
                lost = self.backend.release_worker(f"{socket.gethostname()}:{proc.pid}")
                log.warning("worker %d exited (%s); jobs back: %s", proc.pid, proc.returncode, lost)
                self.procs[i] = self._spawn()

    def stop(self, grace_s: float = 10.0) -> None:
        """SIGTERM every worker (each hands its job back), then SIGKILL stragglers."""
        self._stop.set()
        for proc in self.procs:
            if proc.poll() is None:
                proc.terminate()
        deadline = time.monotonic() + grace_s
        for proc in self.procs:
            try:
                proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()


def main(args: argparse.Namespace) -> int:
    """Serve the API until interrupted."""
    for flag, var in (
        ("queue", "QUEUE"),
        ("data_dir", "DATA_DIR"),
        ("redis_url", "REDIS_URL"),
        ("workers", "WORKERS"),
    ):
        value = getattr(args, flag)
        if value is not None:
            os.environ[f"CROSSGEN_{var}"] = str(value)
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(name)s %(message)s")
    import uvicorn
    from pydantic import ValidationError

    from service.app import create_app
    from service.config import get_settings

    get_settings.cache_clear()
    try:
        settings = get_settings()
    except ValidationError as exc:
        raise ValueError(f"bad CROSSGEN_* setting: {exc.errors()[0]['msg']}") from None
    os.environ["CROSSGEN_DATA_DIR"] = str(settings.data_dir.resolve())
    app = create_app(settings)
    pool = None
    if settings.queue == "embedded" and settings.workers > 0:
        pool = WorkerPool(settings.workers, app.state.backend)
        pool.start()
    try:
        uvicorn.run(app, host=args.host, port=args.port, log_level=args.log_level)
    finally:
        if pool is not None:
            pool.stop()
    return 0


if __name__ == "__main__":  # `python -m service.cli`, same as `crossgen serve`
    _p = argparse.ArgumentParser(prog="crossgen serve")
    add_arguments(_p)
    raise SystemExit(main(_p.parse_args()))
