"""The SQL catalogue: tables, migrations, the durable job queue and CRUD helpers.

The catalogue is the job queue and the source of truth (docs/design.md §7); Ray only
executes. SQLite is the embedded default, PostgreSQL is used via a URL::

    from placeit.catalog import default_url, open_catalogue

    with open_catalogue(default_url(data_dir)) as catalogue:
        job = catalogue.queue.submit(spec, budget=20_000)

This package imports SQLAlchemy and Alembic only — never Ray, FastAPI or the engine.
"""

from __future__ import annotations

from placeit.catalog.catalogue import Catalogue, SchemaOutOfDate, display_url, open_catalogue
from placeit.catalog.clock import Clock, utcnow
from placeit.catalog.database import (
    current_revision,
    default_url,
    head_revision,
    make_engine,
    upgrade,
)
from placeit.catalog.errors import (
    AlreadyExists,
    ApiKeyNotFound,
    CatalogError,
    CatalogUnavailable,
    DatasetConflict,
    DatasetNotFound,
    IdempotencyConflict,
    InvalidApiKey,
    JobNotFound,
    MeshNotFound,
    NotFound,
    ScenarioNotFound,
    StaleAttempt,
)
from placeit.catalog.queue import JobQueue
from placeit.catalog.records import (
    ApiKey,
    CreatedApiKey,
    Dataset,
    DatasetFileRecord,
    DatasetRecord,
    HeartbeatResult,
    Job,
    JobStatus,
    Mesh,
    Scenario,
)
from placeit.catalog.repository import Repository, hash_api_key

__all__ = [
    "AlreadyExists",
    "ApiKey",
    "ApiKeyNotFound",
    "CatalogError",
    "CatalogUnavailable",
    "Catalogue",
    "Clock",
    "CreatedApiKey",
    "Dataset",
    "DatasetConflict",
    "DatasetFileRecord",
    "DatasetNotFound",
    "DatasetRecord",
    "HeartbeatResult",
    "IdempotencyConflict",
    "InvalidApiKey",
    "Job",
    "JobNotFound",
    "JobQueue",
    "JobStatus",
    "Mesh",
    "MeshNotFound",
    "NotFound",
    "Repository",
    "Scenario",
    "ScenarioNotFound",
    "SchemaOutOfDate",
    "StaleAttempt",
    "current_revision",
    "default_url",
    "display_url",
    "hash_api_key",
    "head_revision",
    "make_engine",
    "open_catalogue",
    "upgrade",
    "utcnow",
]
