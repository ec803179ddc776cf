"""A deployment of a finished dataset folder (``placeit deploy``, the benchmark).

The same episodes the deploy stage would run, for a dataset made with QDGP but
without ``deploy:``: the job's spec is rebuilt from the dataset's metadata (scenario,
method, budget, seed, QDGP options), the pick-side job found in (or added to) the
grasp cache, the episodes drawn from the deploy stage's seed of the dataset's seed (so
``placeit deploy`` and a job with the same ``deploy:`` options choose the same
episodes), run in this process, and ``deployments.parquet`` written into the folder
atomically with a new card.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from placeit.datasets.analysis.reading import scenario_of
from placeit.datasets.deployments import deployments_table, outcome_rates, write_deployments
from placeit.datasets.files import WrittenFile, read_metadata
from placeit.engine.deploy.episode import EpisodeResults
from placeit.engine.scene import resolve_scenario
from placeit.schemas.datasets import PLACEMENTS_FILE
from placeit.schemas.deploy import DeployOptions
from placeit.schemas.grasping import QdgpOptions
from placeit.schemas.jobs import JobSpec
from placeit.schemas.layout import stage_seed
from placeit.workers.checkpoints import job_identity
from placeit.workers.deploy import DeployBench, DeployTask
from placeit.workers.deploy_pick import pick_job_spec, pick_side_dataset
from placeit.workers.deploy_selection import PairSource, plan_deployment

__all__ = ["DEPLOY_SEED_KEY", "FolderDeployment", "deploy_folder", "spec_of_dataset"]

logger = logging.getLogger(__name__)

DEPLOY_SEED_KEY = 6
"""The deploy stage's seed key (:mod:`placeit.workers.pipeline.stages.deploy`)."""


@dataclass(frozen=True)
class FolderDeployment:
    """What :func:`deploy_folder` did.

    Attributes:
        file: ``deployments.parquet``, written.
        rates: per world, the outcome counts and rates (:func:`outcome_rates`).
        episodes: rows written (episodes × worlds).
    """

    file: WrittenFile
    rates: dict[str, dict[str, object]]
    episodes: int


def spec_of_dataset(folder: Path, options: DeployOptions, mesh_dir: Path | None) -> JobSpec:
    """The job spec a QDGP dataset was made with, with ``options`` as its ``deploy``.

    Raises:
        ValueError: the dataset was made without QDGP.
    """
    meta = read_metadata(Path(folder) / PLACEMENTS_FILE)
    qdgp = meta.get("qdgp")
    if not isinstance(qdgp, dict) or "options" not in qdgp:
        raise ValueError(f"{folder} was made without QDGP: deployment executes its pairs")
    return JobSpec(
        scenario=scenario_of(folder, mesh_dir),
        method=str(meta["method"]),
        budget=int(meta["budget"]),
        seed=int(meta["seed"]),
        qdgp=QdgpOptions.model_validate(qdgp["options"]),
        deploy=options,
    )


def deploy_folder(
    folder: Path,
    options: DeployOptions,
    *,
    grasp_dir: Path | None,
    mesh_dir: Path | None = None,
    on_episode: Callable[[int, int], None] | None = None,
) -> FolderDeployment:
    """Run a deployment of a dataset folder and write its ``deployments.parquet``.

    Args:
        folder: a dataset folder made with QDGP.
        options: the deployment (episodes, select, worlds, pick side).
        grasp_dir: the grasp cache (the pick-side job is cached there; None: in a
            temporary folder).
        mesh_dir: the store of uploaded meshes.
        on_episode: told ``(done, total)`` after every episode.

    Raises:
        ValueError: the dataset was made without QDGP.
        NoUsablePairsError: no placement has a pair usable from the pick table.
        PickSideMismatchError: the pick side's grasp archive is not the dataset's.
    """
    folder = Path(folder)
    spec = spec_of_dataset(folder, options, mesh_dir)
    meta = read_metadata(folder / PLACEMENTS_FILE)
    grasp_key = str((meta.get("qdgp") or {}).get("grasp_cache_key", ""))
    target = PairSource.from_folder(folder)
    with pick_side_dataset(
        spec, options, grasp_key=grasp_key, grasp_dir=grasp_dir, work_dir=None, mesh_dir=mesh_dir
    ) as pick_dir:
        pick = PairSource.from_folder(pick_dir)
    rng = np.random.default_rng(stage_seed(spec.seed, DEPLOY_SEED_KEY))
    plan = plan_deployment(target, pick, options, rng)
    from placeit.workers.pipeline.stages.deploy import (  # the stage's own row layout
        DeployStageResult,
        deploy_metadata,
        episode_inputs,
    )

    worlds = tuple(options.worlds)
    inputs = episode_inputs(plan, worlds)
    task = DeployTask(options)
    bench = DeployBench(resolve_scenario(spec.scenario_spec, mesh_dir=mesh_dir))
    parts: list[EpisodeResults] = []
    try:
        for i in range(len(inputs)):
            parts.append(bench.deploy_episodes(task, inputs.rows(slice(i, i + 1))))
            if on_episode is not None:
                on_episode(i + 1, len(inputs))
    finally:
        bench.close()
    results = EpisodeResults.concatenate(parts) if parts else EpisodeResults.empty()
    meta_out: dict[str, Any] = deploy_metadata(options, job_identity(pick_job_spec(spec, options)))
    result = DeployStageResult(plan, worlds, results, meta_out)
    table = deployments_table(result.rows(options.select))
    rates = outcome_rates(table)
    written = write_deployments(folder, table, {**meta_out, "outcomes": rates})
    logger.info(
        "deployment of %s: %d episodes",
        folder,
        len(table),
        extra={"action": "deploy_folder", "episodes": len(table)},
    )
    return FolderDeployment(written, rates, len(table))
