"""artifacts.py: where uploads and job outputs live (a local/shared folder, or Redis).

Both stores publish a job's outputs atomically: readers see all of them or
none. :class:`PathStore` renames a finished work folder into place;
:class:`RedisStore` writes every file in one ``MULTI`` with a TTL and refuses
outputs above a size cap. Only names from ``ARTIFACT_NAMES`` are ever stored
or served, so a name from a URL can never reach outside the store.
"""

from __future__ import annotations

import os
import shutil
from abc import ABC, abstractmethod
from pathlib import Path

from crossgen.io import atomic_write
from service.queue.base import ARTIFACT_NAMES


class ArtifactTooLarge(Exception):
    """A job's outputs exceed the store's size cap."""


def input_filename(fmt: str) -> str:
    """File name an upload of format ``fmt`` is stored under (extension from the content)."""
    return f"input.{fmt}" if fmt.isalnum() else "input.bin"


class ArtifactStore(ABC):
    """Uploads and outputs of jobs, by job id."""

    @abstractmethod
    def put_input(self, job_id: str, data: bytes, fmt: str) -> None:
        """Keep the upload of ``job_id`` (format ``fmt``) until the job is deleted."""

    @abstractmethod
    def fetch_input(self, job_id: str, workdir: Path) -> Path:
        """Make the upload available as a local file inside ``workdir``; its path."""

    @abstractmethod
    def put_outputs(self, job_id: str, src: Path) -> dict[str, int]:
        """Publish the known artifacts found in folder ``src``; name -> bytes."""

    @abstractmethod
    def read(self, job_id: str, name: str) -> bytes | Path | None:
        """The artifact as bytes or as a local file path; None when missing."""

    @abstractmethod
    def delete(self, job_id: str) -> None:
        """Forget the upload and the artifacts of ``job_id``."""


class PathStore(ArtifactStore):
    """Folders under ``root``: ``inputs/<id>/input.<fmt>`` and ``artifacts/<id>/<name>``."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        for sub in ("inputs", "artifacts", "work"):
            (self.root / sub).mkdir(parents=True, exist_ok=True)

    def work_root(self) -> Path:
        """Scratch folder on the same file system (so publishing is a rename)."""
        return self.root / "work"

    def put_input(self, job_id: str, data: bytes, fmt: str) -> None:
        folder = self.root / "inputs" / job_id
        folder.mkdir(parents=True, exist_ok=True)
        atomic_write(folder / input_filename(fmt), lambda f: f.write(data))

    def fetch_input(self, job_id: str, workdir: Path) -> Path:
        files = [p for p in (self.root / "inputs" / job_id).glob("input.*")]
        if not files:
            raise FileNotFoundError(f"upload of job {job_id} is missing")
        return files[0]

    def put_outputs(self, job_id: str, src: Path) -> dict[str, int]:
        staged = self.root / "artifacts" / f".{job_id}.staging"
        shutil.rmtree(staged, ignore_errors=True)
        staged.mkdir(parents=True)
        sizes = {}
        for name in ARTIFACT_NAMES:
            if (src / name).is_file():
                os.replace(src / name, staged / name)
                sizes[name] = (staged / name).stat().st_size
        final = self.root / "artifacts" / job_id
        if final.exists():  # outputs of an earlier attempt
            shutil.rmtree(final)
        os.replace(staged, final)
        return sizes

    def read(self, job_id: str, name: str) -> bytes | Path | None:
        if name not in ARTIFACT_NAMES:
            return None
        path = self.root / "artifacts" / job_id / name
        return path if path.is_file() else None

    def delete(self, job_id: str) -> None:
        shutil.rmtree(self.root / "inputs" / job_id, ignore_errors=True)
        shutil.rmtree(self.root / "artifacts" / job_id, ignore_errors=True)


class RedisStore(ArtifactStore):
    """Keys ``crossgen:input:<id>`` and ``crossgen:artifact:<id>:<name>`` with a TTL."""

    def __init__(self, client, ttl_s: int, max_bytes: int) -> None:
        self.client, self.ttl_s, self.max_bytes = client, int(ttl_s), int(max_bytes)

    def _input_key(self, job_id: str) -> str:
        return f"crossgen:input:{job_id}"

    def _key(self, job_id: str, name: str) -> str:
        return f"crossgen:artifact:{job_id}:{name}"

    def put_input(self, job_id: str, data: bytes, fmt: str) -> None:
        self.client.hset(self._input_key(job_id), mapping={"fmt": fmt, "data": data})
        self.client.expire(self._input_key(job_id), self.ttl_s)

    def fetch_input(self, job_id: str, workdir: Path) -> Path:
        fmt, data = self.client.hmget(self._input_key(job_id), ["fmt", "data"])
        if data is None:
            raise FileNotFoundError(f"upload of job {job_id} is missing (expired?)")
        path = Path(workdir) / input_filename(fmt.decode())
        path.write_bytes(data)
        return path

    def put_outputs(self, job_id: str, src: Path) -> dict[str, int]:
        files = {n: (src / n).read_bytes() for n in ARTIFACT_NAMES if (src / n).is_file()}
        total = sum(len(b) for b in files.values())
        if total > self.max_bytes:
            raise ArtifactTooLarge(
                f"artifacts are {total} bytes, above the {self.max_bytes}-byte cap"
            )
        pipe = self.client.pipeline(transaction=True)
        stale = [self._key(job_id, n) for n in ARTIFACT_NAMES if n not in files]
        if stale:  # outputs of an earlier attempt
            pipe.delete(*stale)
        for name, data in files.items():
            pipe.set(self._key(job_id, name), data, ex=self.ttl_s)
        pipe.execute()
        return {n: len(b) for n, b in files.items()}

    def read(self, job_id: str, name: str) -> bytes | Path | None:
        if name not in ARTIFACT_NAMES:
            return None
        return self.client.get(self._key(job_id, name))

    def delete(self, job_id: str) -> None:
        keys = [self._key(job_id, n) for n in ARTIFACT_NAMES] + [self._input_key(job_id)]
        self.client.delete(*keys)
