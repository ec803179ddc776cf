"""Run a search job on this machine: search → DR filter on the elites → dataset.

The same pipeline the Ray driver runs, with evaluation in this process. Seeds derive
from the job seed with ``numpy.random.SeedSequence``: [0] the optimiser, [1] the DR
perturbations.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from placeit.datasets.dataset import dataset_metadata, write_dataset
from placeit.datasets.files import WrittenFile
from placeit.engine.drops import MEASURE_DIM, DropResults
from placeit.engine.evaluator import Evaluator
from placeit.engine.qd import MeasurementArchive, make_optimizer
from placeit.engine.scene import ResolvedScenario, resolve_scenario
from placeit.engine.search import Search, SearchOutcome, SearchProgress
from placeit.engine.search_spaces import SearchSpace, make_search_space, space_geometry
from placeit.engine.stability import Perturbations, StabilityResults, draw_perturbations
from placeit.schemas.enums import STATUS_CODES
from placeit.schemas.scenario import ScenarioSpec
from placeit.schemas.search import MethodName, SearchParams, SearchSpaceName, method_parts
from placeit.workers.checkpoints import (
    DEFAULT_CHECKPOINT_EVERY,
    LocalCheckpoint,
    request_fingerprint,
)
from placeit.workers.pool import PoolEvaluator

logger = logging.getLogger(__name__)

StageFn = Callable[[str, int, int], None]
StabilityFn = Callable[[np.ndarray, np.ndarray, Perturbations], StabilityResults]


@dataclass(frozen=True)
class JobRequest:
    """A search job.

    Attributes:
        scenario: the scenario.
        method: one of the ten methods.
        budget: evaluations.
        seed: the job seed.
        search: optimiser hyper-parameters.
        dr: run the DR filter on the placements.
        mesh_dir: uploaded-mesh store (for ``mesh_id`` references).
        all_successes: placements are every successful evaluation (``placeit sample``)
            instead of the optimiser's final archive elites.
    """

    scenario: ScenarioSpec
    method: MethodName
    budget: int
    seed: int
    search: SearchParams = field(default_factory=SearchParams)
    dr: bool = True
    mesh_dir: Path | None = None
    all_successes: bool = False


@dataclass(frozen=True)
class JobSummary:
    """What a finished job reports."""

    scenario: str
    method: str
    budget: int
    seed: int
    evaluations: int
    statuses: dict[str, int]
    success_rate: float
    coverage: float
    filled_cells: int
    placements: int
    robust: int | None
    search_seconds: float
    evals_per_s: float
    dr_seconds: float
    files: list[WrittenFile]

    def to_dict(self) -> dict[str, object]:
        """JSON-ready summary."""
        out = {k: v for k, v in self.__dict__.items() if k != "files"}
        out["files"] = [{"name": f.name, "path": str(f.path), "rows": f.rows} for f in self.files]
        return out


def open_evaluation(
    stack: contextlib.ExitStack,
    resolved: ResolvedScenario,
    space_name: SearchSpaceName,
    processes: int,
    mesh_dir: Path | None,
) -> tuple[Evaluator, SearchSpace, Callable[[np.ndarray], DropResults], StabilityFn]:
    """The scene, its search space, and how to evaluate and DR-test on this machine.

    One process evaluates in the scene itself; more use a :class:`PoolEvaluator`
    (one scene per worker process). Everything opened is closed with ``stack``.
    """
    evaluator = stack.enter_context(Evaluator(resolved))
    space = make_search_space(space_name, space_geometry(evaluator))
    if processes > 1:
        pool = stack.enter_context(
            PoolEvaluator(resolved.spec, space_name, processes=processes, mesh_dir=mesh_dir)
        )
        return evaluator, space, pool, pool.stability_test
    return (
        evaluator,
        space,
        functools.partial(evaluator.evaluate, space=space),
        (evaluator.stability_test),
    )


class JobCancelled(Exception):  # noqa: N818 - the public name is the contract
    """The job stopped because ``should_cancel()`` returned True; no result."""


def run_job_locally(
    request: JobRequest,
    out_dir: Path,
    *,
    on_progress: Callable[[SearchProgress], None] | None = None,
    on_stage: StageFn | None = None,
    processes: int = 1,
    should_cancel: Callable[[], bool] | None = None,
    checkpoint_path: Path | None = None,
    checkpoint_every: int = DEFAULT_CHECKPOINT_EVERY,
) -> JobSummary:
    """Run a job on this machine and write its dataset to ``out_dir``.

    Evaluation is pure given the genome, so a job resumed from a checkpoint — or run in
    one go, in one process or a pool — writes the same dataset.

    Args:
        request: The job.
        out_dir: Dataset folder (created; each file appears only when complete).
        on_progress: Called after every search batch.
        on_stage: Called as ``(stage, done, total)`` during DR.
        processes: Evaluation processes (1: evaluate in this process).
        should_cancel: Polled before every batch and DR chunk.
        checkpoint_path: Resume from here if it holds this request's checkpoint; saved
            every ``checkpoint_every`` evaluations and when cancelled (``None``: no
            checkpoints).
        checkpoint_every: Evaluations between checkpoints (>= 1).

    Raises:
        JobCancelled: ``should_cancel()`` returned True.
        MeshError: A mesh cannot be used.
        OSError: A file could not be written.
    """
    if checkpoint_every < 1:
        raise ValueError(f"checkpoint_every must be >= 1, got {checkpoint_every}")
    cancelled = should_cancel or (lambda: False)
    checkpoint = (
        LocalCheckpoint(checkpoint_path, request_fingerprint(request))
        if checkpoint_path is not None
        else None
    )
    optimizer_name, space_name = method_parts(request.method)
    seeds = np.random.SeedSequence(request.seed).spawn(2)
    resolved = resolve_scenario(request.scenario, mesh_dir=request.mesh_dir)
    spec = resolved.spec
    with contextlib.ExitStack() as stack:
        evaluator, space, evaluate, tester = open_evaluation(
            stack, resolved, space_name, processes, request.mesh_dir
        )
        search = checkpoint.load() if checkpoint is not None else None
        if search is None:
            optimizer = make_optimizer(
                optimizer_name,
                space.genome_dim,
                MEASURE_DIM,
                spec.measure_resolution,
                request.search,
                seeds[0],
            )
            archive = MeasurementArchive(spec.measure_resolution, MEASURE_DIM)
            search = Search(optimizer, archive, request.budget)
        else:
            logger.info(
                "resumed from checkpoint",
                extra={
                    "action": "resume",
                    "path": str(checkpoint_path),
                    "evaluations": search.evaluations,
                    "budget": request.budget,
                },
            )
            if on_progress is not None:
                on_progress(search.progress())
        start_evaluations = search.evaluations
        saved_at = search.evaluations
        t0 = time.perf_counter()
        while not search.done:
            if cancelled():
                if checkpoint is not None:
                    checkpoint.save(search)
                raise JobCancelled(f"cancelled after {search.evaluations} evaluations")
            snapshot = search.tell(evaluate(search.ask()))
            if on_progress is not None:
                on_progress(snapshot)
            if (
                checkpoint is not None
                and search.evaluations - saved_at >= checkpoint_every
                and not search.done
            ):
                written = checkpoint.save(search)
                saved_at = search.evaluations
                logger.info(
                    "checkpoint written",
                    extra={
                        "action": "checkpoint_write",
                        "path": str(checkpoint_path),
                        "evaluations": search.evaluations,
                        "bytes": written,
                    },
                )
        search_s = time.perf_counter() - t0
        outcome = search.outcome()
        placements = (
            np.flatnonzero(outcome.log.drops.success)
            if request.all_successes
            else outcome.optimizer_elites
        )

        def stage_and_poll(stage: str, done: int, total: int) -> None:
            if on_stage is not None:
                on_stage(stage, done, total)
            if cancelled():
                raise JobCancelled(f"cancelled during {stage} ({done}/{total})")

        if cancelled():
            raise JobCancelled("cancelled before the DR filter")
        t0 = time.perf_counter()
        stability = (
            _stability(
                tester,
                spec.dr.trials,
                outcome,
                placements,
                np.random.default_rng(seeds[1]),
                stage_and_poll,
            )
            if request.dr
            else None
        )
        dr_s = time.perf_counter() - t0
        measure_box = evaluator.box
        object_com = evaluator.simulation.frames.com
    if cancelled():
        raise JobCancelled("cancelled before writing the dataset")
    return JobSummary(
        **publish_outcome(
            request,
            resolved,
            out_dir,
            outcome,
            placements,
            stability,
            measure_box=measure_box,
            object_com=object_com,
            search_seconds=search_s,
            dr_seconds=dr_s,
            evaluations_here=len(outcome.log) - start_evaluations,
        )
    )


def publish_outcome(
    request: JobRequest,
    resolved: ResolvedScenario,
    out_dir: Path,
    outcome: SearchOutcome,
    placements: np.ndarray,
    stability: StabilityResults | None,
    *,
    measure_box: np.ndarray,
    object_com: np.ndarray,
    search_seconds: float,
    dr_seconds: float,
    evaluations_here: int,
) -> dict[str, Any]:
    """Write a finished search's dataset; return the :class:`JobSummary` fields.

    The one place where every executor (this one, the checkpointing local executor
    and the Ray driver) turns a search outcome into files, so their datasets agree.

    Args:
        request: the job.
        resolved: its scenario.
        out_dir: the dataset folder.
        outcome: the search's outcome.
        placements: (k,) eval indices of the placements.
        stability: their DR results, or None.
        measure_box: (2, 3) the measure box (support frame, m).
        object_com: (3,) the object's COM in its frame, m.
        search_seconds: time spent searching.
        dr_seconds: time spent in DR.
        evaluations_here: evaluations made by this attempt (for evals/s).
    """
    spec = resolved.spec
    optimizer_name, space_name = method_parts(request.method)
    meta = dataset_metadata(
        scenario=resolved.metadata(),
        sim=spec.sim.model_dump(),
        dr=spec.dr.model_dump(),
        search={
            "optimizer": optimizer_name.value,
            "space": space_name.value,
            **request.search.model_dump(),
        },
        method=request.method.value,
        seed=request.seed,
        budget=request.budget,
        measure_box=measure_box,
        extra={"object_com": np.asarray(object_com).tolist(), "coverage": outcome.archive.coverage},
    )
    files = write_dataset(
        out_dir,
        scenario_name=spec.name,
        method=request.method.value,
        seed=request.seed,
        log=outcome.log,
        placements=placements,
        stability=stability,
        meta=meta,
    )
    status = outcome.log.drops.status
    return {
        "scenario": spec.name,
        "method": request.method.value,
        "budget": request.budget,
        "seed": request.seed,
        "evaluations": len(status),
        "statuses": {s.value: int((status == i).sum()) for i, s in enumerate(STATUS_CODES)},
        "success_rate": float(outcome.log.drops.success.mean()),
        "coverage": outcome.archive.coverage,
        "filled_cells": outcome.archive.filled,
        "placements": len(placements),
        "robust": int(stability.robust.sum()) if stability is not None else None,
        "search_seconds": search_seconds,
        "evals_per_s": evaluations_here / search_seconds if search_seconds > 0 else float("nan"),
        "dr_seconds": dr_seconds,
        "files": files,
    }


def _stability(
    tester: StabilityFn,
    trials: int,
    outcome: SearchOutcome,
    placements: np.ndarray,
    rng: np.random.Generator,
    on_stage: StageFn | None,
    chunk: int = 64,
) -> StabilityResults:
    """DR on the placements; perturbations drawn up front so chunking changes nothing."""
    drops = outcome.log.drops
    perturbations = draw_perturbations(rng, len(placements), trials)
    parts: list[StabilityResults] = []
    for start in range(0, len(placements), chunk):
        idx = placements[start : start + chunk]
        sub = type(perturbations)(
            axis=perturbations.axis[start : start + chunk],
            sign=perturbations.sign[start : start + chunk],
        )
        parts.append(tester(drops.final_pos[idx], drops.final_quat[idx], sub))
        if on_stage is not None:
            on_stage("dr", min(start + chunk, len(placements)), len(placements))
    if not parts:
        empty = np.zeros(0)
        return StabilityResults(empty, empty, empty, np.zeros(0, bool), np.zeros((0, trials)))
    return StabilityResults.concatenate(parts)
