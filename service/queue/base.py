"""base.py: the job record, its state transitions and the backend interface.

A job moves ``queued -> running -> succeeded | failed | cancelled``. Every
transition is a pure function on a :class:`JobRecord` defined here once; each
backend only applies them atomically (SQLite ``BEGIN IMMEDIATE``, Redis
``WATCH``/``MULTI``), so both backends obey the same rules:

- a job is claimed only from ``queued``; a claim counts an attempt;
- only the worker holding a job may report on it or finish it, so a worker
  whose job was reaped cannot overwrite the new attempt;
- a running job whose heartbeat is older than the lease is re-queued while it
  has attempts left, else failed with ``worker_lost``: never stuck in running.
"""

from __future__ import annotations

import json
import secrets
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from enum import StrEnum
from pathlib import Path

from crossgen.pipeline import ARTIFACTS


class JobStatus(StrEnum):
    """Lifecycle state of a job."""

    queued = "queued"
    running = "running"
    succeeded = "succeeded"
    failed = "failed"
    cancelled = "cancelled"


ACTIVE = (JobStatus.queued, JobStatus.running)
FINAL = (JobStatus.succeeded, JobStatus.failed, JobStatus.cancelled)
KINDS = ("reconstruct", "generate")
ARTIFACT_NAMES = ARTIFACTS  # the fixed set of names a job may publish (crossgen.pipeline)
# upper bounds (seconds) of the stage-duration histogram buckets; +Inf is implied
STAGE_BUCKETS = (0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 120.0, 300.0)


class QueueFull(Exception):
    """The queue holds ``max_active_jobs`` queued or running jobs."""


class IdempotencyConflict(Exception):
    """An Idempotency-Key was reused with a different request."""


class JobActive(Exception):
    """The job is running and cannot be deleted before it is cancelled."""


def new_job_id() -> str:
    """A random, URL-safe job id (96 bits of entropy)."""
    return "j" + secrets.token_hex(12)


@dataclass
class JobRecord:
    """Everything the service knows about one job (stored as JSON by both backends)."""

    id: str
    kind: str = "reconstruct"
    owner: str = ""
    status: str = JobStatus.queued
    stage: str = "queued"
    progress: float = 0.0
    options: dict = field(default_factory=dict)
    input_name: str = ""
    input_format: str = ""
    input_bytes: int = 0
    created_at: float = field(default_factory=time.time)
    started_at: float | None = None
    finished_at: float | None = None
    timings: dict = field(default_factory=dict)
    error_code: str | None = None
    error_message: str | None = None
    attempts: int = 0
    idempotency_key: str | None = None
    request_hash: str | None = None
    artifacts: dict = field(default_factory=dict)  # name -> size in bytes
    cancel_requested: bool = False
    worker: str | None = None
    heartbeat: float | None = None

    def to_json(self) -> str:
        """The record as one JSON string."""
        return json.dumps(asdict(self))

    @classmethod
    def from_json(cls, text: str | bytes) -> JobRecord:
        """Inverse of :meth:`to_json`."""
        return cls(**json.loads(text))


# --- transitions: each returns True when it changed ``job`` (then the backend stores it) ---


def claim(job: JobRecord, worker: str, now: float) -> bool:
    """``queued -> running`` for ``worker``; counts one attempt."""
    if job.status != JobStatus.queued:
        return False
    job.status, job.stage, job.progress = JobStatus.running, "starting", 0.0
    job.attempts += 1
    job.worker, job.heartbeat = worker, now
    job.started_at = job.started_at or now
    return True


def beat(
    job: JobRecord, worker: str, now: float, stage: str | None, progress: float | None
) -> bool:
    """Heartbeat (and optionally progress) from the worker holding the job."""
    if job.status != JobStatus.running or job.worker != worker:
        return False
    job.heartbeat = now
    if stage is not None:
        job.stage = stage
    if progress is not None:
        job.progress = max(job.progress, min(1.0, float(progress)))
    return True


def finish(
    job: JobRecord,
    worker: str,
    now: float,
    status: str,
    *,
    timings: dict | None = None,
    artifacts: dict | None = None,
    error: tuple[str, str] | None = None,
) -> bool:
    """``running -> succeeded | failed | cancelled`` by the worker holding the job."""
    if job.status != JobStatus.running or job.worker != worker:
        return False
    job.status, job.finished_at, job.heartbeat = status, now, None
    job.stage = "done" if status == JobStatus.succeeded else status
    if status == JobStatus.succeeded:
        job.progress = 1.0
    job.timings.update(timings or {})
    job.timings["queued_s"] = round((job.started_at or now) - job.created_at, 4)
    job.timings["total_s"] = round(now - job.created_at, 4)
    job.artifacts = dict(artifacts or {})
    job.error_code, job.error_message = error if error else (None, None)
    return True


def cancel(job: JobRecord, now: float) -> bool:
    """Cancel a queued job at once; ask the worker of a running job to stop it."""
    if job.status == JobStatus.queued:
        job.status, job.stage, job.finished_at = JobStatus.cancelled, "cancelled", now
        job.error_code, job.error_message = "cancelled", "cancelled by the client"
        return True
    if job.status == JobStatus.running and not job.cancel_requested:
        job.cancel_requested = True
        return True
    return False


def reap(job: JobRecord, now: float, lease_s: float, max_attempts: int) -> bool:
    """Re-queue (attempts left) or fail with ``worker_lost`` a running job whose lease expired."""
    if job.status != JobStatus.running or (job.heartbeat or 0.0) > now - lease_s:
        return False
    lose(job, now, max_attempts)
    return True


def lose(job: JobRecord, now: float, max_attempts: int) -> None:
    """The worker of a running job is gone: re-queue it or fail it with ``worker_lost``."""
    job.worker, job.heartbeat = None, None
    if job.cancel_requested:
        job.status, job.stage, job.finished_at = JobStatus.cancelled, "cancelled", now
        job.error_code, job.error_message = "cancelled", "cancelled by the client"
    elif job.attempts < max_attempts:
        job.status, job.stage, job.progress = JobStatus.queued, "queued", 0.0
    else:
        job.status, job.stage, job.finished_at = JobStatus.failed, "failed", now
        job.error_code = "worker_lost"
        job.error_message = f"the worker running this job was lost {job.attempts} time(s)"


def bucket_index(seconds: float) -> int:
    """Index of the first STAGE_BUCKETS bound >= ``seconds`` (len(STAGE_BUCKETS) for +Inf)."""
    for i, bound in enumerate(STAGE_BUCKETS):
        if seconds <= bound:
            return i
    return len(STAGE_BUCKETS)


def cumulative(per_bucket: list[int]) -> list[int]:
    """Running sums of per-bucket counts (Prometheus buckets are cumulative)."""
    out, acc = [], 0
    for n in per_bucket:
        acc += n
        out.append(acc)
    return out


Transition = Callable[[JobRecord], bool]


class Backend(ABC):
    """A job table plus a queue plus an artifact store.

    The API calls :meth:`submit`, :meth:`get`, :meth:`list`, :meth:`cancel`,
    :meth:`delete`, :meth:`counts`; workers call :meth:`claim`, :meth:`report`,
    :meth:`complete`; both call :meth:`reap`. Uploads and artifacts go through
    ``self.artifacts`` (a :class:`service.artifacts.ArtifactStore`).
    """

    name: str

    def __init__(self, settings) -> None:
        self.settings = settings

    # --- storage primitives each backend implements ---

    @abstractmethod
    def ping(self) -> None:
        """Raise when the job table is unreachable."""

    @abstractmethod
    def get(self, job_id: str) -> JobRecord | None:
        """The job, or None."""

    @abstractmethod
    def update(self, job_id: str, transition: Transition) -> JobRecord | None:
        """Apply ``transition`` atomically; the job after it (None when the job is unknown)."""

    @abstractmethod
    def insert(self, job: JobRecord, data: bytes) -> JobRecord:
        """Store the upload and the queued job, checking capacity and the idempotency key.

        Returns the stored job: ``job`` itself, or the earlier job of the same
        owner and Idempotency-Key. Raises QueueFull or IdempotencyConflict.
        """

    @abstractmethod
    def list(
        self, owner: str | None, limit: int, offset: int, status: str | None = None
    ) -> tuple[list[JobRecord], int]:
        """Jobs newest first (all owners when ``owner`` is None) and the total count."""

    @abstractmethod
    def remove(self, job_id: str) -> bool:
        """Delete a job that is not running, with its upload and artifacts."""

    @abstractmethod
    def counts(self) -> dict[str, int]:
        """Number of jobs per status (every status present)."""

    @abstractmethod
    def running_ids(self) -> list[str]:
        """Ids of the running jobs (for :meth:`reap`)."""

    @abstractmethod
    def purge(self, cutoff: float) -> list[str]:
        """Delete every finished job with ``finished_at < cutoff``, with its files; their ids."""

    @abstractmethod
    def add_stage_times(self, seconds: dict[str, float]) -> None:
        """Add one job's stage durations to the stage histogram."""

    @abstractmethod
    def stage_histogram(self) -> dict[str, dict]:
        """stage -> {"buckets": [count per STAGE_BUCKETS bound, cumulative], "sum", "count"}."""

    # --- operations shared by both backends ---

    def submit(self, job: JobRecord, data: bytes) -> JobRecord:
        """Queue ``job`` with its upload ``data``; see :meth:`insert`."""
        return self.insert(job, data)

    def cancel(self, job_id: str) -> JobRecord | None:
        """Cancel ``job_id`` (see :func:`cancel`); the job afterwards, None when unknown."""
        return self.update(job_id, lambda j: cancel(j, time.time()))

    def delete(self, job_id: str) -> bool:
        """Delete a finished or queued job; raises JobActive for a running one."""
        job = self.get(job_id)
        if job is None:
            return False
        if job.status == JobStatus.running:
            raise JobActive(job_id)
        return self.remove(job_id)

    def claim_id(self, job_id: str, worker: str) -> JobRecord | None:
        """Claim ``job_id`` for ``worker``; None unless it was queued."""
        claimed = []

        def fn(j: JobRecord) -> bool:
            claimed.append(claim(j, worker, time.time()))
            return claimed[-1]

        job = self.update(job_id, fn)
        return job if claimed and claimed[-1] else None

    def report(
        self, job_id: str, worker: str, stage: str | None = None, progress: float | None = None
    ) -> JobRecord | None:
        """Heartbeat plus progress; returns the job (None when it is gone)."""
        return self.update(job_id, lambda j: beat(j, worker, time.time(), stage, progress))

    def complete(self, job_id: str, worker: str, status: str, **kw) -> JobRecord | None:
        """Finish the job held by ``worker`` (see :func:`finish`)."""
        job = self.update(job_id, lambda j: finish(j, worker, time.time(), status, **kw))
        if job is not None and job.status == status and "timings" in kw:
            stages = {k: v for k, v in (kw["timings"] or {}).items() if not k.endswith("_s")}
            self.add_stage_times(stages)
        return job

    def give_back(self, job_id: str, worker: str) -> JobRecord | None:
        """Put a job back in the queue without counting the attempt (worker shutdown)."""

        def fn(j: JobRecord) -> bool:
            if j.status != JobStatus.running or j.worker != worker:
                return False
            j.status, j.stage, j.progress = JobStatus.queued, "queued", 0.0
            j.worker, j.heartbeat, j.attempts = None, None, max(0, j.attempts - 1)
            return True

        job = self.update(job_id, fn)
        if job is not None and job.status == JobStatus.queued:
            self.requeued(job)
        return job

    def purge_expired(self, now: float | None = None) -> list[str]:
        """Purge the jobs that finished more than ``settings.job_retention_s`` before ``now``.

        Record, upload and artifacts go together (the redis backend also gives each
        finished record a Redis TTL of the same length); the purged ids.
        """
        now = time.time() if now is None else float(now)
        return self.purge(now - self.settings.job_retention_s)

    def _purge_now_and_then(self) -> None:
        """:meth:`purge_expired`, at most every tenth of the retention (and once a minute)."""
        every = min(60.0, self.settings.job_retention_s / 10)
        last = getattr(self, "_last_purge", None)
        if last is None or time.monotonic() - last >= every:
            self._last_purge = time.monotonic()
            self.purge_expired()

    def reap(self) -> list[str]:
        """Re-queue or fail every running job whose lease expired; the affected ids.

        Also purges expired finished jobs now and then (see :meth:`purge_expired`), so the
        API's reaper thread and the workers keep both job tables bounded.
        """
        self._purge_now_and_then()
        now, lease, attempts = time.time(), self.settings.lease_s, self.settings.max_attempts
        done = []
        for job_id in self.running_ids():
            changed = []

            def fn(j: JobRecord, changed=changed) -> bool:
                ok = reap(j, now, lease, attempts)
                changed.append(ok)
                return ok

            job = self.update(job_id, fn)
            if job is not None and changed and changed[-1]:
                done.append(job_id)
                self.requeued(job)
        return done

    def release_worker(self, worker: str) -> list[str]:
        """The process ``worker`` died: re-queue or fail its running jobs at once."""
        done = []
        for job_id in self.running_ids():
            hit = []

            def fn(j: JobRecord, hit=hit) -> bool:
                if j.status != JobStatus.running or j.worker != worker:
                    return False
                lose(j, time.time(), self.settings.max_attempts)
                hit.append(True)
                return True

            job = self.update(job_id, fn)
            if job is not None and hit:
                done.append(job_id)
                self.requeued(job)
        return done

    def requeued(self, job: JobRecord) -> None:
        """Hook after a lost job changed state (the redis backend re-enqueues it)."""
        return None

    def close(self) -> None:
        """Release connections."""
        return None

    def input_path(self, job_id: str, workdir: Path) -> Path:
        """Fetch the job's upload into ``workdir``; its local path."""
        return self.artifacts.fetch_input(job_id, workdir)
