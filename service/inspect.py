"""inspect.py: upload checks in sandbox processes, so a hostile file cannot hang the API.

Recognising and parsing an upload (``crossgen.io.sniff_format`` and
``load_bytes`` with the element limit) runs in a small pool of spawned
processes. A parse that outlives ``inspect_timeout_s`` (a decompression or
instancing bomb) or that kills its process is refused with a reason, the
process is replaced, and the API thread that asked goes on serving.
"""

from __future__ import annotations

import multiprocessing
import queue
import threading


class UploadRejected(Exception):
    """An upload the API refuses: ``status`` (415, 422, or 429 when busy) and a reason."""

    def __init__(self, status: int, reason: str) -> None:
        super().__init__(reason)
        self.status, self.reason = status, reason


def _line(exc: BaseException) -> str:
    return " ".join((str(exc) or exc.__class__.__name__).split())[:500]


def _serve(conn) -> None:
    """Body of an inspector process: answer (data, name, max_elements) requests forever."""
    from service.jobs import die_with_parent

    die_with_parent()
    from crossgen import io

    while True:
        try:
            data, name, max_elements = conn.recv()
        except EOFError:
            return
        try:
            fmt = io.sniff_format(data, name)
        except ValueError as exc:
            conn.send(("unsupported", _line(exc)))
            continue
        try:
            shape = io.load_bytes(data, name, max_elements=max_elements)
        except (ValueError, MemoryError, OverflowError) as exc:
            conn.send(("invalid", f"invalid {fmt} upload: {_line(exc)}"))
        except Exception as exc:  # noqa: BLE001 - a parser bug is still a refused upload
            conn.send(("invalid", f"could not read this {fmt} file ({exc.__class__.__name__})"))
        else:
            conn.send(("ok", fmt, bool(shape.is_mesh)))


class Inspector:
    """A pool of ``size`` inspector processes, started on first use."""

    def __init__(self, size: int, timeout_s: float) -> None:
        self.size, self.timeout_s = max(1, size), timeout_s
        self._ctx = multiprocessing.get_context("spawn")
        self._idle: queue.Queue = queue.Queue()
        self._lock = threading.Lock()
        self._started = False
        self._all: list = []

    def _spawn(self):
        parent, child = self._ctx.Pipe()
        proc = self._ctx.Process(target=_serve, args=(child,), daemon=True, name="inspector")
        proc.start()
        child.close()
        self._all.append(proc)
        return proc, parent

    def start(self) -> None:
        """Start the processes (idempotent)."""
        with self._lock:
            if not self._started:
                for _ in range(self.size):
                    self._idle.put(self._spawn())
                self._started = True

    def inspect(self, data: bytes, name: str, max_elements: int) -> tuple[str, bool]:
        """(format, is_mesh) of an acceptable upload; raises UploadRejected otherwise."""
        self.start()
        try:
            proc, conn = self._idle.get(timeout=self.timeout_s)
        except queue.Empty:
            raise UploadRejected(429, "every upload reader is busy; retry later") from None
        healthy = False
        try:
            conn.send((data, name, max_elements))
            if not conn.poll(self.timeout_s):
                raise UploadRejected(
                    422, f"reading this upload took longer than {self.timeout_s:g} s; refused"
                )
            answer = conn.recv()
            healthy = True
        except (EOFError, OSError):
            raise UploadRejected(422, "the reader crashed on this upload; refused") from None
        finally:
            if healthy:
                self._idle.put((proc, conn))
            else:
                proc.kill()
                proc.join(5)
                conn.close()
                self._all.remove(proc)
                self._idle.put(self._spawn())
        if answer[0] == "unsupported":
            raise UploadRejected(415, f"unsupported upload: {answer[1]}")
        if answer[0] == "invalid":
            raise UploadRejected(422, answer[1])
        return answer[1], answer[2]

    def close(self) -> None:
        """Stop every process."""
        for proc in list(self._all):
            proc.kill()
            proc.join(5)
        self._all.clear()
