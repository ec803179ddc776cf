"""FastAPI dependencies (``Annotated`` aliases): the app context and the caller's identity.

``Owner`` is the id of the verified API key of the request. Every route but the health
checks depends on it, and passes it to the catalogue, which only returns rows of that
owner — another key's mesh, job or dataset is a 404, exactly like one that does not
exist.
"""

from __future__ import annotations

from typing import Annotated, cast

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from placeit.api.context import ApiContext
from placeit.api.errors import BEARER_CHALLENGE, ApiError
from placeit.catalog import InvalidApiKey

MAX_KEY_CHARS = 512

bearer_scheme = HTTPBearer(
    auto_error=False,
    scheme_name="ApiKey",
    bearerFormat="opaque API key",
    description="An API key created with `placeit keys create NAME`, sent as "
    "`Authorization: Bearer <key>`.",
)


async def get_context(request: Request) -> ApiContext:
    """The context of the app serving ``request`` (async: no thread hop)."""
    return cast(ApiContext, request.app.state.placeit)


Ctx = Annotated[ApiContext, Depends(get_context)]
"""The app's :class:`ApiContext`."""


def _unauthorized(code: str, message: str) -> ApiError:
    return ApiError(401, code, message, field="Authorization", headers=BEARER_CHALLENGE)


async def current_owner(
    ctx: Ctx,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer_scheme)],
) -> str:
    """Verifies the bearer API key and returns its id (the owner of what it creates).

    Raises:
        ApiError: 401 ``missing_api_key`` or ``invalid_api_key`` (unknown or revoked).
    """
    if credentials is None or not credentials.credentials:
        raise _unauthorized(
            "missing_api_key",
            "this route needs an API key: send 'Authorization: Bearer <key>' (create a key "
            "with `placeit keys create NAME`)",
        )
    key = credentials.credentials
    if len(key) > MAX_KEY_CHARS or not key.isascii() or not key.isprintable():
        raise _unauthorized("invalid_api_key", "unknown API key")
    cached = ctx.keys.get(key)
    if cached is not None:
        return cached
    try:
        owner = await ctx.db(ctx.repo.verify_api_key, key)
    except InvalidApiKey as exc:
        raise _unauthorized("invalid_api_key", str(exc)) from None
    ctx.keys.put(key, owner)
    return owner


Owner = Annotated[str, Depends(current_owner)]
"""The verified API key id of the request."""


async def require_json(request: Request) -> None:
    """Refuses a request body that is not JSON with 415 (before it is validated).

    Raises:
        ApiError: 415 ``unsupported_media_type``.
    """
    ctype = request.headers.get("content-type")
    if ctype is None:
        return
    main = ctype.split(";", 1)[0].strip().lower()
    if main != "application/json" and not (
        main.startswith("application/") and main.endswith("+json")
    ):
        raise ApiError(
            415,
            "unsupported_media_type",
            f"send the body as JSON with 'Content-Type: application/json' (got {main!r})",
            field="Content-Type",
        )


JsonBody = Depends(require_json)
"""Add to ``dependencies=[...]`` of routes that take a JSON body."""
