"""The ``pairs`` stage (QDGP): the placements (all, or max_placements) paired with grasps.

Each placement is paired with the grasp search's elites and validated on the backend
(``validate_pairs``: geometric checks, then the release simulated), in chunks with its
own checkpoint like DR. It runs after DR (the pairing order and the pairs' ``robust``
column need its labels). The checks are deterministic; the one draw is the sample of
placements under ``pair_order: uniform``, from the stage's seed (key 3), so a resumed
job pairs the same ones.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from placeit.datasets.qdgp import QdgpTables
from placeit.engine.grasping import hand_frame_convention
from placeit.schemas.grasping import QdgpOptions
from placeit.workers.pipeline.loops import run_chunked
from placeit.workers.pipeline.stage import DatasetPart, Stage, StageContext
from placeit.workers.pipeline.stages.grasps import GraspStageResult
from placeit.workers.qdgp import PairTask, PlacementPairs

__all__ = ["PAIRS_CHUNK", "STAGE", "pairing_order"]

PAIRS_CHUNK = 4
"""Placements per ``pairs`` chunk, at least (× the backend's parallelism): each costs up
to ``pairs_per_placement`` release simulations and several geometric checks."""


def pairing_order(
    robust: np.ndarray | None,
    n: int,
    limit: int | None,
    *,
    order: str = "robust_first",
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """Which placements are paired, in which order (at most ``limit``).

    Args:
        robust: (n,) bool, the placements' ``robust`` label as the dataset holds it
            (:attr:`~placeit.workers.pipeline.stage.StageContext.robust`; None: DR did
            not run, the placements' own order).
        n: placements.
        limit: placements paired at most (None: all).
        order: ``robust_first`` — the robust placements, then the others, each in
            the placements' order; ``uniform`` — a uniform random permutation of all
            placements (from ``rng``), so a capped sample keeps the dataset's
            robust/non-robust proportions.
        rng: the draws of ``uniform`` (required there; unused otherwise).

    Returns:
        (k,) int64 placement indices (into the dataset's placements).

    Raises:
        ValueError: an unknown ``order``, or ``uniform`` without ``rng``.
    """
    if order == "uniform":
        if rng is None:
            raise ValueError("pair_order 'uniform' needs the pairs stage's generator")
        ranked = rng.permutation(n).astype(np.int64)
    elif order == "robust_first":
        if robust is None:
            ranked = np.arange(n, dtype=np.int64)
        else:
            robust = np.asarray(robust, dtype=bool)
            ranked = np.concatenate([np.flatnonzero(robust), np.flatnonzero(~robust)])
            ranked = ranked.astype(np.int64)
    else:
        raise ValueError(f"unknown pair_order {order!r}: use robust_first or uniform")
    return ranked if limit is None else ranked[:limit]


def _run(ctx: StageContext, options: QdgpOptions) -> QdgpTables:
    search = ctx.search
    grasp: GraspStageResult = ctx.results["grasps"]
    robust = ctx.robust
    placements = np.asarray(search.placements, dtype=np.int64)
    order = pairing_order(
        robust,
        len(placements),
        options.max_placements,
        order=options.pair_order,
        rng=np.random.default_rng(ctx.seed()),
    )
    grasps = grasp.grasps
    pos, quat = search.poses(order)
    task = PairTask.of(grasp.hand, options, grasps)

    def compute(a: int, b: int) -> PlacementPairs:
        if b <= a or len(grasps) == 0:  # nothing to validate: no call to the backend
            return PlacementPairs.empty(b - a)
        rows = np.arange(a, b, dtype=np.int64)
        return ctx.backend.validate_pairs(task, rows, pos[a:b], quat[a:b])

    pairs: PlacementPairs = run_chunked(
        ctx, len(order), compute, ctx.store(), ctx.chunk(PAIRS_CHUNK)
    )
    pair_robust = None if robust is None else robust[order[pairs.place_row]]
    results = grasp.outcome.log.drops
    return QdgpTables(
        grasps=grasps,
        pair_eval_index=placements[order[pairs.place_row]],
        pair_grasp_id=grasps.grasp_id[pairs.grasp_index],
        pairs=pairs.results,
        pair_robust=pair_robust,
        validated=order,
        metadata={
            "options": options.model_dump(mode="json"),
            "hand_frame": hand_frame_convention(task.hand),
            "grasp_cache_key": grasp.key,
            "grasp_cache_identity": grasp.identity,
            "grasp_search": {
                "evaluations": len(results),
                "successes": int(np.sum(results.success)),
                "filled_cells": int(grasp.outcome.archive.filled),
                "coverage": float(grasp.outcome.archive.coverage),
            },
            "pairing": {
                "placements_validated": len(order),
                "order": "robust placements first, then the others, each in eval_index order",
                "grasps": "the grasp search's elites (best success per grasp cell)",
                "selection": "per placement, grasps in ranking order (robustness + approach "
                "against gravity) are checked geometrically until pairs_per_placement pass "
                "or 5 x pairs_per_placement were checked; those are release-simulated",
            },
        },
        run={
            "grasp_evaluations_by_this_attempt": grasp.evaluated,
            "grasps_from_cache": grasp.evaluated == 0 and len(results) > 0,
            "grasp_search_seconds": grasp.seconds,
        },
    )


def _summary(result: QdgpTables, ctx: StageContext) -> dict[str, Any]:
    return {"qdgp": result.summary()}


STAGE = Stage(
    name="pairs", label="grasp–place pairs (QDGP)", run=_run, order=3, seed_key=3,
    options=lambda spec: spec.qdgp, reads=("qdgp",),
    enabled=lambda spec: spec.qdgp is not None, checkpoint="pairs",
    dataset=lambda result, ctx: DatasetPart(qdgp=result), summary=_summary,
    adds_columns=("valid_grasps",), adds_tables=("grasps.parquet", "grasp_place_pairs.parquet"),
)  # fmt: skip
