"""cli_worker.py: ``crossgen worker``, a worker of the redis queue backend.

Runs an rq worker on the ``crossgen`` queue of ``CROSSGEN_REDIS_URL``; start as
many as you like on any machine that reaches Redis (and the shared artifact
path when ``CROSSGEN_ARTIFACT_STORE=path``). Jobs run in forked child processes
(:mod:`service.jobs`), so a crashing job never takes the worker down.
"""

from __future__ import annotations

import argparse
import logging
import os


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``crossgen worker``."""
    p.add_argument("--redis-url", default=None, help="overrides CROSSGEN_REDIS_URL")
    p.add_argument("--burst", action="store_true", help="exit once the queue is empty")
    p.add_argument("--name", default=None, help="rq worker name (default: host and pid)")


def main(args: argparse.Namespace) -> int:
    """Run the rq worker until SIGTERM (or until the queue is empty with --burst)."""
    if args.redis_url:
        os.environ["CROSSGEN_REDIS_URL"] = args.redis_url
    os.environ["CROSSGEN_QUEUE"] = "redis"
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    from rq import SimpleWorker

    from service.config import get_settings
    from service.queue.redis_backend import RQ_QUEUE, RedisBackend
    from service.worker import preload

    get_settings.cache_clear()
    backend = RedisBackend(get_settings())
    backend.ping()
    preload(backend.settings.warmup)
    worker = SimpleWorker([RQ_QUEUE], connection=backend.client, name=args.name)
    worker.work(burst=args.burst, with_scheduler=False, logging_level="WARNING")
    return 0


if __name__ == "__main__":  # `python -m service.cli_worker`, same as `crossgen worker`
    _p = argparse.ArgumentParser(prog="crossgen worker")
    add_arguments(_p)
    raise SystemExit(main(_p.parse_args()))
