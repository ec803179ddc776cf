"""The QDGP files of a dataset: ``grasps.parquet`` and ``grasp_place_pairs.parquet``.

A job with ``qdgp`` adds (schemas in :mod:`placeit.schemas.datasets`):

* ``grasps.parquet`` — the grasps paired with the placements: the grasp search's
  elites (the best successful grasp of each grasp-archive cell), the hand frame in
  the object mesh frame once the fingers closed;
* ``grasp_place_pairs.parquet`` — every (placement, grasp) pair checked: the hand in
  the support frame, the pre-place pose, the checks and ``valid``;
* ``valid_grasps`` in ``placements.parquet`` — valid pairs of the placement (null for
  a placement that was not paired, or when QDGP did not run).

:class:`QdgpTables` is what the pipeline hands over; :func:`grasps_table`,
:func:`pairs_table` and :func:`valid_grasps_counts` build the columns.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pyarrow as pa

from placeit.engine.grasping import GraspResults, PairResults
from placeit.engine.records import RowRecords
from placeit.schemas.datasets import GRASP_PLACE_PAIRS_SCHEMA, GRASPS_SCHEMA

__all__ = [
    "GraspSet",
    "QdgpTables",
    "grasps_table",
    "pairs_table",
    "valid_grasps_counts",
]


@dataclass(frozen=True)
class GraspSet(RowRecords):
    """The grasps a job pairs with its placements: the grasp search's elites.

    Attributes:
        grasp_id: (g,) int64 grasp evaluation index in the grasp search (the id in
            ``grasps.parquet`` and ``grasp_place_pairs.parquet``).
        hand_pos: (g, 3) held grasps, hand frame in the object frame, m.
        hand_quat: (g, 4) their orientations ``x, y, z, w``.
        finger_width: (g,) openings at the grasp, m.
        robustness: (g,) share of the K perturbations that also hold.
        fitness: (g,) the search's fitness (the robustness).
        measures: (g, 5) the grasp measures.
        cells: (g,) their grasp-archive cells.
    """

    grasp_id: np.ndarray
    hand_pos: np.ndarray
    hand_quat: np.ndarray
    finger_width: np.ndarray
    robustness: np.ndarray
    fitness: np.ndarray
    measures: np.ndarray
    cells: np.ndarray

    @staticmethod
    def of(results: GraspResults, cells: np.ndarray, index: np.ndarray) -> GraspSet:
        """The grasps at eval indices ``index`` of a grasp search's log."""
        idx = np.asarray(index, dtype=np.int64)
        return GraspSet(
            grasp_id=idx,
            hand_pos=np.asarray(results.hand_pos[idx], dtype=np.float64).reshape(-1, 3),
            hand_quat=np.asarray(results.hand_quat[idx], dtype=np.float64).reshape(-1, 4),
            finger_width=np.asarray(results.finger_width[idx], dtype=np.float64),
            robustness=np.asarray(results.robustness[idx], dtype=np.float64),
            fitness=np.asarray(results.fitness[idx], dtype=np.float64),
            measures=np.asarray(results.measures[idx], dtype=np.float64).reshape(-1, 5),
            cells=np.asarray(cells[idx], dtype=np.int64),
        )


@dataclass(frozen=True)
class QdgpTables:
    """What the QDGP stages of a job produced, for the dataset.

    Attributes:
        grasps: the grasps paired with the placements.
        pair_eval_index: (m,) int64 eval index of each pair's placement.
        pair_grasp_id: (m,) int64 grasp id of each pair.
        pairs: the m pairs' checks.
        pair_robust: (m,) the DR label of each pair's placement (None: DR did not run).
        validated: (k,) indices of the placements that were paired (into the dataset's
            placements), in pairing order.
        metadata: the ``qdgp`` key of the dataset metadata (options, hand frame
            convention, grasp cache key, the stages' figures): deterministic, the same
            however the job ran.
        run: how this attempt ran the stages (grasp evaluations made, from the cache,
            seconds): for the job summary, not written to the files.
    """

    grasps: GraspSet
    pair_eval_index: np.ndarray
    pair_grasp_id: np.ndarray
    pairs: PairResults
    pair_robust: np.ndarray | None
    validated: np.ndarray
    metadata: dict[str, Any] = field(default_factory=dict)
    run: dict[str, Any] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        """The figures a job summary reports (JSON-ready)."""
        valid = np.asarray(self.pairs.valid, dtype=bool)
        released = np.isfinite(np.asarray(self.pairs.release_pos_error, dtype=np.float64))
        out: dict[str, Any] = {
            **{f"grasp_{k}": v for k, v in self.metadata.get("grasp_search", {}).items()},
            **self.run,
            "grasps": len(self.grasps),
            "placements_paired": len(self.validated),
            "pairs_checked": len(valid),
            "releases_simulated": int(released.sum()),
            "valid_pairs": int(valid.sum()),
            "valid_share": float(valid.sum() / released.sum()) if released.any() else None,
            "valid_share_of_candidates": float(valid.mean()) if len(valid) else None,
            "placements_with_a_valid_pair": len(np.unique(self.pair_eval_index[valid])),
        }
        if self.pair_robust is not None:
            robust = np.asarray(self.pair_robust, dtype=bool)
            for name, mask in (("robust", robust), ("non_robust", ~robust)):
                tried = released & mask
                out[f"valid_share_{name}"] = (
                    float((valid & mask).sum() / tried.sum()) if tried.any() else None
                )
        return out


def _xyz(prefix: str, values: np.ndarray) -> dict[str, pa.Array]:
    return {f"{prefix}_{a}": pa.array(values[:, k]) for k, a in enumerate("xyz")}


def _xyzw(prefix: str, values: np.ndarray) -> dict[str, pa.Array]:
    return {f"{prefix}_{a}": pa.array(values[:, k]) for k, a in enumerate("xyzw")}


def grasps_table(grasps: GraspSet, *, method: str, seed: int) -> pa.Table:
    """``grasps.parquet`` (``GRASPS_SCHEMA``): one row per grasp.

    Args:
        grasps: the grasps.
        method: the grasp search's optimiser.
        seed: the job seed.
    """
    g = len(grasps)
    cols: dict[str, pa.Array] = {
        "grasp_id": pa.array(grasps.grasp_id.astype(np.int64)),
        **_xyz("hand_pos", grasps.hand_pos),
        **_xyzw("hand_quat", grasps.hand_quat),
        "finger_width": pa.array(grasps.finger_width),
        "fitness": pa.array(grasps.fitness),
        "robustness": pa.array(grasps.robustness),
        **{f"m{k}": pa.array(grasps.measures[:, k]) for k in range(grasps.measures.shape[1])},
        "method": pa.array([method] * g, pa.string()),
        "seed": pa.array(np.full(g, seed, dtype=np.int64)),
    }
    return pa.Table.from_pydict(cols, schema=GRASPS_SCHEMA)


def pairs_table(tables: QdgpTables) -> pa.Table:
    """``grasp_place_pairs.parquet`` (``GRASP_PLACE_PAIRS_SCHEMA``): every pair checked."""
    r = tables.pairs
    m = len(r)
    pos_err = np.asarray(r.release_pos_error, dtype=np.float64)
    rot_err = np.asarray(r.release_rot_error, dtype=np.float64)
    robust = (
        pa.nulls(m, pa.bool_())
        if tables.pair_robust is None
        else pa.array(np.asarray(tables.pair_robust, dtype=bool))
    )
    cols: dict[str, pa.Array] = {
        "eval_index": pa.array(np.asarray(tables.pair_eval_index, dtype=np.int64)),
        "grasp_id": pa.array(np.asarray(tables.pair_grasp_id, dtype=np.int64)),
        **_xyz("hand_pos", np.asarray(r.hand_pos).reshape(-1, 3)),
        **_xyzw("hand_quat", np.asarray(r.hand_quat).reshape(-1, 4)),
        **_xyz("preplace_pos", np.asarray(r.preplace_pos).reshape(-1, 3)),
        **_xyzw("preplace_quat", np.asarray(r.preplace_quat).reshape(-1, 4)),
        "finger_width": pa.array(np.asarray(r.finger_width, dtype=np.float64)),
        "collision_free": pa.array(np.asarray(r.collision_free, dtype=bool)),
        "approach_free": pa.array(np.asarray(r.approach_free, dtype=bool)),
        "release_ok": pa.array(np.asarray(r.release_ok, dtype=bool)),
        "release_pos_error": pa.array(pos_err, mask=np.isnan(pos_err)),
        "release_rot_error": pa.array(rot_err, mask=np.isnan(rot_err)),
        "valid": pa.array(np.asarray(r.valid, dtype=bool)),
        "robust": robust,
    }
    return pa.Table.from_pydict(cols, schema=GRASP_PLACE_PAIRS_SCHEMA)


def valid_grasps_counts(tables: QdgpTables, placement_eval_index: np.ndarray) -> pa.Array:
    """``valid_grasps`` of the placements: valid pairs each (null if not paired).

    Args:
        tables: the QDGP outcome.
        placement_eval_index: (k,) eval indices of the dataset's placements.
    """
    idx = np.asarray(placement_eval_index, dtype=np.int64)
    counts = np.zeros(len(idx), dtype=np.int64)
    valid = np.asarray(tables.pairs.valid, dtype=bool)
    position = {int(e): i for i, e in enumerate(idx)}
    for e in np.asarray(tables.pair_eval_index, dtype=np.int64)[valid]:
        counts[position[int(e)]] += 1
    paired = np.zeros(len(idx), dtype=bool)
    paired[np.asarray(tables.validated, dtype=np.int64)] = True
    return pa.array(counts, pa.int64(), mask=~paired)
