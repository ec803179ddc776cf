"""Errors of the REST API: one JSON envelope, stable codes, a 4xx for every client error.

Every error response is ``{"error": {"code", "message", "field"}}`` (docs/design.md §6c),
optionally with ``details`` (one entry per invalid field). ``code`` is a stable,
machine-readable string (``validation_error``, ``job_not_found``, ``payload_too_large``,
…); ``message`` tells a person how to fix the request; ``field`` names the offending
field (dotted path into the JSON body, or a parameter name) when there is one.

Route code raises :class:`ApiError`; catalogue exceptions (``NotFound``,
``IdempotencyConflict``, ``InvalidApiKey``…) and FastAPI's validation errors are mapped
by the handlers that :func:`install_exception_handlers` registers.
"""

from __future__ import annotations

import errno
import logging
from collections.abc import Mapping, Sequence
from typing import Any

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from placeit.api.mesh_check import MeshRejected
from placeit.catalog import (
    AlreadyExists,
    CatalogError,
    CatalogUnavailable,
    IdempotencyConflict,
    InvalidApiKey,
    NotFound,
)
from placeit.schemas.api import ErrorResponse

logger = logging.getLogger(__name__)

STATUS_CODES: Mapping[int, str] = {
    400: "bad_request",
    404: "not_found",
    405: "method_not_allowed",
    409: "conflict",
    410: "gone",
    413: "payload_too_large",
    415: "unsupported_media_type",
    416: "range_not_satisfiable",
    422: "validation_error",
    500: "internal_error",
    503: "unavailable",
    507: "storage_full",
}
"""The default ``code`` of an HTTP status when nothing more specific applies."""

FALLBACK_CLIENT_CODE = "client_error"
"""The code of a 4xx status missing from :data:`STATUS_CODES` (should not happen)."""
FALLBACK_SERVER_CODE = "server_error"
"""The code of a 5xx status missing from :data:`STATUS_CODES` (should not happen)."""

BEARER_CHALLENGE = {"WWW-Authenticate": 'Bearer realm="placeit"'}


class ApiError(StarletteHTTPException):
    """A client error with a stable code, raised by route code.

    Args:
        status_code: The HTTP status (4xx).
        code: Stable machine-readable code, e.g. ``"mesh_too_large"``.
        message: What went wrong and how to fix it.
        field: The offending field or parameter, if any.
        headers: Extra response headers.
        details: One entry per problem (``code``, ``field``, ``location``, ``message``).
    """

    def __init__(
        self,
        status_code: int,
        code: str,
        message: str,
        *,
        field: str | None = None,
        headers: Mapping[str, str] | None = None,
        details: Sequence[Mapping[str, Any]] | None = None,
    ) -> None:
        super().__init__(status_code=status_code, detail=message, headers=dict(headers or {}))
        self.code = code
        self.message = message
        self.field = field
        self.details = tuple(details or ())


DISK_FULL_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT})
"""``errno`` values of a write the server's disk (or quota) had no room for."""


def is_disk_full(exc: BaseException) -> bool:
    """Whether ``exc`` is an ``OSError`` of a full disk or an exhausted quota."""
    return isinstance(exc, OSError) and exc.errno in DISK_FULL_ERRNOS


def mesh_not_found(mesh_id: str, field: str) -> ApiError:
    """The 404 of a ``mesh_id`` this API key did not upload.

    Args:
        mesh_id: The id asked for.
        field: The request field that named it, e.g. ``"object.mesh_id"``.
    """
    return ApiError(
        404,
        "mesh_not_found",
        f"no mesh {mesh_id!r} uploaded with this API key; upload it with POST /v1/meshes first",
        field=field,
    )


def scenario_not_found(scenario_id: str, field: str = "scenario_id") -> ApiError:
    """The 404 of a ``scenario_id`` this API key did not create.

    Args:
        scenario_id: The id asked for.
        field: The request field that named it.
    """
    return ApiError(
        404,
        "scenario_not_found",
        f"no scenario {scenario_id!r} created with this API key; create it with POST /v1/scenarios",
        field=field,
    )


def storage_full(what: str) -> ApiError:
    """The 507 ``storage_full`` answer of a write that found the server's disk full.

    Args:
        what: What could not be written, e.g. ``"the filtered file"``.
    """
    return ApiError(
        507,
        "storage_full",
        f"the server's disk is full: {what} could not be written. Nothing stored was "
        "changed or damaged; retry later (the operator must free space in the data folder)",
    )


def error_body(
    code: str,
    message: str,
    field: str | None = None,
    details: Sequence[Mapping[str, Any]] | None = None,
) -> dict[str, Any]:
    """The JSON envelope of an error."""
    error: dict[str, Any] = {"code": code, "message": message, "field": field}
    if details:
        error["details"] = [dict(d) for d in details]
    return {"error": error}


def error_response(
    status_code: int,
    code: str,
    message: str,
    field: str | None = None,
    *,
    details: Sequence[Mapping[str, Any]] | None = None,
    headers: Mapping[str, str] | None = None,
) -> JSONResponse:
    """A JSON error response."""
    return JSONResponse(
        status_code=status_code,
        content=jsonable_encoder(error_body(code, message, field, details)),
        headers=dict(headers or {}),
    )


def responses(*statuses: int, json_route: bool = True) -> dict[int | str, dict[str, Any]]:
    """The OpenAPI ``responses`` entries of the given error statuses (one schema).

    Args:
        *statuses: The error statuses the route can answer.
        json_route: False for routes whose success is not JSON (files, event streams):
            their errors are still JSON, so the schema is given as explicit content.
    """
    descriptions = {
        400: "Malformed request (e.g. a broken multipart body).",
        401: "Missing, unknown or revoked API key (send `Authorization: Bearer <key>`).",
        404: "No such resource visible to this API key.",
        409: "Conflicts with the current state (idempotency key reuse, finished job, a "
        "dataset whose files are damaged: `dataset_corrupt`…).",
        410: "A catalogued file is gone from the server (`file_missing`).",
        416: "The `Range` starts beyond the end of the file (`range_not_satisfiable`).",
        413: "The request body is larger than the server accepts.",
        415: "Unsupported content type or file type.",
        422: "The request is well-formed but invalid; `field` names the problem.",
        503: "A dependency (database, Ray) is unreachable.",
        507: "The server's disk is full (`storage_full`); nothing was changed, retry later.",
    }
    out: dict[int | str, dict[str, Any]] = {}
    for s in statuses:
        entry: dict[str, Any] = {"description": descriptions.get(s, "Error.")}
        if json_route:
            entry["model"] = ErrorResponse
        else:
            entry["content"] = {
                "application/json": {"schema": {"$ref": "#/components/schemas/ErrorResponse"}}
            }
        out[s] = entry
    return out


def _field_of(loc: Sequence[Any]) -> tuple[str | None, str | None]:
    """``(field, location)`` of a pydantic error location like ``("body", "object", "scale")``."""
    parts = [str(p) for p in loc]
    if not parts:
        return None, None
    location = parts[0] if parts[0] in {"body", "query", "path", "header", "cookie"} else None
    rest = parts[1:] if location else parts
    field = ".".join(rest) if rest else None
    return field, location


def _validation_code(error_type: str) -> str:
    if error_type == "extra_forbidden":
        return "unknown_field"
    if error_type == "json_invalid":
        return "invalid_json"
    if error_type == "missing":
        return "missing_field"
    return "validation_error"


def _json_error_message(err: Mapping[str, Any]) -> str:
    """What is wrong with an unparsable JSON body, and where (a character offset)."""
    loc = tuple(err.get("loc", ()))
    reason = str((err.get("ctx") or {}).get("error") or "not JSON")
    where = f" at character {loc[1]}" if len(loc) > 1 and isinstance(loc[1], int) else ""
    return f"the request body is not valid JSON: {reason}{where}"


async def _request_validation_handler(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    details = []
    for err in exc.errors():
        if err.get("type") == "json_invalid":
            details.append(
                {
                    "code": "invalid_json",
                    "field": None,
                    "location": "body",
                    "message": _json_error_message(err),
                }
            )
            continue
        field, location = _field_of(err.get("loc", ()))
        message = str(err.get("msg", "invalid value"))
        details.append(
            {
                "code": _validation_code(str(err.get("type", ""))),
                "field": field,
                "location": location,
                "message": message,
            }
        )
    first = details[0] if details else {"code": "validation_error", "field": None, "message": ""}
    where = f"{first['field']}: " if first["field"] else ""
    message = f"{where}{first['message']}"
    if len(details) > 1:
        message += f" (and {len(details) - 1} more problem(s), see details)"
    return error_response(422, str(first["code"]), message, first["field"], details=details)


async def _api_error_handler(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, ApiError)
    return error_response(
        exc.status_code,
        exc.code,
        exc.message,
        exc.field,
        details=exc.details,
        headers=exc.headers,
    )


async def _http_exception_handler(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, StarletteHTTPException)
    status = exc.status_code
    fallback = FALLBACK_SERVER_CODE if status >= 500 else FALLBACK_CLIENT_CODE
    code = STATUS_CODES.get(status, fallback)
    message = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
    if status == 404 and message == "Not Found":
        message = f"no route {request.method} {request.url.path}; see /docs for the API"
    elif status == 400 and "json" in request.headers.get("content-type", "").lower():
        code, message = _body_parse_error(exc.__cause__)
    return error_response(status, code, message, headers=exc.headers)


def _body_parse_error(cause: BaseException | None) -> tuple[str, str]:
    """``(code, message)`` of a JSON body FastAPI could not parse, from the parser's error."""
    if isinstance(cause, RecursionError):
        return (
            "json_too_deep",
            "the JSON body nests arrays/objects too deeply for this server to parse (Python's "
            "recursion limit, about 1000 levels); Placeit's request bodies nest a few levels",
        )
    if isinstance(cause, UnicodeDecodeError):
        return (
            "invalid_json",
            f"the request body is not valid UTF-8 (byte {cause.start}: {cause.reason}); send "
            "JSON encoded as UTF-8",
        )
    reason = f" ({type(cause).__name__})" if cause is not None else ""
    return "invalid_json", f"the request body could not be parsed as JSON{reason}"


async def _mesh_rejected_handler(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, MeshRejected)
    return error_response(exc.status, exc.code, exc.message, "file")


async def _not_found_handler(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, NotFound)
    code = f"{exc.kind.replace(' ', '_')}_not_found"
    return error_response(404, code, str(exc), f"{exc.kind.replace(' ', '_')}_id")


async def _idempotency_handler(request: Request, exc: Exception) -> JSONResponse:
    return error_response(409, "idempotency_conflict", str(exc), "Idempotency-Key")


async def _already_exists_handler(request: Request, exc: Exception) -> JSONResponse:
    return error_response(409, "already_exists", str(exc))


async def _invalid_key_handler(request: Request, exc: Exception) -> JSONResponse:
    return error_response(
        401, "invalid_api_key", str(exc), "Authorization", headers=BEARER_CHALLENGE
    )


async def _catalog_unavailable_handler(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, CatalogUnavailable)
    return error_response(
        503,
        "unavailable",
        str(exc),
        headers={"Retry-After": str(exc.retry_after_s)},
    )


async def _catalog_error_handler(request: Request, exc: Exception) -> JSONResponse:
    return error_response(409, "conflict", str(exc))


async def _unexpected_handler(request: Request, exc: Exception) -> JSONResponse:
    logger.exception(
        "unhandled error",
        extra={"action": "http_error", "path": request.url.path, "method": request.method},
        exc_info=exc,
    )
    return error_response(
        500, "internal_error", "internal server error; the server log has the details"
    )


def install_exception_handlers(app: FastAPI) -> None:
    """Registers the handlers that turn every error into the JSON envelope."""
    app.add_exception_handler(RequestValidationError, _request_validation_handler)
    app.add_exception_handler(ApiError, _api_error_handler)
    app.add_exception_handler(StarletteHTTPException, _http_exception_handler)
    app.add_exception_handler(MeshRejected, _mesh_rejected_handler)
    app.add_exception_handler(NotFound, _not_found_handler)
    app.add_exception_handler(IdempotencyConflict, _idempotency_handler)
    app.add_exception_handler(AlreadyExists, _already_exists_handler)
    app.add_exception_handler(InvalidApiKey, _invalid_key_handler)
    app.add_exception_handler(CatalogUnavailable, _catalog_unavailable_handler)
    app.add_exception_handler(CatalogError, _catalog_error_handler)
    app.add_exception_handler(Exception, _unexpected_handler)
