"""app.py: ``create_app()``, the FastAPI application of the crossgen service.

The app holds its settings, one queue backend and a Prometheus registry in
``app.state``. A background thread re-queues jobs whose worker was lost
(:meth:`Backend.reap`), so a job never stays in ``running`` for longer than
the lease, whichever backend runs it. The web page (``service/static``) is
served at ``/`` and ``/static``.
"""

from __future__ import annotations

import logging
import threading
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import FastAPI, Request
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import FileResponse, JSONResponse
from fastapi.routing import APIRoute
from fastapi.staticfiles import StaticFiles

from crossgen import __version__
from service.config import Settings, get_settings
from service.inspect import Inspector
from service.limits import BodySizeLimit
from service.metrics import build_registry
from service.queue import open_backend
from service.routes import health, jobs

log = logging.getLogger("crossgen.service")
STATIC = Path(__file__).resolve().parent / "static"
DESCRIPTION = """Cross fields, SDF meshes and quad meshes for uploaded meshes and point clouds.

Create a job with `POST /v1/jobs` (multipart upload), poll `GET /v1/jobs/{id}` until
`status` is `succeeded`, then download `artifacts[].url`. With API keys configured,
send `Authorization: Bearer <key>`; each key sees only its own jobs.
"""


def _operation_id(route: APIRoute) -> str:
    return f"{route.tags[0]}-{route.name}" if route.tags else route.name


def _reaper(app: FastAPI, stop: threading.Event) -> None:
    """Re-queue or fail lost jobs every third of the lease."""
    backend, period = app.state.backend, max(0.5, app.state.settings.lease_s / 3)
    while not stop.wait(period):
        try:
            lost = backend.reap()
            if lost:
                log.warning("re-queued or failed lost jobs: %s", ", ".join(lost))
        except Exception:  # noqa: BLE001 - the reaper must outlive a flaky connection
            log.exception("reaper pass failed")


@asynccontextmanager
async def _lifespan(app: FastAPI):
    threading.Thread(target=app.state.inspector.start, daemon=True).start()
    stop = threading.Event()
    thread = threading.Thread(target=_reaper, args=(app, stop), name="reaper", daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join(5)
        app.state.inspector.close()


def create_app(settings: Settings | None = None) -> FastAPI:
    """The API for ``settings`` (default: from the ``CROSSGEN_*`` environment)."""
    settings = settings or get_settings()
    app = FastAPI(
        title="crossgen",
        version=__version__,
        description=DESCRIPTION,
        generate_unique_id_function=_operation_id,
        lifespan=_lifespan,
    )
    app.state.settings = settings
    app.state.backend = open_backend(settings)
    app.state.registry = build_registry(app.state.backend)
    app.state.inspector = Inspector(settings.inspectors, settings.inspect_timeout_s)
    app.include_router(jobs.router)
    app.include_router(health.router)
    if settings.cors_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=settings.cors_origins,
            allow_methods=["GET", "POST", "DELETE"],
            allow_headers=["Authorization", "Idempotency-Key", "Content-Type"],
            expose_headers=["Location", "Retry-After", "Idempotent-Replayed"],
        )
    # the size cap must see the raw body first, so it wraps everything else
    app.add_middleware(BodySizeLimit, max_bytes=settings.max_upload_bytes + 64 * 1024)

    @app.exception_handler(Exception)
    async def _internal(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return JSONResponse({"detail": "internal server error"}, status_code=500)

    @app.get("/", include_in_schema=False)
    def index():
        page = STATIC / "index.html"
        if page.is_file():
            return FileResponse(page, media_type="text/html")
        return JSONResponse({"service": "crossgen", "docs": "/docs", "api": "/v1/jobs"})

    if STATIC.is_dir():
        app.mount("/static", StaticFiles(directory=STATIC), name="static")
    return app
