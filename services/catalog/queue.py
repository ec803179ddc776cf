"""The job queue on the SQL catalogue (docs/design.md §7).

The catalogue is the queue and the source of truth; Ray only executes. A job moves
``queued → running → succeeded | failed | cancelled``:

* :meth:`JobQueue.submit` commits the job before returning (durable), deduplicated by
  ``(owner, idempotency_key)``.
* :meth:`JobQueue.claim` takes the oldest queued job in one transaction
  (PostgreSQL: ``SELECT … FOR UPDATE SKIP LOCKED`` then ``UPDATE``; SQLite:
  ``BEGIN IMMEDIATE`` + ``UPDATE … WHERE id = (SELECT …) RETURNING``), increments
  ``attempts`` and grants a lease to the worker.
* The worker renews the lease with :meth:`JobQueue.heartbeat`, which also tells it
  whether a cancel was requested.
* Every worker write carries ``(job_id, attempt)``, the attempt being the fencing token,
  and is an ``UPDATE … WHERE id = ? AND attempts = ? AND status = 'running'``. When no
  row matches the write is refused with :class:`StaleAttempt`: a worker whose lease
  expired and whose job was requeued or re-claimed cannot touch it any more.
* :meth:`JobQueue.reap` requeues running jobs whose lease expired while attempts
  remain, and fails them with the last error when they are exhausted.
* :meth:`JobQueue.requeue` hands a running job back gracefully (its worker is
  stopping, not failing): the attempt does not count against ``max_attempts``
  (``requeues`` grows with it), while ``attempts`` — the fencing token — still only
  grows, so the stopped attempt can never write again.

Every method runs its own short transaction; nothing is held between calls. Times come
from the injectable ``clock`` so tests drive lease expiry without sleeping.
"""

from __future__ import annotations

import logging
from collections.abc import Collection, Mapping
from datetime import datetime, timedelta
from typing import Any

from sqlalchemy import Connection, Engine, Row, func, literal, select, true, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.sql.elements import ColumnElement

from placeit.catalog.clock import Clock, as_utc, utcnow
from placeit.catalog.errors import (
    DatasetConflict,
    IdempotencyConflict,
    JobNotFound,
    StaleAttempt,
)
from placeit.catalog.pages import newest_first
from placeit.catalog.records import (
    DatasetRecord,
    HeartbeatResult,
    Job,
    JobStatus,
    json_object,
    new_id,
)
from placeit.catalog.rows import record_of
from placeit.catalog.tables import UTCDateTime
from placeit.catalog.tables import dataset_files_table as _dataset_files
from placeit.catalog.tables import datasets_table as _datasets
from placeit.catalog.tables import jobs_table as _jobs
from placeit.catalog.transactions import Transactions

logger = logging.getLogger(__name__)


MAX_ERROR_CHARS = 20_000
"""``last_error`` is truncated to this many characters (tracebacks can be huge)."""


def row_to_job(row: Row[Any]) -> Job:
    """Builds a :class:`Job` from a ``jobs`` row."""
    m = row._mapping
    return record_of(
        Job,
        row,
        spec=dict(m["spec"] or {}),
        status=JobStatus(m["status"]),
        progress=dict(m["progress"] or {}),
        cancel_requested=bool(m["cancel_requested"]),
    )


def _truncate_error(error: str) -> str:
    if len(error) <= MAX_ERROR_CHARS:
        return error
    return error[: MAX_ERROR_CHARS - 20] + "\n… [truncated]"


def _positive_int(value: object, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return value


def _lease_delta(lease_seconds: float) -> timedelta:
    if not lease_seconds > 0:
        raise ValueError(f"lease_seconds must be > 0, got {lease_seconds!r}")
    return timedelta(seconds=float(lease_seconds))


def _log_attempt(message: str, action: str, job_id: str, attempt: int, **fields: Any) -> None:
    """Logs one transition of an attempt: ``action``, ``job_id``, ``attempt``, then ``fields``.

    The record names the caller's line (``stacklevel=2``), as a direct call would.
    """
    logger.info(
        message,
        extra={"action": action, "job_id": job_id, "attempt": attempt, **fields},
        stacklevel=2,
    )


def _out_of_attempts(row: Mapping[str, Any]) -> bool:
    """Whether a job row used up its attempts (graceful requeues do not count)."""
    return bool(row["attempts"] - row["requeues"] >= row["max_attempts"])


def _released() -> dict[str, Any]:
    """Column values that drop a job's lease."""
    return {"lease_owner": None, "lease_expires_at": None}


class JobQueue:
    """The durable job queue of the catalogue.

    Args:
        engine: An engine from :func:`placeit.catalog.database.make_engine`, migrated
            with :func:`placeit.catalog.database.upgrade`.
        clock: Returns the current time (aware); inject a fake one in tests.

    Every method raises :class:`~placeit.catalog.errors.CatalogUnavailable` when the
    database cannot be reached.

    Raises:
        ValueError: If the engine is not a supported catalogue engine.
    """

    def __init__(self, engine: Engine, *, clock: Clock = utcnow) -> None:
        self._tx = Transactions(engine)
        self._engine = engine
        self._dialect = self._tx.dialect
        self._clock = clock
        self._write = self._tx.write
        self._read = self._tx.read

    @property
    def engine(self) -> Engine:
        """The database engine: a ``Repository`` of the same catalogue can be built on it."""
        return self._engine

    # ----------------------------------------------------------------- helpers

    def _now(self) -> datetime:
        return as_utc(self._clock(), what="clock()")

    def _typed(self, value: datetime) -> ColumnElement[datetime]:
        return literal(value, UTCDateTime())

    @staticmethod
    def _fence(job_id: str, attempt: int) -> tuple[ColumnElement[bool], ...]:
        return (
            _jobs.c.id == job_id,
            _jobs.c.attempts == attempt,
            _jobs.c.status == JobStatus.RUNNING,
        )

    @staticmethod
    def _owner_clause(owner: str | None) -> ColumnElement[bool]:
        return true() if owner is None else _jobs.c.owner == owner

    def _stale(self, conn: Connection, job_id: str, attempt: int) -> Exception:
        """Explains why a fenced write matched no row."""
        row = conn.execute(
            select(_jobs.c.status, _jobs.c.attempts).where(_jobs.c.id == job_id)
        ).one_or_none()
        if row is None:
            return JobNotFound(job_id)
        logger.warning(
            "stale attempt refused",
            extra={
                "action": "fence",
                "job_id": job_id,
                "attempt": attempt,
                "status": str(row.status),
                "current_attempt": row.attempts,
            },
        )
        return StaleAttempt(
            job_id, attempt, status=str(JobStatus(row.status)), current_attempt=row.attempts
        )

    def _fenced_update(
        self, conn: Connection, job_id: str, attempt: int, values: Mapping[str, Any]
    ) -> Row[Any]:
        """``UPDATE jobs … WHERE id AND attempts AND status='running' RETURNING *``.

        Raises:
            StaleAttempt: If the attempt no longer owns the job.
            JobNotFound: If there is no such job.
        """
        stmt = (
            update(_jobs)
            .where(*self._fence(job_id, attempt))
            .values(dict(values))
            .returning(*_jobs.c)
        )
        row = conn.execute(stmt).one_or_none()
        if row is None:
            raise self._stale(conn, job_id, attempt)
        return row

    def _lock_running(self, conn: Connection, job_id: str, attempt: int) -> Row[Any]:
        """Reads (and on PostgreSQL row-locks) the job if this attempt owns it."""
        row = conn.execute(
            select(_jobs).where(*self._fence(job_id, attempt)).with_for_update()
        ).one_or_none()
        if row is None:
            raise self._stale(conn, job_id, attempt)
        return row

    @staticmethod
    def _progress_values(progress: Mapping[str, Any]) -> dict[str, Any]:
        stored = json_object(progress, what="progress")
        values: dict[str, Any] = {"progress": stored}
        if "evaluations" in stored:
            evaluations = stored["evaluations"]
            if isinstance(evaluations, bool) or not isinstance(evaluations, int) or evaluations < 0:
                raise ValueError(
                    f"progress['evaluations'] must be a non-negative int, got {evaluations!r}"
                )
            values["evaluations"] = evaluations
        return values

    # ----------------------------------------------------------------- clients

    def submit(
        self,
        spec: Mapping[str, Any],
        *,
        owner: str | None = None,
        budget: int,
        max_attempts: int = 3,
        idempotency_key: str | None = None,
    ) -> Job:
        """Adds a job to the queue; it is committed when this returns.

        Args:
            spec: The job spec (docs/design.md §6c); must be a JSON object.
            owner: API key id of the submitter, or ``None`` for CLI/batch use.
            budget: Evaluation budget (>= 1).
            max_attempts: How many claims the job gets before it fails (>= 1).
            idempotency_key: If given, submitting again with the same ``owner`` and key
                returns the existing job instead of creating a second one.

        Returns:
            The queued job (or the existing one for a repeated idempotency key).

        Raises:
            IdempotencyConflict: If the key was used for a different spec or budget.
            ValueError: For an invalid budget, max_attempts or key.
            TypeError: If ``spec`` is not a JSON object.
        """
        stored_spec = json_object(spec, what="job spec")
        budget = _positive_int(budget, "budget")
        max_attempts = _positive_int(max_attempts, "max_attempts")
        if idempotency_key is not None and not idempotency_key:
            raise ValueError("idempotency_key must be a non-empty string or None")
        if idempotency_key is not None:
            existing = self._find_idempotent(owner, idempotency_key)
            if existing is not None:
                return self._check_idempotent(existing, stored_spec, budget, idempotency_key)

        now = self._now()
        job_id = new_id()
        values = {
            "id": job_id,
            "owner": owner,
            "spec": stored_spec,
            "status": JobStatus.QUEUED,
            "attempts": 0,
            "max_attempts": max_attempts,
            "progress": {"evaluations": 0, "budget": budget},
            "evaluations": 0,
            "budget": budget,
            "cancel_requested": False,
            "idempotency_key": idempotency_key,
            "created_at": now,
            "updated_at": now,
        }
        try:
            with self._write() as conn:
                row = conn.execute(_jobs.insert().values(values).returning(*_jobs.c)).one()
        except IntegrityError:
            # Lost a race with a concurrent submit of the same idempotency key.
            if idempotency_key is None:
                raise
            existing = self._find_idempotent(owner, idempotency_key)
            if existing is None:
                raise
            return self._check_idempotent(existing, stored_spec, budget, idempotency_key)
        job = row_to_job(row)
        logger.info(
            "job submitted",
            extra={"action": "submit", "job_id": job.id, "owner": owner, "budget": budget},
        )
        return job

    def _find_idempotent(self, owner: str | None, key: str) -> Job | None:
        """Returns the job holding ``(owner, key)``, or ``None`` if the key is unused."""
        owner_clause = _jobs.c.owner.is_(None) if owner is None else _jobs.c.owner == owner
        with self._read() as conn:
            row = conn.execute(
                select(_jobs).where(owner_clause, _jobs.c.idempotency_key == key)
            ).one_or_none()
        return None if row is None else row_to_job(row)

    @staticmethod
    def _check_idempotent(existing: Job, spec: dict[str, Any], budget: int, key: str) -> Job:
        if existing.spec != spec or existing.budget != budget:
            raise IdempotencyConflict(key, existing.id)
        logger.info(
            "idempotent resubmit",
            extra={"action": "submit", "job_id": existing.id, "idempotent": True},
        )
        return existing

    def get(self, job_id: str, owner: str | None = None) -> Job:
        """Returns a job.

        Args:
            job_id: The job id.
            owner: If given, the job must belong to this owner; ``None`` skips the check
                (CLI and workers; the REST API always passes the caller's key id).

        Raises:
            JobNotFound: If there is no such job visible to ``owner``.
        """
        with self._read() as conn:
            row = conn.execute(
                select(_jobs).where(_jobs.c.id == job_id, self._owner_clause(owner))
            ).one_or_none()
        if row is None:
            raise JobNotFound(job_id)
        return row_to_job(row)

    def list_jobs(
        self,
        owner: str | None = None,
        status: JobStatus | str | None = None,
        *,
        limit: int = 100,
        offset: int = 0,
    ) -> list[Job]:
        """Lists jobs, newest first.

        Args:
            owner: Only this owner's jobs; ``None`` lists everyone's.
            status: Only jobs with this status.
            limit: At most this many (1..1000).
            offset: Skip this many.

        Raises:
            ValueError: For an unknown status or out-of-range limit/offset.
        """
        where: tuple[ColumnElement[bool], ...] = ()
        if status is not None:
            try:
                wanted = JobStatus(status)
            except ValueError:
                choices = ", ".join(s.value for s in JobStatus)
                raise ValueError(f"unknown job status {status!r}; use one of {choices}") from None
            where = (_jobs.c.status == wanted,)
        stmt = newest_first(
            _jobs, owner, limit=limit, offset=offset, where=where, ids_descending=True
        )
        with self._read() as conn:
            return [row_to_job(r) for r in conn.execute(stmt)]

    def request_cancel(self, job_id: str, owner: str | None = None) -> Job:
        """Requests that a job stop.

        A queued job is cancelled immediately. A running job gets
        ``cancel_requested = True``; its worker learns it at the next heartbeat, stops
        and calls :meth:`mark_cancelled` (if the worker dies instead, the reaper
        cancels the job when its lease expires). A finished job is left unchanged.

        Args:
            job_id: The job id.
            owner: If given, the job must belong to this owner.

        Returns:
            The job after the request.

        Raises:
            JobNotFound: If there is no such job visible to ``owner``.
        """
        now = self._now()
        where = (_jobs.c.id == job_id, self._owner_clause(owner))
        with self._write() as conn:
            cancelled = conn.execute(
                update(_jobs)
                .where(*where, _jobs.c.status == JobStatus.QUEUED)
                .values(status=JobStatus.CANCELLED, finished_at=now, updated_at=now)
                .returning(_jobs.c.id)
            ).one_or_none()
            if cancelled is None:
                conn.execute(
                    update(_jobs)
                    .where(*where, _jobs.c.status == JobStatus.RUNNING)
                    .values(cancel_requested=True, updated_at=now)
                )
            row = conn.execute(select(_jobs).where(*where)).one_or_none()
        if row is None:
            raise JobNotFound(job_id)
        job = row_to_job(row)
        logger.info(
            "cancel requested",
            extra={"action": "cancel", "job_id": job_id, "status": str(job.status)},
        )
        return job

    # ----------------------------------------------------------------- workers

    def claim(
        self,
        worker_id: str,
        lease_seconds: float,
        *,
        job_ids: Collection[str] | None = None,
    ) -> Job | None:
        """Claims the oldest queued job for ``worker_id``, in one transaction.

        "Oldest" is by submission time, so a requeued job keeps its place in line.

        The job becomes ``running``, ``attempts`` grows by one (the returned
        ``job.attempts`` is the fencing token for every later write), and the worker
        holds a lease until ``now + lease_seconds`` unless it heartbeats. Concurrent
        claimers never get the same job.

        Args:
            worker_id: Identifies the worker (host, pid, …) in ``lease_owner``.
            lease_seconds: Lease duration (> 0).
            job_ids: Claim only among these jobs (a batch runs its own jobs, not
                whatever else is queued); None for any queued job.

        Returns:
            The claimed job, or ``None`` when the queue is empty (no queued job, or
            none among ``job_ids``) — the only meaning of ``None``; errors raise.
        """
        if not worker_id:
            raise ValueError("worker_id must be a non-empty string")
        if isinstance(job_ids, str):
            raise TypeError("job_ids must be a collection of job ids, not one string")
        now = self._now()
        values = {
            "status": JobStatus.RUNNING,
            "attempts": _jobs.c.attempts + 1,
            "lease_owner": worker_id,
            "lease_expires_at": now + _lease_delta(lease_seconds),
            "heartbeat_at": now,
            "started_at": func.coalesce(_jobs.c.started_at, self._typed(now)),
            "cancel_requested": False,
            "updated_at": now,
        }
        queued = _jobs.c.status == JobStatus.QUEUED
        if job_ids is not None:
            if not job_ids:
                return None
            queued = queued & _jobs.c.id.in_(sorted(job_ids))
        oldest = select(_jobs.c.id).where(queued).order_by(_jobs.c.created_at, _jobs.c.id).limit(1)
        with self._write() as conn:
            if self._dialect == "postgresql":
                job_id = conn.execute(oldest.with_for_update(skip_locked=True)).scalar_one_or_none()
                if job_id is None:
                    return None
                row = conn.execute(
                    update(_jobs)
                    .where(_jobs.c.id == job_id, _jobs.c.status == JobStatus.QUEUED)
                    .values(values)
                    .returning(*_jobs.c)
                ).one()
            else:
                # BEGIN IMMEDIATE holds the write lock: the subquery and the update are
                # one atomic step, no other writer can interleave.
                claimed = conn.execute(
                    update(_jobs)
                    .where(_jobs.c.id == oldest.scalar_subquery())
                    .values(values)
                    .returning(*_jobs.c)
                ).one_or_none()
                if claimed is None:
                    return None
                row = claimed
        job = row_to_job(row)
        logger.info(
            "job claimed",
            extra={
                "action": "claim",
                "job_id": job.id,
                "attempt": job.attempts,
                "worker_id": worker_id,
            },
        )
        return job

    def heartbeat(
        self,
        job_id: str,
        attempt: int,
        *,
        progress: Mapping[str, Any] | None = None,
        lease_seconds: float,
    ) -> HeartbeatResult:
        """Renews the lease of a running attempt and optionally records progress.

        A lease that already expired is still renewed as long as the reaper has not
        requeued the job: expiry only makes the job eligible for reaping.

        Args:
            job_id: The job id.
            attempt: The fencing token (``job.attempts`` from :meth:`claim`).
            progress: If given, replaces the stored progress (see
                :meth:`report_progress`).
            lease_seconds: New lease duration from now (> 0).

        Returns:
            Whether a cancel was requested, and the new lease expiry.

        Raises:
            StaleAttempt: If this attempt no longer owns the job; stop working on it.
        """
        now = self._now()
        expires = now + _lease_delta(lease_seconds)
        values: dict[str, Any] = {
            "lease_expires_at": expires,
            "heartbeat_at": now,
            "updated_at": now,
        }
        if progress is not None:
            values.update(self._progress_values(progress))
        with self._write() as conn:
            row = self._fenced_update(conn, job_id, attempt, values)
        cancel = bool(row._mapping["cancel_requested"])
        logger.debug(
            "heartbeat",
            extra={"action": "heartbeat", "job_id": job_id, "attempt": attempt, "cancel": cancel},
        )
        return HeartbeatResult(cancel_requested=cancel, lease_expires_at=expires)

    def report_progress(self, job_id: str, attempt: int, progress: Mapping[str, Any]) -> Job:
        """Records progress without renewing the lease.

        ``progress`` (a JSON object: ``evaluations``, ``budget``, ``coverage``, …)
        replaces the stored one; its ``evaluations`` entry, when present, also sets the
        ``evaluations`` column (it may go down when an attempt resumes from a checkpoint).

        Raises:
            StaleAttempt: If this attempt no longer owns the job.
        """
        values = self._progress_values(progress)
        values["updated_at"] = self._now()
        with self._write() as conn:
            row = self._fenced_update(conn, job_id, attempt, values)
        return row_to_job(row)

    def save_checkpoint(self, job_id: str, attempt: int, path: str) -> Job:
        """Records the attempt's latest checkpoint; a later attempt resumes from it.

        Write the checkpoint file completely (temp name, fsync, rename) before calling.

        Raises:
            StaleAttempt: If this attempt no longer owns the job.
        """
        if not path:
            raise ValueError("checkpoint path must not be empty")
        with self._write() as conn:
            row = self._fenced_update(
                conn, job_id, attempt, {"checkpoint_path": str(path), "updated_at": self._now()}
            )
        _log_attempt("checkpoint saved", "checkpoint", job_id, attempt, path=path)
        return row_to_job(row)

    def complete(
        self,
        job_id: str,
        attempt: int,
        *,
        dataset: DatasetRecord,
        progress: Mapping[str, Any] | None = None,
    ) -> Job:
        """Marks the attempt succeeded and records its dataset, in one transaction.

        The ``datasets`` and ``dataset_files`` rows and the job's ``succeeded`` status
        commit together or not at all: if the dataset cannot be recorded the job stays
        ``running`` with no dataset rows. Call it only after the files were renamed into
        place (docs/design.md §6). A cancel requested meanwhile does not stop a completion:
        the job's work is done and valid. ``last_error`` (an earlier attempt's) is
        cleared.

        Args:
            job_id: The job id.
            attempt: The fencing token.
            dataset: The dataset and its files.
            progress: Final progress, optional.

        Returns:
            The succeeded job, with ``dataset_id`` set.

        Raises:
            StaleAttempt: If this attempt no longer owns the job; nothing is written.
            DatasetConflict: If the dataset id or a file is already catalogued; nothing
                is written and the job stays running.
        """
        now = self._now()
        values: dict[str, Any] = {
            "status": JobStatus.SUCCEEDED,
            "dataset_id": dataset.id,
            "last_error": None,  # an earlier attempt's error is not this job's outcome
            "finished_at": now,
            "updated_at": now,
            **_released(),
        }
        if progress is not None:
            values.update(self._progress_values(progress))
        try:
            with self._write() as conn:
                row = self._fenced_update(conn, job_id, attempt, values)
                conn.execute(
                    _datasets.insert().values(
                        id=dataset.id,
                        job_id=job_id,
                        owner=row._mapping["owner"],
                        path=dataset.path,
                        meta=dataset.meta,
                        created_at=now,
                    )
                )
                conn.execute(
                    _dataset_files.insert(),
                    [
                        {
                            "dataset_id": dataset.id,
                            "name": f.name,
                            "path": f.path,
                            "rows": f.rows,
                            "bytes": f.bytes,
                            "sha256": f.sha256,
                            "fingerprint": f.fingerprint,
                        }
                        for f in dataset.files
                    ],
                )
        except IntegrityError as exc:
            raise DatasetConflict(
                f"job {job_id!r}: dataset {dataset.id!r} could not be recorded "
                f"({exc.orig}); nothing was written and the job is still running"
            ) from exc
        _log_attempt("job succeeded", "complete", job_id, attempt, dataset_id=dataset.id)
        return row_to_job(row)

    def fail(self, job_id: str, attempt: int, error: str, *, permanent: bool = False) -> Job:
        """Reports that the attempt failed.

        The job goes back to ``queued`` for another attempt while
        ``attempts - requeues < max_attempts``, unless ``permanent`` (retrying cannot help: bad
        spec, unreadable mesh, …) — then, or when attempts are exhausted, it becomes
        ``failed`` with ``last_error = error``. If a cancel was requested the job
        becomes ``cancelled`` instead of being retried.

        Args:
            job_id: The job id.
            attempt: The fencing token.
            error: What went wrong (shown to users).
            permanent: Do not retry.

        Returns:
            The job after the transition.

        Raises:
            StaleAttempt: If this attempt no longer owns the job.
        """
        now = self._now()
        message = _truncate_error(str(error))
        with self._write() as conn:
            current = self._lock_running(conn, job_id, attempt)._mapping
            if current["cancel_requested"]:
                status = JobStatus.CANCELLED
            elif permanent or _out_of_attempts(current):
                status = JobStatus.FAILED
            else:
                status = JobStatus.QUEUED
            values: dict[str, Any] = {
                "status": status,
                "last_error": message,
                "updated_at": now,
                **_released(),
            }
            if status.is_terminal:
                values["finished_at"] = now
            row = self._fenced_update(conn, job_id, attempt, values)
        _log_attempt(
            "attempt failed", "fail", job_id, attempt, status=str(status), permanent=permanent
        )
        return row_to_job(row)

    def requeue(self, job_id: str, attempt: int, *, reason: str | None = None) -> Job:
        """Hands a running attempt back to the queue without using up an attempt.

        For a worker that stops gracefully (SIGTERM, ``placeit serve`` shutting down)
        after saving its checkpoint: the job goes back to ``queued`` at its place in
        line (oldest first) and ``requeues`` grows by one, so this attempt does not
        count against ``max_attempts``. The fencing token ``attempts`` is unchanged
        (the next claim takes ``attempt + 1``), so this attempt's later writes are
        refused. ``last_error`` is left as it was (a requeue is not an error); a job
        whose cancel was requested is cancelled instead.

        Args:
            job_id: The job id.
            attempt: The fencing token.
            reason: Why (logged, e.g. ``"worker host:123 stopping"``).

        Returns:
            The job after the transition (``queued`` or ``cancelled``).

        Raises:
            StaleAttempt: If this attempt no longer owns the job; nothing changed.
        """
        now = self._now()
        with self._write() as conn:
            current = self._lock_running(conn, job_id, attempt)._mapping
            values: dict[str, Any] = {"updated_at": now, **_released()}
            if current["cancel_requested"]:
                values.update(status=JobStatus.CANCELLED, finished_at=now)
            else:
                values.update(status=JobStatus.QUEUED, requeues=_jobs.c.requeues + 1)
            row = self._fenced_update(conn, job_id, attempt, values)
        job = row_to_job(row)
        _log_attempt(
            "attempt requeued", "requeue", job_id, attempt, status=str(job.status), reason=reason
        )
        return job

    def mark_cancelled(self, job_id: str, attempt: int) -> Job:
        """Marks a running attempt cancelled (after it saw ``cancel_requested``).

        Raises:
            StaleAttempt: If this attempt no longer owns the job.
        """
        now = self._now()
        with self._write() as conn:
            row = self._fenced_update(
                conn,
                job_id,
                attempt,
                {
                    "status": JobStatus.CANCELLED,
                    "finished_at": now,
                    "updated_at": now,
                    **_released(),
                },
            )
        _log_attempt("job cancelled", "cancel", job_id, attempt)
        return row_to_job(row)

    # ----------------------------------------------------------------- reaper

    def reap(self, now: datetime | None = None) -> list[str]:
        """Handles running jobs whose lease expired before ``now``.

        Each is requeued while it has attempts left (``attempts - requeues <
        max_attempts``); otherwise it fails with
        ``last_error = "lease_expired: lease expired after N attempts (last error: …)"``. A job
        whose cancel was requested is cancelled instead. Safe to run from every worker
        at once (rows locked by another reaper or a heartbeat are skipped).

        Args:
            now: The time to compare leases against; the queue's clock by default.

        Returns:
            Ids of the jobs reaped.
        """
        now = self._now() if now is None else as_utc(now, what="now")
        expired = (
            select(_jobs)
            .where(_jobs.c.status == JobStatus.RUNNING, _jobs.c.lease_expires_at < now)
            .order_by(_jobs.c.lease_expires_at)
            .with_for_update(skip_locked=True)
        )
        reaped: list[str] = []
        with self._write() as conn:
            for row in conn.execute(expired).all():
                m = row._mapping
                values: dict[str, Any] = {"updated_at": now, **_released()}
                if m["cancel_requested"]:
                    values.update(status=JobStatus.CANCELLED, finished_at=now)
                elif not _out_of_attempts(m):
                    values.update(status=JobStatus.QUEUED)
                else:
                    used = m["attempts"] - m["requeues"]
                    reason = f"lease_expired: lease expired after {used} attempts"
                    if m["last_error"]:
                        reason = f"{reason} (last error: {m['last_error']})"
                    values.update(
                        status=JobStatus.FAILED,
                        finished_at=now,
                        last_error=_truncate_error(reason),
                    )
                result = conn.execute(
                    update(_jobs)
                    .where(*self._fence(m["id"], m["attempts"]), _jobs.c.lease_expires_at < now)
                    .values(values)
                )
                if result.rowcount == 1:
                    reaped.append(m["id"])
                    logger.warning(
                        "lease expired",
                        extra={
                            "action": "reap",
                            "job_id": m["id"],
                            "attempt": m["attempts"],
                            "worker_id": m["lease_owner"],
                            "status": str(values["status"]),
                        },
                    )
        return reaped
