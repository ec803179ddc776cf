"""The ``crosscheck`` stage: every placement at rest and DR-tested in the second engine.

The DR part uses the DR stage's own draws (same axis and sign per trial), so the two
engines' labels are comparable trial by trial; without DR it checks only that each
pose stays. A job searched in MuJoCo has no second engine to check in, so the stage
does not run there.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from placeit.schemas.jobs import JobSpec
from placeit.workers.pipeline.loops import run_chunked
from placeit.workers.pipeline.stage import DatasetPart, Stage, StageContext
from placeit.workers.pipeline.stages.dr import dr_perturbations

if TYPE_CHECKING:
    from placeit.engine.mujoco_eval import CrossCheckResults

__all__ = ["STAGE"]


def _enabled(spec: JobSpec) -> bool:
    """Asked for, and the search ran in Bullet (a MuJoCo search is not checked again)."""
    if not spec.crosscheck:
        return False
    return not spec.is_resolved or spec.scenario_spec.sim.engine != "mujoco"


def _run(ctx: StageContext, options: bool) -> CrossCheckResults:
    search = ctx.search
    pos, quat = search.poses()
    n = len(search.placements)
    perturbations = dr_perturbations(ctx, ctx.resolved, n) if ctx.spec.dr.active else None
    return run_chunked(
        ctx,
        n,
        lambda a, b: ctx.backend.crosscheck(
            pos[a:b], quat[a:b], None if perturbations is None else perturbations.rows(slice(a, b))
        ),
        ctx.store(),
        max(ctx.executor.dr_chunk, 4 * max(1, ctx.backend.parallelism)),
    )


STAGE = Stage(
    name="crosscheck", label="cross-check in MuJoCo", run=_run, order=4, seed_key=4,
    options=lambda spec: spec.crosscheck, reads=("crosscheck", "dr"), enabled=_enabled,
    checkpoint="crosscheck", dataset=lambda result, ctx: DatasetPart(crosscheck=result),
    adds_columns=("mj_stays", "mj_pos_drift", "mj_rot_drift", "mj_robust",
                  "mj_dr_variance_mean", "mj_dr_variance_max", "mj_dr_returned",
                  "engines_agree"),
)  # fmt: skip
