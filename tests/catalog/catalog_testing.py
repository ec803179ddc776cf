"""Helpers for the catalogue tests (a fake clock, scratch PostgreSQL databases, and the
claim loop run in separate processes). Named uniquely so it imports unambiguously."""

from __future__ import annotations

import hashlib
import os
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import UTC, datetime, timedelta
from typing import Any

import psycopg
import pytest
from sqlalchemy import make_url

from placeit.catalog import DatasetFileRecord, DatasetRecord, JobQueue, make_engine

PG_ADMIN_URL = os.environ.get(
    "PLACEIT_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/postgres"
)
"""A maintenance database URL on the test server; fresh databases are created beside it."""

T0 = datetime(2030, 1, 1, tzinfo=UTC)


class FakeClock:
    """A manual clock: returns ``now`` until advanced."""

    def __init__(self, start: datetime = T0) -> None:
        self.now = start

    def __call__(self) -> datetime:
        return self.now

    def advance(self, seconds: float) -> datetime:
        self.now += timedelta(seconds=seconds)
        return self.now


def _libpq_url(url: str) -> str:
    return make_url(url).set(drivername="postgresql").render_as_string(hide_password=False)


@contextmanager
def fresh_postgres_database(prefix: str = "placeit_test") -> Iterator[str]:
    """Creates a uniquely named PostgreSQL database, yields its URL, drops it after.

    Fails the test (never skips) with instructions when the server is unreachable.
    """
    name = f"{prefix}_{uuid.uuid4().hex[:12]}"
    try:
        admin = psycopg.connect(_libpq_url(PG_ADMIN_URL), autocommit=True, connect_timeout=5)
    except psycopg.OperationalError as exc:
        pytest.fail(
            f"PostgreSQL is unreachable at {PG_ADMIN_URL} ({exc}). Start it "
            "(e.g. `pg_ctlcluster 15 main start`; .ci/run does this), point "
            "PLACEIT_TEST_POSTGRES_URL at a server, or deselect with -m 'not postgres'.",
            pytrace=False,
        )
    try:
        admin.execute(f'CREATE DATABASE "{name}"')
        try:
            yield make_url(PG_ADMIN_URL).set(database=name).render_as_string(hide_password=False)
        finally:
            admin.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')
    finally:
        admin.close()


def tiny_dataset(job_id: str) -> DatasetRecord:
    """A one-file dataset record for a job."""
    return DatasetRecord(
        path=f"/data/{job_id}",
        files=(
            DatasetFileRecord(
                name="placements.parquet",
                path=f"/data/{job_id}/placements.parquet",
                rows=1,
                bytes=1,
                sha256=hashlib.sha256(job_id.encode()).hexdigest(),
            ),
        ),
    )


def claim_until_empty(url: str, worker_id: str, start: Any, results: Any) -> None:
    """Process/thread body: wait at ``start``, then claim and complete until empty.

    Puts ``(worker_id, [claimed job ids], error or None)`` on ``results``.
    """
    engine = make_engine(url)
    claimed: list[str] = []
    error: str | None = None
    try:
        queue = JobQueue(engine)
        start.wait()
        while (job := queue.claim(worker_id, 60.0)) is not None:
            claimed.append(job.id)
            queue.complete(job.id, job.attempts, dataset=tiny_dataset(job.id))
    except Exception as exc:  # reported to the parent, which fails the test
        error = f"{type(exc).__name__}: {exc}"
    finally:
        engine.dispose()
        results.put((worker_id, claimed, error))
