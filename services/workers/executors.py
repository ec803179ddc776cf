"""Executors: where a job's pipeline evaluates and keeps its search.

Every executor runs the one job pipeline (:func:`placeit.workers.pipeline.run_job`);
they differ only in the two seams they give it:

* :class:`LocalExecutor` (``local``) — the engine in this process, or in a pool of
  ``processes`` worker processes; the search in this process.
* :class:`RayExecutor` (``ray``) — evaluator actors and an archive actor on the
  connected Ray cluster (``placeit.workers.ray_driver``).
* :class:`RayTaskExecutor` (``ray-task``) — the local executor inside one Ray task
  (1 CPU) on the cluster: many small jobs share a cluster one CPU each. The data folder
  must be shared by the cluster's nodes (the task writes the files).

:func:`make_executor` picks one by name; ``auto`` is ``ray`` when Ray is installed,
else ``local``. Checkpoints are in one format (:mod:`placeit.workers.checkpoints`), so
a job interrupted on one executor resumes on another.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib.util
import logging
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from placeit.engine.library import MeshEvent
from placeit.engine.scene import ResolvedScenario
from placeit.schemas.search import SearchParams, SearchSpaceName
from placeit.workers.checkpoints import (
    DEFAULT_CHECKPOINT_EVERY,
    DEFAULT_CHECKPOINT_MIN_INTERVAL_S,
    CheckpointedSearch,
    SearchSetup,
)
from placeit.workers.local import InProcessBackend, PoolBackend, default_processes
from placeit.workers.pipeline import (
    DR_CHUNK,
    Executor,
    JobCancelled,
    JobContext,
    JobProgress,
    JobSummary,
    run_job,
)

if TYPE_CHECKING:
    from placeit.workers.pipeline import EvaluationBackend, SearchHandle

__all__ = [
    "EXECUTOR_NAMES",
    "Executor",
    "LocalExecutor",
    "RayExecutor",
    "RayTaskExecutor",
    "make_executor",
    "ray_installed",
]

logger = logging.getLogger(__name__)

EXECUTOR_NAMES = ("auto", "local", "ray", "ray-task")


class _PipelineRunner:
    """``run`` for an executor that gives the pipeline its seams itself.

    Subclasses provide ``open_backend``, ``open_search``, ``checkpoint_every`` and
    ``dr_chunk``.
    """

    checkpoint_every: int
    dr_chunk: int

    def run(self, job: JobContext) -> JobSummary:
        """Runs the job; see :class:`~placeit.workers.pipeline.contracts.Executor`."""
        return run_job(self, job)  # type: ignore[arg-type]


@dataclass(frozen=True)
class LocalExecutor(_PipelineRunner):
    """The engine on this machine, checkpointed and cancellable.

    Attributes:
        processes: Evaluation processes (1: in this process; 0: one per core).
        checkpoint_every: Evaluations between search checkpoints.
        dr_chunk: Placements per DR chunk (progress and cancel granularity).
    """

    processes: int = 1
    checkpoint_every: int = DEFAULT_CHECKPOINT_EVERY
    dr_chunk: int = DR_CHUNK
    name: str = field(default="local", init=False)

    @contextlib.contextmanager
    def open_backend(
        self, resolved: ResolvedScenario, space: SearchSpaceName, params: SearchParams
    ) -> Iterator[EvaluationBackend]:
        """In this process (1 process) or a spawned process pool."""
        processes = self.processes or default_processes()
        backend: InProcessBackend | PoolBackend
        if processes > 1:
            backend = PoolBackend(resolved, space, params, processes=processes)
        else:
            backend = InProcessBackend(resolved, space, params)
        try:
            yield backend
        finally:
            backend.close()

    @contextlib.contextmanager
    def open_search(self, setup: SearchSetup) -> Iterator[SearchHandle]:
        """The search in this process."""
        yield CheckpointedSearch(setup)


# ----------------------------------------------------------------------------- Ray


def ray_installed() -> bool:
    """Whether the ``ray`` package is importable."""
    return importlib.util.find_spec("ray") is not None


def _require_ray(what: str) -> None:
    if not ray_installed():
        raise ValueError(
            f"{what} needs Ray: pip install 'placeit[cluster]', or use --executor local"
        )


@dataclass
class RayExecutor(_PipelineRunner):
    """Evaluator actors and an archive actor on the connected Ray cluster.

    Once :meth:`prepare` has run (a worker daemon calls it when it starts), the actors
    outlive their jobs: a finished job's evaluators and archive actor wait, started, for
    the next one (a job loads its scene into them), and the first job finds them ready
    — so a job's first batch comes within seconds of its claim instead of after Ray's
    and the actors' start-up. Concurrent jobs (a batch's threads) each take their own.
    Without :meth:`prepare` every job starts and ends its own actors (their CPUs are
    free again when it ends).

    Attributes:
        address: Ray address (``None``: ``RAY_ADDRESS`` or an embedded local Ray).
        num_evaluators: Evaluator actors per job (``None``: the cluster's CPUs).
        checkpoint_every: Evaluations between search checkpoints.
        checkpoint_min_interval_s: Seconds between two checkpoint starts, at least.
        dr_chunk: Placements per DR chunk, at least.
        max_in_flight: Chunks queued on each evaluator.
        max_failures: Actor deaths tolerated per kind before the job fails.
        chunk_size: Rows per chunk sent to an evaluator (None: guided).
        on_chunk: Called after every chunk that came back (monitoring, fault tests).
        on_tell: Called after every batch told to the archive (monitoring, fault tests).
    """

    address: str | None = None
    num_evaluators: int | None = None
    checkpoint_every: int = DEFAULT_CHECKPOINT_EVERY
    checkpoint_min_interval_s: float = DEFAULT_CHECKPOINT_MIN_INTERVAL_S
    dr_chunk: int = DR_CHUNK
    max_in_flight: int = 2
    max_failures: int = 8
    chunk_size: int | None = None
    on_chunk: Callable[[Any], None] | None = None
    on_tell: Callable[[Any], None] | None = None
    name: str = field(default="ray", init=False)
    keep_warm: bool = field(default=False, init=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, init=False, repr=False)
    _pools: list[Any] = field(default_factory=list, init=False, repr=False)
    _hosts: list[Any] = field(default_factory=list, init=False, repr=False)

    def connect(self) -> None:
        """Attach this process to Ray (once)."""
        from placeit.workers.ray_driver import connect

        with self._lock:
            connect(self.address)

    def _size(self) -> int:
        from placeit.workers.ray_driver import cluster_cpus

        return self.num_evaluators or cluster_cpus()

    def prepare(self) -> float:
        """Start Ray, one job's evaluators and an archive actor (JIT compiled); seconds.

        A worker daemon calls this when it starts, so its first job does not wait for
        them.
        """
        from placeit.workers.ray_driver import new_archive_actor

        t0 = time.perf_counter()
        self.connect()
        pool = self._new_pool(self._size())
        host = new_archive_actor()
        pool.wait_ready()
        import ray

        ray.get(host.warm_up.remote())
        with self._lock:
            self.keep_warm = True
            self._pools.append(pool)
            self._hosts.append(host)
        seconds = time.perf_counter() - t0
        logger.info(
            "ray evaluators ready",
            extra={"action": "ray_prepared", "evaluators": pool.size, "seconds": seconds},
        )
        return seconds

    def _new_pool(self, size: int) -> Any:
        from placeit.workers.ray_driver import EvaluatorPool

        return EvaluatorPool(size, max_in_flight=self.max_in_flight, max_failures=self.max_failures)

    def _take(self, kind: list[Any]) -> Any:
        with self._lock:
            return kind.pop() if kind else None

    @contextlib.contextmanager
    def open_backend(
        self, resolved: ResolvedScenario, space: SearchSpaceName, params: SearchParams
    ) -> Iterator[EvaluationBackend]:
        """The job's evaluator actors (an idle started pool, else a new one)."""
        from placeit.workers.ray_driver import ActorStartError, TooManyFailuresError, loaded

        self.connect()
        size = self._size()
        pool = self._take(self._pools)
        if pool is not None and pool.size != size:
            pool.close()
            pool = None
        if pool is None:
            pool = self._new_pool(size)
        reusable = True
        try:
            with loaded(
                pool, resolved, space, params, chunk_size=self.chunk_size, on_chunk=self.on_chunk
            ) as backend:
                yield backend
        except (ActorStartError, TooManyFailuresError):
            reusable = False
            raise
        finally:
            if reusable and self.keep_warm:
                with self._lock:
                    self._pools.append(pool)
            else:
                pool.close()

    @contextlib.contextmanager
    def open_search(self, setup: SearchSetup) -> Iterator[SearchHandle]:
        """The job's search in an idle archive actor (else a new one)."""
        import dataclasses

        from placeit.workers.ray_driver import RaySearch

        self.connect()
        setup = dataclasses.replace(setup, checkpoint_min_interval_s=self.checkpoint_min_interval_s)
        search = RaySearch(
            setup,
            host=self._take(self._hosts),
            max_failures=self.max_failures,
            on_tell=self.on_tell,
        )
        try:
            yield search
        finally:
            host = search.release()
            if host is not None and self.keep_warm:
                with self._lock:
                    self._hosts.append(host)
            elif host is not None:
                import ray

                ray.kill(host, no_restart=True)

    def close(self) -> None:
        """Kill the idle actors (running jobs keep theirs); jobs start their own again."""
        import ray

        with self._lock:
            self.keep_warm = False
            pools, hosts = list(self._pools), list(self._hosts)
            self._pools.clear()
            self._hosts.clear()
        for pool in pools:
            pool.close()
        for host in hosts:
            ray.kill(host, no_restart=True)


def _run_in_task(job: JobContext, checkpoint_every: int, control: Any) -> JobSummary | None:
    """Body of a ``ray-task`` job (runs in a Ray worker process); ``None``: cancelled.

    ``job`` comes without its hooks; progress, mesh events, cancel and stop go through
    ``control``.
    """
    import ray

    def on_progress(progress: JobProgress) -> None:
        control.report.remote(progress)

    def on_mesh_event(event: MeshEvent) -> None:
        control.mesh_event.remote(event)

    def should_cancel() -> bool:
        return bool(ray.get(control.cancelled.remote()))

    def should_stop() -> bool:
        return bool(ray.get(control.stopping.remote()))

    hooked = dataclasses.replace(
        job,
        on_progress=on_progress,
        should_cancel=should_cancel,
        should_stop=should_stop,
        on_mesh_event=on_mesh_event,
    )
    try:
        return LocalExecutor(checkpoint_every=checkpoint_every).run(hooked)
    except JobCancelled:
        return None  # the driver raises JobCancelled


class _JobControl:
    """A tiny actor between a ``ray-task`` job and its driver: progress and cancel."""

    def __init__(self) -> None:
        self._progress: JobProgress | None = None
        self._events: list[MeshEvent] = []
        self._cancel = False
        self._stop = False

    def report(self, progress: JobProgress) -> None:
        self._progress = progress

    def mesh_event(self, event: MeshEvent) -> None:
        self._events.append(event)

    def latest(self) -> tuple[JobProgress | None, list[MeshEvent]]:
        """The last progress, and the mesh events since the last call."""
        events, self._events = self._events, []
        return self._progress, events

    def request_cancel(self) -> None:
        self._cancel = True

    def request_stop(self) -> None:
        self._stop = True

    def cancelled(self) -> bool:
        return self._cancel

    def stopping(self) -> bool:
        return self._stop


@dataclass
class RayTaskExecutor:
    """The local executor in one Ray task (1 CPU) on the connected cluster.

    Attributes:
        address: Ray address (``None``: ``RAY_ADDRESS`` or a local instance).
        checkpoint_every: Evaluations between search checkpoints.
        poll_interval: Seconds between progress/cancel polls by the driver.
        cancel_grace: Seconds a cancelled task gets to stop before it is killed.
    """

    address: str | None = None
    checkpoint_every: int = DEFAULT_CHECKPOINT_EVERY
    poll_interval: float = 0.5
    cancel_grace: float = 30.0
    name: str = field(default="ray-task", init=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, init=False, repr=False)
    _remote: dict[str, Any] = field(default_factory=dict, init=False, repr=False)

    def _remotes(self) -> tuple[Any, Any]:
        import ray

        from placeit.workers.ray_driver import connect

        with self._lock:
            connect(self.address)
            if not self._remote:
                self._remote["task"] = ray.remote(num_cpus=1, max_retries=0)(_run_in_task)
                self._remote["control"] = ray.remote(num_cpus=0)(_JobControl)
            return self._remote["task"], self._remote["control"]

    def run(self, job: JobContext) -> JobSummary:
        """Runs the job as a Ray task and relays progress, mesh events, cancel and stop."""
        import ray

        task, control_cls = self._remotes()
        control = control_cls.remote()
        ref = task.remote(job.without_hooks(), self.checkpoint_every, control)
        should_cancel, should_stop = job.should_cancel, job.should_stop
        stop_sent = False
        cancel_sent: float | None = None
        try:
            while True:
                ready, _ = ray.wait([ref], timeout=self.poll_interval)
                latest, events = ray.get(control.latest.remote())
                if job.on_progress is not None and latest is not None:
                    job.on_progress(latest)
                if job.on_mesh_event is not None:
                    for event in events:
                        job.on_mesh_event(event)
                if ready:
                    summary = ray.get(ref)
                    if summary is None:
                        raise JobCancelled("cancelled (ray task)")
                    return summary
                if not stop_sent and should_stop is not None and should_stop():
                    control.request_stop.remote()  # the task checkpoints and returns
                    stop_sent = True
                if cancel_sent is None and should_cancel is not None and should_cancel():
                    control.request_cancel.remote()
                    cancel_sent = time.monotonic()
                elif cancel_sent is not None and time.monotonic() - cancel_sent > self.cancel_grace:
                    ray.cancel(ref, force=True)
                    raise JobCancelled("cancelled (ray task killed after the grace period)")
        except ray.exceptions.RayTaskError as exc:
            cause = exc.cause if isinstance(exc.cause, BaseException) else None
            if cause is not None:
                raise cause from exc
            raise
        finally:
            with contextlib.suppress(Exception):
                ray.kill(control)


def make_executor(
    name: str = "auto",
    *,
    ray_address: str | None = None,
    processes: int = 1,
    checkpoint_every: int | None = None,
    num_evaluators: int | None = None,
) -> Executor:
    """Builds an executor by name (see the module docstring).

    Args:
        name: ``auto``, ``local``, ``ray`` or ``ray-task``.
        ray_address: Ray address for the Ray executors.
        processes: Local executor: evaluation processes (0: one per core).
        checkpoint_every: Evaluations between checkpoints (default: 2000).
        num_evaluators: Ray executor: evaluator actors per job.

    Raises:
        ValueError: An unknown name, or a Ray executor without Ray.
    """
    every = checkpoint_every or DEFAULT_CHECKPOINT_EVERY
    if name == "auto":
        name = "ray" if ray_installed() else "local"
    if name == "local":
        return LocalExecutor(processes=processes, checkpoint_every=every)
    if name == "ray":
        _require_ray("--executor ray")
        return RayExecutor(
            address=ray_address, num_evaluators=num_evaluators, checkpoint_every=every
        )
    if name == "ray-task":
        _require_ray("--executor ray-task")
        return RayTaskExecutor(address=ray_address, checkpoint_every=every)
    raise ValueError(f"unknown executor {name!r}; use one of {', '.join(EXECUTOR_NAMES)}")
