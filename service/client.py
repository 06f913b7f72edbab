"""client.py: a minimal standard-library client of the REST API (benchmarks, smoke tests).

Example
-------
>>> c = Client("http://127.0.0.1:8000")                      # doctest: +SKIP
>>> job = c.wait(c.submit(Path("bunny.off").read_bytes(), "bunny.off")["id"])
"""

from __future__ import annotations

import json
import time
import urllib.request
import uuid

FINAL_STATES = ("succeeded", "failed", "cancelled")


class Client:
    """Calls ``/v1`` of the service at ``url``, optionally with an API key."""

    def __init__(self, url: str, api_key: str | None = None, timeout_s: float = 60.0) -> None:
        self.url, self.timeout_s = url.rstrip("/"), timeout_s
        self.headers = {"Authorization": f"Bearer {api_key}"} if api_key else {}

    def _open(self, req: urllib.request.Request) -> bytes:
        for key, value in self.headers.items():
            req.add_header(key, value)
        with urllib.request.urlopen(req, timeout=self.timeout_s) as r:
            return r.read()

    def get_json(self, path: str) -> dict:
        """GET ``path`` (e.g. ``/readyz``) as JSON."""
        return json.loads(self._open(urllib.request.Request(self.url + path)))

    def get_text(self, path: str) -> str:
        """GET ``path`` (e.g. ``/metrics``) as text."""
        return self._open(urllib.request.Request(self.url + path)).decode()

    def submit(self, body: bytes, name: str, **form: object) -> dict:
        """POST a multipart upload to /v1/jobs with form ``options``; the job."""
        boundary = uuid.uuid4().hex
        parts = []
        for key, value in form.items():
            text = str(value).lower() if isinstance(value, bool) else str(value)
            head = f'--{boundary}\r\nContent-Disposition: form-data; name="{key}"\r\n\r\n'
            parts.append(f"{head}{text}\r\n".encode())
        parts.append(
            f'--{boundary}\r\nContent-Disposition: form-data; name="file"; filename="{name}"\r\n'
            f"Content-Type: application/octet-stream\r\n\r\n".encode()
            + body
            + b"\r\n"
        )
        data = b"".join(parts) + f"--{boundary}--\r\n".encode()
        kind = {"Content-Type": f"multipart/form-data; boundary={boundary}"}
        req = urllib.request.Request(f"{self.url}/v1/jobs", data=data, headers=kind)
        return json.loads(self._open(req))

    def wait(self, job_id: str, timeout_s: float = 300.0, every_s: float = 0.1) -> dict:
        """Poll the job until it is final; raises TimeoutError after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while True:
            job = self.get_json(f"/v1/jobs/{job_id}")
            if job["status"] in FINAL_STATES:
                return job
            if time.monotonic() > deadline:
                raise TimeoutError(f"job {job_id} still {job['status']} after {timeout_s} s")
            time.sleep(every_s)

    def download(self, job: dict, name: str) -> bytes:
        """The bytes of artifact ``name`` of a succeeded ``job``."""
        url = next(a["url"] for a in job["artifacts"] if a["name"] == name)
        return self._open(urllib.request.Request(self.url + url))
