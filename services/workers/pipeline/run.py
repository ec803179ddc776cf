"""``run_job``: a job as one loop over the ordered stage registry.

``prepare`` (load and decompose the meshes) → every enabled stage before the dataset,
in order, with the executor's evaluation backend open → ``dataset`` (the Parquet files,
with what each stage adds) → the stages after the dataset (the report) → the summary.

Evaluation is pure given the genome (and a pose's DR test given its perturbations),
and bit-identical whatever the batch is split into, so the same job gives the same
dataset on every executor, resumed or not.
"""

from __future__ import annotations

import contextlib
import logging
from dataclasses import fields
from typing import Any

from placeit.datasets.publish import write_job_dataset
from placeit.engine.scene import resolve_scenario
from placeit.schemas.search import method_parts
from placeit.workers.checkpoints import job_identity
from placeit.workers.pipeline.contracts import JobContext, JobSummary, Seams
from placeit.workers.pipeline.registry import StageRegistry, default_registry
from placeit.workers.pipeline.stage import DatasetPart, Stage, StageClock, StageContext

__all__ = ["run_job"]

logger = logging.getLogger(__name__)

_SUMMARY_FIELDS = frozenset(f.name for f in fields(JobSummary))


def run_job(
    executor: Seams, job: JobContext, *, registry: StageRegistry | None = None
) -> JobSummary:
    """Run a job's stages with ``executor``'s seams and write its dataset to ``job.out_dir``.

    Args:
        executor: provides the search handle and the evaluation backend, and the
            checkpoint and chunk sizes.
        job: the job (see :class:`~placeit.workers.pipeline.contracts.JobContext`).
        registry: the stages (default: :func:`default_registry`).

    Raises:
        JobCancelled: ``should_cancel()`` or ``should_stop()`` returned True.
        MeshError: a mesh of the scenario cannot be used (do not retry).
        ValueError: the spec is not resolved, or a parameter is out of range.
        OSError: a file could not be written (no partial file is visible).
    """
    if executor.checkpoint_every < 1:
        raise ValueError(f"checkpoint_every must be >= 1, got {executor.checkpoint_every}")
    if executor.dr_chunk < 1:
        raise ValueError(f"dr_chunk must be >= 1, got {executor.dr_chunk}")
    registry = registry or default_registry()
    spec = job.spec
    identity = job_identity(spec)  # raises ValueError for an unresolved spec
    clock = StageClock(job)
    clock.enter("prepare")
    resolved = resolve_scenario(
        spec.scenario_spec, mesh_dir=job.mesh_dir, on_mesh_event=job.on_mesh_event
    )
    _, space_name = method_parts(spec.method)
    stages = registry.enabled(spec)
    parts: list[DatasetPart] = []
    summary: dict[str, Any] = {}
    with contextlib.ExitStack() as stack:
        backend = stack.enter_context(executor.open_backend(resolved, space_name, spec.search))
        ctx = StageContext(job, executor, resolved, identity, clock, backend, stack, registry)
        for stage in (s for s in stages if not s.after_dataset):
            view = ctx.for_stage(stage)
            ctx.results[stage.name] = stage.run(view, stage.options(spec))
        if clock.cancel_requested():
            raise clock.cancelled("before writing the dataset")
        scene = backend.scene()
        executor_stats: dict[str, Any] = {"name": executor.name}
        for stats in ctx.stats:
            executor_stats.update(stats())
        executor_stats.update(backend.stats())
    for stage in (s for s in stages if not s.after_dataset):
        if stage.dataset is not None:
            part = stage.dataset(ctx.results[stage.name], ctx.for_stage(stage))
            parts.append(_as_declared(stage, part))
    clock.enter("dataset")
    search = ctx.search
    part = DatasetPart.merge(parts)
    files = write_job_dataset(
        job.out_dir,
        spec,
        resolved,
        search.outcome,
        search.placements,
        part.stability,
        scene,
        crosscheck=part.crosscheck,
        qdgp=part.qdgp,
        columns=part.columns,
        tables=part.tables,
        extra={"stage_seed_keys": registry.seed_keys(), **part.metadata},
        dataset_id=job.dataset_id,
    )
    for stage in (s for s in stages if s.after_dataset):
        ctx.results[stage.name] = stage.run(ctx.for_stage(stage), stage.options(spec))
    clock.finish()
    for stage in stages:
        if stage.summary is not None:
            facts = dict(stage.summary(ctx.results[stage.name], ctx.for_stage(stage)))
            own = {k: facts.pop(k) for k in list(facts) if k in _SUMMARY_FIELDS}
            summary.update(own)
            if facts:
                summary.setdefault("stages", {})[stage.name] = facts
    result = JobSummary(
        scenario=resolved.spec.name,
        method=spec.method.value,
        budget=spec.budget,
        seed=spec.seed,
        stage_seconds=dict(clock.stage_seconds),
        executor=executor_stats,
        files=files,
        **summary,
    )
    logger.info(
        "job done: %d evaluations, %d placements",
        result.evaluations,
        result.placements,
        extra={"action": "job_done", **clock.log, "evaluations": result.evaluations},
    )
    return result


def _as_declared(stage: Stage, part: DatasetPart) -> DatasetPart:
    """``part``, once the columns and files it adds are among those ``stage`` declares.

    Raises:
        ValueError: the stage adds a column or a file it does not declare.
    """
    columns = {field.name for field, _ in part.columns} - set(stage.adds_columns)
    tables = set(part.tables) - set(stage.adds_tables)
    if columns or tables:
        raise ValueError(
            f"stage {stage.name!r} adds {sorted(columns | tables)} without declaring them "
            "(Stage.adds_columns / adds_tables)"
        )
    return part
