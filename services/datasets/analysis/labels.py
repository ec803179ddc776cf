"""The placements' labels: edge pose, pose mode and COM height, computed once and stored.

The ``labels`` job stage computes them (:func:`placement_labels`) and writes them as the
``placements.parquet`` columns ``edge``, ``mode`` and ``com_height``
(:data:`placeit.schemas.datasets.LABEL_FIELDS`, docs/design.md §6e); the report reads
them back (:func:`dataset_labels`) rather than finding them again, and computes them
only for a dataset written before they existed.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from placeit.datasets.analysis.modes import PoseModes, placement_modes
from placeit.datasets.analysis.placements import PlacementSet
from placeit.datasets.analysis.reading import data_file
from placeit.datasets.analysis.scene import SceneGeometry
from placeit.schemas.datasets import LABEL_FIELDS, PLACEMENTS_FILE

__all__ = [
    "LABEL_COLUMNS",
    "PlacementLabels",
    "dataset_labels",
    "has_stored_labels",
    "placement_labels",
    "stored_labels",
]

LABEL_COLUMNS: tuple[str, ...] = tuple(f.name for f in LABEL_FIELDS)
"""The columns' names: ``edge``, ``mode``, ``com_height``."""


@dataclass(frozen=True)
class PlacementLabels:
    """The labels of n placements.

    Attributes:
        edge: (n,) bool, edge poses (:func:`~placeit.datasets.analysis.scene.edge_mask`).
        mode: (n,) int32, pose mode (:func:`placement_modes`'s index; -1: none).
        com_height: (n,) float64, COM height above the support surface
            (:func:`~placeit.datasets.analysis.scene.com_heights`), m.
    """

    edge: np.ndarray
    mode: np.ndarray
    com_height: np.ndarray

    def __len__(self) -> int:
        return len(self.edge)

    def columns(self) -> tuple[tuple[pa.Field, pa.Array], ...]:
        """The three ``placements.parquet`` columns, each field with its ``doc``."""
        edge, mode, height = LABEL_FIELDS
        return (
            (edge, pa.array(np.asarray(self.edge, dtype=bool), type=pa.bool_())),
            (mode, pa.array(np.asarray(self.mode, dtype=np.int32), type=pa.int32())),
            (height, pa.array(np.asarray(self.com_height, dtype=np.float64), type=pa.float64())),
        )

    def modes(
        self, placements: PlacementSet, scene: SceneGeometry, *, rng: np.random.Generator
    ) -> PoseModes:
        """The pose modes these labels number, described (:func:`placement_modes`)."""
        return placement_modes(placements, scene, rng=rng, labels=self.mode, edge=self.edge)


def placement_labels(placements: PlacementSet, scene: SceneGeometry) -> PlacementLabels:
    """The labels of the placements (the report's edge rule and pose modes). Deterministic."""
    modes = placement_modes(placements, scene, samples=0)
    return PlacementLabels(
        edge=modes.edge.astype(bool),
        mode=modes.labels.astype(np.int32),
        com_height=modes.com_height.astype(np.float64),
    )


def has_stored_labels(dataset_dir: str | Path) -> bool:
    """Whether the dataset's ``placements.parquet`` has the label columns."""
    names = pq.read_schema(data_file(Path(dataset_dir), PLACEMENTS_FILE)).names
    return all(c in names for c in LABEL_COLUMNS)


def stored_labels(dataset_dir: str | Path) -> PlacementLabels:
    """The label columns of a dataset's ``placements.parquet``.

    Raises:
        AnalysisError: the folder is not a dataset.
        KeyError: the placements have no label columns (a dataset older than them).
    """
    path = data_file(Path(dataset_dir), PLACEMENTS_FILE)
    names = pq.read_schema(path).names
    missing = [c for c in LABEL_COLUMNS if c not in names]
    if missing:
        raise KeyError(f"{path} has no label columns {missing} (written before schema 1.3)")
    table = pq.read_table(path, columns=list(LABEL_COLUMNS))
    return PlacementLabels(
        edge=np.asarray(table["edge"].to_numpy(zero_copy_only=False), dtype=bool),
        mode=np.asarray(table["mode"].to_numpy(zero_copy_only=False), dtype=np.int32),
        com_height=np.asarray(table["com_height"].to_numpy(zero_copy_only=False), np.float64),
    )


def dataset_labels(
    dataset_dir: str | Path, placements: PlacementSet, scene: SceneGeometry
) -> PlacementLabels:
    """The dataset's stored labels, or (a dataset older than them) computed now.

    Args:
        dataset_dir: the dataset folder.
        placements: its placements (:func:`load_placements` of the folder alone).
        scene: its scene.

    Raises:
        ValueError: the stored labels are not one per placement.
    """
    if not has_stored_labels(dataset_dir):
        return placement_labels(placements, scene)
    labels = stored_labels(dataset_dir)
    if len(labels) != len(placements):
        raise ValueError(
            f"{dataset_dir}: {len(labels)} stored labels for {len(placements)} placements"
        )
    return labels
