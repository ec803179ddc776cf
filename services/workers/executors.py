"""Executors: what runs one job's search → DR → dataset for the worker daemon.

The daemon (:mod:`placeit.workers.daemon`) is thin: it owns the queue, the lease and
publishing; an :class:`Executor` owns the computation. Every executor has the call
signature of the Ray driver ``placeit.workers.ray_runtime.run_job_on_ray``::

    summary = executor(request, out_dir, checkpoint_path=..., on_progress=...,
                       should_cancel=...)

and the same contract:

* it writes the dataset files into ``out_dir`` (each file atomically) and returns a
  :class:`~placeit.workers.local.JobSummary` listing them;
* it resumes from ``checkpoint_path`` when that file holds a checkpoint of the same
  request, and rewrites it (atomically) every few thousand evaluations;
* it polls ``should_cancel()`` between batches and raises :class:`JobCancelled` when it
  returns ``True`` (after writing a last checkpoint), leaving no result behind.

Three executors:

* :class:`LocalExecutor` (``local``) — :func:`placeit.workers.local.run_job_locally`
  (the engine in this process or a process pool) with its checkpoints and cancel.
* :class:`RayExecutor` (``ray``) — the distributed driver of
  ``placeit.workers.ray_runtime`` (evaluator actors + archive actor).
* :class:`RayTaskExecutor` (``ray-task``) — the local executor inside one Ray task
  (1 CPU) on the cluster: many small jobs share a cluster one CPU each. The data folder
  must be shared by the cluster's nodes (the task writes the files).

:func:`make_executor` picks one by name; ``auto`` is ``ray`` when the Ray runtime is
installed, else ``local``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
import importlib.util
import logging
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any, Protocol

from placeit.workers.checkpoints import CHECKPOINT_FORMAT, DEFAULT_CHECKPOINT_EVERY
from placeit.workers.local import JobCancelled, JobRequest, JobSummary, StageFn, run_job_locally
from placeit.workers.pool import default_processes
from placeit.workers.signals import signal_handlers_kept

logger = logging.getLogger(__name__)

ProgressFn = Callable[[Any], None]
"""Receives a :class:`~placeit.engine.search.SearchProgress` (or a mapping) per batch."""
CancelFn = Callable[[], bool]

RAY_RUNTIME_MODULE = "placeit.workers.ray_runtime"
EXECUTOR_NAMES = ("auto", "local", "ray", "ray-task")


class Executor(Protocol):
    """Runs one job and writes its dataset files into ``out_dir``.

    An executor may have a ``checkpoint_format`` attribute naming the format of the
    checkpoints it writes; the daemon discards a checkpoint written in another format
    (by another executor in an earlier attempt) instead of handing it over.
    """

    def __call__(
        self,
        request: JobRequest,
        out_dir: Path,
        *,
        checkpoint_path: Path,
        on_progress: ProgressFn | None = None,
        should_cancel: CancelFn | None = None,
    ) -> JobSummary:
        """Runs ``request``; see the module docstring for the contract.

        Raises:
            JobCancelled: ``should_cancel()`` returned True.
            MeshError: A mesh of the scenario cannot be used (do not retry).
            OSError: The files could not be written.
        """
        ...


@dataclass(frozen=True)
class LocalExecutor:
    """The engine on this machine, checkpointed and cancellable.

    Attributes:
        processes: Evaluation processes (1: in this process; 0: one per core).
        checkpoint_every: Evaluations between checkpoints.
    """

    processes: int = 1
    checkpoint_every: int = DEFAULT_CHECKPOINT_EVERY
    name: str = field(default="local", init=False)
    checkpoint_format: str = field(default=CHECKPOINT_FORMAT, init=False)

    def __call__(
        self,
        request: JobRequest,
        out_dir: Path,
        *,
        checkpoint_path: Path,
        on_progress: ProgressFn | None = None,
        should_cancel: CancelFn | None = None,
    ) -> JobSummary:
        """Runs the job; see :class:`Executor`."""
        return run_job_locally(
            request,
            out_dir,
            on_progress=on_progress,
            on_stage=stage_reporter(on_progress),
            processes=self.processes or default_processes(),
            should_cancel=should_cancel,
            checkpoint_path=checkpoint_path,
            checkpoint_every=self.checkpoint_every,
        )


def stage_reporter(on_progress: ProgressFn | None) -> StageFn | None:
    """DR-stage callbacks as progress mappings (``stage``, ``stage_done``, ``stage_total``)."""
    if on_progress is None:
        return None
    report = on_progress

    def on_stage(stage: str, done: int, total: int) -> None:
        report({"stage": stage, "stage_done": done, "stage_total": total})

    return on_stage


# ----------------------------------------------------------------------------- Ray


def ray_installed() -> bool:
    """Whether the ``ray`` package is importable."""
    return importlib.util.find_spec("ray") is not None


def ray_runtime() -> ModuleType | None:
    """The distributed runtime module if it is installed and complete, else ``None``."""
    if not ray_installed():
        return None
    try:
        if importlib.util.find_spec(RAY_RUNTIME_MODULE) is None:
            return None
        module = importlib.import_module(RAY_RUNTIME_MODULE)
    except Exception as exc:  # a broken runtime must not break the local path
        logger.warning(
            "ray runtime unavailable",
            extra={"action": "ray_runtime_import", "error": f"{type(exc).__name__}: {exc}"},
        )
        return None
    if not all(hasattr(module, n) for n in ("run_job_on_ray", "JobCancelled", "connect")):
        return None
    return module


def connect_ray(address: str | None) -> None:
    """Connects this process to Ray (once): ``address``, else ``RAY_ADDRESS``, else local.

    Uses the runtime's ``connect`` when it exists, else ``ray.init``. Inside a
    ``ray job submit`` entrypoint ``RAY_ADDRESS`` is set, so this joins that cluster.

    Raises:
        RuntimeError: Ray is not installed.
    """
    if not ray_installed():
        raise RuntimeError(
            "Ray is not installed; install the cluster extra (pip install 'placeit[cluster]') "
            "or use --executor local"
        )
    import ray

    if ray.is_initialized():
        return
    runtime = ray_runtime()
    target = address or os.environ.get("RAY_ADDRESS") or None
    if runtime is not None:
        runtime.connect(target)
    else:
        with signal_handlers_kept():
            ray.init(address=target, log_to_driver=False, configure_logging=False)
    logger.info("connected to ray", extra={"action": "ray_connect", "address": target or "local"})


def cluster_cpus() -> int:
    """CPUs of the connected Ray cluster (at least 1)."""
    import ray

    return max(1, int(ray.cluster_resources().get("CPU", 1)))


def cluster_nodes() -> int:
    """Alive nodes of the connected Ray cluster."""
    import ray

    return sum(1 for n in ray.nodes() if n.get("Alive"))


@dataclass
class RayExecutor:
    """The distributed driver of ``placeit.workers.ray_runtime``.

    Attributes:
        address: Ray address (``None``: ``RAY_ADDRESS`` or a local instance).
        num_evaluators: Evaluator actors per job (``None``: the runtime's default).
    """

    address: str | None = None
    num_evaluators: int | None = None
    checkpoint_every: int | None = None
    name: str = field(default="ray", init=False)
    checkpoint_format: str = field(default="placeit.ray-archive", init=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, init=False, repr=False)

    def __call__(
        self,
        request: JobRequest,
        out_dir: Path,
        *,
        checkpoint_path: Path,
        on_progress: ProgressFn | None = None,
        should_cancel: CancelFn | None = None,
    ) -> JobSummary:
        """Runs the job on Ray; the runtime's ``JobCancelled`` becomes ours."""
        runtime = ray_runtime()
        if runtime is None:
            raise RuntimeError(
                f"the Ray runtime ({RAY_RUNTIME_MODULE}) is not available; "
                "use --executor local or --executor ray-task"
            )
        with self._lock:
            connect_ray(self.address)
        extra: dict[str, Any] = {}
        if self.checkpoint_every is not None:
            extra["checkpoint_every"] = self.checkpoint_every
        on_stage = stage_reporter(on_progress)
        if on_stage is not None:
            extra["on_stage"] = on_stage
        try:
            summary: JobSummary = runtime.run_job_on_ray(
                request,
                out_dir,
                checkpoint_path=checkpoint_path,
                num_evaluators=self.num_evaluators,
                on_progress=on_progress,
                should_cancel=should_cancel,
                **extra,
            )
        except runtime.JobCancelled as exc:
            raise JobCancelled(str(exc)) from exc
        return summary


def _run_in_task(
    request: JobRequest,
    out_dir: str,
    checkpoint_path: str,
    checkpoint_every: int,
    control: Any,
) -> JobSummary | None:
    """Body of a ``ray-task`` job (runs in a Ray worker process); ``None``: cancelled."""
    import ray

    def on_progress(progress: Any) -> None:
        control.report.remote({"stage": "search", **progress_dict(progress)})

    def should_cancel() -> bool:
        return bool(ray.get(control.cancelled.remote()))

    try:
        return run_job_locally(
            request,
            Path(out_dir),
            on_progress=on_progress,
            on_stage=stage_reporter(on_progress),
            should_cancel=should_cancel,
            checkpoint_path=Path(checkpoint_path),
            checkpoint_every=checkpoint_every,
        )
    except JobCancelled:
        return None  # the driver raises JobCancelled


class _JobControl:
    """A tiny actor between a ``ray-task`` job and its driver: progress and cancel."""

    def __init__(self) -> None:
        self._progress: dict[str, Any] | None = None
        self._cancel = False

    def report(self, progress: dict[str, Any]) -> None:
        self._progress = progress

    def latest(self) -> dict[str, Any] | None:
        return self._progress

    def request_cancel(self) -> None:
        self._cancel = True

    def cancelled(self) -> bool:
        return self._cancel


@dataclass
class RayTaskExecutor:
    """The local executor in one Ray task (1 CPU) on the connected cluster.

    Attributes:
        address: Ray address (``None``: ``RAY_ADDRESS`` or a local instance).
        checkpoint_every: Evaluations between checkpoints.
        poll_interval: Seconds between progress/cancel polls by the driver.
        cancel_grace: Seconds a cancelled task gets to stop before it is killed.
    """

    address: str | None = None
    checkpoint_every: int = DEFAULT_CHECKPOINT_EVERY
    poll_interval: float = 0.5
    cancel_grace: float = 30.0
    name: str = field(default="ray-task", init=False)
    checkpoint_format: str = field(default=CHECKPOINT_FORMAT, init=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, init=False, repr=False)
    _remote: dict[str, Any] = field(default_factory=dict, init=False, repr=False)

    def _remotes(self) -> tuple[Any, Any]:
        import ray

        with self._lock:
            connect_ray(self.address)
            if not self._remote:
                self._remote["task"] = ray.remote(num_cpus=1, max_retries=0)(_run_in_task)
                self._remote["control"] = ray.remote(num_cpus=0)(_JobControl)
            return self._remote["task"], self._remote["control"]

    def __call__(
        self,
        request: JobRequest,
        out_dir: Path,
        *,
        checkpoint_path: Path,
        on_progress: ProgressFn | None = None,
        should_cancel: CancelFn | None = None,
    ) -> JobSummary:
        """Runs the job as a Ray task and relays progress and cancel."""
        import ray

        task, control_cls = self._remotes()
        control = control_cls.remote()
        ref = task.remote(
            request, str(out_dir), str(checkpoint_path), self.checkpoint_every, control
        )
        cancel_sent: float | None = None
        try:
            while True:
                ready, _ = ray.wait([ref], timeout=self.poll_interval)
                if on_progress is not None:
                    latest = ray.get(control.latest.remote())
                    if latest is not None:
                        on_progress(latest)
                if ready:
                    summary = ray.get(ref)
                    if summary is None:
                        raise JobCancelled("cancelled (ray task)")
                    return summary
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


def progress_dict(progress: Any) -> dict[str, Any]:
    """A JSON-ready dict from a ``SearchProgress``, a dataclass or a mapping."""
    if progress is None:
        return {}
    if dataclasses.is_dataclass(progress) and not isinstance(progress, type):
        return dataclasses.asdict(progress)
    if isinstance(progress, dict):
        return dict(progress)
    return {k: getattr(progress, k) for k in ("evaluations", "budget") if hasattr(progress, k)}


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
        checkpoint_every: Evaluations between checkpoints (default: each executor's).
        num_evaluators: Ray executor: evaluator actors per job.

    Raises:
        ValueError: An unknown name, or a Ray executor without Ray / the runtime.
    """
    if name == "auto":
        name = "ray" if ray_runtime() is not None else "local"
    if name == "local":
        return LocalExecutor(
            processes=processes, checkpoint_every=checkpoint_every or DEFAULT_CHECKPOINT_EVERY
        )
    if name == "ray":
        if ray_runtime() is None:
            raise ValueError(
                f"--executor ray needs Ray and {RAY_RUNTIME_MODULE}, which is not available "
                "here; use --executor local or --executor ray-task"
            )
        return RayExecutor(
            address=ray_address, num_evaluators=num_evaluators, checkpoint_every=checkpoint_every
        )
    if name == "ray-task":
        if not ray_installed():
            raise ValueError(
                "--executor ray-task needs Ray: pip install 'placeit[cluster]', or use "
                "--executor local"
            )
        return RayTaskExecutor(
            address=ray_address, checkpoint_every=checkpoint_every or DEFAULT_CHECKPOINT_EVERY
        )
    raise ValueError(f"unknown executor {name!r}; use one of {', '.join(EXECUTOR_NAMES)}")
