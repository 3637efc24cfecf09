"""A bound on request bodies, answered with a problem document.

Every route takes a small JSON body except the session upload, which streams to disk
against its own limit. Without a bound, anyone could make the server buffer gigabytes
before authentication runs.
"""

from __future__ import annotations

import orjson
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app.errors import FieldError, Problem


def _too_large(limit: int) -> Problem:
    return Problem(413, "too-large", "Content too large",
                   f"body: more than {limit} bytes for this route",
                   [FieldError("body", f"at most {limit} bytes", "too_large")])


def _is_upload(scope: Scope) -> bool:
    return scope["method"] == "POST" and scope["path"].rstrip("/").endswith("/sessions")


class BodyLimit:
    """Pure ASGI middleware: refuse declared sizes at once, count streamed ones."""

    def __init__(self, app: ASGIApp, limit: int) -> None:
        self.app, self.limit = app, limit

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or _is_upload(scope):
            await self.app(scope, receive, send)
            return
        declared = dict(scope.get("headers", [])).get(b"content-length", b"")
        if declared.isdigit() and int(declared) > self.limit:
            problem = _too_large(self.limit)
            body = orjson.dumps(problem.document(scope["path"]))
            await send({"type": "http.response.start", "status": 413, "headers": [
                (b"content-type", b"application/problem+json"),
                (b"content-length", str(len(body)).encode()),
            ]})
            await send({"type": "http.response.body", "body": body})
            return
        seen = 0

        async def counted() -> Message:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.limit:
                    raise _too_large(self.limit)
            return message

        await self.app(scope, counted, send)
