"""A pure ASGI middleware: request body limits (counted while streaming) and safe headers.

Every request body is counted as it is received; past the limit the request fails
with 413 — immediately when ``Content-Length`` already says so, otherwise as soon as
the streamed (e.g. chunked) body crosses it. The mesh upload route gets the upload
limit; every other route the (small) JSON limit. Responses get ``nosniff`` and
``no-referrer`` headers.
"""

from __future__ import annotations

import json
from collections.abc import Iterable

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from placeit.api.errors import ApiError, error_body

SECURITY_HEADERS: tuple[tuple[bytes, bytes], ...] = (
    (b"x-content-type-options", b"nosniff"),
    (b"referrer-policy", b"no-referrer"),
)


def _too_large(limit: int) -> ApiError:
    return ApiError(
        413,
        "payload_too_large",
        f"the request body is larger than this route's limit of {limit} bytes",
    )


class BodyLimitMiddleware:
    """Limits request bodies per route and adds security headers.

    Args:
        app: The wrapped ASGI app.
        default_limit: Body limit of every route (bytes).
        upload_limit: Body limit of the routes in ``upload_paths``.
        upload_paths: Exact paths with the upload limit (e.g. ``/v1/meshes``).
    """

    def __init__(
        self,
        app: ASGIApp,
        *,
        default_limit: int,
        upload_limit: int,
        upload_paths: Iterable[str],
    ) -> None:
        self.app = app
        self.default_limit = int(default_limit)
        self.upload_limit = int(upload_limit)
        self.upload_paths = frozenset(p.rstrip("/") for p in upload_paths)

    def _limit(self, scope: Scope) -> int:
        path = str(scope.get("path", "")).rstrip("/")
        return self.upload_limit if path in self.upload_paths else self.default_limit

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        """Runs the app with a counting ``receive`` and a header-adding ``send``."""
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit = self._limit(scope)
        started = False

        async def send_with_headers(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
                headers = list(message.get("headers", []))
                present = {k.lower() for k, _ in headers}
                headers += [(k, v) for k, v in SECURITY_HEADERS if k not in present]
                message = {**message, "headers": headers}
            await send(message)

        for name, value in scope.get("headers", []):
            if name == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    declared = -1
                if declared > limit:
                    await self._reject(send_with_headers, _too_large(limit))
                    return
                break

        received = 0

        async def counting_receive() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > limit:
                    raise _too_large(limit)
            return message

        try:
            await self.app(scope, counting_receive, send_with_headers)
        except ApiError as exc:
            if started or exc.status_code != 413:
                raise
            await self._reject(send_with_headers, exc)

    @staticmethod
    async def _reject(send: Send, exc: ApiError) -> None:
        body = json.dumps(error_body(exc.code, exc.message, exc.field)).encode()
        await send(
            {
                "type": "http.response.start",
                "status": exc.status_code,
                "headers": [
                    (b"content-type", b"application/json"),
                    (b"content-length", str(len(body)).encode()),
                    (b"connection", b"close"),
                ],
            }
        )
        await send({"type": "http.response.body", "body": body})
