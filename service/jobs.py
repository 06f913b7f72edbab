"""jobs.py: running one claimed job, the same way for both queue backends.

The worker process claims a job, then :func:`execute` forks a child that runs
:func:`crossgen.pipeline.run` (or ``crossgen.generate.run``) and sends its
progress back through a pipe. The parent stays responsive the whole time: it
heartbeats, forwards progress, kills the child on timeout or cancellation, and
turns every outcome into a final state. A crash inside the child (segfault,
out of memory) fails the job with ``internal_error``; it cannot take the worker,
let alone the API, down. Outputs are published atomically by the artifact store.
"""

from __future__ import annotations

import ctypes
import logging
import multiprocessing
import os
import shutil
import signal
import socket
import tempfile
import time
from pathlib import Path

from service.artifacts import ArtifactTooLarge, PathStore
from service.queue.base import Backend, JobRecord, JobStatus

log = logging.getLogger("crossgen.service.jobs")
_PR_SET_PDEATHSIG = 1
HEARTBEAT_S = 1.0


def worker_id() -> str:
    """Identity of this worker process, ``host:pid``."""
    return f"{socket.gethostname()}:{os.getpid()}"


def die_with_parent(sig: int = signal.SIGKILL) -> None:
    """Ask Linux to send ``sig`` to this process when its parent dies (no-op elsewhere)."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
    except (OSError, AttributeError):
        pass


def one_line(exc: BaseException) -> str:
    """An exception as one readable line."""
    text = str(exc) or exc.__class__.__name__
    return " ".join(text.split())[:500]


def _run_child(kind: str, input_path: str, outdir: str, options: dict, conn) -> None:
    """Body of the job process: run the job, send ``("ok", seconds)`` or an error."""
    die_with_parent()
    try:

        def progress(stage: str, fraction: float) -> None:
            conn.send(("progress", str(stage), float(fraction)))

        if kind == "generate":
            from crossgen import generate

            report = generate.run(input_path, outdir, generate.GenerateOptions(**options), progress)
        else:
            from crossgen.pipeline import RunOptions, run

            report = run(input_path, outdir, RunOptions(**options), progress=progress)
        conn.send(("ok", dict(report.get("seconds", {}))))
    except ValueError as exc:
        conn.send(("invalid_input", one_line(exc)))
    except MemoryError:
        conn.send(("internal_error", "the job ran out of memory"))
    except Exception as exc:  # noqa: BLE001 - every failure becomes a job error
        conn.send(("internal_error", f"{exc.__class__.__name__}: {one_line(exc)}"))
    finally:
        conn.close()
        os._exit(0)


def _workdir(backend: Backend, job: JobRecord) -> Path:
    store = backend.artifacts
    root = store.work_root() if isinstance(store, PathStore) else None
    return Path(tempfile.mkdtemp(prefix=f"{job.id}-{job.attempts}-", dir=root))


def _named_input(stored: Path, workdir: Path, name: str) -> Path:
    """The upload under the client's (sanitised) file name, as `crossgen run` would see it."""
    safe = Path(name).name.lstrip(".") or "upload"
    named = workdir / "input" / safe
    named.parent.mkdir()
    os.symlink(stored.resolve(), named)
    return named


def execute(backend: Backend, job: JobRecord, worker: str, stop=lambda: False) -> str:
    """Run the claimed ``job`` to a final state; returns the outcome code.

    ``stop()`` returning True (worker shutting down) kills the child and puts the
    job back in the queue without counting the attempt.
    """
    workdir, code = _workdir(backend, job), "error"
    try:
        input_path = _named_input(backend.input_path(job.id, workdir), workdir, job.input_name)
        outdir = workdir / "out"
        code, detail = _supervise(backend, job, worker, input_path, outdir, stop)
        if code == "ok":
            try:
                sizes = backend.artifacts.put_outputs(job.id, outdir)
            except ArtifactTooLarge as exc:
                code, detail = "artifact_too_large", str(exc)
            else:
                backend.complete(
                    job.id, worker, JobStatus.succeeded, timings=detail, artifacts=sizes
                )
                return code
        if code == "cancelled":
            backend.complete(
                job.id, worker, JobStatus.cancelled, error=("cancelled", "cancelled by the client")
            )
        elif code == "shutdown":
            backend.give_back(job.id, worker)
        elif code != "lost":
            backend.complete(job.id, worker, JobStatus.failed, error=(code, detail))
        return code
    except FileNotFoundError as exc:
        code = "input_missing"
        backend.complete(job.id, worker, JobStatus.failed, error=(code, one_line(exc)))
        return code
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
        log.info("job %s attempt %d: %s", job.id, job.attempts, code)


def _supervise(backend, job, worker, input_path, outdir, stop) -> tuple[str, object]:
    """Fork the job process and watch it; (outcome code, seconds dict or message)."""
    ctx = multiprocessing.get_context("fork")
    recv, send = ctx.Pipe(duplex=False)
    proc = ctx.Process(
        target=_run_child, args=(job.kind, str(input_path), str(outdir), job.options, send)
    )
    proc.start()
    send.close()
    deadline = time.monotonic() + backend.settings.job_timeout_s
    outcome: tuple[str, object] | None = None
    stage, fraction, last_beat, eof = None, None, 0.0, False
    try:
        while True:
            if not eof and recv.poll(0.2):
                try:
                    msg = recv.recv()
                except EOFError:
                    eof = True
                else:
                    if msg[0] == "progress":
                        stage, fraction = msg[1], msg[2]
                    else:
                        outcome = (msg[0], msg[1])
            elif eof:
                proc.join(0.2)
            if outcome is None:
                outcome = _interrupt(
                    backend, job, worker, stage, fraction, deadline, stop, last_beat
                )
                if outcome is not None and outcome[0] == "beat":
                    last_beat, outcome = time.monotonic(), None
            if outcome is not None and outcome[0] not in ("ok", "invalid_input", "internal_error"):
                _kill(proc)
                return outcome
            if eof and not proc.is_alive():
                break
        proc.join()
        if outcome is None:
            how = (
                f"signal {-proc.exitcode}" if (proc.exitcode or 0) < 0 else f"exit {proc.exitcode}"
            )
            return "internal_error", f"the job process died ({how})"
        return outcome
    finally:
        _kill(proc)
        recv.close()


def _interrupt(backend, job, worker, stage, fraction, deadline, stop, last_beat):
    """Why the running job must stop now, ("beat", None) after a heartbeat, or None."""
    now = time.monotonic()
    if now > deadline:
        limit = backend.settings.job_timeout_s
        return "timeout", f"the job ran longer than the {limit:g} s limit"
    if stop():
        return "shutdown", "the worker is shutting down"
    if now - last_beat < HEARTBEAT_S:
        return None
    rec = backend.report(job.id, worker, stage, fraction)
    if rec is None or rec.status != JobStatus.running or rec.worker != worker:
        return "lost", "the job was deleted or handed to another worker"
    if rec.cancel_requested:
        return "cancelled", "cancelled by the client"
    return "beat", None


def _kill(proc) -> None:
    if proc.is_alive():
        proc.kill()
        proc.join(5)


# --- rq entry point (the redis backend) ---

_BACKEND: Backend | None = None


def run_rq_job(job_id: str) -> str:
    """What an rq job of the ``crossgen`` queue runs inside ``crossgen worker``."""
    global _BACKEND
    if _BACKEND is None:
        from service.config import get_settings
        from service.queue.redis_backend import RedisBackend

        _BACKEND = RedisBackend(get_settings())
    worker = worker_id()
    job = _BACKEND.claim_id(job_id, worker)
    if job is None:  # cancelled, deleted or already done by another attempt
        return "skipped"
    return execute(_BACKEND, job, worker)
