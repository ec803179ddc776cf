"""The ``grasps`` stage (QDGP): the grasp search of the object, cached per object and hand.

The same ask/tell search handle as the placements (``open_search``), with its
evaluations on the backend (``evaluate_grasps``). With a grasp cache (``grasp_dir``)
the search lives in ``<grasp_dir>/<key>/`` and is shared, under a lock, by every job
whose object, hand, grasp parameters and seed agree: a finished grasp checkpoint *is*
the cached result (the next job finds the budget spent).
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass
from pathlib import Path

from placeit.datasets.qdgp import GraspSet
from placeit.engine.grasping import (
    HandGeometry,
    draw_grasp_perturbations,
    grasp_cache_identity,
    grasp_seeds,
    hand_geometry,
    make_grasp_space,
)
from placeit.engine.search import SearchOutcome
from placeit.schemas.grasping import QdgpOptions
from placeit.workers.checkpoints import SearchSetup
from placeit.workers.pipeline.loops import run_search
from placeit.workers.pipeline.resume import stage_checkpoint_path, usable_checkpoint
from placeit.workers.pipeline.stage import Stage, StageContext
from placeit.workers.qdgp import GraspTask, grasp_cache_key, grasp_cache_lock

__all__ = ["STAGE", "GraspStageResult"]


@dataclass(frozen=True)
class GraspStageResult:
    """The grasp search's result.

    Attributes:
        hand: the hand's geometry (its meshes loaded once, for the pairs too).
        outcome: the grasp search's outcome.
        grasps: its elites, the grasps placements are paired with.
        key: the grasp cache key (sha256 of ``identity``).
        identity: what the cache key is made of.
        evaluated: grasp evaluations made by this attempt (0: from the cache).
        seconds: wall time of the stage, waiting for the cache included.
    """

    hand: HandGeometry
    outcome: SearchOutcome
    grasps: GraspSet
    key: str
    identity: dict[str, object]
    evaluated: int
    seconds: float


def _run(ctx: StageContext, options: QdgpOptions) -> GraspStageResult:
    t0 = time.perf_counter()
    clock = ctx.clock
    hand = hand_geometry(options.hand_spec(), mesh_dir=ctx.job.mesh_dir)  # uploads too
    identity = grasp_cache_identity(ctx.resolved, options, ctx.spec.seed, hand=hand)
    key = grasp_cache_key(identity)
    optimizer_seed, rng = grasp_seeds(ctx.seed())
    perturbations = draw_grasp_perturbations(rng, options.grasp_eval)
    space = make_grasp_space(options.grasp_space, ctx.resolved.object.mesh, hand)
    task = GraspTask(hand, options.grasp_eval, perturbations, options.grasp_space)
    clock.enter("grasps", total=options.grasp_budget)  # waiting for the cache counts here
    with contextlib.ExitStack() as stack:  # the cache's lock, then the search
        path: Path | None
        if ctx.job.grasp_dir is not None:
            try:
                cached = stack.enter_context(
                    grasp_cache_lock(
                        Path(ctx.job.grasp_dir) / key, identity, clock.cancel_requested
                    )
                )
            except InterruptedError:
                raise clock.cancelled("while waiting for the grasp cache") from None
            path = usable_checkpoint(cached, "grasps", key)
        else:  # the job's own working folder: not shared
            path = stage_checkpoint_path(ctx.job.work_dir, "grasps", key, verify=True)
        setup = SearchSetup(
            stage="grasps",
            identity=key,
            optimizer=options.grasp_method,
            genome_dim=space.genome_dim,
            measure_resolution=tuple(options.grasp_measure_resolution),
            params=options.grasp_search,
            budget=options.grasp_budget,
            seed=optimizer_seed,
            checkpoint_path=path,
            checkpoint_every=ctx.executor.checkpoint_every,
            f_min=options.grasp_search.f_min,
        )
        search = stack.enter_context(ctx.executor.open_search(setup))
        outcome, _, evaluated = run_search(
            ctx,
            search,
            lambda genomes: ctx.backend.evaluate_grasps(task, genomes),
            what="grasp evaluations",
            figures=False,
            resume_action="grasps_resumed",
        )
    log = outcome.log
    grasps = GraspSet.of(log.drops, log.cells, log.elite_indices())
    return GraspStageResult(
        hand, outcome, grasps, key, identity, evaluated, time.perf_counter() - t0
    )


STAGE = Stage(
    name="grasps", label="grasp search (QDGP)", run=_run, order=2, seed_key=2,
    options=lambda spec: spec.qdgp, reads=("qdgp", "seed"),
    enabled=lambda spec: spec.qdgp is not None, checkpoint="grasps",
)  # fmt: skip
