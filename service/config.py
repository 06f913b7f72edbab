"""config.py: service settings, read from ``CROSSGEN_*`` environment variables.

Every knob of the API and its workers lives here so a container is configured
by environment alone (``CROSSGEN_QUEUE=redis CROSSGEN_REDIS_URL=... crossgen serve``).
List settings (``api_keys``, ``cors_origins``) accept a comma-separated string.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict


class Settings(BaseSettings):
    """Settings of the API process and of the workers (same environment for both)."""

    model_config = SettingsConfigDict(env_prefix="CROSSGEN_", extra="ignore")

    # queue backend: "embedded" (SQLite WAL + workers started by `crossgen serve`) or "redis"
    queue: Literal["embedded", "redis"] = "embedded"
    # folder of the SQLite job table, uploads and artifacts (embedded; "path" artifact store)
    data_dir: Path = Path("crossgen-data")
    redis_url: str = "redis://127.0.0.1:6379/0"
    # where the redis backend keeps uploads and artifacts: "redis" (TTL, size cap) or "path"
    artifact_store: Literal["redis", "path"] = "redis"
    artifact_ttl_s: int = Field(default=24 * 3600, ge=60)  # redis artifact lifetime
    artifact_max_bytes: int = Field(default=64 * 2**20, ge=1024)  # redis: cap per job
    # finished jobs (record, upload, artifacts) are purged this long after they finished;
    # None: artifact_ttl_s, so a job record never outlives its artifacts (both backends)
    job_ttl_s: int | None = Field(default=None, ge=1)
    # limits
    max_upload_bytes: int = Field(default=64 * 2**20, ge=1024)  # 413 above
    max_elements: int = Field(default=5_000_000, ge=10)  # vertices + faces, 422 above
    max_target_faces: int = Field(default=200_000, ge=0)
    inspect_timeout_s: float = Field(default=20.0, gt=0)  # parse time allowed per upload
    inspectors: int = Field(default=2, ge=1)  # processes that parse uploads for the API
    job_timeout_s: float = Field(default=600.0, gt=0)  # a running job is killed after this
    max_active_jobs: int = Field(default=200, ge=1)  # queued + running; 429 above
    retry_after_s: int = Field(default=10, ge=1)  # Retry-After header of a 429
    max_attempts: int = Field(default=2, ge=1)  # runs of a job whose worker was lost
    lease_s: float = Field(default=15.0, gt=0)  # a running job without heartbeat is lost
    # workers started by `crossgen serve` for the embedded backend
    workers: int = Field(default=2, ge=0)
    warmup: bool = True  # workers run one tiny job at start so forked jobs start warm
    # security: an empty list turns authentication off
    api_keys: Annotated[list[str], NoDecode] = []
    cors_origins: Annotated[list[str], NoDecode] = []
    # model folder for the learned field (None: the shipped default)
    model_dir: str | None = None
    require_model: bool = False  # /readyz fails when no learned model is found

    @field_validator("api_keys", "cors_origins", mode="before")
    @classmethod
    def _split_commas(cls, value: object) -> object:
        if isinstance(value, str):
            return [part.strip() for part in value.split(",") if part.strip()]
        return value

    @property
    def job_retention_s(self) -> int:
        """Seconds a finished job is kept: ``job_ttl_s``, else ``artifact_ttl_s``."""
        return int(self.job_ttl_s if self.job_ttl_s is not None else self.artifact_ttl_s)

    @property
    def sqlite_path(self) -> Path:
        """The embedded backend's job table."""
        return self.data_dir / "jobs.sqlite"


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """Settings from the environment, read once per process."""
    return Settings()
