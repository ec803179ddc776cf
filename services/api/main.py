"""The app factory of the REST service.

``create_app(settings)`` builds a complete app from a :class:`Settings`; nothing is
created at import time. ``app_from_env()`` reads ``PLACEIT_*`` once and calls it — it
is what uvicorn runs::

    PLACEIT_DATA_DIR=./placeit-data uvicorn --factory placeit.api.main:app_from_env

The lifespan migrates the catalogue (unless ``migrate_on_startup`` is off), creates the
data folders and removes stale staging files; at shutdown it stops the mesh parser and
disposes of the database engine.
"""

from __future__ import annotations

import contextlib
import logging
import shutil
import time
from collections.abc import AsyncIterator
from importlib import metadata
from pathlib import Path

import anyio
from fastapi import FastAPI
from starlette.concurrency import run_in_threadpool

from placeit.api import ui
from placeit.api.context import ApiContext
from placeit.api.docs import install_docs
from placeit.api.errors import install_exception_handlers
from placeit.api.middleware import BodyLimitMiddleware
from placeit.api.routes import datasets, health, jobs, meshes, scenarios
from placeit.api.settings import Settings
from placeit.api.uploads import MULTIPART_OVERHEAD

logger = logging.getLogger(__name__)

STALE_SCRATCH_SECONDS = 3600.0

DESCRIPTION = """
Diverse, physically validated object placements by quality-diversity search.

**Flow.** Upload a mesh (`POST /v1/meshes`), describe a scenario (`POST /v1/scenarios`),
submit a job (`POST /v1/jobs`), follow it (`GET /v1/jobs/{id}` or the event stream
`GET /v1/jobs/{id}/events`), then download its dataset
(`GET /v1/datasets/{id}/files/placements.parquet`) and read it with pyarrow, pandas or
duckdb.

**Auth.** Every route but `/healthz` and `/readyz` needs an API key created with
`placeit keys create NAME`, sent as `Authorization: Bearer <key>`. What a key creates
is visible to that key only: another key gets 404.

**Errors** are JSON `{"error": {"code", "message", "field"}}` with a 4xx status and a
stable `code`.
"""

TAGS = [
    {"name": "meshes", "description": "Upload meshes (the object or the support)."},
    {"name": "scenarios", "description": "Object + support + physics, by mesh id or built-in."},
    {"name": "jobs", "description": "Searches: submit, follow, cancel."},
    {"name": "datasets", "description": "Results as Parquet files and zip bundles."},
    {"name": "health", "description": "Probes (no API key)."},
]


def _version() -> str:
    try:
        return metadata.version("placeit")
    except metadata.PackageNotFoundError:
        return "0+unknown"


def _remove_stale(folder: Path, older_than_s: float) -> None:
    """Deletes entries of ``folder`` not modified for ``older_than_s`` seconds."""
    if not folder.is_dir():
        return
    cutoff = time.time() - older_than_s
    for entry in folder.iterdir():
        with contextlib.suppress(OSError):
            if entry.stat().st_mtime < cutoff:
                if entry.is_dir() and not entry.is_symlink():
                    shutil.rmtree(entry, ignore_errors=True)
                else:
                    entry.unlink()


def _start(ctx: ApiContext) -> None:
    if ctx.settings.migrate_on_startup:
        ctx.catalogue.upgrade()
    for folder in (ctx.layout.meshes, ctx.layout.datasets, ctx.staging_dir, ctx.scratch_dir):
        folder.mkdir(parents=True, exist_ok=True)
    _remove_stale(ctx.staging_dir, STALE_SCRATCH_SECONDS)
    _remove_stale(ctx.scratch_dir, STALE_SCRATCH_SECONDS)


def create_app(settings: Settings) -> FastAPI:
    """Builds the REST app.

    Args:
        settings: The instance's settings (see :class:`placeit.api.settings.Settings`).

    Returns:
        The FastAPI app; its lifespan migrates the catalogue and cleans up at shutdown.
    """
    ctx = ApiContext.build(settings)

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        await run_in_threadpool(_start, ctx)
        ctx.db_limiter = anyio.CapacityLimiter(settings.db_threads)
        ctx.stopping = anyio.Event()
        logger.info(
            "api started",
            extra={
                "action": "api_start",
                "data_dir": str(ctx.layout.root),
                "database": ctx.catalogue.dialect,
            },
        )
        try:
            yield
        finally:
            ctx.begin_shutdown()
            ctx.close()
            logger.info("api stopped", extra={"action": "api_stop"})

    app = FastAPI(
        title="Placeit",
        version=_version(),
        summary="Robot object-placement datasets by quality-diversity search.",
        description=DESCRIPTION,
        openapi_tags=TAGS,
        lifespan=lifespan,
        docs_url=None,
        redoc_url=None,
    )
    install_docs(app)
    app.state.placeit = ctx
    install_exception_handlers(app)
    app.add_middleware(
        BodyLimitMiddleware,
        default_limit=settings.max_body_bytes,
        upload_limit=settings.max_upload_bytes + MULTIPART_OVERHEAD,
        upload_paths=["/v1/meshes", ui.UPLOAD_PATH],
    )
    for module in (health, meshes, scenarios, jobs, datasets):
        app.include_router(module.router)
    app.include_router(ui.router)
    return app


def app_from_env() -> FastAPI:
    """The app configured from ``PLACEIT_*`` environment variables (for uvicorn).

    This is a process's one app, so its start-up heap is frozen out of the garbage
    collector's full collections (see :func:`placeit.api.serve.freeze_heap`).
    """
    from placeit.api.serve import freeze_heap

    app = create_app(Settings())
    freeze_heap()
    return app
