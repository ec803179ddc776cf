"""``deployments.parquet``: one row per simulated pick-and-place episode.

The deploy stage (and ``placeit deploy`` on a finished dataset) adds it (schema
:data:`~placeit.schemas.datasets.DEPLOYMENTS_SCHEMA`): per episode, the world that
executed it, the pair (``eval_index``, ``grasp_id``), the pick pose, the episode's seed,
its outcome class, the object's final errors and pose, what the episode cost, and its
keyframes (the arm's joints and the object's pose at the start and after each segment).

:func:`deployments_table` builds it from the engine's rows; :func:`outcome_rates`
summarises it per world (the figures of Table I); :func:`write_deployments` adds it to
an existing dataset folder atomically, with the dataset's metadata and a new card.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from placeit.datasets.card import INFO_FILE, write_card
from placeit.datasets.files import WrittenFile, read_metadata, with_metadata, write_parquet_atomic
from placeit.engine.deploy.contracts import OUTCOMES
from placeit.engine.deploy.episode import EpisodeResults
from placeit.schemas.datasets import DEPLOYMENTS_FILE, DEPLOYMENTS_SCHEMA, PLACEMENTS_FILE

__all__ = [
    "DeploymentRows",
    "deployments_table",
    "outcome_rates",
    "read_deployments",
    "wilson_interval",
    "write_deployments",
]


@dataclass(frozen=True)
class DeploymentRows:
    """What the rows of ``deployments.parquet`` are made of (n episodes).

    Attributes:
        world: (n,) str the world of each episode.
        episode: (n,) int64 its number within its world.
        select: how the targets were chosen (robust, random, all).
        eval_index: (n,) int64 the target placements.
        grasp_id: (n,) int64 the grasps.
        robust: (n,) bool the targets' DR labels, or None (DR did not run).
        pick_eval_index: (n,) int64 the pick-side placements.
        pick_position: (n, 3) m, the pick poses in the pick table's frame.
        pick_quat: (n, 4) xyzw.
        seed: (n,) int64 the episodes' seeds.
        results: the n episodes' outcomes and costs.
    """

    world: np.ndarray
    episode: np.ndarray
    select: str
    eval_index: np.ndarray
    grasp_id: np.ndarray
    robust: np.ndarray | None
    pick_eval_index: np.ndarray
    pick_position: np.ndarray
    pick_quat: np.ndarray
    seed: np.ndarray
    results: EpisodeResults


def _maybe(values: np.ndarray) -> pa.Array:
    """float64 with NaN stored as null."""
    values = np.asarray(values, dtype=np.float64)
    return pa.array(values, mask=np.isnan(values))


def _keyframes(values: np.ndarray) -> pa.Array:
    """(n, K, 7) keyframes as fixed-size lists of K·7 float64, null where all NaN."""
    values = np.asarray(values, dtype=np.float64)
    flat = values.reshape(len(values), int(np.prod(values.shape[1:])))
    missing = np.isnan(flat).all(axis=1)
    return pa.FixedSizeListArray.from_arrays(
        pa.array(flat.ravel()), flat.shape[1], mask=pa.array(missing)
    )


def deployments_table(rows: DeploymentRows) -> pa.Table:
    """The episodes as ``deployments.parquet`` (``DEPLOYMENTS_SCHEMA``).

    Raises:
        ValueError: the arrays do not have one row per episode.
    """
    res = rows.results
    n = len(res)
    lengths = {len(rows.world), len(rows.episode), len(rows.eval_index), len(rows.seed)}
    if lengths != {n}:
        raise ValueError(f"{n} episode results but rows of lengths {sorted(lengths)}")
    cols: dict[str, pa.Array] = {
        "world": pa.array([str(w) for w in rows.world], pa.string()),
        "episode": pa.array(np.asarray(rows.episode, dtype=np.int64)),
        "select": pa.array([rows.select] * n, pa.string()),
        "eval_index": pa.array(np.asarray(rows.eval_index, dtype=np.int64)),
        "grasp_id": pa.array(np.asarray(rows.grasp_id, dtype=np.int64)),
        "robust": pa.nulls(n, pa.bool_())
        if rows.robust is None
        else pa.array(np.asarray(rows.robust, dtype=bool)),
        "pick_eval_index": pa.array(np.asarray(rows.pick_eval_index, dtype=np.int64)),
    }
    for k, a in enumerate("xyz"):
        cols[f"pick_pos_{a}"] = pa.array(np.asarray(rows.pick_position[:, k], dtype=np.float64))
    for k, a in enumerate("xyzw"):
        cols[f"pick_quat_{a}"] = pa.array(np.asarray(rows.pick_quat[:, k], dtype=np.float64))
    cols["seed"] = pa.array(np.asarray(rows.seed, dtype=np.int64))
    cols["outcome"] = pa.array([str(o) for o in res.outcome], pa.string())
    cols["position_error"] = _maybe(res.position_error)
    cols["rotation_error"] = _maybe(res.rotation_error)
    for k, a in enumerate("xyz"):
        cols[f"final_pos_{a}"] = _maybe(res.final_position[:, k])
    for k, a in enumerate("xyzw"):
        cols[f"final_quat_{a}"] = _maybe(res.final_quat[:, k])
    cols["ik_seconds"] = pa.array(np.asarray(res.ik_seconds, dtype=np.float64))
    cols["planning_seconds"] = pa.array(np.asarray(res.planning_seconds, dtype=np.float64))
    cols["execution_seconds"] = pa.array(np.asarray(res.execution_seconds, dtype=np.float64))
    cols["planned_length"] = _maybe(res.planned_length)
    cols["trajectory_length"] = _maybe(res.trajectory_length)
    cols["grasps_tried"] = pa.array(np.asarray(res.grasps_tried, dtype=np.int32))
    cols["keyframes_q"] = _keyframes(res.keyframes_q)
    cols["keyframes_object"] = _keyframes(res.keyframes_object)
    return pa.Table.from_pydict(cols, schema=DEPLOYMENTS_SCHEMA)


Z_95 = 1.959963984540054
"""The standard normal's 97.5 % quantile: a two-sided 95 % interval."""


def wilson_interval(successes: int, trials: int, z: float = Z_95) -> tuple[float, float] | None:
    """Wilson score interval of a binomial proportion (95 % by default).

    Unlike the normal approximation it stays inside [0, 1] and is not empty at 0 or n
    successes, which matters at Table I's 20 episodes per cell.

    Args:
        successes: k, 0 ≤ k ≤ n.
        trials: n (0: no interval).
        z: the normal quantile of the interval's confidence.

    Returns:
        (low, high), or None when ``trials`` is 0.

    Raises:
        ValueError: k outside [0, n].
    """
    if not 0 <= successes <= trials:
        raise ValueError(f"successes must be in [0, {trials}], got {successes}")
    if trials == 0:
        return None
    p = successes / trials
    z2 = z * z
    centre = (p + z2 / (2 * trials)) / (1 + z2 / trials)
    half = z * np.sqrt(p * (1 - p) / trials + z2 / (4 * trials * trials)) / (1 + z2 / trials)
    return max(0.0, float(centre - half)), min(1.0, float(centre + half))


def outcome_rates(table: pa.Table) -> dict[str, dict[str, object]]:
    """Per world: episodes, the count and share of each outcome class, median costs.

    Args:
        table: a ``deployments.parquet`` table.

    Returns:
        ``{world: {"episodes": n, "success_rate": r, "success_interval": (lo, hi),
        "executed": m, "success_rate_executed": r, "success_interval_executed": (lo,
        hi), "outcomes": {class: count}, "median_seconds": {"ik": s, "planning": s,
        "execution": s}}}``, worlds in order of appearance. ``executed`` counts the
        episodes that were neither ``ik_failed`` nor ``plan_failed`` (the placements the
        arm attempted: the paper's Table I denominators); intervals are 95 % Wilson
        intervals (None when there are no episodes). Each median is over the episodes
        that reached that step (planning: not ``ik_failed``; execution: neither
        ``ik_failed`` nor ``plan_failed``), None when none did.
    """
    worlds = table["world"].to_pylist()
    outcomes = np.asarray(table["outcome"].to_pylist(), dtype=object)
    out: dict[str, dict[str, object]] = {}
    for world in dict.fromkeys(worlds):
        at = np.asarray([w == world for w in worlds], dtype=bool)
        n = int(at.sum())
        counts = {name: int(np.sum(outcomes[at] == name)) for name in OUTCOMES}

        def median(column: str, skip: tuple[str, ...], at: np.ndarray = at) -> float | None:
            """Median over this world's episodes that reached the step (None: none did)."""
            reached = at & ~np.isin(outcomes, skip)
            if not reached.any():
                return None
            values = np.asarray(table[column].to_numpy(), dtype=np.float64)
            return float(np.median(values[reached]))

        executed = n - counts["ik_failed"] - counts["plan_failed"]
        out[str(world)] = {
            "episodes": n,
            "success_rate": counts["success"] / n if n else None,
            "success_interval": wilson_interval(counts["success"], n),
            "executed": executed,
            "success_rate_executed": counts["success"] / executed if executed else None,
            "success_interval_executed": wilson_interval(counts["success"], executed),
            "outcomes": counts,
            "median_seconds": {
                "ik": median("ik_seconds", ()),
                "planning": median("planning_seconds", ("ik_failed",)),
                "execution": median("execution_seconds", ("ik_failed", "plan_failed")),
            },
        }
    return out


def write_deployments(
    folder: Path, table: pa.Table, deploy_metadata: Mapping[str, object]
) -> WrittenFile:
    """Add ``deployments.parquet`` to an existing dataset folder (atomically), new card.

    The file carries the dataset's metadata (from ``placements.parquet``) with the key
    ``deploy`` set to ``deploy_metadata``; the card is written again so that it lists
    the file (keeping its catalogue id). Replaces an earlier ``deployments.parquet``.

    Raises:
        FileNotFoundError: the folder has no ``placements.parquet``.
        OSError: the file could not be written (no partial file is visible).
    """
    folder = Path(folder)
    placements = folder / PLACEMENTS_FILE
    if not placements.is_file():
        raise FileNotFoundError(f"{folder} is not a dataset folder (no {PLACEMENTS_FILE})")
    meta = dict(read_metadata(placements))
    meta["deploy"] = dict(deploy_metadata)
    written = write_parquet_atomic(with_metadata(table, meta), folder / DEPLOYMENTS_FILE)
    info = folder / INFO_FILE
    dataset_id = None
    if info.is_file():  # keep the card's catalogue id
        dataset_id = (json.loads(info.read_text(encoding="utf-8")).get("dataset") or {}).get("id")
    write_card(folder, dataset_id=dataset_id)
    return written


def read_deployments(folder: Path) -> pa.Table | None:
    """``deployments.parquet`` of a dataset folder (None: it has none)."""
    path = Path(folder) / DEPLOYMENTS_FILE
    return pq.read_table(path) if path.is_file() else None
