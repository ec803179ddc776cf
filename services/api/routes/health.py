"""Liveness and readiness probes (the only routes without an API key)."""

from __future__ import annotations

import os
import socket
from pathlib import Path

import anyio
from fastapi import APIRouter
from fastapi.responses import JSONResponse

from placeit.api.deps import Ctx
from placeit.schemas.api import Health, Readiness, ReadinessCheck

router = APIRouter(tags=["health"])

RAY_CLIENT_PORT = 10001
RAY_GCS_PORT = 6379
RAY_CURRENT_CLUSTER = Path("/tmp/ray/ray_current_cluster")


@router.get(
    "/healthz",
    summary="Liveness",
    description="Answers 200 as long as the process serves requests. Needs no API key.",
)
async def healthz() -> Health:
    """The process is alive."""
    return Health()


def ray_endpoint(address: str) -> tuple[str, int] | None:
    """``(host, port)`` to probe for a Ray address, or ``None`` if it cannot be told.

    ``ray://host[:port]`` is the Ray client server (default port 10001), ``host:port``
    the GCS; ``auto`` reads the address of the cluster started on this machine.
    """
    address = address.strip()
    if address in ("auto", "local"):
        try:
            address = RAY_CURRENT_CLUSTER.read_text(encoding="utf-8").strip()
        except OSError:
            return None
    default_port = RAY_GCS_PORT
    if address.startswith("ray://"):
        address, default_port = address[len("ray://") :], RAY_CLIENT_PORT
    address = address.split("/", 1)[0]
    host, _, port = address.rpartition(":")
    if not host:
        host, port = address, ""
    try:
        return host.strip("[]"), int(port) if port else default_port
    except ValueError:
        return None


def _probe_tcp(host: str, port: int, timeout: float) -> str:
    with socket.create_connection((host, port), timeout=timeout):
        return "reachable"


@router.get(
    "/readyz",
    response_model=Readiness,
    summary="Readiness",
    description="200 when the catalogue database answers (and its schema is migrated), the "
    "data folder is writable and — when `RAY_ADDRESS` is configured — the Ray cluster "
    "accepts connections; 503 otherwise. Needs no API key. Only reachability is checked: "
    "the Ray dashboard and jobs API are never proxied.",
    responses={503: {"model": Readiness, "description": "A dependency is unreachable."}},
)
async def readyz(ctx: Ctx) -> JSONResponse:
    """Checks the database, the data folder and (if configured) Ray."""
    timeout = ctx.settings.readiness_timeout_s
    checks: dict[str, ReadinessCheck] = {}

    def database() -> str:
        ctx.catalogue.check()  # CatalogUnavailable, SchemaOutOfDate
        return ctx.catalogue.dialect

    checks["database"] = await _run_check(database, timeout)
    root = ctx.layout.root
    writable = root.is_dir() and os.access(root, os.W_OK)
    checks["data_dir"] = ReadinessCheck(
        ok=writable, detail="writable" if writable else "missing or not writable"
    )
    address = ctx.settings.ray_address
    if address:
        endpoint = ray_endpoint(address)
        if endpoint is None:
            checks["ray"] = ReadinessCheck(ok=False, detail="cannot find the Ray address")
        else:
            host, port = endpoint
            result = await _run_check(lambda: _probe_tcp(host, port, timeout), timeout)
            checks["ray"] = ReadinessCheck(
                ok=result.ok, detail="reachable" if result.ok else result.detail
            )
    else:
        checks["ray"] = ReadinessCheck(ok=True, detail="not configured")
    ready = all(c.ok for c in checks.values())
    body = Readiness(status="ready" if ready else "not_ready", checks=checks)
    return JSONResponse(status_code=200 if ready else 503, content=body.model_dump(mode="json"))


async def _run_check(fn: object, timeout: float) -> ReadinessCheck:
    """Runs a blocking check in a thread with a time limit."""
    assert callable(fn)
    with anyio.move_on_after(timeout + 0.5):
        try:
            detail = await anyio.to_thread.run_sync(fn, abandon_on_cancel=True)
        except Exception as exc:
            # Unauthenticated route: name the failure, never echo addresses or credentials.
            return ReadinessCheck(ok=False, detail=f"{type(exc).__name__}")
        return ReadinessCheck(ok=True, detail=str(detail or ""))
    return ReadinessCheck(ok=False, detail=f"no answer within {timeout:g} s")
