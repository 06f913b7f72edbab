"""health.py: ``/healthz`` (alive), ``/readyz`` (queue reachable, model found) and ``/metrics``."""

from __future__ import annotations

from fastapi import APIRouter, Request, Response
from fastapi.responses import JSONResponse
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from service.deps import BackendDep, SettingsDep
from service.schemas import Health, Ready

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=Health)
def healthz() -> Health:
    """The process answers."""
    return Health(status="ok")


@router.get("/readyz", response_model=Ready, responses={503: {"model": Ready}})
def readyz(backend: BackendDep, settings: SettingsDep) -> JSONResponse:
    """Ready when the queue answers and, with ``CROSSGEN_REQUIRE_MODEL``, a model is found."""
    checks: dict[str, str] = {}
    try:
        backend.ping()
        checks["queue"] = "ok"
    except Exception as exc:  # noqa: BLE001 - any failure means not ready
        checks["queue"] = f"unreachable: {exc.__class__.__name__}"
    model = _model_info(settings.model_dir)
    if model is None:
        checks["model"] = "missing" if settings.require_model else "none (classical field only)"
    elif "error" in model:
        checks["model"] = f"broken: {model['error']}"
    else:
        checks["model"] = "ok"
    model_ok = checks["model"] == "ok" or (model is None and not settings.require_model)
    ready = checks["queue"] == "ok" and model_ok
    body = Ready(ready=ready, queue=backend.name, checks=checks, model=model)
    return JSONResponse(body.model_dump(), status_code=200 if ready else 503)


def _model_info(model_dir: str | None) -> dict | None:
    """Name and version of the learned model workers will load, or None."""
    try:
        from crossgen import runtime
    except ImportError:
        return None
    try:
        path = runtime.find_model_dir(model_dir)
    except ValueError as exc:  # a named folder without model.json
        return {"path": str(model_dir), "error": str(exc)[:300]}
    if path is None:
        return None
    try:
        info = dict(runtime.load_predictor(model_dir).info)
    except Exception as exc:  # noqa: BLE001 - a broken model is reported, not raised
        return {"path": str(path), "error": f"{exc.__class__.__name__}: {exc}"[:300]}
    return {k: v for k, v in info.items() if isinstance(v, str | int | float | bool) or v is None}


@router.get(
    "/metrics",
    response_class=Response,
    responses={200: {"content": {"text/plain": {}}, "description": "Prometheus text format"}},
)
def metrics(request: Request) -> Response:
    """Prometheus metrics: ``crossgen_jobs{state}``, queue depth, stage durations."""
    data = generate_latest(request.app.state.registry)
    return Response(content=data, media_type=CONTENT_TYPE_LATEST)
