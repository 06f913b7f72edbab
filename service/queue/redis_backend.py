"""redis_backend.py: the job table in Redis, the queue in rq, workers anywhere.

Job records are JSON strings under ``crossgen:job:<id>``, indexed by status
sets and by creation-ordered sorted sets (all jobs, per owner). Transitions
run in ``WATCH``/``MULTI`` transactions. The queue itself is an rq queue named
``crossgen``: each rq job carries only a crossgen job id and runs
:func:`service.jobs.run_rq_job` inside ``crossgen worker``. A lost job
re-queued by :meth:`Backend.reap` gets a fresh rq job; a stale rq job finds
its crossgen job no longer ``queued`` and does nothing.

A finished record expires (Redis TTL) ``settings.job_retention_s`` after it finished,
like the artifacts; :meth:`RedisBackend.purge` also drops it from the indexes (a sorted
set of finished ids by finish time, with their owners in a hash) and deletes its files.
"""

from __future__ import annotations

import time

import redis
from rq import Queue

from service.artifacts import PathStore, RedisStore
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
    cumulative,
)

PREFIX = "crossgen:"
RQ_QUEUE = "crossgen"
FINISHED = f"{PREFIX}finished"  # sorted set: finished job id -> finished_at
FINISHED_OWNER = f"{PREFIX}finished:owner"  # hash: finished job id -> owner


class RedisBackend(Backend):
    """Jobs in Redis at ``settings.redis_url``; artifacts per ``settings.artifact_store``."""

    name = "redis"

    def __init__(self, settings) -> None:
        super().__init__(settings)
        self.client = redis.Redis.from_url(settings.redis_url, socket_timeout=30)
        if settings.artifact_store == "path":
            self.artifacts = PathStore(settings.data_dir)
        else:
            self.artifacts = RedisStore(
                self.client, settings.artifact_ttl_s, settings.artifact_max_bytes
            )
        self.queue = Queue(RQ_QUEUE, connection=self.client)

    @staticmethod
    def _job_key(job_id: str) -> str:
        return f"{PREFIX}job:{job_id}"

    @staticmethod
    def _status_key(status: str) -> str:
        return f"{PREFIX}status:{status}"

    @staticmethod
    def _idem_key(owner: str, key: str) -> str:
        return f"{PREFIX}idem:{owner}:{key}"

    def ping(self) -> None:
        self.client.ping()

    def get(self, job_id: str) -> JobRecord | None:
        data = self.client.get(self._job_key(job_id))
        return JobRecord.from_json(data) if data else None

    def update(self, job_id: str, transition: Transition) -> JobRecord | None:
        key = self._job_key(job_id)

        def apply(pipe) -> JobRecord | None:
            data = pipe.get(key)
            if data is None:
                return None
            job = JobRecord.from_json(data)
            before = job.status
            if transition(job):
                pipe.multi()
                if job.status in FINAL and before not in FINAL:
                    self._mark_finished(pipe, job)
                else:
                    pipe.set(key, job.to_json(), keepttl=True)
                if job.status != before:
                    pipe.srem(self._status_key(before), job_id)
                    pipe.sadd(self._status_key(job.status), job_id)
            return job

        return self.client.transaction(apply, key, value_from_callable=True)

    def _mark_finished(self, pipe, job: JobRecord) -> None:
        """Store a just-finished record with its TTL and index it for :meth:`purge`."""
        ttl = self.settings.job_retention_s
        pipe.set(self._job_key(job.id), job.to_json(), ex=ttl)
        pipe.zadd(FINISHED, {job.id: job.finished_at or time.time()})
        pipe.hset(FINISHED_OWNER, job.id, job.owner)
        if job.idempotency_key:
            pipe.expire(self._idem_key(job.owner, job.idempotency_key), ttl)

    def insert(self, job: JobRecord, data: bytes) -> JobRecord:
        self.artifacts.put_input(job.id, data, job.input_format)
        idem = self._idem_key(job.owner, job.idempotency_key) if job.idempotency_key else None
        watch = [self._status_key(s) for s in ACTIVE] + ([idem] if idem else [])

        def apply(pipe) -> JobRecord:
            if idem is not None:
                earlier_id = pipe.get(idem)
                earlier = self.get(earlier_id.decode()) if earlier_id else None
                if earlier is not None:
                    if earlier.request_hash != job.request_hash:
                        raise IdempotencyConflict(job.idempotency_key)
                    return earlier
            active = sum(pipe.scard(self._status_key(s)) for s in ACTIVE)
            if active >= self.settings.max_active_jobs:
                raise QueueFull(active)
            pipe.multi()
            pipe.set(self._job_key(job.id), job.to_json())
            pipe.sadd(self._status_key(job.status), job.id)
            pipe.zadd(f"{PREFIX}jobs", {job.id: job.created_at})
            pipe.zadd(f"{PREFIX}owner:{job.owner}", {job.id: job.created_at})
            if idem is not None:
                pipe.set(idem, job.id)
            return job

        try:
            stored = self.client.transaction(apply, *watch, value_from_callable=True)
        except BaseException:
            self.artifacts.delete(job.id)
            raise
        if stored.id != job.id:
            self.artifacts.delete(job.id)
        else:
            self._enqueue(job.id)
        return stored

    def _enqueue(self, job_id: str) -> None:
        self.queue.enqueue(
            "service.jobs.run_rq_job",
            job_id,
            job_timeout=int(self.settings.job_timeout_s) + 120,
            result_ttl=0,
            failure_ttl=3600,
        )

    def requeued(self, job: JobRecord) -> None:
        if job.status == JobStatus.queued:
            self._enqueue(job.id)

    def list(
        self, owner: str | None, limit: int, offset: int, status: str | None = None
    ) -> tuple[list[JobRecord], int]:
        index = f"{PREFIX}jobs" if owner is None else f"{PREFIX}owner:{owner}"
        if status is None:
            total = int(self.client.zcard(index))
            ids = self.client.zrevrange(index, offset, offset + limit - 1)
        else:
            every = self.client.zrevrange(index, 0, -1)
            member = self.client.smismember(self._status_key(status), every) if every else []
            matching = [i for i, m in zip(every, member, strict=True) if m]
            total, ids = len(matching), matching[offset : offset + limit]
        records = self.client.mget([self._job_key(i.decode()) for i in ids]) if ids else []
        return [JobRecord.from_json(r) for r in records if r], total

    def remove(self, job_id: str) -> bool:
        key = self._job_key(job_id)

        def apply(pipe) -> bool:
            data = pipe.get(key)
            if data is None:
                return False
            job = JobRecord.from_json(data)
            if job.status == JobStatus.running:
                return False
            pipe.multi()
            pipe.delete(key)
            pipe.srem(self._status_key(job.status), job_id)
            pipe.zrem(f"{PREFIX}jobs", job_id)
            pipe.zrem(f"{PREFIX}owner:{job.owner}", job_id)
            if job.idempotency_key:
                pipe.delete(self._idem_key(job.owner, job.idempotency_key))
            pipe.zrem(FINISHED, job_id)
            pipe.hdel(FINISHED_OWNER, job_id)
            return True

        removed = self.client.transaction(apply, key, value_from_callable=True)
        if removed:
            self.artifacts.delete(job_id)
        return bool(removed)

    def purge(self, cutoff: float) -> list[str]:
        if not getattr(self, "_backfilled", False):  # once per process: records of old versions
            self._index_finished_records()
            self._backfilled = True
        ids = [i.decode() for i in self.client.zrangebyscore(FINISHED, "-inf", f"({cutoff}")]
        if not ids:
            return []
        owners = self.client.hmget(FINISHED_OWNER, ids)
        records = self.client.mget([self._job_key(i) for i in ids])
        pipe = self.client.pipeline(transaction=True)
        for job_id, owner, record in zip(ids, owners, records, strict=True):
            pipe.delete(self._job_key(job_id))
            for status in FINAL:
                pipe.srem(self._status_key(status), job_id)
            pipe.zrem(f"{PREFIX}jobs", job_id)
            if owner is not None:
                pipe.zrem(f"{PREFIX}owner:{owner.decode()}", job_id)
            if record is not None:  # not expired yet (the TTL drops the idem key too)
                job = JobRecord.from_json(record)
                if job.idempotency_key:
                    pipe.delete(self._idem_key(job.owner, job.idempotency_key))
            pipe.zrem(FINISHED, job_id)
            pipe.hdel(FINISHED_OWNER, job_id)
        pipe.execute()
        for job_id in ids:
            self.artifacts.delete(job_id)
        return ids

    def _index_finished_records(self) -> None:
        """Give finished records written before job TTLs existed their TTL and index entry."""
        ids = sorted(set().union(*(self.client.smembers(self._status_key(s)) for s in FINAL)))
        if not ids:
            return
        scores = self.client.zmscore(FINISHED, ids)
        missing = [i for i, score in zip(ids, scores, strict=True) if score is None]
        now, ttl = time.time(), self.settings.job_retention_s
        for job_id in missing:
            data = self.client.get(self._job_key(job_id.decode()))
            if data is None:
                continue
            job = JobRecord.from_json(data)
            pipe = self.client.pipeline(transaction=True)
            self._mark_finished(pipe, job)
            left = max(1, int((job.finished_at or now) + ttl - now))  # what is left of its TTL
            pipe.expire(self._job_key(job.id), left)
            pipe.execute()

    def counts(self) -> dict[str, int]:
        pipe = self.client.pipeline(transaction=False)
        for s in JobStatus:
            pipe.scard(self._status_key(s))
        return {s.value: int(n) for s, n in zip(JobStatus, pipe.execute(), strict=True)}

    def running_ids(self) -> list[str]:
        return [i.decode() for i in self.client.smembers(self._status_key(JobStatus.running))]

    def add_stage_times(self, seconds: dict[str, float]) -> None:
        pipe = self.client.pipeline(transaction=True)
        for stage, sec in seconds.items():
            key = f"{PREFIX}stage:{stage}"
            pipe.sadd(f"{PREFIX}stages", stage)
            pipe.hincrby(key, f"b{bucket_index(float(sec))}", 1)
            pipe.hincrbyfloat(key, "sum", float(sec))
            pipe.hincrby(key, "count", 1)
        pipe.execute()

    def stage_histogram(self) -> dict[str, dict]:
        out = {}
        for stage in sorted(s.decode() for s in self.client.smembers(f"{PREFIX}stages")):
            h = {k.decode(): v for k, v in self.client.hgetall(f"{PREFIX}stage:{stage}").items()}
            per = [int(h.get(f"b{i}", 0)) for i in range(len(STAGE_BUCKETS) + 1)]
            out[stage] = {
                "buckets": cumulative(per),
                "sum": float(h.get("sum", 0.0)),
                "count": int(h.get("count", 0)),
            }
        return out

    def close(self) -> None:
        self.client.close()
