"""Assemble and write one dataset folder: placements, evaluations and their metadata."""

from __future__ import annotations

import importlib.metadata
import platform
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pyarrow as pa

from placeit.datasets.build import (
    CrossCheckColumns,
    EvaluationRows,
    evaluations_table,
    placements_table,
)
from placeit.datasets.files import WrittenFile, with_metadata, write_parquet_atomic
from placeit.datasets.qdgp import QdgpTables, grasps_table, pairs_table, valid_grasps_counts
from placeit.engine.search import EvaluationLog
from placeit.engine.stability import StabilityResults
from placeit.schemas.datasets import (
    EVALUATIONS_FILE,
    FRAMES_DOC,
    GRASP_PLACE_PAIRS_FILE,
    GRASPS_FILE,
    PLACEMENTS_FILE,
    SCHEMA_VERSION,
)
from placeit.schemas.jobs import RobustIn
from placeit.schemas.layout import DATASET_FILES

_PACKAGES = ("placeit", "pybullet", "mujoco", "numpy", "scipy", "trimesh", "ribs", "pyarrow")


def package_versions() -> dict[str, str]:
    """Versions of the packages a dataset's numbers depend on."""
    versions = {"python": platform.python_version()}
    for name in _PACKAGES:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = "unknown"
    return versions


def dataset_metadata(
    *,
    scenario: dict[str, object],
    sim: dict[str, object],
    dr: dict[str, object],
    search: dict[str, object],
    method: str,
    seed: int,
    budget: int,
    measure_box: np.ndarray,
    extra: dict[str, object] | None = None,
) -> dict[str, object]:
    """The JSON stored under the ``placeit`` key of every file's schema metadata."""
    return {
        "schema_version": SCHEMA_VERSION,
        "conventions": FRAMES_DOC,
        "quaternion_order": "xyzw",
        "units": "SI",
        "scenario": scenario,
        "sim": sim,
        "dr": dr,
        "search": search,
        "method": method,
        "seed": seed,
        "budget": budget,
        "measure_box": np.asarray(measure_box).tolist(),
        "versions": package_versions(),
        **(extra or {}),
    }


def write_dataset(
    out_dir: Path,
    *,
    scenario_name: str,
    method: str,
    seed: int,
    log: EvaluationLog,
    placements: np.ndarray,
    stability: StabilityResults | None,
    meta: dict[str, object],
    crosscheck: CrossCheckColumns | None = None,
    qdgp: QdgpTables | None = None,
    grasp_method: str | None = None,
    columns: Sequence[tuple[pa.Field, pa.Array]] = (),
    tables: Mapping[str, pa.Table] | None = None,
    robust_in: RobustIn = "search_engine",
) -> list[WrittenFile]:
    """Write ``placements.parquet`` and ``evaluations.parquet`` (and QDGP's) atomically.

    Args:
        out_dir: the dataset folder (created).
        scenario_name: scenario name column.
        method: method name column.
        seed: job seed column.
        log: every evaluation of the job.
        placements: (k,) eval indices of the placements (elites), sorted.
        stability: DR results of the k placements, or None when DR did not run.
        meta: from :func:`dataset_metadata`.
        crosscheck: the placements' other-engine columns (``mj_*`` or ``bt_*``), or None.
        qdgp: the QDGP stages' outcome (``grasps.parquet``,
            ``grasp_place_pairs.parquet``, ``valid_grasps``), or None.
        grasp_method: the grasp search's optimiser (the ``method`` of grasps.parquet).
        columns: more placements columns (field with its ``doc``, (k,) array), appended.
        tables: more files: name (``*.parquet``, not one of the engine's) → table.
        robust_in: what the placements' ``robust`` asks (see
            :func:`~placeit.datasets.build.placements_table`).

    Returns:
        The files, complete on disk (evaluations first, then the QDGP files and the
        other stages' tables, placements last).

    Raises:
        ValueError: a column's length or name, or a table's name, does not fit.
    """
    idx = np.asarray(placements, dtype=np.int64)
    if stability is not None and len(stability.robust) != len(idx):
        raise ValueError(f"{len(idx)} placements but DR results for {len(stability.robust)}")
    all_idx = np.arange(len(log), dtype=np.int64)
    evaluations = evaluations_table(
        EvaluationRows(scenario_name, method, seed, all_idx, log.genomes, log.drops, log.cells)
    )
    chosen = _take(log, idx)
    placements_tab = placements_table(
        EvaluationRows(
            scenario_name, method, seed, idx, chosen.genomes, chosen.drops, chosen.cells
        ),
        stability,
        crosscheck,
        None if qdgp is None else valid_grasps_counts(qdgp, idx),
        robust_in=robust_in,
    )
    for column_field, values in columns:
        if len(values) != len(idx) or column_field.name in placements_tab.column_names:
            raise ValueError(
                f"stage column {column_field.name!r}: {len(values)} values for {len(idx)} "
                "placements, or the name is taken"
            )
        placements_tab = placements_tab.append_column(column_field, values)
    tables = dict(tables or {})
    bad = [n for n in tables if n in DATASET_FILES or not n.endswith(".parquet") or "/" in n]
    if bad:
        raise ValueError(f"stage tables must be new *.parquet names in the folder, got {bad}")
    out_dir = Path(out_dir)
    files = [write_parquet_atomic(with_metadata(evaluations, meta), out_dir / EVALUATIONS_FILE)]
    if qdgp is not None:
        grasps = grasps_table(qdgp.grasps, method=grasp_method or "", seed=seed)
        files.append(write_parquet_atomic(with_metadata(grasps, meta), out_dir / GRASPS_FILE))
        files.append(
            write_parquet_atomic(
                with_metadata(pairs_table(qdgp), meta), out_dir / GRASP_PLACE_PAIRS_FILE
            )
        )
    for name, table in tables.items():
        files.append(write_parquet_atomic(with_metadata(table, meta), out_dir / name))
    files.append(
        write_parquet_atomic(with_metadata(placements_tab, meta), out_dir / PLACEMENTS_FILE)
    )
    return files


def _take(log: EvaluationLog, idx: np.ndarray) -> EvaluationLog:
    fields = type(log.drops).__dataclass_fields__
    drops = type(log.drops)(**{k: getattr(log.drops, k)[idx] for k in fields})
    return EvaluationLog(genomes=log.genomes[idx], drops=drops, cells=log.cells[idx])
