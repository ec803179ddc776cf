"""The coverage curve: the measurement archive's coverage against evaluations (paper Fig. 5)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq

from placeit.datasets.analysis.placements import floats
from placeit.datasets.analysis.reading import AnalysisError, column_array, data_file, read_metadata
from placeit.schemas.datasets import (
    EVALUATIONS_FILE,
)


@dataclass(frozen=True)
class CoverageCurve:
    """Coverage of the fixed measurement archive against evaluations.

    Attributes:
        label: method and seed, for a legend.
        method: the search method.
        evaluations: (k,) evaluation counts (1-based, increasing, the last is all).
        coverage: (k,) share of the archive's cells holding a success after that many.
        cells: cells of the measurement archive.
        filled: cells filled at the end.
        total_evaluations: evaluations of the job.
    """

    label: str
    method: str
    evaluations: np.ndarray
    coverage: np.ndarray
    cells: int
    filled: int
    total_evaluations: int

    @property
    def final(self) -> float:
        """Coverage after the last evaluation."""
        return self.filled / self.cells if self.cells else 0.0

    def at(self, evaluations: int) -> float:
        """Coverage after ``evaluations`` evaluations (step interpolation)."""
        i = int(np.searchsorted(self.evaluations, evaluations, side="right")) - 1
        return float(self.coverage[i]) if i >= 0 else 0.0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {
            "label": self.label,
            "method": self.method,
            "cells": self.cells,
            "filled": self.filled,
            "final": self.final,
            "total_evaluations": self.total_evaluations,
            "evaluations": self.evaluations.tolist(),
            "coverage": floats(self.coverage),
        }


def coverage_curve(dataset_dir: str | Path, *, points: int = 500) -> CoverageCurve:
    """Coverage against evaluations from ``evaluations.parquet``.

    A cell of the scenario's fixed measurement archive is covered from the first
    successful evaluation whose final pose falls in it (docs/design.md §5); every
    evaluation counts, whatever its status.

    Args:
        dataset_dir: the dataset folder.
        points: at most this many points (evenly spaced in evaluations, the last one
            always included).

    Raises:
        AnalysisError: no ``evaluations.parquet``, or no measure resolution recorded.
    """
    path = data_file(dataset_dir, EVALUATIONS_FILE)
    if not path.is_file():
        raise AnalysisError(f"{dataset_dir}: no {EVALUATIONS_FILE}")
    meta = read_metadata(dataset_dir)
    resolution = meta.get("scenario", {}).get("measure_resolution")
    if not resolution:
        raise AnalysisError(f"{dataset_dir}: the metadata has no scenario.measure_resolution")
    cells = int(np.prod(resolution))
    table = pq.read_table(path, columns=["eval_index", "cell", "status"])
    order = np.argsort(column_array(table, "eval_index", np.int64, -1), kind="stable")
    cell = column_array(table, "cell", np.int64, -1)[order]
    success = np.asarray(table.column("status").to_numpy(zero_copy_only=False) == "success")[order]
    n = len(cell)
    new = np.zeros(n, dtype=bool)
    rows = np.flatnonzero(success & (cell >= 0))
    if len(rows):
        _, first = np.unique(cell[rows], return_index=True)
        new[rows[first]] = True
    filled = np.cumsum(new)
    steps = (
        np.unique(np.linspace(1, n, min(points, n)).round().astype(np.int64))
        if n
        else np.zeros(0, np.int64)
    )
    method = str(meta.get("method", "?"))
    return CoverageCurve(
        label=f"{method} seed {meta.get('seed', '?')}",
        method=method,
        evaluations=steps,
        coverage=filled[steps - 1] / cells if n else np.zeros(0),
        cells=cells,
        filled=int(filled[-1]) if n else 0,
        total_evaluations=n,
    )
