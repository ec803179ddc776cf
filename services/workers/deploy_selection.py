"""Which episodes a deployment runs: the target placements, their grasps, the pick poses.

A deployment (docs/design.md §10) executes QDGP pairs with a Franka Panda: the object
starts at rest on the pick table at one of its own robust table-top placements (the
pick-side job, :mod:`placeit.workers.deploy`), is grasped with a grasp that is valid
both there and at the target placement (a valid pair on each side, from the same grasp
archive), and is put down at the target.

* :class:`PairSource` — the placements and pairs of one dataset as plain arrays (from
  the job's own results, or read back from a dataset folder);
* :func:`select_episodes` — the episodes, every choice drawn from one seeded
  Generator: the targets by ``select`` (robust | random | non_robust | all), then per episode up
  to ``grasp_tries`` grasps usable on both sides (ranked, tried in order until one is
  reachable), each with a pick placement where it is valid, then the episode's seed.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
from scipy.spatial.transform import Rotation

from placeit.engine.records import RowRecords
from placeit.schemas.datasets import GRASP_PLACE_PAIRS_FILE, GRASPS_FILE, PLACEMENTS_FILE
from placeit.schemas.deploy import DeployOptions, DeploySelect

__all__ = [
    "DOWNWARD_SLACK",
    "EPISODE_SEED_LIMIT",
    "PICK_XY",
    "EpisodePlan",
    "NoUsablePairsError",
    "PairSource",
    "plan_deployment",
    "select_episodes",
]

EPISODE_SEED_LIMIT = 2**31 - 2
"""Episode seeds are drawn in [0, this): the planner seeds OMPL (a 32-bit seed) with the
episode's seed and the next integer."""


PICK_XY = np.zeros(2)
"""m, where a pick pose is put on the pick table (its frame; the centre, 0.62 m from the
arm's base). A table-top placement's stability and its pairs' checks do not depend on
where on the flat table it stands, but the arm reaches only part of the table: the
pick-side search spreads its placements over all of it."""


DOWNWARD_SLACK = 0.2
"""A target's grasp is drawn among its usable grasps whose approach points down (−z of
the support) within this of the most downward one: an arm reaches a placement from
above far more often than from the side or below (QDGP ranks its pairs the same way)."""


class NoUsablePairsError(ValueError):
    """No target placement has a grasp that is also valid at a robust pick pose."""


def _xyz(table: object, prefix: str, axes: str) -> np.ndarray:
    cols = [np.asarray(table[f"{prefix}_{a}"].to_numpy(), dtype=np.float64) for a in axes]  # type: ignore[index]
    return np.stack(cols, axis=1) if cols[0].size else np.zeros((0, len(axes)))


@dataclass(frozen=True)
class PairSource:
    """The placements, grasps and pairs of one dataset, as arrays.

    Attributes:
        eval_index: (k,) int64 the placements' eval indices.
        position: (k, 3) m, the placements (object mesh frame in the support frame).
        quat: (k, 4) xyzw.
        robust: (k,) bool, their DR labels (None: DR did not run).
        pair_eval_index: (m,) int64 each pair's placement.
        pair_grasp_id: (m,) int64 each pair's grasp.
        pair_valid: (m,) bool whether the pair is valid.
        grasp_id: (g,) int64 the grasps.
        grasp_position: (g, 3) m, the hand frame in the object mesh frame.
        grasp_quat: (g, 4) xyzw.
        finger_width: (g,) m, the grasps' finger openings.
    """

    eval_index: np.ndarray
    position: np.ndarray
    quat: np.ndarray
    robust: np.ndarray | None
    pair_eval_index: np.ndarray
    pair_grasp_id: np.ndarray
    pair_valid: np.ndarray
    grasp_id: np.ndarray
    grasp_position: np.ndarray
    grasp_quat: np.ndarray
    finger_width: np.ndarray

    @staticmethod
    def from_folder(folder: Path) -> PairSource:
        """The source of a dataset folder with QDGP files.

        Raises:
            FileNotFoundError: the folder lacks placements, grasps or pairs.
        """
        folder = Path(folder)
        for name in (PLACEMENTS_FILE, GRASPS_FILE, GRASP_PLACE_PAIRS_FILE):
            if not (folder / name).is_file():
                raise FileNotFoundError(
                    f"{folder} has no {name}: deployment needs a dataset made with QDGP (--qdgp)"
                )
        placements = pq.read_table(folder / PLACEMENTS_FILE)
        grasps = pq.read_table(folder / GRASPS_FILE)
        pairs = pq.read_table(folder / GRASP_PLACE_PAIRS_FILE)
        robust_col = placements["robust"]
        robust = None
        if robust_col.null_count < len(robust_col) or len(robust_col) == 0:
            robust = np.asarray(robust_col.fill_null(False).to_numpy(), dtype=bool)
        return PairSource(
            eval_index=np.asarray(placements["eval_index"].to_numpy(), dtype=np.int64),
            position=_xyz(placements, "pos", "xyz"),
            quat=_xyz(placements, "quat", "xyzw"),
            robust=robust,
            pair_eval_index=np.asarray(pairs["eval_index"].to_numpy(), dtype=np.int64),
            pair_grasp_id=np.asarray(pairs["grasp_id"].to_numpy(), dtype=np.int64),
            pair_valid=np.asarray(pairs["valid"].to_numpy(), dtype=bool),
            grasp_id=np.asarray(grasps["grasp_id"].to_numpy(), dtype=np.int64),
            grasp_position=_xyz(grasps, "hand_pos", "xyz"),
            grasp_quat=_xyz(grasps, "hand_quat", "xyzw"),
            finger_width=np.asarray(grasps["finger_width"].to_numpy(), dtype=np.float64),
        )

    def row_of(self, eval_index: int) -> int:
        """The placement row of an eval index.

        Raises:
            KeyError: no placement has it.
        """
        rows = np.flatnonzero(self.eval_index == eval_index)
        if len(rows) == 0:
            raise KeyError(f"no placement with eval_index {eval_index}")
        return int(rows[0])

    def valid_grasps(self, eval_index: int) -> np.ndarray:
        """(j,) int64 sorted ids of the grasps with a valid pair at placement ``eval_index``."""
        at = (self.pair_eval_index == eval_index) & self.pair_valid
        return np.unique(self.pair_grasp_id[at])

    def is_robust(self, eval_index: int) -> bool | None:
        """The placement's DR label (None: DR did not run)."""
        return None if self.robust is None else bool(self.robust[self.row_of(eval_index)])


@dataclass(frozen=True)
class EpisodePlan(RowRecords):
    """The episodes chosen, one row each (the same rows in every world).

    Each episode has K (grasp, pick pose) alternatives, tried in order until one is
    reachable and planned (``deploy.grasp_tries``); alternative ``k < alternatives[i]``
    of episode ``i`` is real, the others repeat its last one.

    Attributes:
        eval_index: (n,) int64 target placements.
        robust: (n,) bool their DR labels, or None when DR did not run.
        target_position: (n, 3) m, the targets in the support frame.
        target_quat: (n, 4) xyzw.
        alternatives: (n,) int64 real alternatives per episode (1 ≤ · ≤ K).
        grasp_id: (n, K) int64 the grasps.
        grasp_position: (n, K, 3) m, hand frame in the object mesh frame.
        grasp_quat: (n, K, 4) xyzw.
        finger_width: (n, K) m.
        pick_eval_index: (n, K) int64 the pick-side placements.
        pick_position: (n, K, 3) m, the pick poses in the pick table's frame.
        pick_quat: (n, K, 4) xyzw.
        seed: (n,) int64 each episode's own seed.
    """

    eval_index: np.ndarray
    robust: np.ndarray | None
    target_position: np.ndarray
    target_quat: np.ndarray
    alternatives: np.ndarray
    grasp_id: np.ndarray
    grasp_position: np.ndarray
    grasp_quat: np.ndarray
    finger_width: np.ndarray
    pick_eval_index: np.ndarray
    pick_position: np.ndarray
    pick_quat: np.ndarray
    seed: np.ndarray


def _usable_pick_grasps(pick: PairSource) -> dict[int, np.ndarray]:
    """Grasp id → (j,) sorted eval indices of the robust pick placements it is valid at."""
    if pick.robust is None:
        raise ValueError("the pick-side job has no DR labels: pick poses must be robust ones")
    robust_ids = set(pick.eval_index[pick.robust].tolist())
    out: dict[int, list[int]] = {}
    for e, g, ok in zip(pick.pair_eval_index, pick.pair_grasp_id, pick.pair_valid, strict=True):
        if ok and int(e) in robust_ids:
            out.setdefault(int(g), []).append(int(e))
    return {g: np.unique(np.asarray(v, dtype=np.int64)) for g, v in out.items()}


def _downward(source: PairSource, eval_index: int, grasp_ids: np.ndarray) -> np.ndarray:
    """(j,) how much each grasp's approach points down at a placement (−z of the support).

    The hand's +z (its approach axis) in the support frame, placement pose × grasp pose;
    returns its −z component (1: straight down, −1: straight up).
    """
    row = source.row_of(eval_index)
    rows = np.asarray([int(np.flatnonzero(source.grasp_id == g)[0]) for g in grasp_ids])
    place = Rotation.from_quat(source.quat[row])
    approach = (place * Rotation.from_quat(source.grasp_quat[rows])).apply([0.0, 0.0, 1.0])
    return -np.asarray(approach, dtype=np.float64).reshape(-1, 3)[:, 2]


def _ranked_grasps(
    source: PairSource, eval_index: int, candidates: np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    """A target's usable grasps in the order an episode tries them.

    First, in a random order, those whose approach points down about as well as the
    best one (:data:`DOWNWARD_SLACK`); then the others, most downward first.
    """
    down = _downward(source, eval_index, candidates)
    top = down >= down.max() - DOWNWARD_SLACK
    rest = np.flatnonzero(~top)
    rest = rest[np.argsort(-down[rest], kind="stable")]
    return np.concatenate([rng.permutation(candidates[top]), candidates[rest]])


def select_episodes(
    target: PairSource,
    pick: PairSource,
    *,
    select: DeploySelect,
    episodes: int,
    rng: np.random.Generator,
    pick_xy: np.ndarray | None = PICK_XY,
    grasp_tries: int = 1,
) -> EpisodePlan:
    """The episodes of a deployment (every draw from ``rng``, in a fixed order).

    A target placement is *usable* when one of its valid pairs has a grasp that is also
    valid at a robust pick placement. ``robust`` (``non_robust``) draws the targets
    among the usable DR-robust (not robust) placements, ``random`` among every usable
    placement whatever its label (each: a random permutation, repeated when more
    episodes are asked than there are targets), ``all`` takes every usable placement in
    eval_index order (at most ``episodes``). Then, per episode: its usable grasps ranked
    (those that approach the target from above about as well as the best one,
    :data:`DOWNWARD_SLACK`, in a random order, then the others, most downward first),
    the first ``grasp_tries`` of them each with a pick placement drawn uniformly among
    the robust ones where that grasp is valid, and the episode's seed.

    Args:
        target: the dataset's placements and pairs (the support side).
        pick: the pick-side job's (the object on the pick table), same grasp archive.
        select: robust, random or all.
        episodes: episodes asked for (≥ 1).
        rng: the draws.
        pick_xy: (2,) m, where on the pick table a pick pose is put: its drawn
            placement's orientation and height, its mesh frame's x, y moved here (None:
            where the pick-side search found it).
        grasp_tries: K, the (grasp, pick pose) alternatives per episode at most (≥ 1).

    Returns:
        The episodes.

    Raises:
        ValueError: ``episodes`` or ``grasp_tries`` < 1, or ``robust`` / ``non_robust`` without
            DR labels.
        NoUsablePairsError: no target placement is usable (or none with the label asked).
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if grasp_tries < 1:
        raise ValueError(f"grasp_tries must be >= 1, got {grasp_tries}")
    pick_grasps = _usable_pick_grasps(pick)
    usable: list[int] = []
    grasps_of: dict[int, np.ndarray] = {}
    for e in target.eval_index.tolist():
        both = np.asarray(
            [g for g in target.valid_grasps(e).tolist() if g in pick_grasps], dtype=np.int64
        )
        if len(both):
            usable.append(int(e))
            grasps_of[int(e)] = both
    if select in ("robust", "non_robust"):
        if target.robust is None:
            raise ValueError(
                f"select: {select} needs the placements' DR labels (the job ran no DR)"
            )
        usable = [e for e in usable if target.is_robust(e) == (select == "robust")]
    if not usable:
        kind = {"robust": "robust ", "non_robust": "non-robust "}.get(select, "")
        raise NoUsablePairsError(
            f"no {kind}placement has a valid pair whose grasp is also valid at a robust pick "
            "pose on the pick table"
        )
    pool = np.asarray(usable, dtype=np.int64)
    chosen = pool[:episodes] if select == "all" else np.resize(rng.permutation(pool), episodes)
    n, k = len(chosen), grasp_tries
    rows = np.asarray([target.row_of(int(e)) for e in chosen], dtype=np.int64)
    grasp_ids = np.zeros((n, k), dtype=np.int64)
    picks = np.zeros((n, k), dtype=np.int64)
    alternatives = np.zeros(n, dtype=np.int64)
    seeds = np.zeros(n, dtype=np.int64)
    for i, e in enumerate(chosen.tolist()):
        ranked = _ranked_grasps(target, e, grasps_of[e], rng)[:k]
        alternatives[i] = len(ranked)
        for j, g in enumerate(ranked.tolist()):
            grasp_ids[i, j] = g
            picks[i, j] = rng.choice(pick_grasps[g])
        grasp_ids[i, len(ranked) :] = grasp_ids[i, len(ranked) - 1]
        picks[i, len(ranked) :] = picks[i, len(ranked) - 1]
        seeds[i] = rng.integers(0, EPISODE_SEED_LIMIT, dtype=np.int64)
    g_rows = np.asarray(
        [[int(np.flatnonzero(target.grasp_id == g)[0]) for g in row] for row in grasp_ids],
        dtype=np.int64,
    ).reshape(n, k)
    p_rows = np.asarray(
        [[pick.row_of(int(p)) for p in row] for row in picks], dtype=np.int64
    ).reshape(n, k)
    pick_position = pick.position[p_rows].reshape(n, k, 3).copy()
    if pick_xy is not None:
        pick_position[:, :, :2] = np.asarray(pick_xy, dtype=np.float64).reshape(2)
    return EpisodePlan(
        eval_index=chosen.astype(np.int64),
        robust=None if target.robust is None else target.robust[rows].astype(bool),
        target_position=target.position[rows].reshape(-1, 3),
        target_quat=target.quat[rows].reshape(-1, 4),
        alternatives=alternatives,
        grasp_id=grasp_ids,
        grasp_position=target.grasp_position[g_rows].reshape(n, k, 3),
        grasp_quat=target.grasp_quat[g_rows].reshape(n, k, 4),
        finger_width=target.finger_width[g_rows].reshape(n, k),
        pick_eval_index=picks,
        pick_position=pick_position,
        pick_quat=pick.quat[p_rows].reshape(n, k, 4),
        seed=seeds,
    )


def plan_deployment(
    target: PairSource, pick: PairSource, options: DeployOptions, rng: np.random.Generator
) -> EpisodePlan:
    """The episodes of ``deploy:`` options (:func:`select_episodes` with its fields).

    Raises:
        ValueError, NoUsablePairsError: as :func:`select_episodes`.
    """
    return select_episodes(
        target,
        pick,
        select=options.select,
        episodes=options.episodes,
        rng=rng,
        grasp_tries=options.grasp_tries,
    )
