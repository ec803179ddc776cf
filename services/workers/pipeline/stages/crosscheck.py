"""The ``crosscheck`` stage: every placement at rest and DR-tested in the other engine.

A job searched in Bullet is checked in MuJoCo (columns ``mj_*``), one searched in
MuJoCo in Bullet (``bt_*``). The DR part uses the DR stage's own draws (same axis and
sign per trial), so the two engines' labels are comparable trial by trial; without
DR it checks only that each pose stays.

It runs right after the DR stage: with the job's ``robust_in`` ``both_engines`` (the
default), ``robust`` — what the QDGP pairs, the deployments and the dataset carry — is
robust in both engines (:attr:`~placeit.workers.pipeline.stage.StageContext.robust`),
so the summary's ``robust`` counts those; ``robust_search_engine`` counts the DR
stage's own label.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from placeit.engine.crosscheck import crosscheck_columns
from placeit.workers.pipeline.loops import run_chunked
from placeit.workers.pipeline.stage import DatasetPart, Stage, StageContext
from placeit.workers.pipeline.stages.dr import dr_perturbations

if TYPE_CHECKING:
    from placeit.engine.crosscheck import CrossCheckResults

__all__ = ["STAGE"]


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


def _summary(result: CrossCheckResults, ctx: StageContext) -> dict[str, Any]:
    facts: dict[str, Any] = {"engine": result.engine, "stays": int(result.stays.sum())}
    own = ctx.results.get("dr")
    if own is not None and result.robust is not None:
        facts["robust_search_engine"] = int(own.robust.sum())
        facts["robust_both_engines"] = int((own.robust & result.robust).sum())
        facts["robust_in"] = ctx.spec.robust_rule
        facts["robust"] = int(ctx.robust.sum())  # what the dataset's robust holds
    return facts


STAGE = Stage(
    name="crosscheck", label="cross-check in the other engine", run=_run, order=1.5,
    seed_key=4, options=lambda spec: spec.crosscheck, reads=("crosscheck", "dr", "robust_in"),
    enabled=lambda spec: spec.crosscheck, checkpoint="crosscheck",
    dataset=lambda result, ctx: DatasetPart(crosscheck=result), summary=_summary,
    adds_columns=(*crosscheck_columns("mujoco"), *crosscheck_columns("bullet"), "engines_agree"),
)  # fmt: skip
