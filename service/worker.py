"""worker.py: the embedded backend's worker process (``python -m service.worker``).

``crossgen serve`` starts these and restarts any that die. Each one claims the
oldest queued job from the SQLite table, runs it through :func:`service.jobs.execute`,
and while idle re-queues jobs whose worker was lost. SIGTERM stops it after
handing its current job back to the queue; it also exits when its parent dies.
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import time

from service.config import Settings, get_settings
from service.jobs import die_with_parent, execute, worker_id
from service.queue.embedded import EmbeddedBackend

log = logging.getLogger("crossgen.service.worker")
IDLE_SLEEP_S = 0.2
REAP_EVERY_S = 2.0


def preload(warm: bool = True) -> None:
    """Import the pipeline once in the worker, so every forked job starts warm.

    With ``warm``, also run one tiny job here: the numba functions it loads from
    the on-disk cache are then inherited by every forked job process.
    """
    import crossgen.pipeline  # noqa: F401

    for name in ("crossgen.io", "crossgen.field", "crossgen.quad", "crossgen.runtime"):
        try:
            __import__(name)
        except ImportError as exc:  # a stage that is not installed fails inside its job
            log.warning("preload %s: %s", name, exc)
    if warm:
        _warm_up()


def _warm_up() -> None:
    """One small classical job on an analytic ellipsoid (failures only logged)."""
    import tempfile
    from pathlib import Path

    try:
        from crossgen import analytic, io
        from crossgen.pipeline import RunOptions, run

        shape = analytic.make_shape("ellipsoid", faces=600, seed=0)
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "warm.obj"
            io.save_obj(path, shape.V, shape.F)
            t0 = time.perf_counter()
            run(path, Path(tmp) / "out", RunOptions(field="classical", target_faces=50))
        log.info("warm-up job took %.2f s", time.perf_counter() - t0)
    except Exception as exc:  # noqa: BLE001 - a cold worker still works
        log.warning("warm-up failed: %s", exc)


def serve_forever(settings: Settings, *, burst: bool = False) -> int:
    """Claim and run jobs until SIGTERM (or, with ``burst``, until the queue is empty)."""
    stopping = []
    signal.signal(signal.SIGTERM, lambda *_: stopping.append(True))
    signal.signal(signal.SIGINT, lambda *_: stopping.append(True))
    parent = os.getppid()
    backend = EmbeddedBackend(settings)
    preload(settings.warmup)
    me, last_reap = worker_id(), 0.0
    log.info("embedded worker %s on %s", me, settings.sqlite_path)
    while not stopping and os.getppid() == parent:
        job = backend.claim_next(me)
        if job is None:
            if burst:
                break
            if time.monotonic() - last_reap > REAP_EVERY_S:
                backend.reap()
                last_reap = time.monotonic()
            time.sleep(IDLE_SLEEP_S)
            continue
        execute(backend, job, me, stop=lambda: bool(stopping) or os.getppid() != parent)
    backend.close()
    return 0


def main() -> int:
    """Entry point of ``python -m service.worker`` (environment-configured)."""
    die_with_parent(signal.SIGTERM)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    return serve_forever(get_settings(), burst="--burst" in sys.argv[1:])


if __name__ == "__main__":
    raise SystemExit(main())
