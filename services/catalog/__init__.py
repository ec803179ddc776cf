"""The SQL catalogue: tables, migrations, the durable job queue and CRUD helpers.

The catalogue is the job queue and the source of truth (DESIGN.md §7); Ray only
executes. SQLite is the embedded default, PostgreSQL is used via a URL::

    from placeit.catalog import JobQueue, make_engine, upgrade, default_url

    engine = make_engine(default_url(data_dir))
    upgrade(engine)
    queue = JobQueue(engine)
    job = queue.submit(spec, budget=20_000)

This package imports SQLAlchemy and Alembic only — never Ray, FastAPI or the engine.
"""

from __future__ import annotations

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
    "StaleAttempt",
    "current_revision",
    "default_url",
    "hash_api_key",
    "head_revision",
    "make_engine",
    "upgrade",
    "utcnow",
]
