"""queue: job table and queue backends behind one interface (:class:`base.Backend`)."""

from __future__ import annotations

from service.config import Settings
from service.queue.base import Backend


def open_backend(settings: Settings) -> Backend:
    """The backend named by ``settings.queue`` ("embedded" or "redis")."""
    if settings.queue == "redis":
        from service.queue.redis_backend import RedisBackend

        return RedisBackend(settings)
    from service.queue.embedded import EmbeddedBackend

    return EmbeddedBackend(settings)
