"""Graceful requeues, dataset file fingerprints and the catalogued folders (issue 17).

On real SQLite and PostgreSQL databases, like the rest of ``tests/catalog``.
"""

from __future__ import annotations

import hashlib

import pytest
from alembic import command
from sqlalchemy import Engine, inspect

from placeit.catalog import (
    DatasetFileRecord,
    DatasetRecord,
    Job,
    JobQueue,
    JobStatus,
    Repository,
    StaleAttempt,
    current_revision,
    head_revision,
    make_engine,
    upgrade,
)
from placeit.catalog.database import alembic_config
from tests.catalog.catalog_testing import FakeClock

SPEC = {"scenario": "mug-on-table", "method": "cma_mae", "budget": 100, "seed": 0}
LEASE = 30.0


def _claim(queue: JobQueue) -> Job:
    job = queue.claim("w1", LEASE)
    if job is None:
        pytest.fail("expected a queued job to claim")
    return job


def _record(folder: str, fingerprint: str | None) -> DatasetRecord:
    return DatasetRecord(
        path=folder,
        files=(
            DatasetFileRecord(
                name="placements.parquet",
                path=f"{folder}/placements.parquet",
                rows=3,
                bytes=10,
                sha256=hashlib.sha256(folder.encode()).hexdigest(),
                fingerprint=fingerprint,
            ),
        ),
    )


def test_a_graceful_requeue_does_not_use_up_an_attempt(queue: JobQueue) -> None:
    job = queue.submit(SPEC, budget=100, max_attempts=1)
    first = _claim(queue)
    requeued = queue.requeue(job.id, first.attempts, reason="worker stopping")
    assert requeued.status is JobStatus.QUEUED
    assert (requeued.attempts, requeued.requeues, requeued.counted_attempts) == (1, 1, 0)
    assert requeued.lease_owner is None and requeued.last_error is None

    second = _claim(queue)  # max_attempts=1, yet the job is claimed again
    assert second.attempts == 2  # the fencing token still only grows
    with pytest.raises(StaleAttempt):
        queue.report_progress(job.id, first.attempts, {"evaluations": 5})

    # A real failure of the second attempt is its first counted one: out of attempts.
    failed = queue.fail(job.id, second.attempts, "boom")
    assert failed.status is JobStatus.FAILED
    assert failed.counted_attempts == 1


def test_a_failure_after_a_requeue_is_retried_while_attempts_remain(queue: JobQueue) -> None:
    job = queue.submit(SPEC, budget=100, max_attempts=2)
    queue.requeue(job.id, _claim(queue).attempts)
    retried = queue.fail(job.id, _claim(queue).attempts, "transient")
    assert retried.status is JobStatus.QUEUED  # attempts 2, requeues 1: one counted
    assert queue.fail(job.id, _claim(queue).attempts, "again").status is JobStatus.FAILED


def test_the_reaper_does_not_count_requeued_attempts(queue: JobQueue, clock: FakeClock) -> None:
    job = queue.submit(SPEC, budget=100, max_attempts=1)
    queue.requeue(job.id, _claim(queue).attempts)
    _claim(queue)
    clock.advance(LEASE + 1)
    assert queue.reap() == [job.id]
    reaped = queue.get(job.id)
    assert reaped.status is JobStatus.FAILED
    assert reaped.last_error == "lease_expired: lease expired after 1 attempts"


def test_requeue_is_fenced_and_honours_a_cancel(queue: JobQueue) -> None:
    job = queue.submit(SPEC, budget=100)
    attempt = _claim(queue).attempts
    with pytest.raises(StaleAttempt):
        queue.requeue(job.id, attempt + 1)
    queue.request_cancel(job.id)
    cancelled = queue.requeue(job.id, attempt)
    assert cancelled.status is JobStatus.CANCELLED
    assert cancelled.requeues == 0 and cancelled.finished_at is not None
    with pytest.raises(StaleAttempt):
        queue.requeue(job.id, attempt)


def test_fingerprints_are_stored_and_folders_listed(queue: JobQueue, repo: Repository) -> None:
    assert repo.dataset_folders() == frozenset()
    done = []
    for folder, fp in (("/data/a", "1:2:10:3:4"), ("/data/b", None)):
        job = queue.submit({**SPEC, "seed": len(done)}, budget=100)
        done.append(queue.complete(job.id, _claim(queue).attempts, dataset=_record(folder, fp)))
    assert repo.dataset_folders() == frozenset({"/data/a", "/data/b"})
    stored = {d.path: d.files[0].fingerprint for d in repo.list_datasets()}
    assert stored == {"/data/a": "1:2:10:3:4", "/data/b": None}
    assert repo.get_dataset(str(done[0].dataset_id)).files[0].fingerprint == "1:2:10:3:4"


def test_migration_0002_upgrades_existing_rows_and_downgrades(
    tmp_path_factory: pytest.TempPathFactory,
) -> None:
    url = f"sqlite:///{tmp_path_factory.mktemp('mig') / 'catalog.sqlite'}"
    engine = make_engine(url)
    try:
        upgrade(engine, "0001")
        with engine.begin() as conn:
            conn.exec_driver_sql(
                "INSERT INTO jobs (id, spec, status, attempts, max_attempts, progress, "
                "evaluations, budget, cancel_requested, created_at, updated_at) VALUES "
                "('j1', '{}', 'queued', 2, 3, '{}', 0, 5, 0, '2025-01-01 00:00:00', "
                "'2025-01-01 00:00:00')"
            )
        upgrade(engine)
        assert current_revision(engine) == head_revision()
        old = JobQueue(engine).get("j1")
        assert (old.attempts, old.requeues) == (2, 0)
        with pytest.raises(Exception, match="CHECK"), engine.begin() as conn:
            conn.exec_driver_sql("UPDATE jobs SET requeues = -1 WHERE id = 'j1'")
        with engine.begin() as conn:
            command.downgrade(alembic_config(conn), "0001")
        columns = {c["name"] for c in inspect(engine).get_columns("jobs")}
        assert "requeues" not in columns and "attempts" in columns
    finally:
        engine.dispose()


def test_the_head_schema_has_both_columns(engine: Engine) -> None:
    assert "requeues" in {c["name"] for c in inspect(engine).get_columns("jobs")}
    assert "fingerprint" in {c["name"] for c in inspect(engine).get_columns("dataset_files")}
