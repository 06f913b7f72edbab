"""limits.py: an ASGI middleware capping request bodies while they stream in.

A declared ``Content-Length`` above the cap is refused before any byte is
read; a chunked body is counted as it arrives and cut off at the cap. Either
way the client gets ``413`` with a reason and nothing larger is buffered.
"""

from __future__ import annotations

import json

from starlette.exceptions import HTTPException


class BodyTooLarge(HTTPException):
    """Raised inside ``receive`` once the cap is passed (an HTTP 413 for the app's handlers)."""

    def __init__(self, max_bytes: int) -> None:
        super().__init__(413, f"upload larger than the {max_bytes}-byte limit")


class BodySizeLimit:
    """Wrap an ASGI app; refuse HTTP request bodies above ``max_bytes`` with 413."""

    def __init__(self, app, max_bytes: int) -> None:
        self.app, self.max_bytes = app, int(max_bytes)

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = dict(scope.get("headers") or []).get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > self.max_bytes:
            await self._refuse(send)
            return
        seen, started = 0, False

        async def limited_receive():
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_bytes:
                    raise BodyTooLarge(self.max_bytes)
            return message

        async def tracking_send(message):
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, limited_receive, tracking_send)
        except BodyTooLarge:
            if not started:
                await self._refuse(send)

    async def _refuse(self, send) -> None:
        body = json.dumps(
            {"detail": f"upload larger than the {self.max_bytes}-byte limit"}
        ).encode()
        headers = [(b"content-type", b"application/json"), (b"connection", b"close")]
        await send({"type": "http.response.start", "status": 413, "headers": headers})
        await send({"type": "http.response.body", "body": body})
