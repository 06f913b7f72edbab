"""service.py: `crossgen bench service`, a bounded load test of the REST service on loopback.

For each queue backend a full stack is started as real processes (API plus
two workers; a private redis-server for the redis backend). Eight client
threads submit 40 jobs in total (a 1,000-triangle analytic ellipsoid, classical
field, 100 quads, no previews) and poll each to its end. Reported per backend:
jobs that succeeded, lost or duplicated, latency (submit to final state) p50 and
p95, and throughput (jobs per second of wall time).
"""

from __future__ import annotations

import argparse
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

# imported here so that `crossgen bench` skips this suite without the service extra
from service.client import Client
from service.config import Settings
from service.launch import Stack, start_redis

BACKENDS = ("embedded", "redis")
JOB_DEADLINE_S = 300.0  # a job not finished by then counts as lost


def add_arguments(p: argparse.ArgumentParser) -> None:
    """No suite-specific arguments (`--quick` halves the load)."""
    return None


def _client(url: str, body: bytes, count: int, out: list, lock: threading.Lock) -> None:
    client = Client(url)
    for _ in range(count):
        t0 = time.perf_counter()
        job = client.submit(
            body, "ellipsoid.obj", field="classical", target_faces=100, previews=False
        )
        try:
            job = client.wait(job["id"], timeout_s=JOB_DEADLINE_S)
        except TimeoutError:
            job["status"] = "lost"
        with lock:
            out.append((job["id"], job["status"], job["attempts"], time.perf_counter() - t0))


def load_test(backend: str, jobs: int = 40, clients: int = 8, workers: int = 2) -> dict:
    """Run ``jobs`` jobs from ``clients`` threads against a fresh stack; one result row."""
    from crossgen import analytic, io

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        shape = analytic.make_shape("ellipsoid", faces=1000, seed=0)
        io.save_obj(tmp / "ellipsoid.obj", shape.V, shape.F)
        body = (tmp / "ellipsoid.obj").read_bytes()
        redis_proc, extra = None, {}
        if backend == "redis":
            redis_proc, extra["redis_url"] = start_redis(tmp)
        settings = Settings(queue=backend, data_dir=tmp / "data", workers=workers, **extra)
        stack = Stack(settings, rq_workers=workers, log_dir=tmp / "logs")
        try:
            stack.start(timeout_s=120)
            # let the workers finish their warm-up job before the clock starts
            _client(stack.url, body, 1, [], threading.Lock())
            results: list = []
            lock = threading.Lock()
            per = [jobs // clients + (i < jobs % clients) for i in range(clients)]
            threads = [
                threading.Thread(target=_client, args=(stack.url, body, n, results, lock))
                for n in per
            ]
            t0 = time.perf_counter()
            for t in threads:
                t.start()
            for t in threads:
                t.join()
            wall = time.perf_counter() - t0
            listed = Client(stack.url).get_json("/v1/jobs?limit=100")["total"]
        finally:
            stack.stop()
            if redis_proc is not None:
                redis_proc.terminate()
                redis_proc.wait(10)
    lat = np.array([r[3] for r in results])
    ids = [r[0] for r in results]
    return {
        "backend": backend,
        "jobs": jobs,
        "clients": clients,
        "workers": workers,
        "succeeded": sum(r[1] == "succeeded" for r in results),
        "lost": sum(r[1] == "lost" for r in results) + jobs - len(results),
        "duplicated": len(ids) - len(set(ids)),
        "reruns": sum(r[2] != 1 for r in results),
        "listed": listed - 1,  # minus the warm-up job
        "p50_s": float(np.percentile(lat, 50)),
        "p95_s": float(np.percentile(lat, 95)),
        "jobs_per_s": jobs / wall,
        "wall_s": wall,
    }


def run(args: argparse.Namespace) -> list[dict]:
    """One row per backend (`--quick`: 16 jobs from 4 clients)."""
    jobs, clients = (16, 4) if getattr(args, "quick", False) else (40, 8)
    return [load_test(b, jobs=jobs, clients=clients) for b in BACKENDS]
