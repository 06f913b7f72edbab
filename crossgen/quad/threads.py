"""threads.py: a second thread for the kernels of ``quad_mesh`` that release the GIL.

The pipeline is a chain of stages, each needing the previous one's result, so the second core
is used inside stages whose work splits into independent parts: the vertices of one colour of
the position field, the queries of the surface projection, the conformal scale's factorisation
beside its right-hand side. The parts run in numba ``nogil`` kernels or SuperLU (which release
the GIL), the caller's thread doing its share, and every part writes only its own rows, so the
result does not depend on the number of threads or on which thread does which part.

Work is handed out in chunks from a shared counter: when the other core is busy (another
process), the caller takes the chunks the helper thread does not get to, and it waits at the
end only for a chunk the helper has started; a whole job the helper has not started yet runs
on the caller's thread (:class:`Job`). A forked child starts its own helper.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor

__all__ = [
    "Job",
    "available_cores",
    "chunk_size",
    "other_runnable",
    "resolve",
    "run_chunks",
    "submit",
]

_POOL: ThreadPoolExecutor | None = None
_POOL_LOCK = threading.Lock()


def available_cores() -> int:
    """CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def other_runnable() -> int | None:
    """Runnable tasks on the machine besides the caller (``/proc/loadavg``'s instantaneous
    count less one), None where that is not known."""
    try:
        with open("/proc/loadavg") as f:
            return max(int(f.read().split()[3].split("/")[0]) - 1, 0)
    except (OSError, ValueError, IndexError):
        return None


def resolve(threads: int | None) -> int:
    """Threads to use, at most 2 (one helper thread): ``threads``, or for None 2 where the
    process may run on 2 or more CPUs and fewer other tasks are runnable than the other CPUs,
    else 1. Each colour phase of the position field ends at a barrier, so a helper thread that
    must share its core with another process makes the call slower, not faster."""
    if threads is None:
        cores = available_cores()
        busy = other_runnable()
        return 2 if cores >= 2 and (busy is None or busy < cores - 1) else 1
    if threads < 1:
        raise ValueError("threads must be at least 1")
    return min(int(threads), 2)


def _pool() -> ThreadPoolExecutor:
    global _POOL
    with _POOL_LOCK:
        if _POOL is None:
            _POOL = ThreadPoolExecutor(max_workers=1, thread_name_prefix="crossgen-quad")
        return _POOL


def _after_fork() -> None:
    """In a forked child the parent's helper thread does not exist: start a new pool on need."""
    global _POOL, _POOL_LOCK
    _POOL, _POOL_LOCK = None, threading.Lock()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_after_fork)


class Job:
    """``fn(*args)`` handed to the helper thread (``start``, else kept for later); :meth:`result`
    runs it on the caller's thread instead if the helper has not started it (not handed over,
    busy with other work, or not scheduled), so the caller never waits for a job that has not
    begun."""

    def __init__(self, fn: Callable, args: tuple, start: bool = True):
        self._fn, self._args = fn, args
        self._future: Future | None = _pool().submit(fn, *args) if start else None

    def result(self):
        """The value of ``fn(*args)`` (its exception, if it raised)."""
        if self._future is None or self._future.cancel():
            return self._fn(*self._args)
        return self._future.result()


def submit(fn: Callable, *args, threads: int = 2) -> Job:
    """``fn(*args)`` on the helper thread where ``threads > 1``; with one thread it runs on the
    caller's when :meth:`Job.result` is called (:class:`Job`)."""
    return Job(fn, args, start=threads > 1)


# A shared range is cut into about this many chunks (at least _LEAST items each): the caller's
# thread and the helper end a range at most one chunk apart, and each chunk costs a call.
_PARTS = 16
_LEAST = 256


def chunk_size(n: int) -> int:
    """Items per chunk when ``n`` items are shared: ``n / 16`` rounded up, at least 256."""
    return max(_LEAST, -(-n // _PARTS))


def run_chunks(fn: Callable[[int, int], None], n: int, threads: int) -> None:
    """``fn(lo, hi)`` for the chunks ``[lo, hi)`` of ``range(n)`` (:func:`chunk_size` items).

    With ``threads = 2`` and more than one chunk the caller and the helper thread take chunks in
    turn from one counter; ``fn`` must then release the GIL for the time to overlap and write
    only what belongs to its chunk. Exceptions of the helper are raised here."""
    chunk = chunk_size(n)
    if threads < 2 or n <= chunk:
        for lo in range(0, n, chunk):
            fn(lo, min(lo + chunk, n))
        return
    starts = iter(range(0, n, chunk))  # next() on it is atomic under the GIL

    def take() -> None:
        for lo in starts:
            fn(lo, min(lo + chunk, n))

    helper = submit(take)
    take()
    helper.result()  # not started: it finds no chunk left
