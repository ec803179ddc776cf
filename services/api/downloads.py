"""Streaming a file that is already open (and verified), with JSON errors for ranges.

:class:`OpenFileResponse` is Starlette's ``FileResponse`` — ``Range`` (single and
multiple), ``If-Range``, ``HEAD`` — except that it streams a file handle opened (and
checked) by the route instead of re-opening a path, so what is sent is what was
verified even if the path is replaced meanwhile, and that a ``Range`` it cannot
satisfy is answered like every other error: JSON ``{"error": …}`` with 416
``range_not_satisfiable`` (and ``Content-Range: bytes */<size>``) or 400
``invalid_range``, instead of Starlette's ``text/plain``. The handle is closed when the
response is done (or never sent).

It overrides Starlette's private ``_open_file``, whose protocol changed in Starlette
1.11.1 (it yields ``(file, stat_result)`` instead of the file); both are served, and the
download tests fail on a release that changes it again.
"""

from __future__ import annotations

import contextlib
import os
import re
from collections.abc import AsyncIterator, Mapping
from typing import Any, BinaryIO

import anyio
import starlette
from starlette.background import BackgroundTask
from starlette.datastructures import Headers
from starlette.responses import FileResponse, MalformedRangeHeader, RangeNotSatisfiable
from starlette.types import Receive, Scope, Send

from placeit.api.errors import ApiError

CHUNK_BYTES = 1 << 20
PATHSEND = "http.response.pathsend"


def _version(text: str) -> tuple[int, ...]:
    """``"1.11.2"`` → ``(1, 11, 2)`` (a pre-release suffix is ignored)."""
    return tuple(int(part) for part in re.findall(r"\d+", text)[:3])


OPEN_FILE_YIELDS_STAT = _version(starlette.__version__) >= (1, 11, 1)


class OpenFileResponse(FileResponse):
    """A ``FileResponse`` over an open file, in 1 MiB chunks, with JSON range errors.

    Args:
        handle: The open file (binary, seekable); the response closes it.
        stat_result: Its ``fstat`` (size, mtime for ``Last-Modified``).
        media_type: The ``Content-Type``.
        filename: The download name (``Content-Disposition``).
        headers: Extra headers (e.g. ``ETag`` — give the real digest).
        background: Runs after the response (e.g. deleting a temporary file).
        status_code: The status of a whole-file answer (a range answers 206).
    """

    chunk_size = CHUNK_BYTES

    def __init__(
        self,
        handle: BinaryIO,
        stat_result: os.stat_result,
        *,
        media_type: str,
        filename: str,
        headers: Mapping[str, str] | None = None,
        background: BackgroundTask | None = None,
        status_code: int = 200,
    ) -> None:
        self._handle = handle
        super().__init__(
            f"/proc/self/fd/{handle.fileno()}",  # never opened: _open_file uses the handle
            status_code=status_code,
            headers=headers,
            media_type=media_type,
            background=background,
            filename=filename,
            stat_result=stat_result,
        )

    @contextlib.asynccontextmanager
    async def _open_file(self) -> AsyncIterator[Any]:
        """The route's handle, rewound (Starlette does not close it; ``__call__`` does)."""
        await anyio.to_thread.run_sync(self._handle.seek, 0)
        file = anyio.wrap_file(self._handle)
        if OPEN_FILE_YIELDS_STAT:
            yield file, self.stat_result
        else:
            yield file

    def _check_range(self, scope: Scope) -> None:
        """Raises the JSON error Starlette would answer in text for a bad ``Range``."""
        if scope.get("method", "GET").upper() not in ("GET", "HEAD"):
            return
        headers = Headers(scope=scope)
        http_range = headers.get("range")
        if http_range is None:
            return
        if_range = headers.get("if-range")
        if if_range is not None and not self._should_use_range(if_range):
            return
        size = self.stat_result.st_size if self.stat_result is not None else 0
        try:
            self._parse_range_header(http_range, size)
        except MalformedRangeHeader as exc:
            raise ApiError(
                400,
                "invalid_range",
                f"malformed Range header ({exc.content.rstrip('.')}); send e.g. "
                "'Range: bytes=0-1048575'",
                field="Range",
            ) from None
        except RangeNotSatisfiable:
            raise ApiError(
                416,
                "range_not_satisfiable",
                f"the requested range starts beyond the end of the file ({size} bytes); "
                f"ask for bytes 0-{max(size - 1, 0)}",
                field="Range",
                headers={"Content-Range": f"bytes */{size}"},
            ) from None

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        """Sends the file (always from the handle, never by path)."""
        try:
            self._check_range(scope)
            extensions = {k: v for k, v in scope.get("extensions", {}).items() if k != PATHSEND}
            await super().__call__({**scope, "extensions": extensions}, receive, send)
        finally:
            self._handle.close()

    def __del__(self) -> None:
        # A response built but never sent (e.g. the client left) still closes its file.
        with contextlib.suppress(Exception):
            self._handle.close()
