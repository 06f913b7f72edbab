"""Durability for real: SIGKILLed workers, killed servers, crashing and overlong jobs.

Each test runs against both backends with real processes: the job must end
succeeded (re-queued and finished) or failed with a reason, never stay running.
"""

from __future__ import annotations

import os
import signal
from pathlib import Path

import httpx

from service.queue import open_backend
from tests.service.conftest import BUNNY, submit, wait_job, wait_until


def running_job(server, job_id: str) -> dict:
    def check():
        body = httpx.get(f"{server.url}/v1/jobs/{job_id}").json()
        return body if body["status"] == "running" and body["stage"] != "starting" else None

    return wait_until(check, 120, f"job {job_id} to run")


def worker_pid(server, job_id: str) -> int:
    backend = open_backend(server.settings)
    try:
        return int(backend.get(job_id).worker.rsplit(":", 1)[1])
    finally:
        backend.close()


def children(pid: int) -> list[int]:
    text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    return [int(p) for p in text.split()]


def test_sigkilled_worker_job_is_requeued_and_finishes(live_factory, meshes_dir):
    server = live_factory(lease_s=2.0, max_attempts=2).start()
    job = submit(server.url, meshes_dir / BUNNY, field="classical", target_faces=1500).json()
    running_job(server, job["id"])
    os.kill(worker_pid(server, job["id"]), signal.SIGKILL)
    if server.settings.queue == "redis":
        server.start_worker()  # what a process supervisor (compose restart policy) does
    done = wait_job(server.url, job["id"], timeout=120)
    assert done["status"] == "succeeded", done["error"]
    assert done["attempts"] == 2
    report = httpx.get(f"{server.url}/v1/jobs/{job['id']}/artifacts/report.json")
    assert report.status_code == 200 and report.json()["counts"]["quads"] > 0


def test_restarted_server_finishes_queued_and_interrupted_jobs(live_factory, meshes_dir):
    first = live_factory(lease_s=2.0).start()
    ids = [
        submit(
            first.url, meshes_dir / BUNNY, field="classical", target_faces=1500, previews=p
        ).json()["id"]
        for p in (True, False)
    ]
    running_job(first, ids[0])
    first.kill()  # API and workers, mid-job
    second = live_factory(share=first).start()
    for job_id in ids:
        done = wait_job(second.url, job_id, timeout=120)
        assert done["status"] == "succeeded", done["error"]
    assert wait_job(second.url, ids[0])["attempts"] == 2  # interrupted once, then finished
    counts = httpx.get(f"{second.url}/metrics").text
    assert 'crossgen_jobs{state="succeeded"} 2.0' in counts


def test_crashing_job_and_overlong_job_fail_cleanly(live_factory, meshes_dir):
    server = live_factory(job_timeout_s=3.0).start()
    crash = submit(server.url, meshes_dir / BUNNY, field="classical", target_faces=1500)
    crash = crash.json()
    running_job(server, crash["id"])
    pid = worker_pid(server, crash["id"])
    kids = wait_until(lambda: children(pid), 10, "the job process")
    os.kill(kids[0], signal.SIGSEGV)  # a crash inside the job
    failed = wait_job(server.url, crash["id"])
    assert failed["status"] == "failed" and failed["error"]["code"] == "internal_error"
    assert "died" in failed["error"]["message"]
    # a 100k-face mesh at 50k quads takes well over the 3 s limit even on an idle machine
    big = meshes_dir / "organic/meshes__skull.obj"
    slow = submit(server.url, big, field="classical", target_faces=50_000).json()
    late = wait_job(server.url, slow["id"], timeout=60)
    assert late["status"] == "failed" and late["error"]["code"] == "timeout"
    assert httpx.get(f"{server.url}/healthz").status_code == 200
    assert children(pid) == []  # nothing left running in the worker
