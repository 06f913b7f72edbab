"""schemas.py: the JSON bodies of the public API (documented in openapi.yaml)."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Literal

from pydantic import BaseModel, Field

from service.queue.base import ARTIFACT_NAMES, JobRecord, JobStatus

ArtifactName = Literal[ARTIFACT_NAMES]  # one name of the fixed set
JOB_ID_PATTERN = r"^j[0-9a-f]{24}$"


class JobError(BaseModel):
    """Why a job failed or was cancelled."""

    code: str = Field(
        description="invalid_input, internal_error, timeout, worker_lost, cancelled, "
        "artifact_too_large or input_missing"
    )
    message: str


class JobInput(BaseModel):
    """The upload a job works on."""

    name: str = Field(description="file name given by the client")
    format: str = Field(description="format recognised from the content, e.g. ply, obj, npy")
    bytes: int


class Artifact(BaseModel):
    """One downloadable output of a succeeded job."""

    name: ArtifactName
    bytes: int
    url: str


class JobLinks(BaseModel):
    """URLs of the job's resources."""

    self: str
    cancel: str


class JobPublic(BaseModel):
    """A job as the API shows it."""

    id: str
    kind: Literal["reconstruct", "generate"]
    status: JobStatus
    stage: str = Field(description="current pipeline stage: load ... write, done, queued")
    progress: float = Field(ge=0.0, le=1.0)
    attempts: int
    cancel_requested: bool = Field(description="a cancel was asked while the job runs")
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    timings: dict[str, float] = Field(description="seconds per stage, queued_s and total_s")
    error: JobError | None
    input: JobInput
    options: dict[str, str | int | float | bool | None]
    artifacts: list[Artifact]
    links: JobLinks


class JobsPublic(BaseModel):
    """A page of jobs, newest first."""

    items: list[JobPublic]
    total: int
    limit: int
    offset: int


class Problem(BaseModel):
    """An error response."""

    detail: str


class Health(BaseModel):
    """Liveness."""

    status: Literal["ok"]


class Ready(BaseModel):
    """Readiness: the queue answers and, when required, a model is found."""

    ready: bool
    queue: str
    checks: dict[str, str]
    model: dict[str, str | int | float | bool | None] | None


def _ts(t: float | None) -> datetime | None:
    return None if t is None else datetime.fromtimestamp(t, UTC)


def job_public(job: JobRecord, base: str = "/v1/jobs") -> JobPublic:
    """Convert a stored record to its public form (internal fields dropped)."""
    url = f"{base}/{job.id}"
    error = None
    if job.error_code is not None:
        error = JobError(code=job.error_code, message=job.error_message or "")
    return JobPublic(
        id=job.id,
        kind=job.kind,
        status=job.status,
        stage=job.stage,
        progress=round(job.progress, 4),
        attempts=job.attempts,
        cancel_requested=job.cancel_requested,
        created_at=_ts(job.created_at),
        started_at=_ts(job.started_at),
        finished_at=_ts(job.finished_at),
        timings=job.timings,
        error=error,
        input=JobInput(name=job.input_name, format=job.input_format, bytes=job.input_bytes),
        options=job.options,
        artifacts=[
            Artifact(name=n, bytes=b, url=f"{url}/artifacts/{n}")
            for n, b in sorted(job.artifacts.items())
        ],
        links=JobLinks(self=url, cancel=f"{url}/cancel"),
    )
