"""The ``dr`` stage: every placement's domain-randomisation test (paper eq. 4), in chunks.

The perturbations are drawn up front from the stage's seed (:func:`dr_perturbations`;
the cross-check reuses them, so the two engines' labels compare trial by trial).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from placeit.engine.scene import ResolvedScenario
from placeit.engine.stability import Perturbations, StabilityResults, draw_perturbations
from placeit.schemas.jobs import DROptions
from placeit.workers.pipeline.loops import run_chunked
from placeit.workers.pipeline.stage import DatasetPart, Stage, StageContext

__all__ = ["DR_CHUNK", "STAGE", "dr_perturbations"]

DR_CHUNK = 64
"""Placements per DR chunk (at least; more on many evaluators): the unit of progress,
cancel and the DR checkpoint. It does not change any result."""


def dr_perturbations(ctx: StageContext, resolved: ResolvedScenario, n: int) -> Perturbations:
    """The DR draws of the n placements (the DR stage's and the cross-check's)."""
    rng = np.random.default_rng(ctx.seed("dr"))
    return draw_perturbations(rng, n, resolved.spec.dr.trials)


def _run(ctx: StageContext, options: DROptions) -> StabilityResults:
    search = ctx.search
    pos, quat = search.poses()
    n = len(search.placements)
    perturbations = dr_perturbations(ctx, ctx.resolved, n)
    return run_chunked(
        ctx,
        n,
        lambda a, b: ctx.backend.stability(pos[a:b], quat[a:b], perturbations.rows(slice(a, b))),
        ctx.store(),
        max(ctx.executor.dr_chunk, 4 * max(1, ctx.backend.parallelism)),
    )


def _summary(result: StabilityResults, ctx: StageContext) -> dict[str, Any]:
    return {
        "robust": int(result.robust.sum()),
        "dr_seconds": ctx.clock.stage_seconds.get("dr", 0.0),
    }


STAGE = Stage(
    name="dr", label="DR filter", run=_run, order=1, seed_key=1,
    options=lambda spec: spec.dr, reads=("dr",), enabled=lambda spec: spec.dr.active,
    checkpoint="dr", dataset=lambda result, ctx: DatasetPart(stability=result),
    summary=_summary,
    adds_columns=("robust", "dr_variance_mean", "dr_variance_max", "dr_returned",
                  "dr_trials_run", "dr_steps_run", "robust_search_engine"),
)  # fmt: skip
