"""The worker daemon: claim → run → publish, with a lease kept alive by heartbeats.

A :class:`Worker` is a thin loop around the catalogue's :class:`JobQueue` and an
:class:`~placeit.workers.executors.Executor`:

1. ``claim`` the oldest queued job (a lease of ``lease_seconds``); the returned attempt
   number fences every later write.
2. A background :class:`LeaseKeeper` thread heartbeats every ``lease / 3`` with the
   latest progress (``evaluations, budget, coverage, …``), records new checkpoints with
   ``save_checkpoint``, learns about cancel requests, and runs the reaper.
3. The executor runs the job into a hidden partial folder
   ``datasets/.partial-<job>-<attempt>-<dataset>/``, resuming from
   the stage checkpoints in ``jobs/<job>/`` when an earlier attempt left them
   (whichever executor wrote them: there is one checkpoint format).
4. The folder is renamed to ``datasets/<dataset_id>/`` and only then recorded with
   ``complete`` (files with rows, bytes, sha256). If ``complete`` is refused
   (:class:`StaleAttempt`: another worker owns the job now) the files are deleted.

Outcomes: an error that retrying cannot fix (:data:`PERMANENT_ERRORS`: a bad spec,
scenario or mesh, a file the job names that does not exist) fails the job for good
(``permanent``) at the first attempt; any other error fails the attempt (the queue
retries until ``max_attempts``). Either way the job's ``last_error`` is one line,
``"<code>: <reason>"`` (:func:`error_code`, :func:`failure_reason`: no traceback, no
server path, no Ray pid or actor id); the traceback goes to the worker's log. An outage
of the catalogue uses up no attempt: recording a finished dataset waits for it (up to
one lease), and an attempt that cannot be recorded is handed back. A cancel request
stops the executor at the next batch and marks the job ``cancelled``; nothing is
published and no partial file remains.

Shutdown (SIGTERM/SIGINT, :meth:`Worker.stop`): the executor is stopped at its next
batch (it writes a last checkpoint), the heartbeat thread is joined, and the attempt
is failed *retryably* with "worker … stopped" — the job goes straight back to the
queue (no waiting for the lease to expire) and the next attempt resumes from the
checkpoint. If that was the job's last allowed attempt it fails with that reason.
A worker killed outright (SIGKILL, power loss) leaves the lease to expire; any
worker's reaper then requeues the job.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import re
import socket
import threading
import time
from collections.abc import Callable, Collection
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from placeit.catalog import (
    CatalogUnavailable,
    DatasetConflict,
    Job,
    JobNotFound,
    JobQueue,
    JobStatus,
    Repository,
    StaleAttempt,
)
from placeit.catalog.records import DatasetRecord, new_id
from placeit.config import DataLayout
from placeit.datasets.catalogue import dataset_record, publish_folder, remove_tree
from placeit.datasets.files import read_metadata
from placeit.engine.meshes import MeshError
from placeit.workers.executors import Executor
from placeit.workers.jobs import InvalidJobSpec, stored_job_spec
from placeit.workers.pipeline import JobCancelled, JobContext, JobProgress, JobSummary

logger = logging.getLogger(__name__)

PERMANENT_ERRORS: tuple[type[BaseException], ...] = (
    InvalidJobSpec,
    MeshError,
    ValidationError,
    ValueError,
    TypeError,
    NotImplementedError,
    FileNotFoundError,
    IsADirectoryError,
    NotADirectoryError,
)
"""Errors that retrying cannot fix: the job fails at once, with a one-line reason.

A job is deterministic (its spec and seed fix every draw), so a ``ValueError`` or
``TypeError`` from its spec, scenario or meshes comes again at every attempt, and so
does a file it names that does not exist or is not a file, or a format the mesh loader
does not support (``NotImplementedError``). Other file-system errors (disk full, no
permission) may pass and are retried. A Ray task's error is an instance of its cause's
class, so it is classified the same.
"""

ATTEMPT_MARKER = ".placeit-attempt"
"""A published folder's record of the attempt that wrote it (``{"job_id", "attempt"}``),
so the reaper can tell an orphan (its attempt ended, no catalogue row owns the folder)
from a folder whose attempt is still committing. Removed once the catalogue records the
dataset."""

ORPHAN_GRACE_S = 24 * 3600.0
"""An unowned dataset folder without an attempt marker is removed once this old."""

MAX_REASON_CHARS = 300
"""The one-line reason a job's ``last_error`` carries is cut to this many characters."""

_ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")
_RAY_CONTEXT = re.compile(r"\((?:[^()]*\b(?:pid|ip|actor_id|repr|node_id|task_id)=[^()]*)\)")
_ABSOLUTE_PATH = re.compile(r"(?<![\w.~:/-])(?:~|\.{1,2})?/(?:[^\s'\"():,/]+/)*([^\s'\"():,/]+)")
_EXCEPTION_LINE = re.compile(r"^[A-Za-z_][\w.]*(?:\([\w.]+\))?: ")


def failure_reason(exc: BaseException) -> str:
    """One line saying what went wrong, with no server internals: a job's ``last_error``.

    The exception's type and message, where: of a message several lines long (a Ray
    task's error holds the remote traceback) the last ``SomeError: …`` line is kept;
    ANSI colour codes and Ray's ``(pid=…, ip=…, actor_id=…)`` are dropped; every
    absolute path is cut to its last part (``/srv/data/meshes/ab12.stl`` →
    ``ab12.stl``), so a response never names a server folder. The full traceback goes
    to the worker's log, not here.

    Args:
        exc: The error.

    Returns:
        At most :data:`MAX_REASON_CHARS` characters, one line.
    """
    text = _ANSI.sub("", str(exc))
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    raised = [line for line in lines if _EXCEPTION_LINE.match(line)]
    if len(lines) > 1 and raised:
        message = raised[-1]
    else:
        message = f"{type(exc).__name__}: {lines[0] if lines else ''}".rstrip(": ")
    message = _RAY_CONTEXT.sub("", message)
    message = _ABSOLUTE_PATH.sub(lambda m: m.group(1), message)
    message = " ".join(message.split())
    if len(message) > MAX_REASON_CHARS:
        message = message[: MAX_REASON_CHARS - 1] + "…"
    return message


def error_code(exc: BaseException) -> str:
    """The stable code of a job's failure (the first word of its ``last_error``).

    ``invalid_spec`` (the spec or scenario), ``mesh_error`` (a mesh cannot be used),
    ``storage_error`` (a file could not be read or written), ``catalogue_unavailable``
    and ``worker_error`` (anything else).
    """
    if isinstance(exc, MeshError):
        return "mesh_error"
    if isinstance(exc, PERMANENT_ERRORS):
        return "invalid_spec"
    if isinstance(exc, OSError) and not isinstance(exc, ConnectionError):
        return "storage_error"
    if isinstance(exc, CatalogUnavailable):
        return "catalogue_unavailable"
    return "worker_error"


def job_error(code: str, reason: str) -> str:
    """A job's ``last_error``: ``"<code>: <one-line reason>"``."""
    return f"{code}: {reason}"


def default_worker_id() -> str:
    """``host:pid:random``: unique per worker process."""
    return f"{socket.gethostname()}:{os.getpid()}:{new_id()[:6]}"


@dataclass(frozen=True)
class WorkerConfig:
    """How a worker talks to the queue.

    Attributes:
        worker_id: Written to ``lease_owner``.
        lease_seconds: Lease granted by a claim or heartbeat.
        heartbeat_interval: Seconds between heartbeats (default: a third of the lease).
        poll_interval: Seconds between claims while the queue is empty.
        reap_interval: Seconds between reaper runs (default: half the lease, ≤ 30 s).
        progress_interval: Seconds between progress reports between heartbeats (for
            ``placeit status --watch``); progress also rides on every heartbeat.
    """

    worker_id: str = field(default_factory=default_worker_id)
    lease_seconds: float = 60.0
    heartbeat_interval: float | None = None
    poll_interval: float = 2.0
    reap_interval: float | None = None
    progress_interval: float = 2.0

    def __post_init__(self) -> None:
        if not self.lease_seconds > 0:
            raise ValueError(f"lease_seconds must be > 0, got {self.lease_seconds}")
        if self.heartbeat_interval is not None and not (
            0 < self.heartbeat_interval < self.lease_seconds
        ):
            raise ValueError(
                f"heartbeat_interval must be in (0, lease_seconds={self.lease_seconds}), "
                f"got {self.heartbeat_interval}"
            )
        if not self.poll_interval > 0:
            raise ValueError(f"poll_interval must be > 0, got {self.poll_interval}")
        if self.reap_interval is not None and not self.reap_interval > 0:
            raise ValueError(f"reap_interval must be > 0, got {self.reap_interval}")
        if not self.progress_interval > 0:
            raise ValueError(f"progress_interval must be > 0, got {self.progress_interval}")

    @property
    def heartbeat_every(self) -> float:
        """Effective heartbeat interval (s)."""
        return self.heartbeat_interval or self.lease_seconds / 3.0

    @property
    def reap_every(self) -> float:
        """Effective reaper interval (s)."""
        return self.reap_interval or min(self.lease_seconds / 2.0, 30.0)


@dataclass(frozen=True)
class JobOutcome:
    """What happened to one claimed job.

    Attributes:
        job_id: The job.
        attempt: The attempt this worker ran.
        status: The job's status after this worker was done with it (``succeeded``,
            ``failed``, ``cancelled``, ``queued`` for a retry), or ``lost`` when another
            worker owns the job now (nothing was written).
        dataset_id: The dataset published, if succeeded.
        error: The error reported, if any.
    """

    job_id: str
    attempt: int
    status: str
    dataset_id: str | None = None
    error: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return dict(self.__dict__)


class LeaseKeeper:
    """Keeps one attempt's lease alive from a background thread.

    Every ``heartbeat_every`` seconds it heartbeats with the latest progress, records
    a new checkpoint (the working folder's modification time) with ``save_checkpoint``,
    and every
    ``reap_every`` seconds calls ``reap``. A transient database error is logged and
    retried at the next tick; a refused write (:class:`StaleAttempt`) means the lease
    is lost and the keeper stops.

    Args:
        queue: The queue.
        job: The claimed job.
        config: Intervals and lease.
        work_dir: The job's working folder (its stage checkpoints).
        reap: Called periodically (the worker's reaper).
        on_outage: Called when a heartbeat finds the catalogue unavailable.
    """

    def __init__(
        self,
        queue: JobQueue,
        job: Job,
        config: WorkerConfig,
        work_dir: Path,
        reap: Callable[[], object] | None = None,
        on_outage: Callable[[], object] | None = None,
    ) -> None:
        self._queue = queue
        self._job = job
        self._config = config
        self._checkpoint = Path(work_dir)
        self._reap = reap
        self._on_outage = on_outage
        self._lock = threading.Lock()
        self._progress: dict[str, Any] = {"evaluations": 0, "budget": job.budget}
        self._done = threading.Event()
        self.cancel_requested = threading.Event()
        self.lost = threading.Event()
        self._checkpoint_mtime = self._mtime()
        self._thread = threading.Thread(target=self._run, name=f"lease-{job.id[:8]}", daemon=True)

    def _mtime(self) -> int | None:
        try:
            return self._checkpoint.stat().st_mtime_ns
        except OSError:
            return None

    def update(self, **progress: Any) -> None:
        """Merges ``progress`` into what the next heartbeat reports."""
        with self._lock:
            self._progress.update(progress)

    def on_progress(self, progress: JobProgress) -> None:
        """The executor's ``on_progress``: records the job's progress."""
        self.update(**progress.to_dict())

    def snapshot(self) -> dict[str, Any]:
        """The progress the next heartbeat will send."""
        with self._lock:
            return dict(self._progress)

    def start(self) -> LeaseKeeper:
        """Starts the thread."""
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stops the thread and waits for it (at most one heartbeat round trip)."""
        self._done.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join()

    def _run(self) -> None:
        config = self._config
        tick = min(config.heartbeat_every, config.progress_interval)
        last_reap = last_beat = time.monotonic()
        reported = self.snapshot()
        while not self._done.wait(tick):
            now = time.monotonic()
            if now - last_beat >= config.heartbeat_every - 1e-3:
                last_beat = now
                self.beat()
                reported = self.snapshot()
            elif (latest := self.snapshot()) != reported:
                self.report(latest)
                reported = latest
            if self.lost.is_set():
                return
            if self._reap is not None and now - last_reap >= config.reap_every:
                last_reap = now
                self._reap()

    def report(self, progress: dict[str, Any]) -> None:
        """Records progress without renewing the lease; never raises."""
        job = self._job
        try:
            self._queue.report_progress(job.id, job.attempts, progress)
        except (StaleAttempt, JobNotFound) as exc:
            logger.warning(
                "lease lost",
                extra={"action": "lease_lost", "job_id": job.id, "reason": str(exc)},
            )
            self.lost.set()
        except Exception as exc:  # transient; the next heartbeat carries it anyway
            logger.debug(
                "progress report failed",
                extra={"action": "progress_error", "job_id": job.id, "error": str(exc)},
            )

    def beat(self) -> None:
        """One heartbeat (and checkpoint record); never raises."""
        job = self._job
        try:
            result = self._queue.heartbeat(
                job.id,
                job.attempts,
                progress=self.snapshot(),
                lease_seconds=self._config.lease_seconds,
            )
            if result.cancel_requested and not self.cancel_requested.is_set():
                _log_attempt(logging.INFO, "cancel seen", "cancel_seen", job.id, job.attempts)
                self.cancel_requested.set()
            mtime = self._mtime()
            if mtime is not None and mtime != self._checkpoint_mtime:
                self._queue.save_checkpoint(job.id, job.attempts, str(self._checkpoint))
                self._checkpoint_mtime = mtime
        except (StaleAttempt, JobNotFound) as exc:
            _log_attempt(
                logging.WARNING, "lease lost", "lease_lost", job.id, job.attempts, reason=str(exc)
            )
            self.lost.set()
        except Exception as exc:  # transient: the database may be back next tick
            if isinstance(exc, CatalogUnavailable) and self._on_outage is not None:
                self._on_outage()
            _log_attempt(
                logging.WARNING,
                "heartbeat failed",
                "heartbeat_error",
                job.id,
                job.attempts,
                error=f"{type(exc).__name__}: {exc}",
            )


class AttemptStop:
    """The ``should_cancel`` of one attempt: whether, and how, the attempt must stop.

    Calling it answers "stop now?" for any reason — a user's cancel, a lost lease, the
    worker shutting down — as every executor expects. :meth:`abandon_batch` tells the
    two kinds apart for a poll made in the middle of a batch: a cancel or a lost lease
    abandons the batch (its results are not wanted, or not ours to write), while a
    graceful shutdown should let the batch finish so that the search writes a final
    checkpoint at the batch's end and the next attempt resumes there (issue 32 §8: a
    SIGTERM that lands mid-batch made the search drop back to its last periodic
    checkpoint, and 1 080 evaluations were recomputed).

    Args:
        keeper: The attempt's lease keeper (cancel requested, lease lost).
        shutdown: Set when the worker stops gracefully.
    """

    def __init__(self, keeper: LeaseKeeper, shutdown: threading.Event) -> None:
        self._keeper = keeper
        self._shutdown = shutdown

    def __call__(self) -> bool:
        """Whether the attempt must stop (at the next point where it can)."""
        return self.abandon_batch() or self.shutting_down()

    def abandon_batch(self) -> bool:
        """Whether a batch under way must be abandoned: a cancel or a lost lease only.

        The job's ``should_cancel``.
        """
        return self._keeper.cancel_requested.is_set() or self._keeper.lost.is_set()

    def shutting_down(self) -> bool:
        """Whether the worker is stopping gracefully: the job's ``should_stop``."""
        return self._shutdown.is_set()


class Worker:
    """Claims jobs from the queue and runs them with an executor.

    Args:
        queue: The catalogue's job queue.
        executor: Runs a job (see :mod:`placeit.workers.executors`).
        layout: The data folder.
        config: Lease, heartbeat, polling and reaping intervals.
        stop_event: Set it (or call :meth:`stop`) to shut the worker down gracefully.
        only_jobs: Claim only these jobs (``placeit batch`` works its own grid, not
            jobs other users queued); None for any queued job.
    """

    def __init__(
        self,
        queue: JobQueue,
        executor: Executor,
        layout: DataLayout,
        config: WorkerConfig | None = None,
        *,
        stop_event: threading.Event | None = None,
        only_jobs: Collection[str] | None = None,
    ) -> None:
        self.queue = queue
        self.repository = Repository(queue.engine)
        self.executor = executor
        self.layout = layout
        self.config = config or WorkerConfig()
        self.only_jobs = None if only_jobs is None else frozenset(only_jobs)
        self._stop = stop_event or threading.Event()
        self._last_reap = float("-inf")
        self._reap_lock = threading.Lock()
        self._reap_not_before = float("-inf")

    @property
    def worker_id(self) -> str:
        """This worker's lease owner id."""
        return self.config.worker_id

    @property
    def stopping(self) -> bool:
        """Whether a shutdown was requested."""
        return self._stop.is_set()

    def stop(self) -> None:
        """Requests a graceful shutdown (see the module docstring); returns at once."""
        if not self._stop.is_set():
            logger.info("worker stopping", extra={"action": "stop", "worker_id": self.worker_id})
        self._stop.set()

    # ------------------------------------------------------------------ loop

    def saw_outage(self) -> None:
        """Notes that the catalogue was unavailable: no reaping for one lease from now.

        Leases expire during an outage through no fault of their workers, which could
        not heartbeat. Once the catalogue is back, every live worker renews its lease
        within a heartbeat interval (a third of the lease); a worker that saw the
        outage reaps only after a whole lease, so it requeues jobs whose worker is
        really gone, not the ones still running — the outage uses up no attempt.
        """
        with self._reap_lock:
            self._reap_not_before = time.monotonic() + self.config.lease_seconds

    def reap(self) -> list[str]:
        """Runs the queue's reaper and removes partial folders of dead attempts.

        Skipped for one lease after this worker saw the catalogue unavailable (see
        :meth:`saw_outage`). Never raises (a failing database is logged; the next
        round retries).
        """
        with self._reap_lock:
            self._last_reap = time.monotonic()
            if self._last_reap < self._reap_not_before:
                logger.info(
                    "reaping held back after a catalogue outage",
                    extra={"action": "reap_held", **self._log()},
                )
                return []
            try:
                reaped = self.queue.reap()
            except Exception as exc:
                if isinstance(exc, CatalogUnavailable):
                    self._reap_not_before = self._last_reap + self.config.lease_seconds
                logger.warning(
                    "reap failed",
                    extra={"action": "reap_error", "error": f"{type(exc).__name__}: {exc}"},
                )
                return []
            self._sweep_partials()
            return reaped

    def _sweep_partials(self) -> None:
        """Deletes partial dataset folders whose attempt no longer runs, and orphans.

        An orphan is a published-looking ``datasets/<id>/`` folder that no catalogue row
        owns: an attempt renamed it into place but could not tell whether its commit
        landed (the database went away), and a later attempt published the job under
        another id. It is removed once the attempt that wrote it (its
        :data:`ATTEMPT_MARKER`) no longer runs; a folder without a marker (written by
        an older version) once it is older than :data:`ORPHAN_GRACE_S`.
        """
        try:
            entries = list(self.layout.datasets.iterdir())
        except OSError:
            return
        owned: frozenset[str] | None = None
        for entry in entries:
            parsed = DataLayout.parse_partial(entry.name)
            if parsed is None:
                if entry.name.startswith(".") or not entry.is_dir():
                    continue
                if owned is None:
                    try:
                        owned = self.repository.dataset_folders()
                    except Exception:
                        return  # the database is away: nothing can be told apart
                if str(entry) not in owned and self._orphan_is_dead(entry):
                    remove_tree(entry)
                    logger.warning(
                        "orphaned dataset folder removed (no catalogue row owns it)",
                        extra={"action": "sweep_orphan", "path": str(entry)},
                    )
                continue
            job_id, attempt, _ = parsed
            try:
                job = self.queue.get(job_id)
            except JobNotFound:
                job = None
            except Exception:
                continue
            if job is None or job.status != JobStatus.RUNNING or job.attempts != attempt:
                remove_tree(entry)
                logger.info(
                    "partial folder removed",
                    extra={"action": "sweep", "path": str(entry), "job_id": job_id},
                )

    def _orphan_is_dead(self, folder: Path) -> bool:
        """Whether no attempt can still be publishing ``folder`` (see :meth:`_sweep_partials`)."""
        try:
            marker = json.loads((folder / ATTEMPT_MARKER).read_text(encoding="utf-8"))
            job = self.queue.get(str(marker["job_id"]))
        except FileNotFoundError:
            try:
                return time.time() - folder.stat().st_mtime > ORPHAN_GRACE_S
            except OSError:
                return False
        except JobNotFound:
            return True
        except Exception:
            return False  # unreadable marker or database away: leave it for now
        return not (job.status == JobStatus.RUNNING and job.attempts == int(marker["attempt"]))

    def _maybe_reap(self) -> None:
        if time.monotonic() - self._last_reap >= self.config.reap_every:
            self.reap()

    def claim(self) -> Job | None:
        """Reaps if due, then claims one job (``None`` when none is queued)."""
        self._maybe_reap()
        return self.queue.claim(self.worker_id, self.config.lease_seconds, job_ids=self.only_jobs)

    def run_once(self, wait: float = 0.0) -> JobOutcome | None:
        """Processes at most one job.

        Args:
            wait: Keep polling (and reaping) up to this many seconds for a job.

        Returns:
            The outcome, or ``None`` when no job was claimed.
        """
        deadline = time.monotonic() + wait
        while not self.stopping:
            job = self.claim()
            if job is not None:
                return self._process_safely(job)
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            self._stop.wait(min(self.config.poll_interval, remaining))
        return None

    def run(
        self, *, max_jobs: int | None = None, idle_exit: Callable[[], bool] | None = None
    ) -> int:
        """Processes jobs until stopped.

        Args:
            max_jobs: Stop after this many jobs.
            idle_exit: Called when the queue is empty; returning True ends the loop.

        Returns:
            How many jobs were processed.
        """
        logger.info(
            "worker started",
            extra={
                "action": "start",
                "worker_id": self.worker_id,
                "executor": getattr(self.executor, "name", type(self.executor).__name__),
                "lease_seconds": self.config.lease_seconds,
                "data_dir": str(self.layout.root),
            },
        )
        self._prepare_executor()
        processed = 0
        while not self.stopping and (max_jobs is None or processed < max_jobs):
            try:
                job = self.claim()
            except Exception as exc:  # database down: keep the daemon alive
                if isinstance(exc, CatalogUnavailable):
                    self.saw_outage()
                logger.warning(
                    "claim failed",
                    extra={"action": "claim_error", "error": f"{type(exc).__name__}: {exc}"},
                )
                self._stop.wait(self.config.poll_interval)
                continue
            if job is None:
                if idle_exit is not None and idle_exit():
                    break
                self._stop.wait(self.config.poll_interval)
                continue
            self._process_safely(job)
            processed += 1
        logger.info(
            "worker stopped",
            extra={"action": "exit", "worker_id": self.worker_id, "processed": processed},
        )
        return processed

    def _prepare_executor(self) -> None:
        """Start the executor's runtime now (Ray, warm evaluators), not at the first claim.

        Never raises: an executor that cannot prepare starts when its first job runs.
        """
        prepare = getattr(self.executor, "prepare", None)
        if prepare is None or self.stopping:
            return
        try:
            seconds = prepare()
        except Exception as exc:
            logger.warning(
                "executor not prepared; it starts with the first job",
                extra={"action": "prepare_failed", "error": f"{type(exc).__name__}: {exc}"},
            )
            return
        logger.info(
            "executor ready", extra={"action": "prepared", "seconds": seconds, **self._log()}
        )

    def _log(self) -> dict[str, Any]:
        return {"worker_id": self.worker_id}

    # ------------------------------------------------------------------ one job

    def _process_safely(self, job: Job) -> JobOutcome:
        """:meth:`process`, turning a catalogue failure into an ``unknown`` outcome.

        If the database is unreachable while the outcome is written, the job keeps its
        lease until it expires; the reaper then requeues (or fails) it.
        """
        try:
            return self.process(job)
        except Exception as exc:
            error = f"{type(exc).__name__}: {exc}"
            logger.error(
                "job outcome not recorded",
                extra={"action": "outcome_error", "job_id": job.id, "error": error},
            )
            return JobOutcome(job.id, job.attempts, "unknown", error=error)

    def process(self, job: Job) -> JobOutcome:
        """Runs a claimed job to an outcome; never raises for a job's own errors."""
        attempt = job.attempts
        log = {"job_id": job.id, "attempt": attempt, "worker_id": self.worker_id}
        logger.info("job started", extra={"action": "run", **log})
        try:
            spec = stored_job_spec(job)
        except InvalidJobSpec as exc:
            return self._fail_with(job, exc, permanent=True)
        work_dir = self.layout.job_dir(job.id)
        dataset_id = new_id()
        partial = self.layout.partial_dir(job.id, attempt, dataset_id)
        keeper = LeaseKeeper(
            self.queue, job, self.config, work_dir, reap=self.reap, on_outage=self.saw_outage
        )
        keeper.update(
            stage="starting", worker_id=self.worker_id, attempt=attempt, budget=spec.budget
        )
        keeper.start()

        stop = AttemptStop(keeper, self._stop)
        try:
            summary = self.executor.run(
                JobContext(
                    spec,
                    partial,
                    work_dir=work_dir,
                    mesh_dir=self.layout.meshes,
                    on_progress=keeper.on_progress,
                    should_cancel=stop.abandon_batch,
                    should_stop=stop.shutting_down,
                    grasp_dir=self.layout.grasps,
                    dataset_id=dataset_id,
                ),
            )
        except JobCancelled:
            keeper.stop()
            remove_tree(partial)
            return self._stopped(job, keeper)
        except Exception as exc:
            keeper.stop()
            remove_tree(partial)
            if keeper.lost.is_set():
                return self._lost(job)
            permanent = isinstance(exc, PERMANENT_ERRORS)
            prefix = f"scenario {spec.scenario_name!r}: " if permanent else ""
            return self._fail_with(job, exc, permanent=permanent, prefix=prefix)
        except BaseException:
            keeper.stop()
            remove_tree(partial)
            raise
        keeper.stop()
        if keeper.lost.is_set():
            remove_tree(partial)
            return self._lost(job)
        return self._publish(job, summary, partial, dataset_id, keeper.snapshot())

    def _publish(
        self,
        job: Job,
        summary: JobSummary,
        partial: Path,
        dataset_id: str,
        progress: dict[str, Any],
    ) -> JobOutcome:
        attempt = job.attempts
        final = self.layout.dataset_dir(dataset_id)
        try:
            (partial / ATTEMPT_MARKER).write_text(
                json.dumps({"job_id": job.id, "attempt": attempt}), encoding="utf-8"
            )
            publish_folder(partial, final)
            record = dataset_record(
                dataset_id, final, summary.files, self._meta(job, summary, final)
            )
        except Exception as exc:
            remove_tree(partial)
            remove_tree(final)
            return self._fail_with(job, exc, prefix="could not publish the dataset: ")
        final_progress = {
            **progress,
            "stage": "done",
            "evaluations": summary.evaluations,
            "budget": summary.budget,
            "coverage": summary.coverage,
            "placements": summary.placements,
        }
        try:
            self._complete_when_reachable(job, record, final_progress)
        except (StaleAttempt, JobNotFound) as exc:
            remove_tree(final)
            _log_attempt(
                logging.WARNING,
                "completion refused; files removed",
                "complete_refused",
                job.id,
                attempt,
                dataset_id=dataset_id,
                reason=str(exc),
            )
            return JobOutcome(job.id, attempt, "lost", error=str(exc))
        except DatasetConflict as exc:
            remove_tree(final)
            return self._fail_with(job, exc)
        except Exception as exc:
            # The commit may or may not have happened (connection lost mid-commit).
            return self._resolve_uncertain_complete(job, dataset_id, final, exc)
        _drop_marker(final)  # a catalogue row owns the folder now
        remove_tree(self.layout.job_dir(job.id))
        _log_attempt(
            logging.INFO,
            "dataset published",
            "publish",
            job.id,
            attempt,
            dataset_id=dataset_id,
            path=str(final),
        )
        return JobOutcome(job.id, attempt, str(JobStatus.SUCCEEDED), dataset_id=dataset_id)

    def _resolve_uncertain_complete(
        self, job: Job, dataset_id: str, final: Path, exc: Exception
    ) -> JobOutcome:
        error = f"{type(exc).__name__}: {exc}"
        try:
            current = self.queue.get(job.id)
        except Exception:
            current = None
        if current is not None and current.dataset_id == dataset_id:
            _drop_marker(final)  # the commit landed: the row owns the folder
            return JobOutcome(job.id, job.attempts, str(current.status), dataset_id=dataset_id)
        if current is not None:
            remove_tree(final)
        logger.error(
            "complete failed",
            extra={"action": "complete_error", "job_id": job.id, "error": error},
        )
        # Leave the job to its lease: the reaper requeues it if we cannot fail it.
        try:
            return self._fail_with(job, exc, prefix="could not record the dataset: ")
        except Exception:
            return JobOutcome(job.id, job.attempts, "unknown", error=error)

    def _complete_when_reachable(
        self, job: Job, record: DatasetRecord, progress: dict[str, Any]
    ) -> Job:
        """``complete``, waiting out an outage of the catalogue (up to one lease).

        While the catalogue is unavailable the published folder stays in place and the
        worker tries again every ``poll_interval``; before each new try it looks whether
        the previous one did commit (the connection may have dropped after the commit).

        Raises:
            CatalogUnavailable: Still unavailable after ``lease_seconds`` or at a stop.
            StaleAttempt, JobNotFound, DatasetConflict: As ``complete``.
        """
        try:
            return self.queue.complete(job.id, job.attempts, dataset=record, progress=progress)
        except CatalogUnavailable as exc:
            first = exc
        logger.warning(
            "catalogue unavailable; waiting to record the dataset",
            extra={"action": "complete_wait", "job_id": job.id, "reason": first.reason},
        )
        deadline = time.monotonic() + self.config.lease_seconds
        while time.monotonic() < deadline and not self._stop.wait(self.config.poll_interval):
            try:
                current = self.queue.get(job.id)
                if current.dataset_id == record.id:
                    return current
                return self.queue.complete(job.id, job.attempts, dataset=record, progress=progress)
            except CatalogUnavailable:
                continue
        raise first

    def _meta(self, job: Job, summary: JobSummary, folder: Path) -> dict[str, Any]:
        summary_dict = summary.to_dict()
        summary_dict.pop("files", None)
        meta: dict[str, Any] = {
            "summary": summary_dict,
            "job_spec": job.spec,
            "worker_id": self.worker_id,
            "executor": getattr(self.executor, "name", type(self.executor).__name__),
        }
        for f in summary.files:
            if f.name.endswith(".parquet"):
                try:
                    meta["placeit"] = read_metadata(folder / f.name)
                except (OSError, ValueError):
                    continue
                break
        return meta

    def _stopped(self, job: Job, keeper: LeaseKeeper) -> JobOutcome:
        """The executor stopped: cancel, lost lease or shutdown."""
        attempt = job.attempts
        if keeper.lost.is_set():
            return self._lost(job)
        cancel = keeper.cancel_requested.is_set()
        if not cancel:
            try:
                cancel = self.queue.get(job.id).cancel_requested
            except Exception:
                cancel = False
        if cancel:
            try:
                self.queue.mark_cancelled(job.id, attempt)
            except (StaleAttempt, JobNotFound):
                return self._lost(job)
            remove_tree(self.layout.job_dir(job.id))
            return JobOutcome(job.id, attempt, str(JobStatus.CANCELLED))
        return self._hand_back(job, f"worker {self.worker_id} stopping (shutdown requested)")

    def _hand_back(self, job: Job, reason: str) -> JobOutcome:
        """Requeues the job without using up an attempt (shutdown, catalogue outage)."""
        try:
            after = self.queue.requeue(job.id, job.attempts, reason=reason)
        except (StaleAttempt, JobNotFound):
            return self._lost(job)
        _log_attempt(
            logging.INFO,
            "job handed back to the queue; it resumes from its last checkpoint",
            "requeued",
            job.id,
            job.attempts,
        )
        return JobOutcome(job.id, job.attempts, str(after.status))

    def _lost(self, job: Job) -> JobOutcome:
        _log_attempt(
            logging.WARNING,
            "attempt abandoned: another worker owns the job",
            "lost",
            job.id,
            job.attempts,
        )
        return JobOutcome(job.id, job.attempts, "lost")

    def _fail_with(
        self, job: Job, exc: BaseException, *, permanent: bool = False, prefix: str = ""
    ) -> JobOutcome:
        """Reports ``exc`` as the attempt's failure: a code and a one-line reason.

        The traceback goes to the worker's log; the catalogue (and the API) get
        ``"<code>: <reason>"`` (:func:`error_code`, :func:`failure_reason`). A catalogue
        outage is no fault of the job: it is handed back without using up an attempt.
        """
        code = error_code(exc)
        reason = prefix + failure_reason(exc)
        logger.warning(
            "job attempt error",
            exc_info=exc,
            extra={"action": "job_error", "job_id": job.id, "attempt": job.attempts, "code": code},
        )
        if isinstance(exc, CatalogUnavailable):
            return self._hand_back(job, reason)
        return self._fail(job, job_error(code, reason), permanent=permanent)

    def _fail(self, job: Job, error: str, *, permanent: bool = False) -> JobOutcome:
        try:
            after = self.queue.fail(job.id, job.attempts, error, permanent=permanent)
        except (StaleAttempt, JobNotFound):
            return self._lost(job)
        if after.status.is_terminal:
            remove_tree(self.layout.job_dir(job.id))
        _log_attempt(
            logging.WARNING,
            "job attempt failed",
            "job_failed",
            job.id,
            job.attempts,
            status=str(after.status),
            permanent=permanent,
            error=error.splitlines()[0] if error else "",
        )
        return JobOutcome(job.id, job.attempts, str(after.status), error=error)


def _log_attempt(
    level: int, message: str, action: str, job_id: str, attempt: int, **fields: Any
) -> None:
    """Logs an event of one attempt: ``action``, ``job_id``, ``attempt``, then ``fields``.

    The record names the caller's line (``stacklevel=2``), as a direct call would.
    """
    logger.log(
        level,
        message,
        extra={"action": action, "job_id": job_id, "attempt": attempt, **fields},
        stacklevel=2,
    )


def _drop_marker(folder: Path) -> None:
    """Removes a published folder's :data:`ATTEMPT_MARKER` once a catalogue row owns it.

    The marker only tells the sweeper whose attempt an unowned folder is; a dataset
    the catalogue records must not carry it (users and bundles see the folder).
    """
    with contextlib.suppress(OSError):
        (folder / ATTEMPT_MARKER).unlink(missing_ok=True)
