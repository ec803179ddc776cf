"""Racing claimers: every job is claimed exactly once, on SQLite and PostgreSQL.

Threads each use their own engine (own connections); the multiprocessing variant runs
separate interpreter processes (spawn). Correctness never depends on timing: a barrier
releases all claimers at once, and the assertions are about ownership, not speed.
"""

from __future__ import annotations

import multiprocessing
import queue as stdlib_queue
import threading
from collections import Counter
from typing import Any

import pytest

from placeit.catalog import JobQueue, JobStatus, make_engine
from tests.catalog.catalog_testing import claim_until_empty

SPEC = {"scenario": "mug-on-table", "method": "me_rand", "budget": 10, "seed": 0}


def _submit(queue: JobQueue, n: int) -> set[str]:
    return {queue.submit({**SPEC, "seed": i}, budget=10).id for i in range(n)}


def _collect(results: Any, n_workers: int) -> tuple[list[str], list[str]]:
    claimed: list[str] = []
    errors: list[str] = []
    for _ in range(n_workers):
        worker_id, ids, error = results.get(timeout=120)
        claimed.extend(ids)
        if error is not None:
            errors.append(f"{worker_id}: {error}")
    return claimed, errors


def _check_each_claimed_once(queue: JobQueue, submitted: set[str], claimed: list[str]) -> None:
    counts = Counter(claimed)
    duplicates = {job_id: c for job_id, c in counts.items() if c > 1}
    assert duplicates == {}, f"jobs claimed more than once: {duplicates}"
    assert set(claimed) == submitted
    jobs = queue.list_jobs(limit=1000)
    assert {j.status for j in jobs} == {JobStatus.SUCCEEDED}
    assert {j.attempts for j in jobs} == {1}
    assert len({j.dataset_id for j in jobs}) == len(submitted)


def test_two_threads_race_for_one_job(queue: JobQueue, catalog_url: str) -> None:
    (job_id,) = _submit(queue, 1)
    n = 8
    start = threading.Barrier(n)
    winners: stdlib_queue.Queue[tuple[str, str | None]] = stdlib_queue.Queue()

    def race(worker_id: str) -> None:
        engine = make_engine(catalog_url)
        try:
            mine = JobQueue(engine)
            start.wait(timeout=60)
            job = mine.claim(worker_id, 60.0)
            winners.put((worker_id, None if job is None else job.id))
        finally:
            engine.dispose()

    threads = [threading.Thread(target=race, args=(f"t{i}",)) for i in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    results = [winners.get_nowait() for _ in range(n)]
    won = [worker for worker, got in results if got is not None]
    assert len(won) == 1
    assert {got for _, got in results} == {job_id, None}
    stored = queue.get(job_id)
    assert stored.attempts == 1
    assert stored.lease_owner == won[0]


def test_threads_hammering_claim(queue: JobQueue, catalog_url: str) -> None:
    submitted = _submit(queue, 60)
    n = 6
    start = threading.Barrier(n)
    results: stdlib_queue.Queue[Any] = stdlib_queue.Queue()
    threads = [
        threading.Thread(target=claim_until_empty, args=(catalog_url, f"t{i}", start, results))
        for i in range(n)
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    claimed, errors = _collect(results, n)
    assert errors == []
    _check_each_claimed_once(queue, submitted, claimed)


@pytest.mark.slow
def test_processes_hammering_claim(queue: JobQueue, catalog_url: str) -> None:
    submitted = _submit(queue, 80)
    n = 4
    ctx = multiprocessing.get_context("spawn")
    start = ctx.Barrier(n)
    results = ctx.Queue()
    procs = [
        ctx.Process(target=claim_until_empty, args=(catalog_url, f"p{i}", start, results))
        for i in range(n)
    ]
    for p in procs:
        p.start()
    try:
        claimed, errors = _collect(results, n)
    finally:
        for p in procs:
            p.join(timeout=60)
    assert [p.exitcode for p in procs] == [0] * n
    assert errors == []
    _check_each_claimed_once(queue, submitted, claimed)
