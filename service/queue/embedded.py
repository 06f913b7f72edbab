"""embedded.py: the default backend, a SQLite job table in WAL mode.

The API process and the worker processes started by ``crossgen serve`` open
the same file. Each transition runs inside ``BEGIN IMMEDIATE``, so two workers
never claim the same job; WAL lets the API read while a worker writes. Uploads
and artifacts live in folders next to the table (:class:`PathStore`). Finished jobs
are purged with their files ``settings.job_retention_s`` after they finished.
"""

from __future__ import annotations

import sqlite3
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

from service.artifacts import PathStore
from service.queue.base import (
    ACTIVE,
    FINAL,
    STAGE_BUCKETS,
    Backend,
    IdempotencyConflict,
    JobRecord,
    JobStatus,
    QueueFull,
    Transition,
    bucket_index,
    claim,
    cumulative,
)

SCHEMA = """
CREATE TABLE IF NOT EXISTS jobs (
    id TEXT PRIMARY KEY,
    owner TEXT NOT NULL,
    status TEXT NOT NULL,
    created_at REAL NOT NULL,
    idem TEXT,
    data TEXT NOT NULL
);
CREATE UNIQUE INDEX IF NOT EXISTS jobs_idem ON jobs(owner, idem) WHERE idem IS NOT NULL;
CREATE INDEX IF NOT EXISTS jobs_status ON jobs(status, created_at);
CREATE INDEX IF NOT EXISTS jobs_owner ON jobs(owner, created_at);
CREATE TABLE IF NOT EXISTS stage_hist (
    stage TEXT NOT NULL, bucket INTEGER NOT NULL, count INTEGER NOT NULL,
    PRIMARY KEY (stage, bucket)
);
CREATE TABLE IF NOT EXISTS stage_sum (
    stage TEXT PRIMARY KEY, total REAL NOT NULL, count INTEGER NOT NULL
);
"""


class EmbeddedBackend(Backend):
    """SQLite (WAL) job table at ``settings.sqlite_path``; one connection per thread."""

    name = "embedded"

    def __init__(self, settings) -> None:
        super().__init__(settings)
        settings.data_dir.mkdir(parents=True, exist_ok=True)
        self.path = settings.sqlite_path
        self.artifacts = PathStore(settings.data_dir)
        self._local = threading.local()
        self._conn().executescript(SCHEMA)

    def _conn(self) -> sqlite3.Connection:
        conn = getattr(self._local, "conn", None)
        if conn is None:
            conn = sqlite3.connect(self.path, timeout=30.0, isolation_level=None)
            conn.execute("PRAGMA journal_mode=WAL")
            conn.execute("PRAGMA synchronous=NORMAL")
            self._local.conn = conn
        return conn

    @contextmanager
    def _immediate(self) -> Iterator[sqlite3.Connection]:
        """A write transaction taken at once (``BEGIN IMMEDIATE``), rolled back on error."""
        conn = self._conn()
        conn.execute("BEGIN IMMEDIATE")
        try:
            yield conn
        except BaseException:
            conn.execute("ROLLBACK")
            raise
        conn.execute("COMMIT")

    def _write(self, job: JobRecord) -> None:
        self._conn().execute(
            "UPDATE jobs SET status = ?, data = ? WHERE id = ?", (job.status, job.to_json(), job.id)
        )

    def ping(self) -> None:
        self._conn().execute("SELECT 1").fetchone()

    def get(self, job_id: str) -> JobRecord | None:
        row = self._conn().execute("SELECT data FROM jobs WHERE id = ?", (job_id,)).fetchone()
        return JobRecord.from_json(row[0]) if row else None

    def update(self, job_id: str, transition: Transition) -> JobRecord | None:
        with self._immediate() as conn:
            row = conn.execute("SELECT data FROM jobs WHERE id = ?", (job_id,)).fetchone()
            if row is None:
                return None
            job = JobRecord.from_json(row[0])
            if transition(job):
                self._write(job)
        return job

    def insert(self, job: JobRecord, data: bytes) -> JobRecord:
        self.artifacts.put_input(job.id, data, job.input_format)
        try:
            stored = self._insert_row(job)
        except BaseException:
            self.artifacts.delete(job.id)
            raise
        if stored.id != job.id:  # an earlier job with the same Idempotency-Key
            self.artifacts.delete(job.id)
        return stored

    def _insert_row(self, job: JobRecord) -> JobRecord:
        with self._immediate() as conn:
            if job.idempotency_key is not None:
                row = conn.execute(
                    "SELECT data FROM jobs WHERE owner = ? AND idem = ?",
                    (job.owner, job.idempotency_key),
                ).fetchone()
                if row is not None:
                    earlier = JobRecord.from_json(row[0])
                    if earlier.request_hash != job.request_hash:
                        raise IdempotencyConflict(job.idempotency_key)
                    return earlier
            marks = ",".join("?" * len(ACTIVE))
            (active,) = conn.execute(
                f"SELECT COUNT(*) FROM jobs WHERE status IN ({marks})", tuple(ACTIVE)
            ).fetchone()
            if active >= self.settings.max_active_jobs:
                raise QueueFull(active)
            conn.execute(
                "INSERT INTO jobs (id, owner, status, created_at, idem, data) VALUES (?,?,?,?,?,?)",
                (job.id, job.owner, job.status, job.created_at, job.idempotency_key, job.to_json()),
            )
        return job

    def claim_next(self, worker: str) -> JobRecord | None:
        """Claim the oldest queued job for ``worker``; None when the queue is empty."""
        with self._immediate() as conn:
            row = conn.execute(
                "SELECT data FROM jobs WHERE status = ? ORDER BY created_at LIMIT 1",
                (JobStatus.queued.value,),
            ).fetchone()
            if row is None:
                return None
            job = JobRecord.from_json(row[0])
            claim(job, worker, time.time())
            self._write(job)
        return job

    def list(
        self, owner: str | None, limit: int, offset: int, status: str | None = None
    ) -> tuple[list[JobRecord], int]:
        where, args = [], []
        if owner is not None:
            where.append("owner = ?")
            args.append(owner)
        if status is not None:
            where.append("status = ?")
            args.append(status)
        clause = ("WHERE " + " AND ".join(where)) if where else ""
        conn = self._conn()
        (total,) = conn.execute(f"SELECT COUNT(*) FROM jobs {clause}", args).fetchone()
        rows = conn.execute(
            f"SELECT data FROM jobs {clause} ORDER BY created_at DESC, id LIMIT ? OFFSET ?",
            [*args, limit, offset],
        ).fetchall()
        return [JobRecord.from_json(r[0]) for r in rows], int(total)

    def remove(self, job_id: str) -> bool:
        cur = self._conn().execute(
            "DELETE FROM jobs WHERE id = ? AND status != ?", (job_id, JobStatus.running.value)
        )
        if cur.rowcount:
            self.artifacts.delete(job_id)
        return bool(cur.rowcount)

    def purge(self, cutoff: float) -> list[str]:
        marks = ",".join("?" * len(FINAL))
        with self._immediate() as conn:
            ids = [
                r[0]
                for r in conn.execute(
                    f"SELECT id FROM jobs WHERE status IN ({marks}) "
                    "AND json_extract(data, '$.finished_at') < ?",
                    (*FINAL, float(cutoff)),
                )
            ]
            conn.executemany("DELETE FROM jobs WHERE id = ?", [(i,) for i in ids])
        for job_id in ids:  # rows first: a reader never sees a job without its files
            self.artifacts.delete(job_id)
        return ids

    def counts(self) -> dict[str, int]:
        out = {s.value: 0 for s in JobStatus}
        for status, n in self._conn().execute("SELECT status, COUNT(*) FROM jobs GROUP BY status"):
            out[status] = int(n)
        return out

    def running_ids(self) -> list[str]:
        rows = (
            self._conn()
            .execute("SELECT id FROM jobs WHERE status = ?", (JobStatus.running.value,))
            .fetchall()
        )
        return [r[0] for r in rows]

    def add_stage_times(self, seconds: dict[str, float]) -> None:
        with self._immediate() as conn:
            for stage, sec in seconds.items():
                conn.execute(
                    "INSERT INTO stage_hist VALUES (?, ?, 1) "
                    "ON CONFLICT(stage, bucket) DO UPDATE SET count = count + 1",
                    (stage, bucket_index(float(sec))),
                )
                conn.execute(
                    "INSERT INTO stage_sum VALUES (?, ?, 1) ON CONFLICT(stage) "
                    "DO UPDATE SET total = total + excluded.total, count = count + 1",
                    (stage, float(sec)),
                )

    def stage_histogram(self) -> dict[str, dict]:
        conn = self._conn()
        out = {}
        for stage, total, count in conn.execute("SELECT stage, total, count FROM stage_sum"):
            per = [0] * (len(STAGE_BUCKETS) + 1)
            for bucket, n in conn.execute(
                "SELECT bucket, count FROM stage_hist WHERE stage = ?", (stage,)
            ):
                per[bucket] += n
            out[stage] = {"buckets": cumulative(per), "sum": float(total), "count": int(count)}
        return out

    def close(self) -> None:
        conn = getattr(self._local, "conn", None)
        if conn is not None:
            conn.close()
            self._local.conn = None
