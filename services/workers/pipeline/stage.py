"""What a stage is: its declaration (:class:`Stage`) and what it gets when it runs.

A job stage is one module of :mod:`placeit.workers.pipeline.stages` holding one
``STAGE = Stage(...)``. The declaration says everything the rest of the project needs
of it — its name and seed key, when it runs, its progress label, the job options it
reads, its checkpoint, what it adds to the dataset, the summary and the report — so
that the CLI's progress, the seed split, the summary, the dataset and the report are
derived from the registry (:mod:`placeit.workers.pipeline.registry`) and no other file
names the stage.

When it runs, a stage gets a :class:`StageContext`: the job, the executor's seams, the
scenario, the evaluation backend, the results of the stages before it, and the clock
that reports its progress and polls cancel.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from placeit.datasets.report import ReportSection
from placeit.engine.crosscheck import exported_robust
from placeit.engine.scene import ResolvedScenario
from placeit.engine.search import SearchOutcome, SearchProgress
from placeit.schemas.jobs import JobSpec
from placeit.schemas.layout import stage_seed
from placeit.workers.checkpoints import StageCheckpoint
from placeit.workers.pipeline.contracts import (
    EvaluationBackend,
    JobCancelled,
    JobContext,
    JobProgress,
    Seams,
)
from placeit.workers.pipeline.resume import stage_checkpoint_path

if TYPE_CHECKING:
    import pyarrow as pa

    from placeit.datasets.qdgp import QdgpTables
    from placeit.engine.crosscheck import CrossCheckResults
    from placeit.engine.stability import StabilityResults
    from placeit.workers.pipeline.registry import StageRegistry

__all__ = ["DatasetPart", "ReportSection", "Stage", "StageClock", "StageContext"]

logger = logging.getLogger(__name__)


def _always(spec: JobSpec) -> bool:
    return True


def _no_options(spec: JobSpec) -> None:
    return None


@dataclass(frozen=True)
class DatasetPart:
    """What one stage adds to the dataset.

    The engine's own results (DR, cross-check, QDGP) have their columns and files in
    :mod:`placeit.datasets`; any other stage gives Arrow columns of the placements
    (each field documented with ``doc`` metadata, as every column is) and whole tables.

    Attributes:
        stability: the placements' DR results (the ``robust`` / ``dr_*`` columns).
        crosscheck: the placements' check in the other engine (``mj_*`` or ``bt_*``,
            ``engines_agree``).
        qdgp: the QDGP tables (``grasps.parquet``, ``grasp_place_pairs.parquet``,
            ``valid_grasps``).
        columns: more columns of ``placements.parquet``: (field, (k,) array) pairs, in
            the order they are appended.
        tables: more files of the dataset: file name (``*.parquet``) → table.
        metadata: keys added to the dataset metadata.
    """

    stability: StabilityResults | None = None
    crosscheck: CrossCheckResults | None = None
    qdgp: QdgpTables | None = None
    columns: tuple[tuple[pa.Field, pa.Array], ...] = ()
    tables: Mapping[str, pa.Table] = field(default_factory=dict)
    metadata: Mapping[str, object] = field(default_factory=dict)

    @staticmethod
    def merge(parts: Sequence[DatasetPart]) -> DatasetPart:
        """One part from several stages' (each thing given by one stage at most).

        Raises:
            ValueError: two stages give the same result, column, table or key.
        """
        merged: dict[str, Any] = {"columns": [], "tables": {}, "metadata": {}}
        for part in parts:
            for name in ("stability", "crosscheck", "qdgp"):
                value = getattr(part, name)
                if value is not None:
                    if merged.get(name) is not None:
                        raise ValueError(f"two stages give the dataset's {name}")
                    merged[name] = value
            names = {f.name for f, _ in merged["columns"]}
            for column in part.columns:
                if column[0].name in names:
                    raise ValueError(f"two stages give the column {column[0].name!r}")
                merged["columns"].append(column)
            for kind in ("tables", "metadata"):
                clash = set(merged[kind]) & set(getattr(part, kind))
                if clash:
                    raise ValueError(f"two stages give the {kind} {sorted(clash)}")
                merged[kind].update(getattr(part, kind))
        merged["columns"] = tuple(merged["columns"])
        return DatasetPart(**merged)


@dataclass(frozen=True)
class Stage:
    """One job stage, declared (see the module docstring).

    Attributes:
        name: the stage's name (progress, checkpoints, logs, the summary).
        label: what the CLI's progress display calls it.
        run: ``(ctx, options) → result``: the stage's work.
        order: where it runs: stages run in increasing order (the built-in stages use
            their seed keys; the dataset is written between the stages before and the
            stages ``after_dataset``).
        seed_key: its seed child number (:func:`placeit.schemas.layout.stage_seed`),
            or None for a stage that draws nothing. Never renumber a stage: every
            other stage keeps its draws.
        options: ``spec → options``: the one options object the stage reads.
        reads: the job spec fields ``options`` reads (documentation, checked by a test).
        enabled: ``spec → bool``: whether the stage runs for this job.
        counted: whether the CLI shows its progress as a count (``done/total``).
        checkpoint: its checkpoint's part name in the job's working folder
            (``<work_dir>/<checkpoint>.ckpt``), or None.
        after_dataset: it runs once the dataset's files are written (the report).
        dataset: ``(result, ctx) → DatasetPart``: what it adds to the dataset.
        summary: ``(result, ctx) → {field: value}``: what it adds to the job summary (fields
            of :class:`~placeit.workers.pipeline.contracts.JobSummary`; any other key
            lands in ``JobSummary.stages[name]``).
        report: ``(dataset folder) → sections``: what it adds to the report, read from
            the written dataset, so that ``placeit report`` of a folder gives it too
            (there, for any dataset: no section when the folder lacks the stage's files
            or columns).
        adds_columns: the ``placements.parquet`` columns its ``dataset`` adds.
        adds_tables: the files its ``dataset`` adds.
    """

    name: str
    label: str
    run: Callable[[StageContext, Any], Any]
    order: float
    seed_key: int | None = None
    options: Callable[[JobSpec], Any] = _no_options
    reads: tuple[str, ...] = ()
    enabled: Callable[[JobSpec], bool] = _always
    counted: bool = True
    checkpoint: str | None = None
    after_dataset: bool = False
    dataset: Callable[[Any, StageContext], DatasetPart] | None = None
    summary: Callable[[Any, StageContext], Mapping[str, Any]] | None = None
    report: Callable[[Path], Sequence[ReportSection]] | None = None
    adds_columns: tuple[str, ...] = ()
    adds_tables: tuple[str, ...] = ()


class StageClock:
    """One attempt at a job: its progress hooks, the stage clock and the stop polls."""

    def __init__(self, job: JobContext):
        spec = job.spec
        self.spec = spec
        self._on_progress = job.on_progress
        self._should_cancel = job.should_cancel or (lambda: False)
        self._should_stop = job.should_stop or (lambda: False)
        self.stage_seconds: dict[str, float] = {}
        self._stage = "prepare"
        self._stage_start = time.perf_counter()
        self._stage_done0 = 0
        self.last = JobProgress(stage="prepare", budget=spec.budget)
        self.log = {"scenario": spec.scenario_name, "method": spec.method.value, "seed": spec.seed}

    @property
    def stage(self) -> str:
        """The current stage."""
        return self._stage

    def enter(self, stage: str, *, done: int = 0, total: int = 0) -> None:
        """Start ``stage`` (the previous one's time is recorded)."""
        now = time.perf_counter()
        self.stage_seconds[self._stage] = self.stage_seconds.get(self._stage, 0.0) + (
            now - self._stage_start
        )
        self._stage, self._stage_start, self._stage_done0 = stage, now, done
        logger.info("stage %s", stage, extra={"action": "stage_start", "stage": stage, **self.log})
        self.report(done=done, total=total)

    def finish(self) -> None:
        """Record the last stage's time."""
        self.enter("done")
        self.stage_seconds.pop("done", None)

    def report(self, *, search: SearchProgress | None = None, done: int, total: int) -> None:
        """Progress of the current stage (and the search's figures, if given)."""
        elapsed = time.perf_counter() - self._stage_start
        rate_done = done - self._stage_done0
        eta = None
        if rate_done > 0 and elapsed > 0 and total >= done:
            eta = (total - done) * elapsed / rate_done
        last = self.last
        self.last = JobProgress(
            stage=self._stage,
            evaluations=search.evaluations if search else last.evaluations,
            budget=search.budget if search else last.budget,
            coverage=search.coverage if search else last.coverage,
            filled=search.filled if search else last.filled,
            successes=search.successes if search else last.successes,
            stage_done=done,
            stage_total=total,
            eta_seconds=eta,
        )
        if self._on_progress is not None:
            self._on_progress(self.last)

    def cancel_requested(self) -> bool:
        """Whether the job must stop now (cancel, or a graceful stop)."""
        return bool(self._should_cancel()) or self.stop_requested()

    def abandon_requested(self) -> bool:
        """Whether a batch in flight must be abandoned (a cancel, not a graceful stop)."""
        return bool(self._should_cancel())

    def stop_requested(self) -> bool:
        """Whether a graceful stop was asked for (finish the batch, checkpoint, stop)."""
        return bool(self._should_stop())

    def cancelled(self, where: str) -> JobCancelled:
        """The exception that stops the job (logged)."""
        logger.info(
            "job cancelled %s", where, extra={"action": "job_cancelled", "where": where, **self.log}
        )
        return JobCancelled(f"cancelled {where}")


@dataclass
class StageContext:
    """What a stage gets when it runs (one per job; :meth:`for_stage` per stage).

    Attributes:
        job: the job as its caller asked for it.
        executor: the executor's seams (``open_search``; chunk sizes).
        resolved: the scenario, meshes loaded.
        identity: the job's identity (checkpoints belong to it).
        clock: progress, stage times, cancel.
        backend: where the simulations run.
        stack: closes what stages open (search handles, locks) when the job's
            simulations are done, before the dataset is written.
        registry: the stages the job runs with (seed keys, report sections).
        results: the results of the stages that ran before, by name.
        stats: what the seams want the summary to say (``executor``), collected.
        stage: the stage running now.
    """

    job: JobContext
    executor: Seams
    resolved: ResolvedScenario
    identity: str
    clock: StageClock
    backend: EvaluationBackend
    stack: contextlib.ExitStack
    registry: StageRegistry
    results: dict[str, Any] = field(default_factory=dict)
    stats: list[Callable[[], dict[str, Any]]] = field(default_factory=list)
    stage: Stage | None = None

    @property
    def spec(self) -> JobSpec:
        """The job spec."""
        return self.job.spec

    def for_stage(self, stage: Stage) -> StageContext:
        """This context as ``stage`` sees it (same results, same clock)."""
        return dataclasses.replace(self, stage=stage)

    def seed(self, stage: str | None = None) -> np.random.SeedSequence:
        """The seed of ``stage`` (default: the running one), from the job seed.

        Raises:
            ValueError: the stage draws nothing (it has no seed key).
        """
        name = stage or self._running().name
        key = self.registry.seed_keys().get(name)
        if key is None:
            raise ValueError(f"stage {name!r} has no seed key")
        return stage_seed(self.spec.seed, key)

    def checkpoint_path(self, part: str | None = None, *, verify: bool = False) -> Path | None:
        """The checkpoint file of ``part`` (default: the stage's), checked before resuming.

        None when the job has no working folder.
        """
        name = part or self._running().checkpoint or self._running().name
        return stage_checkpoint_path(self.job.work_dir, name, self.identity, verify=verify)

    def store(self, part: str | None = None) -> StageCheckpoint | None:
        """The results checkpoint of a stage that is not a search (None: no folder)."""
        name = part or self._running().checkpoint or self._running().name
        path = self.checkpoint_path(name)
        return None if path is None else StageCheckpoint(path, name, self.identity)

    @property
    def search(self) -> SearchStageResult:
        """The search stage's result (every stage after it may read it)."""
        result = self.results.get("search")
        if not isinstance(result, SearchStageResult):  # pragma: no cover - run order
            raise RuntimeError("the search stage has not run")
        return result

    @property
    def robust(self) -> np.ndarray | None:
        """(k,) bool: the placements' ``robust`` label as the dataset holds it (None: no DR).

        The DR stage's label; with the job's ``robust_in`` ``both_engines`` (the
        default when the cross-check runs) also the cross-check's, which runs before
        every stage that reads this.
        """
        stability = self.results.get("dr")
        if stability is None:
            return None
        checked = self.results.get("crosscheck")
        other = None if checked is None else checked.robust
        return exported_robust(stability.robust, other, self.spec.robust_rule)

    def chunk(self, at_least: int) -> int:
        """Rows per chunk of a chunked stage: ``at_least`` × the backend's parallelism."""
        return at_least * max(1, self.backend.parallelism)

    def _running(self) -> Stage:
        if self.stage is None:  # pragma: no cover - run() sets it
            raise RuntimeError("no stage is running")
        return self.stage


@dataclass(frozen=True)
class SearchStageResult:
    """The search stage's result: the outcome and which evaluations are placements.

    Attributes:
        outcome: the search's outcome (every evaluation, the archives).
        placements: (k,) int64 eval indices of the dataset's placements, sorted.
        resumed_from: evaluations restored from a checkpoint.
        evaluated: evaluations made by this attempt.
    """

    outcome: SearchOutcome
    placements: np.ndarray
    resumed_from: int
    evaluated: int

    def poses(self, rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(k, 3) positions and (k, 4) orientations of placements (support frame).

        Args:
            rows: which placements (indices into ``placements``; None: all).
        """
        idx = self.placements if rows is None else np.asarray(self.placements)[rows]
        drops = self.outcome.log.drops
        return drops.final_pos[idx], drops.final_quat[idx]
