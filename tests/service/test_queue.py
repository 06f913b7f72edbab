"""The backend interface, run against both real backends (SQLite WAL and Redis + rq)."""

from __future__ import annotations

import time

import pytest

from service.queue import open_backend
from service.queue.base import (
    ARTIFACT_NAMES,
    IdempotencyConflict,
    JobActive,
    JobRecord,
    JobStatus,
    QueueFull,
    new_job_id,
)


@pytest.fixture
def backend(settings):
    b = open_backend(settings)
    yield b
    b.close()


def queued(backend, owner: str = "", key: str | None = None, digest: str = "h") -> JobRecord:
    job = JobRecord(
        id=new_job_id(),
        owner=owner,
        input_name="x.obj",
        input_format="obj",
        idempotency_key=key,
        request_hash=digest,
    )
    return backend.submit(job, b"v 0 0 0\n")


def test_job_ids_are_random_and_url_safe():
    ids = {new_job_id() for _ in range(1000)}
    assert len(ids) == 1000
    assert all(len(i) == 25 and i[0] == "j" and int(i[1:], 16) >= 0 for i in ids)


def test_submit_get_and_list_newest_first_per_owner(backend):
    a = [queued(backend, owner="a") for _ in range(3)]
    b = queued(backend, owner="b")
    assert backend.get(a[0].id).status == JobStatus.queued
    page, total = backend.list("a", limit=2, offset=0)
    assert total == 3 and [j.id for j in page] == [a[2].id, a[1].id]
    page, _ = backend.list("a", limit=2, offset=2)
    assert [j.id for j in page] == [a[0].id]
    everyone, total = backend.list(None, limit=10, offset=0)
    assert total == 4 and b.id in {j.id for j in everyone}
    assert backend.get("j" + "0" * 24) is None


def test_a_job_is_claimed_once_and_counts_an_attempt(backend):
    job = queued(backend)
    first = backend.claim_id(job.id, "w1")
    assert first is not None and first.status == JobStatus.running and first.attempts == 1
    assert backend.claim_id(job.id, "w2") is None
    assert backend.counts()["running"] == 1 and backend.counts()["queued"] == 0


def test_only_the_holding_worker_reports_and_finishes(backend):
    job = queued(backend)
    backend.claim_id(job.id, "w1")
    assert backend.report(job.id, "w2", "field", 0.5).stage == "starting"
    assert backend.report(job.id, "w1", "field", 0.5).stage == "field"
    backend.complete(job.id, "w2", JobStatus.failed, error=("x", "y"))
    assert backend.get(job.id).status == JobStatus.running
    done = backend.complete(job.id, "w1", JobStatus.succeeded, timings={"field": 0.3})
    assert done.status == JobStatus.succeeded and done.progress == 1.0
    assert done.timings["field"] == 0.3 and done.timings["total_s"] >= 0
    hist = backend.stage_histogram()["field"]
    # 0.3 s falls in the 0.5 bucket and every bucket above it (cumulative counts)
    assert hist["count"] == 1 and hist["buckets"][2] == 0 and hist["buckets"][3] == 1


def test_idempotency_key_returns_the_first_job_or_conflicts(backend):
    first = queued(backend, owner="a", key="k1", digest="same")
    again = queued(backend, owner="a", key="k1", digest="same")
    assert again.id == first.id
    other_owner = queued(backend, owner="b", key="k1", digest="same")
    assert other_owner.id != first.id
    with pytest.raises(IdempotencyConflict):
        queued(backend, owner="a", key="k1", digest="different")
    assert backend.list("a", 10, 0)[1] == 1


def test_capacity_counts_queued_and_running(backend, settings):
    jobs = [queued(backend) for _ in range(settings.max_active_jobs)]
    with pytest.raises(QueueFull):
        queued(backend)
    backend.claim_id(jobs[0].id, "w")
    backend.complete(jobs[0].id, "w", JobStatus.succeeded, timings={})
    queued(backend)  # a finished job frees a slot


def test_cancel_queued_at_once_and_running_by_request(backend):
    a, b = queued(backend), queued(backend)
    assert backend.cancel(a.id).status == JobStatus.cancelled
    assert backend.claim_id(a.id, "w") is None
    backend.claim_id(b.id, "w")
    running = backend.cancel(b.id)
    assert running.status == JobStatus.running and running.cancel_requested


def test_lost_job_is_requeued_then_failed_worker_lost(backend, settings):
    job = queued(backend)
    assert settings.max_attempts == 2
    backend.claim_id(job.id, "w1")
    assert backend.reap() == []  # heartbeat is fresh
    time.sleep(settings.lease_s + 0.2)
    assert backend.reap() == [job.id]
    assert backend.get(job.id).status == JobStatus.queued
    backend.claim_id(job.id, "w2")
    assert backend.release_worker("w2") == [job.id]
    lost = backend.get(job.id)
    assert lost.status == JobStatus.failed and lost.error_code == "worker_lost"
    assert lost.attempts == 2


def test_give_back_does_not_count_the_attempt(backend):
    job = queued(backend)
    backend.claim_id(job.id, "w1")
    back = backend.give_back(job.id, "w1")
    assert back.status == JobStatus.queued and back.attempts == 0


def test_delete_refuses_running_and_removes_artifacts(backend, tmp_path):
    job = queued(backend)
    backend.claim_id(job.id, "w")
    with pytest.raises(JobActive):
        backend.delete(job.id)
    out = tmp_path / "out"
    out.mkdir()
    (out / "report.json").write_text("{}")
    (out / "secret.txt").write_text("not an artifact")
    sizes = backend.artifacts.put_outputs(job.id, out)
    assert sizes == {"report.json": 2}
    assert backend.artifacts.read(job.id, "secret.txt") is None
    backend.complete(job.id, "w", JobStatus.succeeded, timings={}, artifacts=sizes)
    assert backend.artifacts.read(job.id, "report.json") is not None
    assert backend.delete(job.id)
    assert backend.get(job.id) is None
    assert backend.artifacts.read(job.id, "report.json") is None


def test_outputs_are_published_all_at_once(backend, tmp_path):
    # readers see the full set from one attempt: a second attempt replaces it wholesale
    job = queued(backend)
    for attempt, names in enumerate([ARTIFACT_NAMES[:3], ARTIFACT_NAMES[3:4]]):
        out = tmp_path / f"out{attempt}"
        out.mkdir()
        for n in names:
            (out / n).write_bytes(n.encode())
        backend.artifacts.put_outputs(job.id, out)
    present = [n for n in ARTIFACT_NAMES if backend.artifacts.read(job.id, n) is not None]
    assert present == list(ARTIFACT_NAMES[3:4])


def test_redis_backend_can_keep_artifacts_on_a_shared_path(redis_url, tmp_path):
    from service.artifacts import PathStore
    from tests.service.conftest import make_settings

    settings = make_settings("redis", tmp_path / "shared", redis_url, artifact_store="path")
    backend = open_backend(settings)
    assert isinstance(backend.artifacts, PathStore)
    job = queued(backend)
    assert (tmp_path / "shared" / "inputs" / job.id / "input.obj").is_file()
    backend.close()


def test_redis_artifacts_expire_and_respect_the_size_cap(redis_url, tmp_path):
    from service.artifacts import ArtifactTooLarge
    from tests.service.conftest import make_settings

    settings = make_settings(
        "redis", tmp_path / "d", redis_url, artifact_ttl_s=120, artifact_max_bytes=2048
    )
    backend = open_backend(settings)
    job = queued(backend)
    out = tmp_path / "out"
    out.mkdir()
    (out / "report.json").write_bytes(b"{}" * 512)  # 1 KiB: fits
    assert backend.artifacts.put_outputs(job.id, out) == {"report.json": 1024}
    assert 0 < backend.client.ttl(f"crossgen:artifact:{job.id}:report.json") <= 120
    (out / "quad_mesh.obj").write_bytes(b"v 0 0 0\n" * 200)  # 1.6 KiB more: over the cap
    with pytest.raises(ArtifactTooLarge):
        backend.artifacts.put_outputs(job.id, out)
    assert backend.artifacts.read(job.id, "quad_mesh.obj") is None
    backend.close()


def _finish_with_report(backend, tmp_path, status=JobStatus.succeeded) -> JobRecord:
    job = queued(backend, key=new_job_id())
    backend.claim_id(job.id, "w")
    out = tmp_path / job.id
    out.mkdir()
    (out / "report.json").write_text("{}")
    sizes = backend.artifacts.put_outputs(job.id, out)
    return backend.complete(job.id, "w", status, timings={}, artifacts=sizes)


def test_finished_jobs_are_purged_after_the_retention_with_their_files(backend, tmp_path):
    keep = backend.settings.job_retention_s
    assert keep == backend.settings.artifact_ttl_s  # job_ttl_s unset: the artifacts' retention
    done = _finish_with_report(backend, tmp_path)
    failed = _finish_with_report(backend, tmp_path, JobStatus.failed)
    waiting = queued(backend)
    running = queued(backend)
    backend.claim_id(running.id, "w")
    t = done.finished_at
    assert backend.purge_expired(now=t + keep - 5) == []  # still inside the retention
    assert backend.get(done.id).status == JobStatus.succeeded
    purged = backend.purge_expired(now=max(t, failed.finished_at) + keep + 1)
    assert sorted(purged) == sorted([done.id, failed.id])
    for job in (done, failed):
        assert backend.get(job.id) is None
        assert backend.artifacts.read(job.id, "report.json") is None
    # queued and running jobs are never purged; indexes and counts forget the purged ones
    assert backend.get(waiting.id).status == JobStatus.queued
    assert backend.get(running.id).status == JobStatus.running
    page, total = backend.list(None, 10, 0)
    assert total == 2 and {j.id for j in page} == {waiting.id, running.id}
    assert backend.list(None, 10, 0, status="succeeded")[1] == 0
    assert backend.counts() == {
        "queued": 1,
        "running": 1,
        "succeeded": 0,
        "failed": 0,
        "cancelled": 0,
    }
    # the Idempotency-Key of a purged job is free again: a retry makes a new job
    again = queued(backend, key=done.idempotency_key)
    assert again.id != done.id and again.status == JobStatus.queued
    assert backend.purge_expired(now=t + 10 * keep) == []  # nothing finished is left


def test_a_job_finished_longer_ago_than_job_ttl_s_is_gone(backend_name, tmp_path, request):
    # a real wait: job_ttl_s=1 s, the reaper pass (workers and API call reap) purges it
    from tests.service.conftest import make_settings

    url = request.getfixturevalue("redis_url") if backend_name == "redis" else None
    settings = make_settings(backend_name, tmp_path / "data", url, job_ttl_s=1)
    backend = open_backend(settings)
    try:
        job = _finish_with_report(backend, tmp_path)
        if backend_name == "redis":  # the record itself carries the TTL in Redis
            assert 0 < backend.client.pttl(f"crossgen:job:{job.id}") <= 1000
            assert 0 < backend.client.pttl(f"crossgen:idem::{job.idempotency_key}") <= 1000
        backend.reap()
        assert backend.get(job.id) is not None
        time.sleep(1.3)
        backend.reap()
        assert backend.get(job.id) is None
        assert backend.artifacts.read(job.id, "report.json") is None
        assert backend.counts()["succeeded"] == 0
    finally:
        backend.close()


def test_redis_records_of_an_older_version_get_their_ttl_and_are_purged(redis_url, tmp_path):
    # finished records as versions before job TTLs wrote them: no TTL, no purge index entry
    from tests.service.conftest import make_settings

    settings = make_settings("redis", tmp_path / "d", redis_url)
    backend = open_backend(settings)
    try:
        old = _finish_with_report(backend, tmp_path)
        recent = _finish_with_report(backend, tmp_path)
        old.finished_at = 1.0  # finished long ago
        for job in (old, recent):
            backend.client.set(f"crossgen:job:{job.id}", job.to_json())  # no TTL
            backend.client.zrem("crossgen:finished", job.id)
            backend.client.hdel("crossgen:finished:owner", job.id)
            assert backend.client.ttl(f"crossgen:job:{job.id}") == -1
        keep = settings.job_retention_s
        # the first purge indexes both; only `old` is past the retention
        now = recent.finished_at + keep - 5
        assert backend.purge_expired(now=now) == [old.id]
        assert backend.get(old.id) is None
        assert 0 < backend.client.ttl(f"crossgen:job:{recent.id}") <= keep
        assert backend.purge_expired(now=recent.finished_at + keep + 1) == [recent.id]
        assert backend.counts()["succeeded"] == 0 and backend.list(None, 10, 0)[1] == 0
    finally:
        backend.close()
