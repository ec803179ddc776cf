"""The ``deploy`` stage: the QDGP pairs executed by a simulated Franka Panda.

With ``deploy:`` (and ``qdgp:``) a job ends its simulations with pick-and-place
episodes (docs/design.md §10): the pick-side job gives robust table-top poses of the
object on the pick table, paired with the same grasp archive
(:mod:`placeit.workers.deploy_pick`, cached per object); the episodes are chosen from
the stage's seed (:func:`~placeit.workers.deploy_selection.select_episodes`), the same
ones in every world; each is planned and executed on the backend
(``deploy_episodes``) in chunks with its own checkpoint, like the pairs. The result is
``deployments.parquet``, one row per (world, episode).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from placeit.datasets.deployments import DeploymentRows, deployments_table, outcome_rates
from placeit.datasets.qdgp import QdgpTables
from placeit.datasets.report import ReportSection
from placeit.engine.deploy.episode import EpisodeResults
from placeit.schemas.datasets import DEPLOYMENTS_FILE
from placeit.schemas.deploy import DeployOptions
from placeit.workers.deploy import DeployTask, EpisodeInputs
from placeit.workers.deploy_pick import pick_job_spec, pick_side_dataset
from placeit.workers.deploy_selection import EpisodePlan, PairSource, plan_deployment
from placeit.workers.pipeline.loops import run_chunked
from placeit.workers.pipeline.stage import DatasetPart, Stage, StageContext
from placeit.workers.pipeline.stages.grasps import GraspStageResult

__all__ = ["DEPLOY_CHUNK", "STAGE", "DeployStageResult", "episode_inputs", "job_pair_source"]

DEPLOY_CHUNK = 2
"""Episodes per ``deploy`` chunk, at least (× the backend's parallelism): each costs a
plan (up to a few seconds) and a few seconds of simulation."""


@dataclass(frozen=True)
class DeployStageResult:
    """The deploy stage's result.

    Attributes:
        plan: the episodes chosen (the same in every world).
        worlds: the worlds, in row order (rows are world-major: world w, episode e is
            row ``w * len(plan) + e``).
        results: one row per (world, episode).
        metadata: the ``deploy`` key of the dataset metadata.
    """

    plan: EpisodePlan
    worlds: tuple[str, ...]
    results: EpisodeResults
    metadata: dict[str, Any]

    def rows(self, select: str) -> DeploymentRows:
        """The rows of ``deployments.parquet`` (each with the alternative it tried last)."""
        n = len(self.plan)
        w = len(self.worlds)

        def tile(values: np.ndarray) -> np.ndarray:
            return np.concatenate([values] * w) if w else values[:0]

        episode = tile(np.arange(n, dtype=np.int64))
        last = np.asarray(self.results.grasps_tried, dtype=np.int64) - 1
        plan = self.plan
        return DeploymentRows(
            world=np.repeat(np.asarray(self.worlds, dtype=object), n),
            episode=episode,
            select=select,
            eval_index=tile(plan.eval_index),
            grasp_id=plan.grasp_id[episode, last],
            robust=None if plan.robust is None else tile(plan.robust),
            pick_eval_index=plan.pick_eval_index[episode, last],
            pick_position=plan.pick_position[episode, last].reshape(-1, 3),
            pick_quat=plan.pick_quat[episode, last].reshape(-1, 4),
            seed=tile(plan.seed),
            results=self.results,
        )


def job_pair_source(ctx: StageContext) -> PairSource:
    """The job's own placements, grasps and pairs (what its dataset will hold)."""
    search = ctx.search
    qdgp: QdgpTables = ctx.results["pairs"]
    robust = ctx.robust
    pos, quat = search.poses()
    grasps = qdgp.grasps
    return PairSource(
        eval_index=np.asarray(search.placements, dtype=np.int64),
        position=np.asarray(pos, dtype=np.float64),
        quat=np.asarray(quat, dtype=np.float64),
        robust=robust,
        pair_eval_index=np.asarray(qdgp.pair_eval_index, dtype=np.int64),
        pair_grasp_id=np.asarray(qdgp.pair_grasp_id, dtype=np.int64),
        pair_valid=np.asarray(qdgp.pairs.valid, dtype=bool),
        grasp_id=np.asarray(grasps.grasp_id, dtype=np.int64),
        grasp_position=np.asarray(grasps.hand_pos, dtype=np.float64),
        grasp_quat=np.asarray(grasps.hand_quat, dtype=np.float64),
        finger_width=np.asarray(grasps.finger_width, dtype=np.float64),
    )


def episode_inputs(plan: EpisodePlan, worlds: tuple[str, ...]) -> EpisodeInputs:
    """The backend's rows: every episode of ``plan`` in each world, world-major."""
    n, w = len(plan), len(worlds)

    def tile(values: np.ndarray) -> np.ndarray:
        return np.concatenate([values] * w, axis=0)

    return EpisodeInputs(
        world=np.repeat(
            np.asarray([EpisodeInputs.world_index(x) for x in worlds], dtype=np.int64),
            n,
        ),
        target_position=tile(plan.target_position),
        target_quat=tile(plan.target_quat),
        alternatives=tile(plan.alternatives),
        grasp_position=tile(plan.grasp_position),
        grasp_quat=tile(plan.grasp_quat),
        finger_width=tile(plan.finger_width),
        pick_position=tile(plan.pick_position),
        pick_quat=tile(plan.pick_quat),
        seed=tile(plan.seed),
    )


def deploy_metadata(options: DeployOptions, pick_job_identity: str) -> dict[str, Any]:
    """The ``deploy`` metadata key: the options, the cell, the pick-side job."""
    from placeit.engine.deploy.cell import BASE_IN_SUPPORT, FLOOR_HEIGHT, PICK_TABLE_IN_SUPPORT

    return {
        "options": options.model_dump(mode="json"),
        "cell": {
            "frame": "support frame (the scenario's support mesh frame), m, yaw 0",
            "base_position": BASE_IN_SUPPORT.tolist(),
            "pick_table_position": PICK_TABLE_IN_SUPPORT.tolist(),
            "pick_table": "the built-in 0.6 x 0.6 x 0.04 m table, top at z = 0 of its frame",
            "floor_height": FLOOR_HEIGHT,
            "arm": "Franka Panda, pybullet_data/franka_panda/panda.urdf, starting at HOME",
        },
        "pick_job": {
            "identity": pick_job_identity,
            "what": "the object on the pick table: a search, DR and QDGP pairs with the "
            "job's grasp archive (the same grasp cache key); pick poses are its robust "
            "placements",
        },
        "rows": "world-major: every episode in each world; the same targets, grasps, pick "
        "poses and seeds in every world",
        "success": "the object at rest within position_tolerance and rotation_tolerance_deg "
        "of the target placement, in the support frame",
    }


def _run(ctx: StageContext, options: DeployOptions) -> DeployStageResult:
    from placeit.workers.checkpoints import job_identity

    grasp: GraspStageResult = ctx.results["grasps"]
    target = job_pair_source(ctx)
    clock = ctx.clock
    clock.enter("deploy")
    try:
        with pick_side_dataset(
            ctx.spec,
            options,
            grasp_key=grasp.key,
            grasp_dir=ctx.job.grasp_dir,
            work_dir=ctx.job.work_dir,
            mesh_dir=ctx.job.mesh_dir,
            should_cancel=clock.cancel_requested,
        ) as pick_dir:
            pick = PairSource.from_folder(pick_dir)
    except InterruptedError:
        raise clock.cancelled("while waiting for the pick-side cache") from None
    rng = np.random.default_rng(ctx.seed())
    plan = plan_deployment(target, pick, options, rng)
    worlds = tuple(options.worlds)
    inputs = episode_inputs(plan, worlds)
    task = DeployTask(options)

    def compute(a: int, b: int) -> EpisodeResults:
        if b <= a:
            return EpisodeResults.empty()
        return ctx.backend.deploy_episodes(task, inputs.rows(slice(a, b)))

    results: EpisodeResults = run_chunked(
        ctx, len(inputs), compute, ctx.store(), ctx.chunk(DEPLOY_CHUNK)
    )
    meta = deploy_metadata(options, job_identity(pick_job_spec(ctx.spec, options)))
    return DeployStageResult(plan, worlds, results, meta)


def _dataset(result: DeployStageResult, ctx: StageContext) -> DatasetPart:
    options: DeployOptions = ctx.spec.deploy
    table = deployments_table(result.rows(options.select))
    meta = {**result.metadata, "outcomes": outcome_rates(table)}
    return DatasetPart(tables={DEPLOYMENTS_FILE: table}, metadata={"deploy": meta})


def _summary(result: DeployStageResult, ctx: StageContext) -> dict[str, Any]:
    options: DeployOptions = ctx.spec.deploy
    return {"outcomes": outcome_rates(deployments_table(result.rows(options.select)))}


def _report(dataset_dir: Path) -> list[ReportSection]:
    from placeit.datasets.deployment_report import deployment_sections

    return deployment_sections(dataset_dir)


STAGE = Stage(
    name="deploy", label="pick-and-place episodes", run=_run, order=4.5, seed_key=6,
    options=lambda spec: spec.deploy, reads=("deploy",),
    enabled=lambda spec: spec.deploy is not None and spec.qdgp is not None,
    checkpoint="deploy", dataset=_dataset, summary=_summary, report=_report,
    adds_tables=(DEPLOYMENTS_FILE,),
)  # fmt: skip
