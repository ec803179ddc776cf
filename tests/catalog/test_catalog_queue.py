"""The job queue of docs/design.md §7 on real SQLite and PostgreSQL databases."""

from __future__ import annotations

import hashlib
from datetime import datetime, timedelta
from typing import Any

import pytest
from sqlalchemy import Engine, func, select

from placeit.catalog import (
    DatasetConflict,
    DatasetFileRecord,
    DatasetRecord,
    IdempotencyConflict,
    Job,
    JobNotFound,
    JobQueue,
    JobStatus,
    Repository,
    StaleAttempt,
    make_engine,
)
from placeit.catalog.tables import DatasetFileRow, DatasetRow
from tests.catalog.catalog_testing import FakeClock

SPEC = {"scenario": "mug-on-table", "method": "cma_mae", "budget": 100, "seed": 0}
LEASE = 30.0
NOT_A_MAPPING: Any = ["not", "a", "dict"]


def _dataset(name: str = "placements.parquet", *, dataset_id: str | None = None) -> DatasetRecord:
    files = (
        DatasetFileRecord(
            name=name,
            path=f"/data/ds/{name}",
            rows=10,
            bytes=1234,
            sha256=hashlib.sha256(name.encode()).hexdigest(),
        ),
        DatasetFileRecord(
            name="evaluations.parquet",
            path="/data/ds/evaluations.parquet",
            rows=100,
            bytes=4321,
            sha256=hashlib.sha256(b"e").hexdigest(),
        ),
    )
    if dataset_id is None:
        return DatasetRecord(path="/data/ds", files=files, meta={"seed": 0})
    return DatasetRecord(path="/data/ds", files=files, meta={"seed": 0}, id=dataset_id)


def _claim(queue: JobQueue, worker: str = "w1", lease: float = LEASE) -> Job:
    job = queue.claim(worker, lease)
    if job is None:
        pytest.fail("expected a queued job to claim")
    return job


# ------------------------------------------------------------------ submit


def test_submit_is_durable_and_visible_to_a_new_engine(
    queue: JobQueue, catalog_url: str, clock: FakeClock
) -> None:
    job = queue.submit(SPEC, budget=100, owner="k1")
    assert job.status is JobStatus.QUEUED
    assert job.attempts == 0
    assert job.created_at == clock.now
    assert job.created_at.tzinfo is not None and job.created_at.utcoffset() == timedelta(0)

    other = make_engine(catalog_url)
    try:
        seen = JobQueue(other).get(job.id)
    finally:
        other.dispose()
    assert seen == job
    assert seen.spec == SPEC
    assert seen.as_dict()["status"] == "queued"
    assert {"id", "status", "evaluations", "budget", "dataset_id"} <= seen.as_dict().keys()


def test_idempotency_key_returns_the_existing_job(queue: JobQueue) -> None:
    first = queue.submit(SPEC, budget=100, owner="k1", idempotency_key="abc")
    again = queue.submit(SPEC, budget=100, owner="k1", idempotency_key="abc")
    assert again.id == first.id
    # Same key, another owner: a different job. CLI jobs (owner None) too, once each.
    other = queue.submit(SPEC, budget=100, owner="k2", idempotency_key="abc")
    cli = queue.submit(SPEC, budget=100, idempotency_key="abc")
    cli_again = queue.submit(SPEC, budget=100, idempotency_key="abc")
    assert len({first.id, other.id, cli.id}) == 3
    assert cli_again.id == cli.id
    assert len(queue.list_jobs()) == 3
    with pytest.raises(IdempotencyConflict) as err:
        queue.submit({**SPEC, "seed": 1}, budget=100, owner="k1", idempotency_key="abc")
    assert err.value.job_id == first.id


def test_submit_rejects_bad_arguments(queue: JobQueue) -> None:
    with pytest.raises(ValueError, match="budget"):
        queue.submit(SPEC, budget=0)
    with pytest.raises(ValueError, match="max_attempts"):
        queue.submit(SPEC, budget=1, max_attempts=0)
    with pytest.raises(TypeError, match="JSON"):
        queue.submit({"x": object()}, budget=1)
    with pytest.raises(TypeError, match="mapping"):
        queue.submit(NOT_A_MAPPING, budget=1)
    assert queue.list_jobs() == []


def test_naive_clock_is_refused(engine: Engine) -> None:
    queue = JobQueue(engine, clock=lambda: datetime(2030, 1, 1))
    with pytest.raises(ValueError, match="naive"):
        queue.submit(SPEC, budget=1)


# ------------------------------------------------------------------- claim


def test_claim_takes_the_oldest_first_and_none_when_empty(
    queue: JobQueue, clock: FakeClock
) -> None:
    ids = []
    for seed in range(3):
        ids.append(queue.submit({**SPEC, "seed": seed}, budget=10).id)
        clock.advance(1)
    claimed = [_claim(queue, f"w{i}") for i in range(3)]
    assert [j.id for j in claimed] == ids
    first = claimed[0]
    assert first.status is JobStatus.RUNNING
    assert first.attempts == 1
    assert first.lease_owner == "w0"
    assert first.lease_expires_at == clock.now + timedelta(seconds=LEASE)
    assert first.started_at == clock.now
    assert queue.claim("w9", LEASE) is None  # queue empty


def test_claim_among_job_ids_leaves_other_jobs_queued(queue: JobQueue, clock: FakeClock) -> None:
    ids = []
    for seed in range(4):
        ids.append(queue.submit({**SPEC, "seed": seed}, budget=10).id)
        clock.advance(1)
    mine = {ids[1], ids[3]}
    first = queue.claim("w", LEASE, job_ids=mine)
    second = queue.claim("w", LEASE, job_ids=mine)
    assert first is not None and second is not None
    assert [first.id, second.id] == [ids[1], ids[3]]  # oldest first among them
    assert queue.claim("w", LEASE, job_ids=mine) is None
    assert queue.claim("w", LEASE, job_ids=[]) is None
    assert queue.claim("w", LEASE, job_ids=["no-such-job"]) is None
    assert {j.id for j in queue.list_jobs(status="queued")} == {ids[0], ids[2]}
    with pytest.raises(TypeError, match="collection"):
        queue.claim("w", LEASE, job_ids=ids[0])
    assert _claim(queue).id == ids[0]  # without job_ids: any queued job


def test_claim_validates_arguments(queue: JobQueue) -> None:
    queue.submit(SPEC, budget=10)
    with pytest.raises(ValueError, match="lease_seconds"):
        queue.claim("w", 0)
    with pytest.raises(ValueError, match="worker_id"):
        queue.claim("", LEASE)
    assert queue.list_jobs(status="queued")  # nothing was claimed


# ------------------------------------------------------- heartbeat, progress


def test_heartbeat_renews_the_lease_and_records_progress(queue: JobQueue, clock: FakeClock) -> None:
    queue.submit(SPEC, budget=100)
    job = _claim(queue)
    clock.advance(20)
    beat = queue.heartbeat(
        job.id, job.attempts, progress={"evaluations": 40, "budget": 100}, lease_seconds=LEASE
    )
    assert beat.cancel_requested is False
    assert beat.lease_expires_at == clock.now + timedelta(seconds=LEASE)
    # The first lease would have expired by now; the renewed one has not.
    clock.advance(20)
    assert queue.reap() == []
    now = queue.report_progress(job.id, job.attempts, {"evaluations": 60, "coverage": 0.25})
    assert now.evaluations == 60
    assert now.progress == {"evaluations": 60, "coverage": 0.25}
    stored = queue.get(job.id)
    assert stored.heartbeat_at == clock.now - timedelta(seconds=20)
    assert stored.evaluations == 60
    with pytest.raises(ValueError, match="evaluations"):
        queue.report_progress(job.id, job.attempts, {"evaluations": -1})


def test_checkpoint_path_survives_a_requeue(queue: JobQueue, clock: FakeClock) -> None:
    queue.submit(SPEC, budget=100)
    job = _claim(queue)
    queue.save_checkpoint(job.id, job.attempts, "/data/ckpt/a1.pkl")
    queue.fail(job.id, job.attempts, "worker crashed")
    again = _claim(queue, "w2")
    assert again.attempts == 2
    assert again.checkpoint_path == "/data/ckpt/a1.pkl"
    assert again.last_error == "worker crashed"


# ------------------------------------------------- lease expiry and fencing


def test_expired_lease_is_requeued_and_the_stale_attempt_is_fenced(
    queue: JobQueue, clock: FakeClock
) -> None:
    queue.submit(SPEC, budget=100, max_attempts=3)
    first = _claim(queue, "w1", lease=10)
    assert queue.reap(now=clock.now + timedelta(seconds=9)) == []  # not yet expired
    clock.advance(11)
    assert queue.reap() == [first.id]
    requeued = queue.get(first.id)
    assert requeued.status is JobStatus.QUEUED
    assert requeued.lease_owner is None and requeued.lease_expires_at is None

    second = _claim(queue, "w2")
    assert second.id == first.id
    assert second.attempts == 2

    stale = first.attempts
    with pytest.raises(StaleAttempt) as err:
        queue.heartbeat(first.id, stale, lease_seconds=LEASE)
    assert err.value.current_attempt == 2 and err.value.status == "running"
    with pytest.raises(StaleAttempt):
        queue.report_progress(first.id, stale, {"evaluations": 99})
    with pytest.raises(StaleAttempt):
        queue.save_checkpoint(first.id, stale, "/stale")
    with pytest.raises(StaleAttempt):
        queue.complete(first.id, stale, dataset=_dataset())
    with pytest.raises(StaleAttempt):
        queue.fail(first.id, stale, "late error")
    with pytest.raises(StaleAttempt):
        queue.mark_cancelled(first.id, stale)

    # Nothing the stale attempt tried changed the job.
    after = queue.get(first.id)
    assert after.status is JobStatus.RUNNING
    assert after.lease_owner == "w2"
    assert after.evaluations == 0
    assert after.checkpoint_path is None
    assert after.last_error is None
    assert after.dataset_id is None

    # The current attempt still works.
    done = queue.complete(second.id, second.attempts, dataset=_dataset())
    assert done.status is JobStatus.SUCCEEDED


def test_stale_attempt_on_a_requeued_job_before_reclaim(queue: JobQueue, clock: FakeClock) -> None:
    queue.submit(SPEC, budget=100)
    job = _claim(queue, lease=1)
    clock.advance(2)
    queue.reap()
    with pytest.raises(StaleAttempt) as err:
        queue.heartbeat(job.id, job.attempts, lease_seconds=LEASE)
    assert err.value.status == "queued"
    with pytest.raises(JobNotFound):
        queue.heartbeat("no-such-job", 1, lease_seconds=LEASE)


def test_max_attempts_exhausted_by_lease_expiry_fails_with_the_reason(
    queue: JobQueue, clock: FakeClock
) -> None:
    job = queue.submit(SPEC, budget=100, max_attempts=2)
    first = _claim(queue, lease=5)
    queue.fail(first.id, first.attempts, "evaluator OOM")  # retried: 1 < 2
    second = _claim(queue, lease=5)
    assert second.attempts == 2
    clock.advance(6)
    assert queue.reap() == [job.id]
    final = queue.get(job.id)
    assert final.status is JobStatus.FAILED
    assert final.last_error == (
        "lease_expired: lease expired after 2 attempts (last error: evaluator OOM)"
    )
    assert final.finished_at == clock.now
    assert queue.claim("w", LEASE) is None


def test_fail_retries_then_fails_and_permanent_errors_do_not_retry(queue: JobQueue) -> None:
    job = queue.submit(SPEC, budget=100, max_attempts=2)
    a1 = _claim(queue)
    assert queue.fail(job.id, a1.attempts, "boom 1").status is JobStatus.QUEUED
    a2 = _claim(queue)
    failed = queue.fail(job.id, a2.attempts, "boom 2")
    assert failed.status is JobStatus.FAILED
    assert failed.last_error == "boom 2"
    assert failed.attempts == 2

    other = queue.submit(SPEC, budget=100, max_attempts=5)
    b1 = _claim(queue)
    assert b1.id == other.id
    permanent = queue.fail(other.id, b1.attempts, "mesh unreadable", permanent=True)
    assert permanent.status is JobStatus.FAILED
    assert permanent.last_error == "mesh unreadable"


# ------------------------------------------------------------------ cancel


def test_cancel_a_queued_job_is_immediate(queue: JobQueue) -> None:
    job = queue.submit(SPEC, budget=100, owner="k1")
    with pytest.raises(JobNotFound):
        queue.request_cancel(job.id, owner="k2")
    cancelled = queue.request_cancel(job.id, owner="k1")
    assert cancelled.status is JobStatus.CANCELLED
    assert cancelled.finished_at is not None
    assert queue.claim("w", LEASE) is None


def test_cancel_a_running_job_goes_through_the_heartbeat(queue: JobQueue) -> None:
    queue.submit(SPEC, budget=100)
    job = _claim(queue)
    requested = queue.request_cancel(job.id)
    assert requested.status is JobStatus.RUNNING
    assert requested.cancel_requested is True
    beat = queue.heartbeat(job.id, job.attempts, lease_seconds=LEASE)
    assert beat.cancel_requested is True
    final = queue.mark_cancelled(job.id, job.attempts)
    assert final.status is JobStatus.CANCELLED
    assert final.dataset_id is None
    # A finished job is left as it is.
    assert queue.request_cancel(job.id).status is JobStatus.CANCELLED


def test_cancel_requested_job_is_not_retried(queue: JobQueue, clock: FakeClock) -> None:
    a = queue.submit(SPEC, budget=100, max_attempts=3)
    ja = _claim(queue, lease=5)
    queue.request_cancel(a.id)
    # Its worker dies: the reaper cancels instead of requeueing.
    clock.advance(6)
    assert queue.reap() == [a.id]
    assert queue.get(a.id).status is JobStatus.CANCELLED
    assert ja.attempts == 1

    b = queue.submit(SPEC, budget=100, max_attempts=3)
    jb = _claim(queue)
    queue.request_cancel(b.id)
    assert queue.fail(b.id, jb.attempts, "interrupted").status is JobStatus.CANCELLED


def test_completed_job_cannot_be_cancelled(queue: JobQueue) -> None:
    queue.submit(SPEC, budget=100)
    job = _claim(queue)
    queue.complete(job.id, job.attempts, dataset=_dataset())
    assert queue.request_cancel(job.id).status is JobStatus.SUCCEEDED
    assert queue.get(job.id).cancel_requested is False


# ---------------------------------------------------------------- complete


def test_complete_records_the_dataset_and_files(queue: JobQueue, repo: Repository) -> None:
    queue.submit(SPEC, budget=100, owner="k1")
    job = _claim(queue)
    record = _dataset()
    done = queue.complete(
        job.id, job.attempts, dataset=record, progress={"evaluations": 100, "coverage": 0.5}
    )
    assert done.status is JobStatus.SUCCEEDED
    assert done.dataset_id == record.id
    assert done.evaluations == 100
    assert done.lease_owner is None
    stored = repo.get_dataset(record.id, owner="k1")
    assert stored.job_id == job.id
    assert stored.owner == "k1"
    assert stored.meta == {"seed": 0}
    assert stored.files == tuple(sorted(record.files, key=lambda f: f.name))
    assert repo.get_dataset_for_job(job.id).id == record.id


def test_complete_is_atomic_when_the_dataset_cannot_be_recorded(
    queue: JobQueue, engine: Engine
) -> None:
    queue.submit(SPEC, budget=100)
    first = _claim(queue)
    queue.complete(first.id, first.attempts, dataset=_dataset(dataset_id="ds-1"))

    queue.submit(SPEC, budget=100)
    second = _claim(queue)
    # Same dataset id as the first job's: the insert fails inside the transaction.
    with pytest.raises(DatasetConflict, match="nothing was written"):
        queue.complete(
            second.id, second.attempts, dataset=_dataset("other.parquet", dataset_id="ds-1")
        )
    still = queue.get(second.id)
    assert still.status is JobStatus.RUNNING
    assert still.dataset_id is None
    assert still.finished_at is None
    with engine.connect() as conn:
        assert conn.execute(select(func.count()).select_from(DatasetRow)).scalar_one() == 1
        names = conn.execute(select(DatasetFileRow.name).order_by(DatasetFileRow.name)).scalars()
        assert list(names) == ["evaluations.parquet", "placements.parquet"]
    # The attempt is still valid and can complete with a proper dataset.
    assert (
        queue.complete(second.id, second.attempts, dataset=_dataset()).status is JobStatus.SUCCEEDED
    )


def test_dataset_record_validates_its_files() -> None:
    with pytest.raises(ValueError, match="unique"):
        DatasetRecord(path="/d", files=(_dataset().files[0], _dataset().files[0]))
    with pytest.raises(ValueError, match="at least one"):
        DatasetRecord(path="/d", files=())
    with pytest.raises(ValueError, match="sha256"):
        DatasetFileRecord(name="a", path="/d/a", rows=1, bytes=1, sha256="nope")


# -------------------------------------------------------------- get, list


def test_get_hides_other_owners_jobs(queue: JobQueue) -> None:
    job = queue.submit(SPEC, budget=100, owner="k1")
    assert queue.get(job.id, owner="k1").id == job.id
    assert queue.get(job.id).id == job.id
    with pytest.raises(JobNotFound):
        queue.get(job.id, owner="k2")
    with pytest.raises(JobNotFound):
        queue.get("missing")


def test_list_jobs_filters_and_pages(queue: JobQueue, clock: FakeClock) -> None:
    ids = []
    for i in range(5):
        ids.append(queue.submit({**SPEC, "seed": i}, budget=10, owner="k1" if i % 2 else "k2").id)
        clock.advance(1)
    _claim(queue)  # the oldest (k2, seed 0) is now running
    newest_first = list(reversed(ids))
    assert [j.id for j in queue.list_jobs()] == newest_first
    assert [j.id for j in queue.list_jobs(limit=2, offset=1)] == newest_first[1:3]
    assert {j.id for j in queue.list_jobs(owner="k1")} == {ids[1], ids[3]}
    assert [j.id for j in queue.list_jobs(status=JobStatus.RUNNING)] == [ids[0]]
    assert len(queue.list_jobs(owner="k2", status="queued")) == 2
    with pytest.raises(ValueError, match="unknown job status"):
        queue.list_jobs(status="done")
    with pytest.raises(ValueError, match="limit"):
        queue.list_jobs(limit=0)
