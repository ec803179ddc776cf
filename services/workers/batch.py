"""Batch experiments: a grid of jobs run concurrently on the Ray cluster it is attached to.

``placeit batch EXPERIMENT.yaml`` expands the grid scenarios × methods × seeds ×
budgets (:class:`~placeit.schemas.jobs.ExperimentSpec`) into jobs, submits them to the
catalogue (idempotently: re-running the experiment reuses its jobs), then works the
queue with ``concurrency`` in-process :class:`~placeit.workers.daemon.Worker` threads
until every job of the batch is finished (none is started when an earlier run has
finished them all). Each thread holds one job's lease and drives
its executor; with a Ray executor the computation runs on the cluster:

* ``ray`` — the distributed runtime; each job gets ``cluster CPUs / concurrency``
  evaluator actors;
* ``ray-task`` — each job is one Ray task (1 CPU); ``concurrency`` defaults to the
  cluster's CPUs.

It works as the entrypoint of ``ray job submit -- placeit batch exp.yaml``: the job
supervisor sets ``RAY_ADDRESS``, so the batch joins that cluster. Jobs, leases,
checkpoints and datasets go through the catalogue exactly as with ``placeit worker``,
so daemons working the same catalogue may take some of the batch's jobs, and a batch
killed half-way is resumed by running it again (or by any worker).

Batch threads claim only the batch's own jobs (``JobQueue.claim(job_ids=…)``): other
jobs queued in the same catalogue wait for the worker daemons.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from placeit.catalog import Job, JobQueue
from placeit.config import DataLayout
from placeit.schemas.identity import canonical_sha256
from placeit.schemas.jobs import ExperimentSpec, JobSpec
from placeit.workers.daemon import Worker, WorkerConfig
from placeit.workers.executors import Executor, make_executor, ray_installed
from placeit.workers.jobs import (
    InvalidJobSpec,
    format_validation_error,
    read_yaml_mapping,
    resolve_job_spec,
    submit_job,
)

logger = logging.getLogger(__name__)


def load_experiment(path: Path) -> ExperimentSpec:
    """Reads an experiment YAML file.

    Raises:
        InvalidJobSpec: The file is missing or does not validate.
    """
    data = read_yaml_mapping(Path(path), "experiment")
    data.setdefault("name", Path(path).stem)
    try:
        return ExperimentSpec.model_validate(data)
    except ValidationError as exc:
        raise InvalidJobSpec(format_validation_error(exc, str(path), ExperimentSpec)) from None


def expand(experiment: ExperimentSpec, base_dir: Path | None = None) -> list[JobSpec]:
    """The experiment's jobs, each scenario resolved once (relative paths: ``base_dir``).

    Raises:
        InvalidJobSpec: A scenario is unknown or invalid.
    """
    resolved: dict[str, Any] = {}
    out = []
    for spec in experiment.job_specs():
        key = str(spec.scenario)
        if key not in resolved:
            resolved[key] = resolve_job_spec(spec, base_dir=base_dir).scenario
        out.append(spec.model_copy(update={"scenario": resolved[key], "scenario_ref": key}))
    return out


def idempotency_key(experiment: ExperimentSpec, spec: JobSpec) -> str:
    """``batch:<name>:<sha256 of the resolved spec>``: the same grid point, the same job."""
    return f"batch:{experiment.name}:{canonical_sha256(spec.to_catalogue())[:32]}"


def submit_batch(queue: JobQueue, experiment: ExperimentSpec, specs: list[JobSpec]) -> list[Job]:
    """Submits the grid; jobs already submitted by an earlier run are returned as they are."""
    return [
        submit_job(queue, spec, idempotency_key=idempotency_key(experiment, spec)) for spec in specs
    ]


@dataclass(frozen=True)
class BatchPlan:
    """How a batch runs.

    Attributes:
        executor_name: ``local``, ``ray`` or ``ray-task``.
        concurrency: Jobs run at once.
        num_evaluators: Evaluator actors per job (``ray`` only).
        ray_address: Where Ray is (``None``: local or ``RAY_ADDRESS``).
        cluster_cpus: CPUs of the cluster (``None`` without Ray).
        cluster_nodes: Alive nodes of the cluster (``None`` without Ray).
    """

    executor_name: str
    concurrency: int
    num_evaluators: int | None = None
    ray_address: str | None = None
    cluster_cpus: int | None = None
    cluster_nodes: int | None = None


def plan_batch(
    n_jobs: int,
    *,
    executor: str = "auto",
    concurrency: int | None = None,
    ray_address: str | None = None,
) -> BatchPlan:
    """Chooses the executor and concurrency (connecting to Ray when it is used).

    ``auto``: the Ray executor if Ray is installed, else ``local``.

    Raises:
        ValueError: An executor that is not available here.
    """
    address = ray_address or os.environ.get("RAY_ADDRESS") or None
    if executor == "auto":
        executor = "ray" if ray_installed() else "local"
    if executor == "local":
        # One engine per process: local jobs run one after the other.
        return BatchPlan("local", concurrency=1)
    make_executor(executor)  # raises a clear error if unavailable
    from placeit.workers.ray_driver import cluster_cpus, cluster_nodes, connect

    connect(address)
    cpus, nodes = cluster_cpus(), cluster_nodes()
    running = min(concurrency or cpus, max(1, n_jobs))
    if executor == "ray-task":
        return BatchPlan("ray-task", running, None, address, cpus, nodes)
    return BatchPlan("ray", running, max(1, cpus // running), address, cpus, nodes)


@dataclass
class BatchResult:
    """What a batch did.

    Attributes:
        experiment: The experiment name.
        plan: How it ran.
        jobs: One entry per grid point: id, scenario, method, seed, budget, status,
            dataset_id, evaluations, attempts, error.
        workers: Worker threads started (0 when an earlier run had finished every job).
        seconds: Wall time.
    """

    experiment: str
    plan: BatchPlan
    jobs: list[dict[str, Any]] = field(default_factory=list)
    workers: int = 0
    seconds: float = 0.0

    @property
    def counts(self) -> dict[str, int]:
        """Jobs per status."""
        out: dict[str, int] = {}
        for j in self.jobs:
            out[j["status"]] = out.get(j["status"], 0) + 1
        return out

    @property
    def ok(self) -> bool:
        """Whether every job succeeded."""
        return all(j["status"] == "succeeded" for j in self.jobs)

    def to_dict(self) -> dict[str, Any]:
        """The JSON summary ``placeit batch`` prints last."""
        return {
            "experiment": self.experiment,
            "ok": self.ok,
            "jobs_total": len(self.jobs),
            "counts": self.counts,
            "executor": self.plan.executor_name,
            "concurrency": self.plan.concurrency,
            "num_evaluators": self.plan.num_evaluators,
            "cluster_cpus": self.plan.cluster_cpus,
            "cluster_nodes": self.plan.cluster_nodes,
            "ray_address": self.plan.ray_address,
            "workers": self.workers,
            "seconds": round(self.seconds, 3),
            "jobs": self.jobs,
        }


def _job_entry(job: Job) -> dict[str, Any]:
    scenario = job.spec.get("scenario")
    return {
        "id": job.id,
        "scenario": scenario.get("name") if isinstance(scenario, dict) else scenario,
        "method": job.spec.get("method"),
        "seed": job.spec.get("seed"),
        "budget": job.budget,
        "status": str(job.status),
        "dataset_id": job.dataset_id,
        "evaluations": job.evaluations,
        "attempts": job.attempts,
        "error": job.last_error if job.status != "succeeded" else None,
    }


def run_batch(
    queue: JobQueue,
    layout: DataLayout,
    experiment: ExperimentSpec,
    specs: list[JobSpec],
    plan: BatchPlan,
    *,
    executor: Executor | None = None,
    worker_config: WorkerConfig | None = None,
    stop_event: threading.Event | None = None,
    on_update: Callable[[list[Job]], None] | None = None,
    checkpoint_every: int | None = None,
) -> BatchResult:
    """Submits the batch and works the queue until all its jobs are finished.

    Args:
        queue: The catalogue's queue.
        layout: The data folder.
        experiment: The experiment.
        specs: Its resolved jobs (:func:`expand`).
        plan: From :func:`plan_batch`.
        executor: Overrides the plan's executor (tests).
        worker_config: Lease and intervals for the worker threads.
        stop_event: Set to stop gracefully (jobs are requeued, see the daemon).
        on_update: Called with the batch's jobs about once per poll interval.
        checkpoint_every: Evaluations between checkpoints (local and ray-task).

    Returns:
        The result; its jobs are in grid order.
    """
    t0 = time.perf_counter()
    stop = stop_event or threading.Event()
    jobs = submit_batch(queue, experiment, specs)
    ids = [j.id for j in jobs]
    # An earlier run's finished jobs need no worker: starting one would only prepare
    # its executor (Ray evaluator actors: tens of seconds) to find nothing to claim.
    to_run = sum(not j.status.is_terminal for j in jobs)
    n_workers = min(plan.concurrency, to_run)
    logger.info(
        "batch submitted",
        extra={
            "action": "batch_submit",
            "experiment": experiment.name,
            "jobs": len(ids),
            "to_run": to_run,
            "executor": plan.executor_name,
            "concurrency": plan.concurrency,
        },
    )
    if n_workers > 0:
        _work_queue(
            queue,
            executor or _batch_executor(plan, checkpoint_every),
            layout,
            ids,
            n_workers,
            worker_config or WorkerConfig(),
            stop,
            on_update,
        )
    result = BatchResult(
        experiment.name, plan, [_job_entry(queue.get(i)) for i in ids], workers=n_workers
    )
    result.seconds = time.perf_counter() - t0
    logger.info(
        "batch finished",
        extra={"action": "batch_done", "experiment": experiment.name, "counts": result.counts},
    )
    return result


def _batch_executor(plan: BatchPlan, checkpoint_every: int | None) -> Executor:
    kwargs: dict[str, Any] = {"ray_address": plan.ray_address}
    if checkpoint_every is not None:
        kwargs["checkpoint_every"] = checkpoint_every
    if plan.num_evaluators is not None:
        kwargs["num_evaluators"] = plan.num_evaluators
    return make_executor(plan.executor_name, **kwargs)


def _work_queue(
    queue: JobQueue,
    executor: Executor,
    layout: DataLayout,
    ids: list[str],
    n_workers: int,
    base: WorkerConfig,
    stop: threading.Event,
    on_update: Callable[[list[Job]], None] | None,
) -> None:
    """Runs ``n_workers`` worker threads on the batch's jobs until all are finished."""

    def finished() -> bool:
        return all(queue.get(i).status.is_terminal for i in ids)

    def work(index: int) -> None:
        config = dataclasses.replace(base, worker_id=f"{base.worker_id}/batch-{index}")
        worker = Worker(queue, executor, layout, config, stop_event=stop, only_jobs=ids)
        worker.run(idle_exit=finished)

    threads = [
        threading.Thread(target=work, args=(i,), name=f"batch-{i}", daemon=True)
        for i in range(n_workers)
    ]
    for t in threads:
        t.start()
    while any(t.is_alive() for t in threads):
        for t in threads:
            t.join(timeout=base.poll_interval)
        if on_update is not None:
            on_update([queue.get(i) for i in ids])
