"""Joint-space motion planning for the Panda in the cell: OMPL RRTConnect, then timing.

:class:`PlanningScene` is a Bullet DIRECT client holding the cell as the data's engine
builds it (the scenario's support and object: :class:`~placeit.engine.simulation.Simulation`),
the arm (:class:`~placeit.engine.deploy.arm.PandaModel`), the pick table and the floor
(:mod:`placeit.engine.deploy.bullet_cell`). The object is either absent, an obstacle at
a world pose, or attached to the hand at a fixed hand–object transform.
:meth:`PlanningScene.is_valid` is the planner's state validity checker.

:func:`plan_path` plans with OMPL's RRTConnect in joint space (the URDF's bounds),
then simplifies the path with OMPL's ``PathSimplifier`` (vertex reduction, rope
shortcutting, vertex reduction: a bounded amount of work, so the result depends only
on the seed); :func:`time_parameterize` times the
piecewise-linear path with Ruckig (rest to rest on each straight piece, phase
synchronised so the arm follows the checked straight line exactly) within the URDF's
velocity limits and Franka's acceleration and jerk limits, sampled at 250 Hz.
"""

from __future__ import annotations

import itertools
import logging
import time
from typing import Literal

import numpy as np
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou
from ruckig import InputParameter, Result, Ruckig, Synchronization, Trajectory

from placeit.engine.bullet import pybullet
from placeit.engine.deploy.arm import JointLimits, PandaModel
from placeit.engine.deploy.bullet_cell import add_cell_bodies, body_from_object
from placeit.engine.deploy.contracts import CellLayout, JointTrajectory
from placeit.engine.scene import ResolvedScenario
from placeit.engine.simulation import Simulation

__all__ = [
    "JERK_LIMITS",
    "SELF_COLLISION_PAIRS",
    "PlanFailed",
    "PlanningScene",
    "interpolate_path",
    "plan_path",
    "time_parameterize",
]

logger = logging.getLogger(__name__)

#: Joint jerk limits, rad/s³ — Franka Emika, "Robot and interface specifications"
#: (Franka Control Interface documentation): [7500, 3750, 5000, 6250, 7500, 10000, 10000].
JERK_LIMITS = np.array([7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0])
#: Largest joint-space step between two checked states of an edge, rad (∞-norm).
CHECK_STEP = 0.02
#: The link pairs checked for self-collision. As MoveIt's setup assistant does, the
#: pairs that can never touch are left out: of the non-adjacent pairs with collision
#: shapes, not touching at home, these 22 are those found touching in 3000 uniform
#: samples of the joint limits (seed 0), plus the hand and fingers against links 3 and 4
#: (rare, but possible with the elbow folded).
_ARM = ("panda_link0", "panda_link1", "panda_link2")
_WRIST = ("panda_link5", "panda_link6", "panda_link7", "panda_hand")
_HAND = ("panda_hand", "panda_leftfinger", "panda_rightfinger")
SELF_COLLISION_PAIRS: tuple[tuple[str, str], ...] = (
    *((a, b) for a in _ARM for b in (*_WRIST, "panda_leftfinger", "panda_rightfinger")),
    *(("panda_link5", b) for b in ("panda_link7", *_HAND)),
    *((a, b) for a in ("panda_link3", "panda_link4") for b in _HAND),
)
#: Where the object waits when the scene has none, m.
_FAR_AWAY = (0.0, 0.0, 1.0e4)

ObjectMode = Literal["none", "obstacle", "attached"]


class PlanFailed(RuntimeError):  # noqa: N818 (the name the deployment shares)
    """No collision-free joint path was found (or an end of it is in collision)."""


class PlanningScene:
    """The cell in a Bullet DIRECT client, for collision checking.

    Args:
        scenario: the resolved scenario (its support, object and physics).
        layout: the cell (:func:`~placeit.engine.deploy.cell.cell_layout`).
        margin: m, clearance required between the arm (or the held object) and the
            environment in free motion (contact moves use :meth:`is_valid` with
            ``contact=True``: only penetrations deeper than 1 mm count).

    Attributes:
        model: the arm.
        environment: the static bodies (support parts, pick table, floor).
    """

    def __init__(
        self, scenario: ResolvedScenario, layout: CellLayout, *, margin: float = 0.01
    ) -> None:
        if not margin >= 0.0:
            raise ValueError(f"margin must be ≥ 0 m, got {margin}")
        self.layout = layout
        self.margin = float(margin)
        self.sim = Simulation.from_scenario(scenario)
        try:
            c = self.client = self.sim.client
            self.model = PandaModel(c, layout.base_position, layout.base_quat)
            cell = add_cell_bodies(c, layout)
            self.cell = cell
            self.environment: tuple[int, ...] = (*self.sim.support_ids, cell.pick_table, cell.floor)
            self.object_id = self.sim.object_id
            self.body = self.sim.body
            self._mode: ObjectMode = "none"
            self._hand_object = (np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]))
            self.finger = 0.04
            self._self_pairs = self._collision_pairs()
        except Exception:
            self.sim.close()
            raise

    # -- the scene's state ------------------------------------------------------------

    def set_fingers(self, opening: float) -> None:
        """Each finger at half the pad opening ``opening`` m (0–0.08)."""
        self.finger = float(np.clip(opening / 2.0, 0.0, self.model.limits.finger_travel))

    def remove_object(self) -> None:
        """No object in the scene."""
        self._mode = "none"
        pybullet.resetBasePositionAndOrientation(
            self.object_id, _FAR_AWAY, (0, 0, 0, 1), physicsClientId=self.client
        )

    def place_object(self, position: np.ndarray, quat: np.ndarray) -> None:
        """The object, an obstacle, with its mesh frame at a world pose (m, xyzw)."""
        self._mode = "obstacle"
        p, q = body_from_object(self.body, position, quat)
        pybullet.resetBasePositionAndOrientation(
            self.object_id, p.tolist(), q.tolist(), physicsClientId=self.client
        )

    def attach_object(self, position: np.ndarray, quat: np.ndarray) -> None:
        """The object attached to the hand: its mesh frame in the hand frame (m, xyzw)."""
        self._mode = "attached"
        self._hand_object = (
            np.asarray(position, dtype=np.float64),
            np.asarray(quat, dtype=np.float64),
        )

    # -- checks -----------------------------------------------------------------------

    def is_valid(self, q: np.ndarray, *, contact: bool = False) -> bool:
        """Whether (7,) ``q`` rad is free of collision.

        Checks the arm's link pairs of :data:`SELF_COLLISION_PAIRS`, the arm's moving
        links against the environment, the object against the arm (and, attached, against
        the environment). With ``contact`` (grasping or placing), the hand, the
        fingers and the object may touch (≤ 1 mm penetration) the environment and each
        other; without it, the arm and the held object keep ``margin`` from the
        environment.
        """
        q = np.asarray(q, dtype=np.float64)
        if not self.model.limits.within(q):
            return False
        c, arm = self.client, self.model.body
        self.model.set_configuration(q, self.finger)
        if self._mode == "attached":
            hand_p, hand_q = self.model.current_hand_pose()
            p, r = _compose(hand_p, hand_q, *self._hand_object)
            bp, bq = body_from_object(self.body, p, r)
            pybullet.resetBasePositionAndOrientation(
                self.object_id, bp.tolist(), bq.tolist(), physicsClientId=c
            )
        hand_links = {self.model.hand_link, *self.model.finger_joints.tolist()}
        # the smallest distance allowed: a clearance in free motion, −1 mm in contact
        limit = -0.001 if contact else self.margin
        reach = max(limit, 0.0)
        for env in self.environment:
            points = pybullet.getClosestPoints(arm, env, reach, physicsClientId=c)
            # the fixed base (link −1) cannot move: it may stand on the environment
            if any(p[8] < limit and p[3] != -1 for p in points):
                return False
        if self._mode != "none":
            obj = self.object_id
            if self._mode == "attached":
                for env in self.environment:
                    points = pybullet.getClosestPoints(obj, env, reach, physicsClientId=c)
                    if any(p[8] < limit for p in points):
                        return False
            hand_may_touch = self._mode == "attached" or contact
            for p in pybullet.getClosestPoints(arm, obj, reach, physicsClientId=c):
                if p[8] < limit and not (hand_may_touch and p[3] in hand_links):
                    return False
        for a, b in self._self_pairs:
            if pybullet.getClosestPoints(arm, arm, 0.0, a, b, physicsClientId=c):
                return False
        return True

    def path_is_valid(self, path: np.ndarray, *, contact: bool = False) -> bool:
        """Whether every state of ``path`` (k, 7) interpolated at :data:`CHECK_STEP` is valid."""
        return all(self.is_valid(q, contact=contact) for q in interpolate_path(path, CHECK_STEP))

    def close(self) -> None:
        """Disconnect the client (idempotent)."""
        self.sim.close()

    def __enter__(self) -> PlanningScene:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _collision_pairs(self) -> list[tuple[int, int]]:
        """Link index pairs of :data:`SELF_COLLISION_PAIRS` (checked for self-collision)."""
        index = {name: i for i, name in self.model.link_names.items()}
        return [(index[a], index[b]) for a, b in SELF_COLLISION_PAIRS]


def _compose(
    p1: np.ndarray, q1: np.ndarray, p2: np.ndarray, q2: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The transform (p1, q1) · (p2, q2): m and xyzw."""
    p, q = pybullet.multiplyTransforms(p1.tolist(), q1.tolist(), p2.tolist(), q2.tolist())
    return np.array(p), np.array(q)


def interpolate_path(path: np.ndarray, step: float) -> np.ndarray:
    """The states of a piecewise-linear path (k, 7) at most ``step`` rad apart (∞-norm)."""
    path = np.atleast_2d(np.asarray(path, dtype=np.float64))
    states = [path[:1]]
    for a, b in itertools.pairwise(path):
        n = max(1, int(np.ceil(np.max(np.abs(b - a)) / step)))
        t = np.linspace(0.0, 1.0, n + 1)[1:, None]
        states.append(a + t * (b - a))
    return np.concatenate(states)


def plan_path(
    scene: PlanningScene,
    q_from: np.ndarray,
    q_to: np.ndarray,
    rng_seed: int,
    *,
    timeout: float = 1.5,
) -> np.ndarray:
    """A collision-free joint path from ``q_from`` to ``q_to`` (RRTConnect, simplified).

    The scene's object state (absent, obstacle, attached) is that of the call. The
    edges are checked at :data:`CHECK_STEP`; the simplified path is checked again.

    Args:
        scene: the planning scene.
        q_from: (7,) rad, the start.
        q_to: (7,) rad, the goal.
        rng_seed: seeds OMPL's random numbers (the same seed gives the same path).
        timeout: s, the planner's time budget.

    Returns:
        (k, 7) rad, the waypoints from ``q_from`` to ``q_to`` (k ≥ 2).

    Raises:
        PlanFailed: the start or the goal is invalid, or no path in ``timeout``.
    """
    q_from = np.asarray(q_from, dtype=np.float64).reshape(7)
    q_to = np.asarray(q_to, dtype=np.float64).reshape(7)
    if not scene.is_valid(q_from):
        raise PlanFailed("the start configuration is in collision or outside the limits")
    if not scene.is_valid(q_to):
        raise PlanFailed("the goal configuration is in collision or outside the limits")
    straight = np.stack([q_from, q_to])
    if scene.path_is_valid(straight):
        return straight
    # OMPL warns (as an error) that reseeding after the first draw is not deterministic;
    # reseeding does restart its seed sequence (the tests check the same seed gives the
    # same path in one process), so the message is silenced.
    ou.setLogLevel(ou.LOG_NONE)
    ou.RNG.setSeed(int(rng_seed) % (2**31 - 1) + 1)
    ou.setLogLevel(ou.LOG_WARN)
    space = ob.RealVectorStateSpace(7)
    bounds = ob.RealVectorBounds(7)
    limits = scene.model.limits.position
    for j in range(7):
        bounds.setLow(j, float(limits[j, 0]))
        bounds.setHigh(j, float(limits[j, 1]))
    space.setBounds(bounds)
    setup = og.SimpleSetup(space)
    setup.setStateValidityChecker(lambda s: scene.is_valid(np.array([s[j] for j in range(7)])))
    si = setup.getSpaceInformation()
    si.setStateValidityCheckingResolution(CHECK_STEP / space.getMaximumExtent())
    planner = og.RRTConnect(si)
    setup.setPlanner(planner)
    start, goal = space.allocState(), space.allocState()
    for j in range(7):
        start[j], goal[j] = float(q_from[j]), float(q_to[j])
    setup.setStartAndGoalStates(start, goal)
    t0 = time.perf_counter()
    status = setup.solve(float(timeout))
    t1 = time.perf_counter()
    if not setup.haveExactSolutionPath():
        raise PlanFailed(f"RRTConnect found no path in {timeout:.2f} s ({status})")
    path = setup.getSolutionPath()
    simplifier = og.PathSimplifier(si)
    simplifier.reduceVertices(path)
    simplifier.ropeShortcutPath(path)
    simplifier.reduceVertices(path)
    logger.debug("RRTConnect: %.3f s, simplification %.3f s", t1 - t0, time.perf_counter() - t1)
    states = path.getStates()
    waypoints = np.array([[s[j] for j in range(7)] for s in states])
    waypoints[0], waypoints[-1] = q_from, q_to
    if not scene.path_is_valid(waypoints):
        raise PlanFailed("the simplified path is in collision")
    return waypoints


def time_parameterize(
    path: np.ndarray,
    limits: JointLimits,
    *,
    rate: float = 250.0,
    velocity_scale: float = 0.5,
    acceleration_scale: float = 0.5,
) -> JointTrajectory:
    """Time a piecewise-linear joint path within the limits (Ruckig, rest to rest).

    Each straight piece is a phase-synchronised jerk-limited motion from rest to rest,
    so every joint moves along the piece's straight line and the executed path is the
    checked one.

    Args:
        path: (k, 7) rad waypoints (k ≥ 1; one waypoint gives a single sample).
        limits: the arm's limits.
        rate: Hz, the samples' rate.
        velocity_scale: fraction of the URDF velocity limits used (0–1].
        acceleration_scale: fraction of the acceleration (and jerk) limits used (0–1].

    Returns:
        The trajectory sampled at ``rate`` (the last sample at the path's end).

    Raises:
        ValueError: bad scales or rate, or a waypoint outside the position limits.
        RuntimeError: Ruckig could not time a piece.
    """
    if not (0.0 < velocity_scale <= 1.0 and 0.0 < acceleration_scale <= 1.0 and rate > 0.0):
        raise ValueError("scales must be in (0, 1] and the rate positive")
    path = np.atleast_2d(np.asarray(path, dtype=np.float64))
    if path.shape[1] != 7:
        raise ValueError(f"expected a (k, 7) path, got {path.shape}")
    if not all(limits.within(q, tol=1e-6) for q in path):
        raise ValueError("a waypoint is outside the joint limits")
    dt = 1.0 / rate
    times, positions, velocities, accelerations = (
        [np.zeros(1)],
        [path[:1]],
        [np.zeros((1, 7))],
        [np.zeros((1, 7))],
    )
    t0 = 0.0
    otg = Ruckig(7)
    for a, b in itertools.pairwise(path):
        if np.max(np.abs(b - a)) < 1e-9:
            continue
        inp = InputParameter(7)
        inp.current_position, inp.target_position = a.tolist(), b.tolist()
        inp.current_velocity = inp.current_acceleration = [0.0] * 7
        inp.target_velocity = inp.target_acceleration = [0.0] * 7
        inp.max_velocity = (limits.velocity * velocity_scale).tolist()
        inp.max_acceleration = (limits.acceleration * acceleration_scale).tolist()
        inp.max_jerk = (JERK_LIMITS * acceleration_scale).tolist()
        inp.synchronization = Synchronization.Phase
        traj = Trajectory(7)
        result = otg.calculate(inp, traj)
        if result not in (Result.Working, Result.Finished):
            raise RuntimeError(f"Ruckig could not time a path piece ({result})")
        n = max(1, int(np.ceil(traj.duration / dt)))
        ts = np.linspace(0.0, traj.duration, n + 1)[1:]
        samples = [traj.at_time(float(t)) for t in ts]
        times.append(t0 + ts)
        positions.append(np.array([s[0] for s in samples]))
        velocities.append(np.array([s[1] for s in samples]))
        accelerations.append(np.array([s[2] for s in samples]))
        positions[-1][-1] = b
        velocities[-1][-1] = 0.0
        t0 += traj.duration
    return JointTrajectory(
        time=np.concatenate(times),
        position=np.concatenate(positions),
        velocity=np.concatenate(velocities),
        acceleration=np.concatenate(accelerations),
    )
