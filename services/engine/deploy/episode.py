"""One pick-and-place episode: plan it, execute it in a world, classify its outcome.

An episode (docs/design.md §10) is planned against the Bullet model of the cell
(:func:`placeit.engine.deploy.script.plan_episode`) with its first (grasp, pick pose)
alternative that is reachable and planned, as a cell would choose among its grasps,
then executed in one :class:`~placeit.engine.deploy.contracts.World`. Its outcome is
exactly one of :data:`~placeit.engine.deploy.contracts.OUTCOMES`, decided in this order:

1. ``ik_failed`` — for every alternative, a hand pose has no verified IK solution
   (:class:`~placeit.engine.deploy.ik.IkFailed`), or the last one tried has none;
2. ``plan_failed`` — the last alternative tried reached planning and a segment has no
   collision-free joint path within the planning timeout
   (:class:`~placeit.engine.deploy.planning.PlanFailed`). Both are planning failures,
   never placement failures;
3. ``grasp_slipped`` — the world reports the object not held at the end of a segment
   the plan has it attached in;
4. ``collision`` — the world reports an unexpected contact of the arm, the hand or
   the held object with the support or a table;
5. ``success`` — the object at rest within ``position_tolerance`` (1 cm) and
   ``rotation_tolerance`` (10°) of the target placement, both in the support frame
   (the same pose test for insertion and hanging);
6. ``placement_failed`` — anything else.

:class:`EpisodeResults` holds episodes as rows (one per episode), so the deploy stage
chunks, checkpoints and joins them like every other engine result. Each row keeps
:data:`N_KEYFRAMES` keyframes of what the arm did (:func:`keyframes`), the same
layout whichever world executed it, for the report's strip.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from placeit.engine.body import canonical_quat
from placeit.engine.deploy.contracts import (
    KEYFRAMES,
    OUTCOMES,
    CellLayout,
    EpisodeScript,
    EpisodeTolerances,
    ExecutionTrace,
    Outcome,
    PickPlace,
    PlannedEpisode,
    World,
    WorldPhysics,
)
from placeit.engine.records import RowRecords
from placeit.engine.scene import ResolvedScenario

__all__ = [
    "N_KEYFRAMES",
    "EpisodePlanner",
    "EpisodeResults",
    "classify",
    "keyframes",
    "pose_in_frame",
    "run_episode",
]

logger = logging.getLogger(__name__)

N_KEYFRAMES = len(KEYFRAMES)
"""K = 8 keyframes per episode, at the instants of
:data:`~placeit.engine.deploy.contracts.KEYFRAMES` (the start, then each segment's end)."""


@dataclass(frozen=True)
class EpisodeResults(RowRecords):
    """Episodes as rows (n of them).

    Attributes:
        outcome: (n,) str, one of :data:`OUTCOMES`.
        position_error: (n,) m, the object at rest from the target (NaN: not executed).
        rotation_error: (n,) rad (NaN: not executed).
        final_position: (n, 3) m, the object mesh frame at rest in the support frame
            (NaN: not executed).
        final_quat: (n, 4) xyzw (NaN: not executed).
        ik_seconds: (n,) s.
        planning_seconds: (n,) s (IK excluded).
        execution_seconds: (n,) s (0: not executed).
        planned_length: (n,) rad, joint-space length of the plan (NaN: no plan).
        trajectory_length: (n,) rad, of the path the arm followed (NaN: not executed).
        grasps_tried: (n,) int64 alternatives tried (the executed one is the last).
        keyframes_q: (n, K, 7) rad, the arm's joints at the K = :data:`N_KEYFRAMES`
            instants of :data:`~placeit.engine.deploy.contracts.KEYFRAMES` (all NaN: not
            executed; a NaN row: an instant the world did not report).
        keyframes_object: (n, K, 7) the object mesh frame in the support frame at those
            instants: x, y, z m, then quaternion x, y, z, w (w ≥ 0) (NaN as
            ``keyframes_q``).
    """

    outcome: np.ndarray
    position_error: np.ndarray
    rotation_error: np.ndarray
    final_position: np.ndarray
    final_quat: np.ndarray
    ik_seconds: np.ndarray
    planning_seconds: np.ndarray
    execution_seconds: np.ndarray
    planned_length: np.ndarray
    trajectory_length: np.ndarray
    grasps_tried: np.ndarray
    keyframes_q: np.ndarray
    keyframes_object: np.ndarray

    @staticmethod
    def empty() -> EpisodeResults:
        """No episode."""
        return EpisodeResults.one_of([])

    @staticmethod
    def one_of(rows: list[dict[str, object]]) -> EpisodeResults:
        """Rows given as mappings of the field names (one per episode)."""

        def col(name: str, *width: int) -> np.ndarray:
            shape = (len(rows), *width)
            return np.asarray([r[name] for r in rows], dtype=np.float64).reshape(shape)

        return EpisodeResults(
            outcome=np.asarray([str(r["outcome"]) for r in rows], dtype="<U16"),
            position_error=col("position_error"),
            rotation_error=col("rotation_error"),
            final_position=col("final_position", 3),
            final_quat=col("final_quat", 4),
            ik_seconds=col("ik_seconds"),
            planning_seconds=col("planning_seconds"),
            execution_seconds=col("execution_seconds"),
            planned_length=col("planned_length"),
            trajectory_length=col("trajectory_length"),
            grasps_tried=np.asarray([int(r["grasps_tried"]) for r in rows], dtype=np.int64),
            keyframes_q=col("keyframes_q", N_KEYFRAMES, 7),
            keyframes_object=col("keyframes_object", N_KEYFRAMES, 7),
        )

    def counts(self) -> dict[str, int]:
        """Episodes per outcome class, every class listed (in :data:`OUTCOMES` order)."""
        return {name: int(np.sum(self.outcome == name)) for name in OUTCOMES}


def pose_in_frame(
    position: np.ndarray, quat: np.ndarray, frame_position: np.ndarray, frame_quat: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """A world pose expressed in a frame given in the world.

    Args:
        position: (3,) m, the pose in the world.
        quat: (4,) xyzw.
        frame_position: (3,) m, the frame's origin in the world.
        frame_quat: (4,) xyzw, its orientation.

    Returns:
        (3,) m and (4,) xyzw (w ≥ 0), the pose in the frame.
    """
    inv = Rotation.from_quat(frame_quat).inv()
    pos = inv.apply(np.asarray(position, dtype=np.float64) - frame_position)
    rot = inv * Rotation.from_quat(quat)
    return pos, canonical_quat(rot.as_quat())


def keyframes(
    trace: ExecutionTrace, support_position: np.ndarray, support_quat: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """A trace's frames as the :data:`N_KEYFRAMES` keyframes of a row.

    Args:
        trace: what the world reported (its frames: the start, then each segment's end).
        support_position: (3,) m, the support frame in the world.
        support_quat: (4,) xyzw.

    Returns:
        (K, 7) rad, the arm's joints, and (K, 7) the object in the support frame (x, y,
        z m, quaternion x, y, z, w with w ≥ 0); rows past the trace's frames are NaN.

    Raises:
        ValueError: the trace has more than K frames, or frames of another shape.
    """
    frames = np.asarray(trace.frames, dtype=np.float64).reshape(-1, 7)
    objects = np.asarray(trace.frame_objects, dtype=np.float64)
    if objects.shape != frames.shape or len(frames) > N_KEYFRAMES:
        raise ValueError(
            f"a trace needs at most {N_KEYFRAMES} frames of 7 values and as many object "
            f"poses, got {frames.shape} and {objects.shape}"
        )
    q = np.full((N_KEYFRAMES, 7), np.nan)
    obj = np.full((N_KEYFRAMES, 7), np.nan)
    q[: len(frames)] = frames
    for k, pose in enumerate(objects):
        pos, quat = pose_in_frame(pose[:3], pose[3:], support_position, support_quat)
        obj[k] = np.concatenate([pos, quat])
    return q, obj


def classify(
    script: EpisodeScript,
    trace: ExecutionTrace,
    *,
    support_position: np.ndarray,
    support_quat: np.ndarray,
    tolerances: EpisodeTolerances,
) -> tuple[Outcome, float, float, np.ndarray, np.ndarray]:
    """The outcome of an executed episode (steps 3–6 of the module docstring).

    Args:
        script: the executed plan (its target, its segments' ``attached`` flags).
        trace: what the world reported.
        support_position: (3,) m, the support frame in the world.
        support_quat: (4,) xyzw.
        tolerances: the success test.

    Returns:
        The outcome, the position error (m) and rotation error (rad) of the object at
        rest from the target, and its (3,) position and (4,) xyzw orientation in the
        support frame.

    Raises:
        ValueError: the trace does not report one ``held`` flag per segment.
    """
    if len(trace.held) != len(script.segments):
        raise ValueError(f"{len(script.segments)} segments but {len(trace.held)} held flags")
    final_pos, final_quat = pose_in_frame(
        trace.object_position, trace.object_quat, support_position, support_quat
    )
    target_pos, target_quat = pose_in_frame(
        script.target_position, script.target_quat, support_position, support_quat
    )
    pos_err = float(np.linalg.norm(final_pos - target_pos))
    rot_err = float(
        (Rotation.from_quat(final_quat).inv() * Rotation.from_quat(target_quat)).magnitude()
    )
    outcome: Outcome
    segments = zip(script.segments, trace.held, strict=True)
    if any(seg.attached and not held for seg, held in segments):
        outcome = "grasp_slipped"
    elif trace.collision:
        outcome = "collision"
    elif pos_err <= tolerances.position and rot_err <= tolerances.rotation:
        outcome = "success"
    else:
        outcome = "placement_failed"
    return outcome, pos_err, rot_err, final_pos, final_quat


def _not_executed(outcome: Outcome, ik_s: float, plan_s: float, tried: int) -> dict[str, object]:
    nan3, nan4 = np.full(3, np.nan), np.full(4, np.nan)
    return {
        "outcome": outcome, "position_error": np.nan, "rotation_error": np.nan,
        "final_position": nan3, "final_quat": nan4, "ik_seconds": ik_s,
        "planning_seconds": plan_s, "execution_seconds": 0.0, "planned_length": np.nan,
        "trajectory_length": np.nan, "grasps_tried": tried,
        "keyframes_q": np.full((N_KEYFRAMES, 7), np.nan),
        "keyframes_object": np.full((N_KEYFRAMES, 7), np.nan),
    }  # fmt: skip


def run_episode(
    plans: Sequence[Callable[[], PlannedEpisode]],
    world: World,
    physics: WorldPhysics,
    rng: np.random.Generator,
    *,
    support_position: np.ndarray,
    support_quat: np.ndarray,
    tolerances: EpisodeTolerances,
    planning_failures: tuple[type[Exception], type[Exception]],
) -> EpisodeResults:
    """Plan one episode with its first workable alternative, execute it, classify it.

    Args:
        plans: one planner per (grasp, pick pose) alternative, tried in order; each
            raises the IK or the planning failure (at least one).
        world: where it is executed.
        physics: how the world differs from the data's.
        rng: the world's draws (the tracking error).
        support_position: (3,) m, the support frame in the world.
        support_quat: (4,) xyzw.
        tolerances: the success test.
        planning_failures: the IK failure and the planning failure exception classes
            (``ik_failed``, ``plan_failed``), in that order.

    Returns:
        The episode, one row: ``ik_seconds`` and ``planning_seconds`` add up every
        alternative tried; ``grasps_tried`` counts them; the keyframes are the trace's
        frames (:func:`keyframes`).

    Raises:
        ValueError: no alternative was given, or the trace has more than
            :data:`N_KEYFRAMES` frames.
    """
    if not plans:
        raise ValueError("an episode needs at least one (grasp, pick pose) alternative")
    ik_failure, plan_failure = planning_failures
    ik_s = plan_s = 0.0
    planned: PlannedEpisode | None = None
    failed: Outcome = "ik_failed"
    tried = 0
    for plan in plans:
        tried += 1
        t0 = time.perf_counter()
        try:
            planned = plan()
        except ik_failure as exc:
            ik_s += time.perf_counter() - t0
            failed = "ik_failed"
            logger.debug("alternative %d: %s", tried, exc, extra={"action": "deploy_ik_failed"})
            continue
        except plan_failure as exc:
            plan_s += time.perf_counter() - t0
            failed = "plan_failed"
            logger.debug("alternative %d: %s", tried, exc, extra={"action": "deploy_plan_failed"})
            continue
        break
    if planned is None:
        logger.info(
            "episode %s after %d alternatives",
            failed,
            tried,
            extra={"action": f"deploy_{failed}", "grasps_tried": tried},
        )
        return EpisodeResults.one_of([_not_executed(failed, ik_s, plan_s, tried)])
    t1 = time.perf_counter()
    trace = world.execute(planned.script, physics, rng)
    t2 = time.perf_counter()
    outcome, pos_err, rot_err, final_pos, final_quat = classify(
        planned.script,
        trace,
        support_position=support_position,
        support_quat=support_quat,
        tolerances=tolerances,
    )
    key_q, key_object = keyframes(trace, support_position, support_quat)
    logger.debug(
        "episode %s: %.4f m, %.2f deg",
        outcome,
        pos_err,
        math.degrees(rot_err),
        extra={"action": "deploy_episode", "outcome": outcome},
    )
    return EpisodeResults.one_of(
        [
            {
                "outcome": outcome,
                "position_error": pos_err,
                "rotation_error": rot_err,
                "final_position": final_pos,
                "final_quat": final_quat,
                "ik_seconds": ik_s + planned.ik_seconds,
                "planning_seconds": plan_s + planned.planning_seconds,
                "execution_seconds": t2 - t1,
                "planned_length": planned.script.length,
                "trajectory_length": trace.executed_length,
                "grasps_tried": tried,
                "keyframes_q": key_q,
                "keyframes_object": key_object,
            }
        ]
    )


class EpisodePlanner:
    """The planning side of a backend's episodes: the Bullet model of the cell, kept.

    The arm starts every episode at :data:`~placeit.engine.deploy.arm.HOME`. Before
    the plan, the IK of the two hand poses that decide reachability (the grasp at the
    pick pose, the hand at the target placement) is solved on its own and timed: that
    is an episode's ``ik_seconds`` (an unreachable pose fails there, cheaply); the
    plan itself (:func:`~placeit.engine.deploy.script.plan_episode`: every IK, the
    free moves, the straight moves, the timing) is ``planning_seconds``.

    Args:
        scenario: the job's scenario.
        layout: the cell (default: :func:`~placeit.engine.deploy.cell.cell_layout`).

    Attributes:
        layout: the cell.
        failures: the IK and the planning failure classes (``ik_failed``,
            ``plan_failed``).
    """

    def __init__(self, scenario: ResolvedScenario, layout: CellLayout | None = None) -> None:
        from placeit.engine.deploy.cell import cell_layout
        from placeit.engine.deploy.ik import IkFailed
        from placeit.engine.deploy.planning import PlanFailed, PlanningScene

        self.layout = layout if layout is not None else cell_layout(scenario)
        self.scene = PlanningScene(scenario, self.layout)
        self.failures: tuple[type[Exception], type[Exception]] = (IkFailed, PlanFailed)

    def plan(
        self,
        pair: PickPlace,
        *,
        rng: np.random.Generator,
        seed: int,
        timeout: float,
    ) -> PlannedEpisode:
        """Plan one episode (object poses in the world; grasp in the object frame).

        Args:
            pair: the object's pick and target poses, the grasp and the opening.
            rng: the plan's IK seeds' draws.
            seed: the planner's seed.
            timeout: s per free move.

        Raises:
            IkFailed: a hand pose has no verified IK solution.
            PlanFailed: a free move has no path.
        """
        from placeit.engine.deploy.arm import HOME
        from placeit.engine.deploy.ik import solve_ik
        from placeit.engine.deploy.script import hand_in_world, plan_episode

        model = self.scene.model
        t0 = time.perf_counter()
        check = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(1,)))
        poses = ((pair.pick_position, pair.pick_quat), (pair.target_position, pair.target_quat))
        for obj_p, obj_q in poses:
            hand_p, hand_q = hand_in_world(obj_p, obj_q, pair.grasp_position, pair.grasp_quat)
            solve_ik(model, hand_p, hand_q, HOME, check)
        t1 = time.perf_counter()
        script = plan_episode(
            self.scene, model, pair, q_start=HOME, rng=rng, seed=seed, timeout=timeout
        )
        return PlannedEpisode(script, t1 - t0, time.perf_counter() - t1)

    def close(self) -> None:
        """Release the planning scene's Bullet client."""
        self.scene.close()
