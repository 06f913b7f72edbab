"""jobs.py: the ``/v1`` job routes: create, get, list, download, cancel, delete, generate.

Uploads are checked before a job is queued, in sandbox processes
(:mod:`service.inspect`): the format is recognised from the content (415
otherwise), the file is parsed with the element-count limit (422 with the
reason, also for a parse that runs too long), the options are validated (422).
Only then is the job stored and queued (202).
"""

from __future__ import annotations

import hashlib
import json
import re
from typing import Annotated, Literal

from fastapi import (
    APIRouter,
    File,
    Form,
    Header,
    HTTPException,
    Path,
    Query,
    Request,
    Response,
    UploadFile,
)
from fastapi.responses import FileResponse

from service.deps import BackendDep, OwnerDep, SettingsDep
from service.inspect import UploadRejected
from service.queue.base import (
    FINAL,
    IdempotencyConflict,
    JobActive,
    JobRecord,
    JobStatus,
    QueueFull,
    new_job_id,
)
from service.schemas import JOB_ID_PATTERN, ArtifactName, JobPublic, JobsPublic, Problem, job_public

router = APIRouter(prefix="/v1", tags=["jobs"])

JobId = Annotated[str, Path(pattern=JOB_ID_PATTERN, description="job id from the create call")]
IdemKey = Annotated[
    str | None,
    Header(
        alias="Idempotency-Key",
        min_length=1,
        max_length=200,
        description="a retry with the same key and body returns the first job",
    ),
]
MEDIA_TYPES = {
    ".ply": "application/octet-stream",
    ".npz": "application/octet-stream",
    ".obj": "text/plain",
    ".json": "application/json",
    ".png": "image/png",
}
ERRORS = {
    404: {"model": Problem, "description": "no such job (or not yours)"},
    401: {"model": Problem, "description": "API key missing or wrong"},
}
CREATE_ERRORS = {
    **ERRORS,
    409: {"model": Problem, "description": "Idempotency-Key reused with another request"},
    413: {"model": Problem, "description": "upload above the size limit"},
    415: {"model": Problem, "description": "upload format not recognised"},
    422: {"model": Problem, "description": "invalid upload or options (the reason is given)"},
    429: {"model": Problem, "description": "queue full; retry after Retry-After seconds"},
}


def _safe_name(name: str | None) -> str:
    """A display-only version of the client's file name."""
    base = re.split(r"[\\/]", name or "")[-1]
    return re.sub(r"[^A-Za-z0-9._-]", "_", base).lstrip(".")[:120] or "upload"


def _read_upload(upload: UploadFile, settings) -> bytes:
    data = upload.file.read(settings.max_upload_bytes + 1)
    if len(data) > settings.max_upload_bytes:
        raise HTTPException(413, f"upload larger than the {settings.max_upload_bytes}-byte limit")
    if not data:
        raise HTTPException(422, "the uploaded file is empty")
    return data


def _inspect_shape(request: Request, data: bytes, name: str, max_elements: int) -> tuple[str, bool]:
    """(format, is_mesh) of a mesh or point-cloud upload; HTTP 415/422 when it is not usable."""
    try:
        fmt, is_mesh = request.app.state.inspector.inspect(data, name, max_elements)
    except UploadRejected as exc:
        retry = {"Retry-After": str(request.app.state.settings.retry_after_s)}
        headers = retry if exc.status == 429 else None
        raise HTTPException(exc.status, exc.reason, headers=headers) from None
    return fmt, is_mesh


def _check_point_cloud(field: str, surface: str, model_dir: str | None) -> None:
    """422 now for a point cloud the pipeline would refuse later (it needs the learned field)."""
    if field == "classical":
        raise HTTPException(422, "the classical field needs a mesh; this upload is a point cloud")
    if surface == "input":
        raise HTTPException(422, "surface 'input' needs a mesh; this upload is a point cloud")
    from crossgen.pipeline import RunOptions, resolve_field

    try:
        method = resolve_field(RunOptions(field=field, model_dir=model_dir))
    except ValueError as exc:
        raise HTTPException(422, _line(exc)) from None
    if method != "learned":
        raise HTTPException(
            422, "point clouds need the learned field, and this server has no model installed"
        )


def _line(exc: BaseException) -> str:
    return " ".join((str(exc) or exc.__class__.__name__).split())[:500]


def _queue_job(
    backend, settings, owner: str, kind: str, data: bytes, name: str, fmt: str, options: dict, idem
) -> tuple[JobRecord, bool]:
    """Store and queue a job; (job, replayed) where replayed means an earlier identical call."""
    digest = hashlib.sha256(kind.encode() + json.dumps(options, sort_keys=True).encode())
    digest.update(data)
    job = JobRecord(
        id=new_job_id(),
        kind=kind,
        owner=owner,
        options=options,
        input_name=name,
        input_format=fmt,
        input_bytes=len(data),
        idempotency_key=idem,
        request_hash=digest.hexdigest(),
    )
    try:
        stored = backend.submit(job, data)
    except QueueFull:
        raise HTTPException(
            429,
            f"the queue holds {settings.max_active_jobs} active jobs; retry later",
            headers={"Retry-After": str(settings.retry_after_s)},
        ) from None
    except IdempotencyConflict:
        raise HTTPException(409, "Idempotency-Key already used with a different request") from None
    return stored, stored.id != job.id


def _accepted(job: JobRecord, replayed: bool, response: Response) -> JobPublic:
    public = job_public(job)
    response.headers["Location"] = public.links.self
    if replayed:
        response.headers["Idempotent-Replayed"] = "true"
    return public


@router.post("/jobs", status_code=202, response_model=JobPublic, responses=CREATE_ERRORS)
def create_job(
    request: Request,
    response: Response,
    backend: BackendDep,
    settings: SettingsDep,
    owner: OwnerDep,
    file: Annotated[UploadFile, File(description="mesh (OBJ PLY OFF STL GLB) or point cloud")],
    field: Annotated[Literal["auto", "learned", "classical"], Form()] = "auto",
    surface: Annotated[Literal["auto", "sdf", "input"], Form()] = "auto",
    target_faces: Annotated[int, Form(ge=0, le=1_000_000, description="0 skips quads")] = 10_000,
    points: Annotated[int, Form(ge=1_000, le=2_000_000)] = 150_000,
    seed: Annotated[int, Form(ge=0, le=2**31 - 1)] = 0,
    previews: Annotated[bool, Form(description="render the preview PNGs")] = True,
    idempotency_key: IdemKey = None,
) -> JobPublic:
    """Queue a reconstruction job for an uploaded mesh or point cloud (202 + the job)."""
    from crossgen.pipeline import RunOptions

    if target_faces > settings.max_target_faces:
        raise HTTPException(422, f"target_faces above this server's {settings.max_target_faces}")
    data = _read_upload(file, settings)
    name = _safe_name(file.filename)
    fmt, is_mesh = _inspect_shape(request, data, name, settings.max_elements)
    if not is_mesh:
        _check_point_cloud(field, surface, settings.model_dir)
    options = {
        "field": field,
        "surface": surface,
        "target_faces": target_faces,
        "points": points,
        "seed": seed,
        "previews": previews,
        "max_elements": settings.max_elements,
        "model_dir": settings.model_dir,
    }
    try:
        RunOptions(**options).validate()
    except ValueError as exc:
        raise HTTPException(422, _line(exc)) from None
    job, replayed = _queue_job(
        backend, settings, owner, "reconstruct", data, name, fmt, options, idempotency_key
    )
    return _accepted(job, replayed, response)


@router.post(
    "/generate",
    status_code=202,
    response_model=JobPublic,
    responses={**CREATE_ERRORS, 503: {"model": Problem, "description": "generation unavailable"}},
)
def create_generate_job(
    response: Response,
    backend: BackendDep,
    settings: SettingsDep,
    owner: OwnerDep,
    file: Annotated[UploadFile, File(description="sketch image (PNG or JPEG)")],
    target_faces: Annotated[int, Form(ge=0, le=1_000_000)] = 4_000,
    seed: Annotated[int, Form(ge=0, le=2**31 - 1)] = 0,
    steps: Annotated[int, Form(ge=1, le=200, description="DDIM steps per stage")] = 20,
    guidance: Annotated[float, Form(ge=0.0, le=20.0)] = 2.0,
    previews: Annotated[bool, Form(description="render the preview PNGs")] = True,
    idempotency_key: IdemKey = None,
) -> JobPublic:
    """Queue a generation job from a sketch; 503 while ``crossgen.generate`` is not installed."""
    try:
        from crossgen import generate
    except ImportError as exc:
        raise HTTPException(503, f"generation is not available on this server: {exc}") from None
    if not callable(getattr(generate, "run", None)):
        raise HTTPException(503, "generation is not available on this server yet")
    if target_faces > settings.max_target_faces:
        raise HTTPException(422, f"target_faces above this server's {settings.max_target_faces}")
    data = _read_upload(file, settings)
    if data.startswith(b"\x89PNG\r\n\x1a\n"):
        fmt = "png"
    elif data.startswith(b"\xff\xd8\xff"):
        fmt = "jpg"
    else:
        raise HTTPException(415, "a sketch must be a PNG or JPEG image")
    options = {
        "target_faces": target_faces,
        "seed": seed,
        "steps": steps,
        "guidance": guidance,
        "previews": previews,
    }
    try:
        generate.GenerateOptions(**options).validate()
    except (TypeError, ValueError) as exc:
        raise HTTPException(422, _line(exc)) from None
    job, replayed = _queue_job(
        backend,
        settings,
        owner,
        "generate",
        data,
        _safe_name(file.filename),
        fmt,
        options,
        idempotency_key,
    )
    return _accepted(job, replayed, response)


def _own_job(backend, owner: str, job_id: str) -> JobRecord:
    job = backend.get(job_id)
    if job is None or job.owner != owner:
        kept = backend.settings.job_retention_s
        raise HTTPException(
            404,
            f"no job {job_id} (never created, not yours, deleted,"
            f" or purged {kept} s after it finished)",
        )
    return job


@router.get("/jobs", response_model=JobsPublic, responses=ERRORS)
def list_jobs(
    backend: BackendDep,
    owner: OwnerDep,
    limit: Annotated[int, Query(ge=1, le=100)] = 20,
    offset: Annotated[int, Query(ge=0, le=1_000_000)] = 0,
    status: JobStatus | None = None,
) -> JobsPublic:
    """The caller's jobs, newest first, one page at a time."""
    jobs, total = backend.list(owner, limit, offset, None if status is None else status.value)
    return JobsPublic(items=[job_public(j) for j in jobs], total=total, limit=limit, offset=offset)


@router.get("/jobs/{job_id}", response_model=JobPublic, responses=ERRORS)
def get_job(job_id: JobId, backend: BackendDep, owner: OwnerDep) -> JobPublic:
    """Status, stage, progress, timings, error and artifact links of one job."""
    return job_public(_own_job(backend, owner, job_id))


@router.get(
    "/jobs/{job_id}/artifacts/{name}",
    response_class=Response,
    responses={**ERRORS, 200: {"content": {"application/octet-stream": {}}}},
)
def get_artifact(job_id: JobId, name: ArtifactName, backend: BackendDep, owner: OwnerDep):
    """Download one artifact of a succeeded job (names from a fixed set)."""
    job = _own_job(backend, owner, job_id)
    found = backend.artifacts.read(job.id, name) if name in job.artifacts else None
    if found is None:
        raise HTTPException(404, f"job {job_id} has no artifact {name}")
    suffix = name[name.rindex(".") :]
    media = MEDIA_TYPES.get(suffix, "application/octet-stream")
    headers = {"Content-Disposition": f'attachment; filename="{name}"'}
    if isinstance(found, bytes):
        return Response(content=found, media_type=media, headers=headers)
    return FileResponse(found, media_type=media, headers=headers)


@router.post(
    "/jobs/{job_id}/cancel",
    response_model=JobPublic,
    responses={**ERRORS, 409: {"model": Problem, "description": "job already finished"}},
)
def cancel_job(job_id: JobId, backend: BackendDep, owner: OwnerDep) -> JobPublic:
    """Cancel a queued job at once, or ask the worker to stop a running one."""
    job = _own_job(backend, owner, job_id)
    if job.status in FINAL:
        raise HTTPException(409, f"job {job_id} already {job.status}")
    job = backend.cancel(job_id)
    if job is None:
        raise HTTPException(404, f"no job {job_id}")
    return job_public(job)


@router.delete(
    "/jobs/{job_id}",
    status_code=204,
    response_class=Response,
    responses={**ERRORS, 409: {"model": Problem, "description": "job is running"}},
)
def delete_job(job_id: JobId, backend: BackendDep, owner: OwnerDep) -> Response:
    """Delete a job with its upload and artifacts (a running job must be cancelled first)."""
    _own_job(backend, owner, job_id)
    try:
        removed = backend.delete(job_id)
    except JobActive:
        raise HTTPException(409, f"job {job_id} is running; cancel it first") from None
    if not removed:
        raise HTTPException(404, f"no job {job_id}")
    return Response(status_code=204)
