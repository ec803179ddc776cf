"""The pick side of a deployment: the object's own table-top job, cached per object.

An episode starts with the object at rest on the pick table (the built-in 0.6 m
table, :mod:`placeit.engine.deploy.cell`) at one of its robust table-top placements,
held with a grasp valid there too. Those come from a *pick-side job*: the job's
object on the built-in table, a small search, DR and QDGP pairs with the **same grasp
archive** as the job (same object, hand, grasp options and seed, so the same grasp
cache key; checked). It is the pipeline itself (:func:`~placeit.workers.pipeline.run_job`
on a derived :class:`~placeit.schemas.jobs.JobSpec`), run in this process.

It is cached like the grasp search: in ``<grasp_dir>/pick-<key>/`` (shared by every job
whose object, grasp options, pick options and seed agree; ``key`` = the pick job's
identity), under the same folder lock; without a grasp cache, in the job's working
folder (``<work_dir>/pick/``). The folder holds ``dataset/`` (the finished pick job,
renamed into place once complete: its presence *is* the cached result) and ``work/``
(its checkpoints while it runs, so an interrupted pick job resumes).
"""

from __future__ import annotations

import contextlib
import logging
import shutil
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path

from placeit.datasets.files import read_metadata
from placeit.schemas.datasets import PLACEMENTS_FILE
from placeit.schemas.deploy import DeployOptions
from placeit.schemas.jobs import JobSpec
from placeit.schemas.scenario import ScenarioSpec
from placeit.workers.checkpoints import job_identity
from placeit.workers.qdgp import grasp_cache_lock

__all__ = [
    "PICK_SCENARIO_NAME",
    "PickSideMismatchError",
    "pick_job_spec",
    "pick_scenario",
    "pick_side_dataset",
]

logger = logging.getLogger(__name__)

PICK_SCENARIO_NAME = "pick-table"
"""The name of every pick-side scenario (the object is in its spec; the name is not)."""


class PickSideMismatchError(RuntimeError):
    """The pick-side job's grasps are not the job's (another grasp cache key)."""


def pick_scenario(scenario: ScenarioSpec) -> ScenarioSpec:
    """The pick side of ``scenario``: its object, simulation and DR on the built-in table.

    Args:
        scenario: the job's (resolved) scenario.

    Returns:
        The same object on ``{builtin: table}`` at the identity pose.
    """
    data = scenario.model_dump(mode="json")
    data["name"] = PICK_SCENARIO_NAME
    data["description"] = "The job's object on the pick table (the built-in 0.6 m table)."
    data["support"] = {"builtin": "table"}
    return ScenarioSpec.model_validate(data)


def pick_job_spec(spec: JobSpec, options: DeployOptions) -> JobSpec:
    """The pick-side job of a deploying job: a small search, DR, pairs with its grasps.

    The seed and the QDGP grasp options are the job's, so the grasp search (and its
    cache key) is the same; only ``max_placements`` (the pick placements paired) is
    the deployment's.

    Raises:
        ValueError: the job has no QDGP options, or is not resolved.
    """
    if spec.qdgp is None:
        raise ValueError("a deployment needs the job's QDGP options (qdgp)")
    qdgp = spec.qdgp.model_copy(update={"max_placements": options.pick_placements})
    return JobSpec(
        scenario=pick_scenario(spec.scenario_spec),
        method=options.pick_method,
        budget=options.pick_budget,
        seed=spec.seed,
        dr={"trials": options.pick_dr_trials},
        qdgp=qdgp,
        crosscheck=False,
        report=False,
        deploy=None,
        scenario_ref=PICK_SCENARIO_NAME,
    )


def _grasp_key(dataset: Path) -> str:
    qdgp = read_metadata(dataset / PLACEMENTS_FILE).get("qdgp") or {}
    return str(qdgp.get("grasp_cache_key", "")) if isinstance(qdgp, dict) else ""


@contextlib.contextmanager
def _pick_folder(
    grasp_dir: Path | None,
    work_dir: Path | None,
    key: str,
    identity: dict[str, object],
    should_cancel: Callable[[], bool],
) -> Iterator[Path]:
    """The pick job's folder, held (locked) while it is used."""
    if grasp_dir is not None:
        with grasp_cache_lock(Path(grasp_dir) / f"pick-{key}", identity, should_cancel) as ckpt:
            yield ckpt.parent
    elif work_dir is not None:
        folder = Path(work_dir) / "pick"
        folder.mkdir(parents=True, exist_ok=True)
        yield folder
    else:
        with tempfile.TemporaryDirectory(prefix="placeit-pick-") as tmp:
            yield Path(tmp)


@contextlib.contextmanager
def pick_side_dataset(
    spec: JobSpec,
    options: DeployOptions,
    *,
    grasp_key: str,
    grasp_dir: Path | None,
    work_dir: Path | None,
    mesh_dir: Path | None,
    should_cancel: Callable[[], bool] | None = None,
) -> Iterator[Path]:
    """The pick-side job's dataset folder (run now unless cached), held while in use.

    Args:
        spec: the deploying job's resolved spec.
        options: its deployment options.
        grasp_key: the job's grasp cache key (the pick job's must be the same).
        grasp_dir: the grasp cache (None: the job's working folder, else a temporary
            folder removed at the end).
        work_dir: the job's working folder.
        mesh_dir: the store of uploaded meshes.
        should_cancel: polled while waiting for the cache and while the pick job runs.

    Yields:
        The pick job's dataset folder (``placements.parquet``, the QDGP files).

    Raises:
        PickSideMismatchError: the pick job's grasp cache key is not ``grasp_key``.
        JobCancelled: a cancel while the pick job ran (its checkpoints are kept).
        InterruptedError: a cancel while waiting for the cache.
    """
    from placeit.workers.executors import LocalExecutor  # the executors import the pipeline
    from placeit.workers.pipeline import JobContext

    cancel = should_cancel or (lambda: False)
    pick = pick_job_spec(spec, options)
    key = job_identity(pick)
    identity = {"pick_job": pick.to_catalogue()}
    with _pick_folder(grasp_dir, work_dir, key, identity, cancel) as folder:
        dataset = folder / "dataset"
        if not (dataset / PLACEMENTS_FILE).is_file():
            partial = folder / "dataset.partial"
            if partial.exists():
                shutil.rmtree(partial)
            logger.info(
                "pick-side job %s", key[:12], extra={"action": "deploy_pick_job", "key": key}
            )
            job = JobContext(
                spec=pick,
                out_dir=partial,
                work_dir=folder / "work",
                mesh_dir=mesh_dir,
                grasp_dir=Path(grasp_dir) if grasp_dir is not None else folder / "grasps",
                should_cancel=cancel,
            )
            LocalExecutor(processes=1).run(job)
            partial.replace(dataset)
            shutil.rmtree(folder / "work", ignore_errors=True)
        found = _grasp_key(dataset)
        if found != grasp_key:
            raise PickSideMismatchError(
                f"the pick-side job's grasp archive ({found[:12] or 'none'}) is not the job's "
                f"({grasp_key[:12]}): its grasp ids would not match"
            )
        yield dataset
