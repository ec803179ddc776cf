"""The ``search`` stage: the QD search of placements (paper §III), checkpointed.

Its result — the search's outcome and which evaluations become the dataset's
placements (:func:`choose_placements`) — is what every later stage works on.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from placeit.engine.search import SearchOutcome
from placeit.engine.search_spaces import genome_dim
from placeit.schemas.enums import STATUS_CODES
from placeit.schemas.jobs import JobSpec
from placeit.schemas.search import SearchParams, method_parts
from placeit.workers.checkpoints import SearchSetup
from placeit.workers.pipeline.loops import run_search
from placeit.workers.pipeline.stage import SearchStageResult, Stage, StageContext

__all__ = ["STAGE", "choose_placements"]


def choose_placements(spec: JobSpec, outcome: SearchOutcome) -> np.ndarray:
    """Eval indices of the dataset's placements, sorted.

    ``elites``: the optimiser's final archive elites that are successes (one per cell);
    ``successes``: every successful evaluation (``placeit sample``).
    """
    if spec.placements == "successes":
        return np.flatnonzero(outcome.log.drops.success)
    return np.asarray(outcome.optimizer_elites, dtype=np.int64)


def _run(ctx: StageContext, params: SearchParams) -> SearchStageResult:
    spec = ctx.spec
    optimizer_name, space_name = method_parts(spec.method)
    setup = SearchSetup(
        stage="search",
        identity=ctx.identity,
        optimizer=optimizer_name,
        genome_dim=genome_dim(space_name),
        measure_resolution=tuple(ctx.resolved.spec.measure_resolution),
        params=params,
        budget=spec.budget,
        seed=ctx.seed(),
        checkpoint_path=ctx.checkpoint_path(verify=True),
        checkpoint_every=ctx.executor.checkpoint_every,
    )
    search = ctx.stack.enter_context(ctx.executor.open_search(setup))
    ctx.stats.append(search.stats)
    start = search.progress()
    ctx.clock.enter("search", done=start.evaluations, total=start.budget)
    outcome, resumed_from, evaluated = run_search(
        ctx,
        search,
        ctx.backend.evaluate,
        what="evaluations",
        figures=True,
        resume_action="resume",
    )
    return SearchStageResult(outcome, choose_placements(spec, outcome), resumed_from, evaluated)


def _summary(result: SearchStageResult, ctx: StageContext) -> dict[str, Any]:
    drops = result.outcome.log.drops
    status = drops.status
    seconds = ctx.clock.stage_seconds.get("search", 0.0)
    return {
        "evaluations": len(status),
        "statuses": {s.value: int((status == i).sum()) for i, s in enumerate(STATUS_CODES)},
        "success_rate": float(drops.success.mean()),
        "coverage": result.outcome.archive.coverage,
        "filled_cells": result.outcome.archive.filled,
        "placements": len(result.placements),
        "search_seconds": seconds,
        "evals_per_s": result.evaluated / seconds if seconds > 0 and result.evaluated else None,
        "resumed_from": result.resumed_from,
    }


STAGE = Stage(
    name="search", label="search", run=_run, order=0, seed_key=0, checkpoint="search",
    options=lambda spec: spec.search, reads=("method", "budget", "search", "placements"),
    summary=_summary,
)  # fmt: skip
