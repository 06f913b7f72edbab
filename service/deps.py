"""deps.py: FastAPI dependencies: settings, the backend, the caller's identity."""

from __future__ import annotations

import hashlib
import hmac
from typing import Annotated

from fastapi import Depends, HTTPException, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from service.config import Settings
from service.queue.base import Backend

bearer = HTTPBearer(auto_error=False, description="an API key, when the server requires keys")


def get_settings_dep(request: Request) -> Settings:
    """The settings the app was created with."""
    return request.app.state.settings


def get_backend(request: Request) -> Backend:
    """The app's queue backend."""
    return request.app.state.backend


def owner_of(key: str) -> str:
    """The stored owner id of an API key (a hash, never the key itself)."""
    return hashlib.sha256(key.encode()).hexdigest()[:24]


def get_owner(
    settings: Annotated[Settings, Depends(get_settings_dep)],
    creds: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)],
) -> str:
    """The caller's owner id: "" when keys are off, else the hash of a valid key (401 if not)."""
    if not settings.api_keys:
        return ""
    given = creds.credentials if creds is not None else ""
    if given and any(hmac.compare_digest(given, k) for k in settings.api_keys):
        return owner_of(given)
    raise HTTPException(
        status_code=401,
        detail="a valid API key is required: Authorization: Bearer <key>",
        headers={"WWW-Authenticate": "Bearer"},
    )


SettingsDep = Annotated[Settings, Depends(get_settings_dep)]
BackendDep = Annotated[Backend, Depends(get_backend)]
OwnerDep = Annotated[str, Depends(get_owner)]
