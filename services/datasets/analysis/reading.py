"""Reading a dataset folder or bundle for the analysis: its files, metadata and scenario."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from placeit.schemas.datasets import (
    METADATA_KEY,
    PLACEMENTS_FILE,
)
from placeit.schemas.scenario import ScenarioSpec


class AnalysisError(ValueError):
    """A dataset that cannot be analysed, with a message that says how to fix it."""


BUNDLE_SCENARIO = "scenario.yaml"
"""A bundle's scenario file, its mesh paths relative to the bundle
(:mod:`placeit.datasets.bundle`)."""


def data_file(dataset_dir: str | Path, name: str) -> Path:
    """A data file of a dataset folder (``<folder>/<name>``) or bundle (``data/<name>``)."""
    folder = Path(dataset_dir)
    bundled = folder / "data" / name
    return bundled if not (folder / name).is_file() and bundled.is_file() else folder / name


def read_metadata(dataset_dir: str | Path) -> dict[str, Any]:
    """The JSON metadata (schema key ``placeit``) of a dataset's placements file.

    Raises:
        AnalysisError: no ``placements.parquet`` or no ``placeit`` metadata in it.
    """
    path = data_file(dataset_dir, PLACEMENTS_FILE)
    if not path.is_file():
        raise AnalysisError(
            f"{dataset_dir}: no {PLACEMENTS_FILE}; give a dataset folder (what `placeit run` "
            "or `placeit export` writes)"
        )
    raw = (pq.read_schema(path).metadata or {}).get(METADATA_KEY)
    if raw is None:
        raise AnalysisError(f"{path}: no '{METADATA_KEY.decode()}' schema metadata")
    return json.loads(raw)


_BUILTIN_SOURCE = re.compile(r"^builtin:([A-Za-z0-9_\-]+)")


def scenario_of(dataset_dir: str | Path, mesh_dir: Path | None = None) -> ScenarioSpec:
    """The scenario a dataset was made with.

    A bundle's own ``scenario.yaml`` first (its meshes travel with it, under relative
    paths); then the full ``scenario_spec`` the job pipeline records in the metadata;
    for older datasets it rebuilds the spec from ``scenario`` (mesh sources, scale,
    mass, friction, support pose, measure resolution, and the ``sim`` / ``dr``
    parameters) when both meshes are built-ins.

    Args:
        dataset_dir: the dataset folder.
        mesh_dir: uploaded-mesh store; only checked to give a better error (resolve
            the returned spec with the same ``mesh_dir``).

    Raises:
        AnalysisError: the metadata holds neither a ``scenario_spec`` nor built-in mesh
            sources (the message says what to pass instead).
    """
    bundled = Path(dataset_dir) / BUNDLE_SCENARIO
    if bundled.is_file():
        try:
            return ScenarioSpec.from_yaml(bundled)
        except (ValueError, OSError) as exc:
            raise AnalysisError(f"{bundled}: {exc}") from exc
    meta = read_metadata(dataset_dir)
    if "scenario_spec" in meta:
        return ScenarioSpec.model_validate(meta["scenario_spec"])
    scenario = meta.get("scenario")
    if not isinstance(scenario, dict):
        raise AnalysisError(f"{dataset_dir}: the metadata has no 'scenario' record")
    parts: dict[str, dict[str, Any]] = {}
    for role in ("object", "support"):
        info = scenario.get(role, {})
        match = _BUILTIN_SOURCE.match(str(info.get("source", "")))
        if match is None:
            hint = " (or pass mesh_dir)" if mesh_dir is None else ""
            raise AnalysisError(
                f"{dataset_dir}: the {role} mesh is {info.get('source')!r}, not a built-in, "
                "and this dataset predates the 'scenario_spec' metadata: re-run the job, or "
                f"give the scenario (YAML or ScenarioSpec) explicitly{hint}"
            )
        part: dict[str, Any] = {"builtin": match.group(1), "scale": info.get("scale", 1.0)}
        if "friction" in info:
            part["friction"] = info["friction"]
        if role == "object" and "mass_kg" in info:
            part["mass"] = info["mass_kg"]
        if role == "support" and "pose" in info:
            part["pose"] = info["pose"]
        parts[role] = part
    fields: dict[str, Any] = {"name": scenario.get("name", "scenario"), **parts}
    if "measure_resolution" in scenario:
        fields["measure_resolution"] = tuple(scenario["measure_resolution"])
    for key in ("sim", "dr"):
        if isinstance(meta.get(key), dict):
            fields[key] = meta[key]
    return ScenarioSpec.model_validate(fields)


def column_array(table: pa.Table, name: str, dtype: type, fill: float | bool) -> np.ndarray:
    """A column of a Parquet table as a numpy array of ``dtype``, nulls replaced by ``fill``."""
    col = table.column(name)
    return np.asarray(col.fill_null(fill).to_numpy(zero_copy_only=False), dtype=dtype)
