"""Plan one pick-and-place episode: IK of every hand pose, joint paths, timing.

Every hand pose is a product of stored transforms (docs/design.md §10): with ``T_wo``
the object mesh frame in the world (the pick pose, or the target placement) and
``T_oh`` the grasp (the hand frame in the object mesh frame), the hand is at
``T_wo · T_oh``. The pre-grasp and the pre-place poses are that hand pose moved back
10 cm along the hand's −z (QDGP's pre-place,
:func:`placeit.engine.grasping.pairing.preplace_poses`); the lift moves the grasp pose
10 cm up (world +z); the retreat goes back 10 cm along −z from the place pose.

Segments (:class:`~placeit.engine.deploy.contracts.Segment`), in order:

=========  ==========================================================  =======  ========
name       motion                                                      gripper  attached
=========  ==========================================================  =======  ========
approach   start → pre-grasp (RRTConnect), pre-grasp → grasp (straight)  open     no
grasp      hold the grasp configuration                                close    yes
lift       grasp → lift (straight)                                     hold     yes
move       lift → pre-place (RRTConnect, the object attached)          hold     yes
place      pre-place → place (straight)                                hold     yes
release    hold the place configuration                                open     no
retreat    place → retreat (straight)                                  open     no
=========  ==========================================================  =======  ========

Straight moves are Cartesian: IK every 2 cm along the hand's straight line, each
solution seeded from the previous one, checked with contact allowed
(:meth:`PlanningScene.is_valid` ``contact=True``). When the joint line between the
first and the last solution keeps the hand within 5 mm and 1° of the Cartesian line
(the usual case over 10 cm), the move is that one joint line, timed in one piece.
Straight moves run at a fifth of the arm's velocity and acceleration limits, the free
moves at half.
"""

from __future__ import annotations

import logging

import numpy as np
from scipy.spatial.transform import Rotation

from placeit.engine.body import canonical_quat
from placeit.engine.deploy.arm import PandaModel
from placeit.engine.deploy.contracts import EpisodeScript, JointTrajectory, PickPlace, Segment
from placeit.engine.deploy.ik import IkFailed, pose_error, solve_ik
from placeit.engine.deploy.planning import PlanFailed, PlanningScene, plan_path, time_parameterize

__all__ = ["APPROACH_DISTANCE", "LIFT_HEIGHT", "hand_in_world", "plan_episode"]

logger = logging.getLogger(__name__)

#: m, the pre-grasp, pre-place and retreat distance along the hand's −z (QDGP's).
APPROACH_DISTANCE = 0.10
#: m, how far the lift raises the grasped object (world +z).
LIFT_HEIGHT = 0.10
#: m, the Cartesian step of a straight move.
_STRAIGHT_STEP = 0.02
#: m, how far the hand may leave the straight line when a straight move is one joint line.
_LINE_TOLERANCE = 0.005
#: rad, the largest joint jump allowed between two Cartesian steps (∞-norm).
_MAX_JUMP = 0.35
#: s, how long the gripper closes / opens, and how long the retreat lets things settle.
_GRIPPER_TIME = 0.8
_FINAL_SETTLE = 1.0
_FREE_SCALE, _STRAIGHT_SCALE = 0.5, 0.2


def hand_in_world(
    object_position: np.ndarray,
    object_quat: np.ndarray,
    grasp_position: np.ndarray,
    grasp_quat: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """The hand frame in the world: the object pose (world) times the grasp (object frame).

    Returns:
        (3,) m and (4,) xyzw.
    """
    r_wo = Rotation.from_quat(object_quat)
    p = np.asarray(object_position, dtype=np.float64) + r_wo.apply(grasp_position)
    return p, canonical_quat((r_wo * Rotation.from_quat(grasp_quat)).as_quat())


def _back(position: np.ndarray, quat: np.ndarray, distance: float) -> np.ndarray:
    """The position moved ``distance`` m along the hand's −z."""
    return position - distance * Rotation.from_quat(quat).apply([0.0, 0.0, 1.0])


def plan_episode(
    scene: PlanningScene,
    model: PandaModel,
    pair: PickPlace,
    *,
    q_start: np.ndarray,
    rng: np.random.Generator,
    seed: int,
    timeout: float = 1.5,
) -> EpisodeScript:
    """Plan the episode of one grasp–place pair.

    Args:
        scene: the planning scene (its object state is changed).
        model: the arm in ``scene`` (``scene.model``).
        pair: the object's pick and target poses, the grasp and the opening.
        q_start: (7,) rad, the arm's configuration at the start.
        rng: draws IK seeds.
        seed: seeds the planner (each free move gets ``seed`` + its index).
        timeout: s, the planner's budget per free move.

    Returns:
        The episode's script.

    Raises:
        IkFailed: a hand pose has no valid IK solution (or a straight move breaks).
        PlanFailed: a free move has no path.
    """
    limits = model.limits
    open_width = pair.open_width
    pick_p, pick_q = _pose(pair.pick_position, pair.pick_quat)
    tgt_p, tgt_q = _pose(pair.target_position, pair.target_quat)
    grasp_p, grasp_q = _pose(pair.grasp_position, pair.grasp_quat)
    q_start = np.asarray(q_start, dtype=np.float64).reshape(7)
    hand_pick_p, hand_q_pick = hand_in_world(pick_p, pick_q, grasp_p, grasp_q)
    hand_place_p, hand_q_place = hand_in_world(tgt_p, tgt_q, grasp_p, grasp_q)
    pregrasp_p = _back(hand_pick_p, hand_q_pick, APPROACH_DISTANCE)
    lift_p = hand_pick_p + np.array([0.0, 0.0, LIFT_HEIGHT])
    preplace_p = _back(hand_place_p, hand_q_place, APPROACH_DISTANCE)
    # the hand frame in the object frame is the grasp; the object in the hand its inverse
    r_hand_obj = Rotation.from_quat(grasp_q).inv()
    obj_in_hand = (-r_hand_obj.apply(grasp_p), canonical_quat(r_hand_obj.as_quat()))

    # -- pick side: the object is an obstacle on the pick table -------------------------
    scene.set_fingers(open_width)
    scene.place_object(pick_p, pick_q)
    descend = _descent(scene, model, q_start, pregrasp_p, hand_pick_p, hand_q_pick, rng)
    q_pre, q_grasp = descend[0], descend[-1]
    to_pre = plan_path(scene, q_start, q_pre, seed, timeout=timeout)
    # -- carrying: the object attached to the hand ---------------------------------------
    scene.attach_object(*obj_in_hand)
    lift = _straight(scene, model, q_grasp, hand_pick_p, lift_p, hand_q_pick, rng)
    q_lift = lift[-1]
    place = _descent(scene, model, q_lift, preplace_p, hand_place_p, hand_q_place, rng)
    q_preplace, q_place = place[0], place[-1]
    move = plan_path(scene, q_lift, q_preplace, seed + 1, timeout=timeout)
    # -- after release: the object is an obstacle at its target --------------------------
    scene.place_object(tgt_p, tgt_q)
    retreat = _straight(scene, model, q_place, hand_place_p, preplace_p, hand_q_place, rng)

    def timed(path: np.ndarray, scale: float) -> JointTrajectory:
        return time_parameterize(path, limits, velocity_scale=scale, acceleration_scale=scale)

    approach_traj = _join(timed(to_pre, _FREE_SCALE), timed(descend, _STRAIGHT_SCALE))
    segments = (
        Segment("approach", approach_traj, "open", 0.2, False),
        Segment("grasp", _still(q_grasp), "close", _GRIPPER_TIME, True),
        Segment("lift", timed(lift, _STRAIGHT_SCALE), "hold", 0.2, True),
        Segment("move", timed(move, _FREE_SCALE), "hold", 0.2, True),
        Segment("place", timed(place, _STRAIGHT_SCALE), "hold", 0.2, True),
        Segment("release", _still(q_place), "open", _GRIPPER_TIME, False),
        Segment("retreat", timed(retreat, _STRAIGHT_SCALE), "open", _FINAL_SETTLE, False),
    )
    return EpisodeScript(
        q_start=q_start,
        segments=segments,
        open_width=float(open_width),
        object_position=pick_p,
        object_quat=pick_q,
        target_position=tgt_p,
        target_quat=tgt_q,
    )


def _pose(position: np.ndarray, quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(3,) m and canonical (4,) xyzw float arrays of a pose."""
    return np.asarray(position, float), canonical_quat(np.asarray(quat, float))


def _descent(
    scene: PlanningScene,
    model: PandaModel,
    q_ref: np.ndarray,
    p_far: np.ndarray,
    p_near: np.ndarray,
    quat: np.ndarray,
    rng: np.random.Generator,
) -> np.ndarray:
    """(k, 7) rad: a straight move from the pre-pose ``p_far`` down to ``p_near``.

    The pre-pose's IK (closest to ``q_ref``, collision-free) starts a straight move down;
    when that move breaks (a joint limit or a branch change on the way), the near pose's
    IK starts one up instead, reversed.

    Raises:
        IkFailed: neither way works.
    """
    try:
        q_far = solve_ik(model, p_far, quat, q_ref, rng, is_valid=scene.is_valid)
        return _straight(scene, model, q_far, p_far, p_near, quat, rng)
    except IkFailed as forward:
        logger.debug("straight move down failed (%s); trying it upwards", forward)

        def valid(q: np.ndarray) -> bool:
            return scene.is_valid(q, contact=True)

        q_near = solve_ik(model, p_near, quat, q_ref, rng, is_valid=valid)
        up = _straight(scene, model, q_near, p_near, p_far, quat, rng)[::-1].copy()
        if not scene.is_valid(up[0]):
            raise IkFailed("the pre-pose reached upwards is in collision", 0.0, 0.0) from None
        return up


def _straight(
    scene: PlanningScene,
    model: PandaModel,
    q_from: np.ndarray,
    p_from: np.ndarray,
    p_to: np.ndarray,
    quat: np.ndarray,
    rng: np.random.Generator,
) -> np.ndarray:
    """(k, 7) rad: IK every 2 cm along the hand's line from ``p_from`` to ``p_to``."""
    n = max(1, int(np.ceil(np.linalg.norm(p_to - p_from) / _STRAIGHT_STEP)))
    path = [np.asarray(q_from, dtype=np.float64)]

    def valid(q: np.ndarray) -> bool:
        return scene.is_valid(q, contact=True)

    for t in np.linspace(0.0, 1.0, n + 1)[1:]:
        p = p_from + t * (p_to - p_from)
        try:  # the previous solution is almost always the right seed
            q = solve_ik(model, p, quat, path[-1], rng, seeds=1, is_valid=valid)
        except IkFailed:
            q = path[-1] + np.inf
        if np.max(np.abs(q - path[-1])) > _MAX_JUMP:
            q = solve_ik(model, p, quat, path[-1], rng, seeds=4, is_valid=valid)
        if np.max(np.abs(q - path[-1])) > _MAX_JUMP:
            raise IkFailed(
                "a straight hand move needs a joint jump (the IK changed branch)", 0.0, 0.0
            )
        path.append(q)
    result = np.array(path)
    line = result[[0, -1]]
    if _follows_line(model, line, p_from, p_to, quat) and scene.path_is_valid(line, contact=True):
        return line  # one straight joint piece: timed in one go, no stop every 2 cm
    if not scene.path_is_valid(result, contact=True):
        raise PlanFailed("a straight hand move is in collision between its IK steps")
    return result


def _follows_line(
    model: PandaModel,
    line: np.ndarray,
    p_from: np.ndarray,
    p_to: np.ndarray,
    quat: np.ndarray,
) -> bool:
    """Whether the joint line ``line`` (2, 7) keeps the hand on the Cartesian line.

    True when, at 11 points along the joint line, the hand stays within
    :data:`_LINE_TOLERANCE` m of the segment ``p_from``–``p_to`` and within 1° of ``quat``.
    """
    axis = p_to - p_from
    length2 = float(axis @ axis)
    for t in np.linspace(0.0, 1.0, 11):
        p, q = model.hand_pose(line[0] + t * (line[1] - line[0]))
        s = float(np.clip((p - p_from) @ axis / length2, 0.0, 1.0)) if length2 > 0 else 0.0
        if np.linalg.norm(p - (p_from + s * axis)) > _LINE_TOLERANCE:
            return False
        if pose_error(p, q, p, quat)[1] > np.deg2rad(1.0):
            return False
    return True


def _still(q: np.ndarray) -> JointTrajectory:
    """A single-sample trajectory holding ``q``."""
    q = np.asarray(q, dtype=np.float64).reshape(1, 7)
    return JointTrajectory(np.zeros(1), q.copy(), np.zeros((1, 7)), np.zeros((1, 7)))


def _join(a: JointTrajectory, b: JointTrajectory) -> JointTrajectory:
    """``a`` then ``b`` (``b`` starts where ``a`` ends; its first sample is dropped)."""
    t0 = a.time[-1]
    return JointTrajectory(
        time=np.concatenate([a.time, t0 + b.time[1:]]),
        position=np.concatenate([a.position, b.position[1:]]),
        velocity=np.concatenate([a.velocity, b.velocity[1:]]),
        acceleration=np.concatenate([a.acceleration, b.acceleration[1:]]),
    )
