"""Receiving a mesh upload: a streaming multipart parser with a hard size limit.

FastAPI's ``UploadFile`` reads the whole body (spooling it to disk) before the route
runs. Here the route reads the raw body chunk by chunk (``request.stream()``), feeds a
``python_multipart`` parser, counts every byte, and aborts with 413 as soon as the
limit is crossed — whether or not the client sent a ``Content-Length`` (chunked
uploads are counted the same way). The file part is written to a server-chosen name in
a staging folder (never the mesh store) while it is hashed, and its first bytes are
kept for the header checks. Anything that goes wrong deletes the staged file.

Only one part is accepted: ``file``, with a plain file name (no directories, no ``..``,
no control characters) whose extension says the mesh type.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from python_multipart.exceptions import MultipartParseError
from python_multipart.multipart import MultipartParser, parse_options_header
from starlette.requests import ClientDisconnect, Request

from placeit.api.errors import ApiError, is_disk_full, storage_full
from placeit.api.mesh_check import HEADER_BYTES

FILE_FIELD = "file"
MULTIPART_OVERHEAD = 64 * 1024
"""Bytes of multipart framing allowed on top of the file size limit."""
MAX_PARTS = 4
MAX_PART_HEADER_BYTES = 8 * 1024
MAX_FILENAME_CHARS = 255

_CONTROL = re.compile(r"[\x00-\x1f\x7f]")


@dataclass(frozen=True)
class StagedUpload:
    """An uploaded file, complete on disk under a server-chosen staging name.

    Attributes:
        path: The staging file (delete it when done).
        filename: The validated client file name (display only).
        size: Bytes.
        sha256: Hex sha256 of the bytes (they are stored once per sha256; the id a
            tenant sees is its own, not this).
        head: The first bytes, for type sniffing and header checks.
    """

    path: Path
    filename: str
    size: int
    sha256: str
    head: bytes


def check_filename(raw: str | None) -> str:
    """Validates a client file name: a plain base name with an extension.

    Raises:
        ApiError: 422 ``missing_filename`` or ``invalid_filename``.
    """
    if raw is None or not raw.strip():
        raise ApiError(
            422,
            "missing_filename",
            "the 'file' part needs a file name with the mesh's extension, e.g. "
            'filename="apple.obj"',
            field="file",
        )
    name = raw.strip()
    problems = []
    if len(name) > MAX_FILENAME_CHARS:
        problems.append(f"longer than {MAX_FILENAME_CHARS} characters")
    if "/" in name or "\\" in name:
        problems.append("contains a directory separator")
    if ".." in name or name.startswith("."):
        problems.append("contains '..' or starts with '.'")
    if _CONTROL.search(name):
        problems.append("contains control characters")
    if problems:
        raise ApiError(
            422,
            "invalid_filename",
            f"file name {name[:80]!r} is not a plain file name ({'; '.join(problems)}); "
            "send just the base name, e.g. 'apple.obj' — the server chooses where it is "
            "stored",
            field="file",
        )
    return name


class _PartCollector:
    """The parser callbacks: one ``file`` part, streamed into the staging file."""

    def __init__(self, sink: BinaryIO, max_file_bytes: int) -> None:
        self._sink = sink
        self._max = max_file_bytes
        self._digest = hashlib.sha256()
        self._head = bytearray()
        self._size = 0
        self._parts = 0
        self._header_bytes = 0
        self._field = bytearray()
        self._value = bytearray()
        self._headers: dict[str, str] = {}
        self._in_file = False
        self.filename: str | None = None
        self.seen_file = False
        self.ended = False

    # header callbacks
    def on_part_begin(self) -> None:
        self._parts += 1
        if self._parts > MAX_PARTS:
            raise ApiError(
                422,
                "too_many_parts",
                f"the multipart body has more than {MAX_PARTS} parts; send only 'file'",
            )
        self._headers = {}
        self._header_bytes = 0

    def _count_header(self, n: int) -> None:
        self._header_bytes += n
        if self._header_bytes > MAX_PART_HEADER_BYTES:
            raise ApiError(400, "malformed_multipart", "a multipart part's headers are too long")

    def on_header_field(self, data: bytes, start: int, end: int) -> None:
        self._count_header(end - start)
        self._field += data[start:end]

    def on_header_value(self, data: bytes, start: int, end: int) -> None:
        self._count_header(end - start)
        self._value += data[start:end]

    def on_header_end(self) -> None:
        name = bytes(self._field).decode("latin-1").strip().lower()
        self._headers[name] = bytes(self._value).decode("latin-1")
        self._field.clear()
        self._value.clear()

    def on_headers_finished(self) -> None:
        disposition, options = parse_options_header(self._headers.get("content-disposition"))
        if disposition != b"form-data" or b"name" not in options:
            raise ApiError(
                400,
                "malformed_multipart",
                "every part needs 'Content-Disposition: form-data; name=...'",
            )
        field = options[b"name"].decode("utf-8", errors="replace")
        if field != FILE_FIELD:
            raise ApiError(
                422,
                "unknown_field",
                f"unknown form field {field[:80]!r}; send the mesh in the field 'file' "
                "(and the scale as the ?scale= query parameter)",
                field=field[:80],
            )
        if self.seen_file:
            raise ApiError(422, "duplicate_field", "send exactly one 'file' part", field="file")
        raw = options.get(b"filename")
        self.filename = check_filename(
            None if raw is None else raw.decode("utf-8", errors="replace")
        )
        self.seen_file = True
        self._in_file = True

    # data callbacks
    def on_part_data(self, data: bytes, start: int, end: int) -> None:
        if not self._in_file:
            return
        chunk = data[start:end]
        self._size += len(chunk)
        if self._size > self._max:
            raise payload_too_large(self._max)
        if len(self._head) < HEADER_BYTES:
            self._head += chunk[: HEADER_BYTES - len(self._head)]
        self._digest.update(chunk)
        self._sink.write(chunk)

    def on_part_end(self) -> None:
        self._in_file = False

    def on_end(self) -> None:
        self.ended = True

    def callbacks(self) -> dict[str, Callable[..., None]]:
        return {
            "on_part_begin": self.on_part_begin,
            "on_header_field": self.on_header_field,
            "on_header_value": self.on_header_value,
            "on_header_end": self.on_header_end,
            "on_headers_finished": self.on_headers_finished,
            "on_part_data": self.on_part_data,
            "on_part_end": self.on_part_end,
            "on_end": self.on_end,
        }

    @property
    def size(self) -> int:
        return self._size

    @property
    def sha256(self) -> str:
        return self._digest.hexdigest()

    @property
    def head(self) -> bytes:
        return bytes(self._head)


def payload_too_large(limit: int) -> ApiError:
    """The 413 error of an upload larger than ``limit`` bytes."""
    return ApiError(
        413,
        "payload_too_large",
        f"the upload is larger than the limit of {limit} bytes ({limit / (1 << 20):.1f} MiB); "
        "simplify the mesh or ask the operator to raise PLACEIT_MAX_UPLOAD_BYTES",
        field="file",
    )


def _boundary(request: Request) -> bytes:
    ctype, options = parse_options_header(request.headers.get("content-type"))
    if ctype != b"multipart/form-data":
        shown = ctype.decode("latin-1") or "none"
        raise ApiError(
            415,
            "unsupported_media_type",
            f"send the mesh as multipart/form-data with the file in the field 'file' "
            f"(got content type {shown!r})",
            field="Content-Type",
        )
    boundary = options.get(b"boundary")
    if not boundary or len(boundary) > 200:
        raise ApiError(
            400, "malformed_multipart", "the multipart Content-Type has no valid boundary"
        )
    return boundary


async def receive_upload(
    request: Request, *, staging_dir: Path, max_file_bytes: int
) -> StagedUpload:
    """Streams a multipart upload's ``file`` part into the staging folder.

    Args:
        request: The request; its body is read here (and only here).
        staging_dir: Folder for the staging file (created if missing).
        max_file_bytes: Largest file accepted.

    Returns:
        The staged file.

    Raises:
        ApiError: 415 (not multipart), 400 (malformed), 413 (too large), 422 (no
            ``file`` part, another field, a bad file name), 507 ``storage_full`` (the
            staging folder's disk is full; nothing is left behind).
    """
    boundary = _boundary(request)
    max_body = max_file_bytes + MULTIPART_OVERHEAD
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > max_body:
        raise payload_too_large(max_file_bytes)
    path = staging_dir / f".upload-{os.getpid()}-{uuid.uuid4().hex}"
    received = 0
    try:
        staging_dir.mkdir(parents=True, exist_ok=True)
        with path.open("xb") as sink:
            collector = _PartCollector(sink, max_file_bytes)
            parser = MultipartParser(boundary, collector.callbacks())  # type: ignore[arg-type]
            async for chunk in request.stream():
                received += len(chunk)
                if received > max_body:
                    raise payload_too_large(max_file_bytes)
                if chunk:
                    parser.write(chunk)
            parser.finalize()
        if not collector.ended:
            raise ApiError(
                400,
                "malformed_multipart",
                "the multipart body ended before its closing boundary (truncated upload?)",
            )
        if not collector.seen_file or collector.filename is None:
            raise ApiError(
                422,
                "missing_file",
                "no 'file' part: send the mesh as multipart/form-data in the field 'file'",
                field="file",
            )
        return StagedUpload(
            path=path,
            filename=collector.filename,
            size=collector.size,
            sha256=collector.sha256,
            head=collector.head,
        )
    except MultipartParseError as exc:
        with contextlib.suppress(OSError):
            path.unlink()
        raise ApiError(400, "malformed_multipart", f"malformed multipart body: {exc}") from None
    except ClientDisconnect:
        with contextlib.suppress(OSError):
            path.unlink()
        raise ApiError(400, "client_disconnected", "the client closed the upload") from None
    except OSError as exc:
        with contextlib.suppress(OSError):
            path.unlink()
        if is_disk_full(exc):
            raise storage_full("the uploaded file") from None
        raise
    except BaseException:
        with contextlib.suppress(OSError):
            path.unlink()
        raise
