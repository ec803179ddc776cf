"""The placements of one or more datasets as named arrays (:class:`PlacementSet`)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
from scipy.spatial.transform import Rotation

from placeit.datasets.analysis.reading import AnalysisError, column_array, data_file, read_metadata
from placeit.schemas.datasets import (
    PLACEMENTS_FILE,
)

#: Columns the cross-check (``mj_*`` of a Bullet job, ``bt_*`` of a MuJoCo one) and
#: grasp stages add to placements (docs/design.md §9).
OPTIONAL_COLUMNS = (
    "valid_grasps", "mj_stays", "mj_robust", "bt_stays", "bt_robust", "engines_agree",
)  # fmt: skip


@dataclass(frozen=True)
class PlacementSet:
    """Placements of one or more datasets of one scenario, as named arrays.

    Attributes:
        position: (n, 3) object frame in the support frame, m.
        quat: (n, 4) its orientation, x, y, z, w.
        fitness: (n,) −σ.
        variance: (n,) σ, m² + rad².
        robust: (n,) DR label (False where DR did not run; see ``dr_ran``).
        dr_ran: (n,) whether the DR label exists.
        dr_variance_mean: (n,) mean σ_DR (NaN where DR did not run), m² + rad².
        eval_index: (n,) index of the evaluation in its job.
        seed: (n,) job seed.
        dataset: (n,) index into ``sources``.
        sources: the dataset folders.
        extra: optional columns present in every file (``OPTIONAL_COLUMNS``), (n,) each.
    """

    position: np.ndarray
    quat: np.ndarray
    fitness: np.ndarray
    variance: np.ndarray
    robust: np.ndarray
    dr_ran: np.ndarray
    dr_variance_mean: np.ndarray
    eval_index: np.ndarray
    seed: np.ndarray
    dataset: np.ndarray
    sources: tuple[str, ...]
    extra: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.fitness)

    @classmethod
    def from_poses(
        cls,
        position: np.ndarray,
        quat: np.ndarray,
        fitness: np.ndarray,
        *,
        robust: np.ndarray | None = None,
        dr_variance_mean: np.ndarray | None = None,
    ) -> PlacementSet:
        """Placements from arrays (n, 3), (n, 4), (n,): e.g. poses made in code."""
        position = np.asarray(position, dtype=np.float64).reshape(-1, 3)
        n = len(position)
        dr = robust is not None
        return cls(
            position=position,
            quat=np.asarray(quat, dtype=np.float64).reshape(n, 4),
            fitness=np.asarray(fitness, dtype=np.float64).reshape(n),
            variance=-np.asarray(fitness, dtype=np.float64).reshape(n),
            robust=np.asarray(robust, dtype=bool) if dr else np.zeros(n, dtype=bool),
            dr_ran=np.full(n, dr),
            dr_variance_mean=(
                np.asarray(dr_variance_mean, dtype=np.float64)
                if dr_variance_mean is not None
                else np.full(n, math.nan)
            ),
            eval_index=np.arange(n, dtype=np.int64),
            seed=np.zeros(n, dtype=np.int64),
            dataset=np.zeros(n, dtype=np.int64),
            sources=("<memory>",),
        )

    @property
    def rotation(self) -> Rotation:
        """The n orientations."""
        return Rotation.from_quat(self.quat) if len(self) else Rotation.identity(0)

    def subset(self, rows: np.ndarray) -> PlacementSet:
        """The placements selected by a boolean mask or an index array."""
        take = {
            k: getattr(self, k)[rows]
            for k in (
                "position",
                "quat",
                "fitness",
                "variance",
                "robust",
                "dr_ran",
                "dr_variance_mean",
                "eval_index",
                "seed",
                "dataset",
            )
        }
        return PlacementSet(
            **take, sources=self.sources, extra={k: v[rows] for k, v in self.extra.items()}
        )

    def pose_dicts(self, rows: Sequence[int] | np.ndarray) -> list[dict[str, Any]]:
        """JSON-ready poses of some rows (dataset, seed, eval_index, position, quat, σ_DR)."""
        out = []
        for i in np.asarray(rows, dtype=np.int64):
            out.append(
                {
                    "row": int(i),
                    "dataset": self.sources[int(self.dataset[i])],
                    "seed": int(self.seed[i]),
                    "eval_index": int(self.eval_index[i]),
                    "position": floats(self.position[i]),
                    "quat": floats(self.quat[i]),
                    "fitness": float(self.fitness[i]),
                    "robust": bool(self.robust[i]) if self.dr_ran[i] else None,
                    "dr_variance_mean": float_or_none(self.dr_variance_mean[i]),
                }
            )
        return out


def load_placements(dataset_dirs: str | Path | Sequence[str | Path]) -> PlacementSet:
    """Read (and pool) the placements of datasets of one scenario.

    Args:
        dataset_dirs: one dataset folder or several (e.g. several seeds).

    Raises:
        AnalysisError: a folder is not a dataset, or the datasets' meshes differ.
    """
    dirs = [dataset_dirs] if isinstance(dataset_dirs, str | Path) else list(dataset_dirs)
    if not dirs:
        raise AnalysisError("give at least one dataset folder")
    parts: list[dict[str, np.ndarray]] = []
    identity: tuple[str, str] | None = None
    tables = []
    for k, folder in enumerate(dirs):
        meta = read_metadata(folder)
        scen = meta.get("scenario", {})
        ident = (
            str(scen.get("object", {}).get("sha256")),
            str(scen.get("support", {}).get("sha256")),
        )
        if identity is None:
            identity = ident
        elif ident != identity:
            raise AnalysisError(
                f"{folder}: its meshes differ from {dirs[0]}'s; pool only datasets of one scenario"
            )
        table = pq.read_table(data_file(folder, PLACEMENTS_FILE))
        tables.append(table)
        n = table.num_rows
        parts.append(
            {
                "position": np.stack(
                    [column_array(table, f"pos_{a}", np.float64, math.nan) for a in "xyz"], axis=1
                ).reshape(n, 3),
                "quat": np.stack(
                    [column_array(table, f"quat_{a}", np.float64, math.nan) for a in "xyzw"], axis=1
                ).reshape(n, 4),
                "fitness": column_array(table, "fitness", np.float64, math.nan),
                "variance": column_array(table, "variance", np.float64, math.nan),
                "robust": column_array(table, "robust", bool, False),
                "dr_ran": np.asarray(table.column("robust").is_valid().to_numpy(), dtype=bool),
                "dr_variance_mean": column_array(table, "dr_variance_mean", np.float64, math.nan),
                "eval_index": column_array(table, "eval_index", np.int64, -1),
                "seed": column_array(table, "seed", np.int64, -1),
                "dataset": np.full(n, k, dtype=np.int64),
            }
        )
    names = [c for c in OPTIONAL_COLUMNS if all(c in t.column_names for t in tables)]
    extra: dict[str, np.ndarray] = {}
    for c in names:
        values = [t.column(c).to_numpy(zero_copy_only=False) for t in tables]
        extra[c] = np.concatenate(values) if values else np.zeros(0)
    merged = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    return PlacementSet(**merged, sources=tuple(str(d) for d in dirs), extra=extra)


def floats(values: np.ndarray) -> list[float | None]:
    """JSON-ready floats of an array (flattened), non-finite values as None."""
    return [float_or_none(v) for v in np.asarray(values, dtype=np.float64).ravel()]


def float_or_none(value: float) -> float | None:
    """A JSON-ready float: the value, or None when it is not finite."""
    v = float(value)
    return v if math.isfinite(v) else None
