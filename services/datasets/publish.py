"""A finished job's dataset files: the one place a search outcome becomes Parquet.

Every executor's job goes through :func:`write_job_dataset` (via the job pipeline,
:mod:`placeit.workers.pipeline`), so their datasets agree bit for bit. It also writes
the job's dataset card (``README.md`` and ``meta/info.json``, :mod:`placeit.datasets.card`):
every job's dataset carries its card, and its callers need not write one.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa

from placeit.datasets.card import write_card
from placeit.datasets.dataset import dataset_metadata, write_dataset
from placeit.datasets.files import WrittenFile
from placeit.datasets.qdgp import QdgpTables
from placeit.engine.scene import ResolvedScenario
from placeit.engine.search import SearchOutcome
from placeit.engine.stability import StabilityResults
from placeit.schemas.jobs import JobSpec
from placeit.schemas.search import method_parts

if TYPE_CHECKING:
    from placeit.engine.crosscheck import CrossCheckResults

__all__ = ["SceneFacts", "crosscheck_metadata", "write_job_dataset"]


def crosscheck_metadata(engine: str) -> dict[str, object]:
    """What the dataset metadata says about a cross-check in ``engine`` (key ``crosscheck``).

    Args:
        engine: the engine that checked: ``mujoco`` (a Bullet job; its scene settings
            are recorded) or ``bullet`` (a MuJoCo job).

    Raises:
        ValueError: neither engine.
    """
    import dataclasses

    from placeit.engine.crosscheck import CrossCheckParams, crosscheck_columns, other_engine

    searched = other_engine(engine)
    names = {"mujoco": "MuJoCo", "bullet": "Bullet"}
    meta: dict[str, object] = {
        "engine": engine,
        "searched_in": searched,
        "what": f"each placement put at rest at its stored pose in {names[engine]} (the "
        "same convex parts, mass and friction), simulated 1 s, then DR-tested with the "
        f"same perturbation draws as the {names[searched]} DR stage",
        "stays": "moved at most 0.005 m and 5 degrees in 1 s",
        "columns": [*crosscheck_columns(engine), "engines_agree"],
        "params": dataclasses.asdict(CrossCheckParams.for_engine(engine)),
    }
    if engine == "mujoco":
        from placeit.engine.mujoco_scene import MujocoSettings

        meta["settings"] = dataclasses.asdict(MujocoSettings())
    return meta


@dataclass(frozen=True)
class SceneFacts:
    """What a dataset records about the simulated scene (from any evaluator).

    Attributes:
        measure_box: (2, 3) the box the position measures are normalised to (support
            frame, m).
        object_com: (3,) the object's centre of mass in its mesh frame, m.
    """

    measure_box: np.ndarray
    object_com: np.ndarray


def write_job_dataset(
    out_dir: Path,
    spec: JobSpec,
    resolved: ResolvedScenario,
    outcome: SearchOutcome,
    placements: np.ndarray,
    stability: StabilityResults | None,
    scene: SceneFacts,
    *,
    crosscheck: CrossCheckResults | None = None,
    qdgp: QdgpTables | None = None,
    columns: Sequence[tuple[pa.Field, pa.Array]] = (),
    tables: Mapping[str, pa.Table] | None = None,
    extra: dict[str, object] | None = None,
    dataset_id: str | None = None,
) -> list[WrittenFile]:
    """Write a finished job's ``evaluations.parquet`` and ``placements.parquet``, then its card.

    With ``qdgp``, also ``grasps.parquet`` and ``grasp_place_pairs.parquet``, the
    placements' ``valid_grasps``, and the metadata key ``qdgp`` (options, the hand frame
    convention, the grasp cache key, the stages' figures).

    Args:
        out_dir: the dataset folder (created; each file appears only when complete).
        spec: the resolved job spec.
        resolved: its scenario, meshes loaded.
        outcome: the search's outcome.
        placements: (k,) eval indices of the placements.
        stability: their DR results, or None when DR did not run.
        scene: measure box and object COM of the scene.
        crosscheck: the placements' check in the other engine, or None.
        qdgp: the QDGP stages' outcome, or None when QDGP did not run.
        columns: more ``placements.parquet`` columns from other stages: (field with
            its ``doc``, (k,) array) pairs, appended in this order.
        tables: more files from other stages: file name → table.
        extra: more metadata keys (stage facts).
        dataset_id: the catalogue id the dataset will be published under, for its card
            (None: a dataset outside a catalogue, e.g. ``placeit run``'s).

    Returns:
        The data files, complete on disk (the card's two files are not among them: the
        catalogue records the data files).

    Raises:
        OSError: a file could not be written (no partial file is visible).
    """
    scenario = resolved.spec
    optimizer_name, space_name = method_parts(spec.method)
    meta = dataset_metadata(
        scenario=resolved.metadata(),
        sim=scenario.sim.model_dump(),
        dr=scenario.dr.model_dump(),
        search={
            "optimizer": optimizer_name.value,
            "space": space_name.value,
            **spec.search.model_dump(),
        },
        method=spec.method.value,
        seed=spec.seed,
        budget=spec.budget,
        measure_box=scene.measure_box,
        extra={
            "object_com": np.asarray(scene.object_com).tolist(),
            "coverage": outcome.archive.coverage,
            "placements_are": spec.placements,
            "dr_applied": stability is not None,
            "robust_in": spec.robust_rule,
            "crosscheck": None if crosscheck is None else crosscheck_metadata(crosscheck.engine),
            "qdgp": None if qdgp is None else qdgp.metadata,
            "scenario_spec": scenario.model_dump(mode="json"),
            **(extra or {}),
        },
    )
    files = write_dataset(
        out_dir,
        scenario_name=scenario.name,
        method=spec.method.value,
        seed=spec.seed,
        log=outcome.log,
        placements=placements,
        stability=stability,
        meta=meta,
        crosscheck=None if crosscheck is None else crosscheck.columns(),
        qdgp=qdgp,
        grasp_method=None if spec.qdgp is None else spec.qdgp.grasp_method.value,
        columns=columns,
        tables=tables or {},
        robust_in=spec.robust_rule,
    )
    write_card(out_dir, dataset_id=dataset_id)  # the card describes the files just written
    return files
