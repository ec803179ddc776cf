"""Bullet executes a planned episode: the ``bullet-dr`` world (and the nominal Bullet world).

The world holds the scenario's support and object exactly as the data's engine builds
them (:class:`~placeit.engine.simulation.Simulation`: same convex parts, mass, inertia,
friction, time step and solver iterations), the Panda from its URDF with its fingers
(:class:`~placeit.engine.deploy.arm.PandaModel`), the pick table and the floor
(:mod:`placeit.engine.deploy.bullet_cell`).

Control, at the scenario's time step (1/240 s by default):

- The arm: Bullet's default joint velocity motors are disabled; each step applies the
  computed-torque law ``τ = ID(q, q̇, q̈_d + Kp (q_d − q) + Kd (q̇_d − q̇))`` with Bullet's
  inverse dynamics of the arm (gravity compensation included; the held object is not
  in the model, the feedback takes its weight), ``Kp`` = 900 s⁻², ``Kd`` = 60 s⁻¹ (a
  critically damped 30 rad/s joint loop, stable at 240 Hz whatever the link inertia),
  clipped to the URDF's effort limits.
- The fingers: the left finger's position motor is limited to the Panda hand's finger
  force (70 N, :class:`~placeit.schemas.grasping.HandSpec`) and speed (0.05 m/s); the
  right finger follows it as a rack (:data:`COUPLING_FORCE`), as the QDGP hand's
  fingers do, so they close symmetrically; ``open`` drives each to half the script's
  opening, ``close`` to 0 (they stop on the object).

Randomised physics (:func:`draw_world_physics`, ``bullet-dr``): every friction
coefficient ×U(0.7, 1.3), the object's mass and inertia ×U(0.8, 1.2), the pick pose
moved by up to 5 mm horizontally and turned by up to 3° about the vertical (it stays
a resting pose), and a constant per-joint tracking offset per segment of standard
deviation 0.002 rad added to the controller's reference.

The trace: the object's pose at rest at the end (the world simulates, arm retreated
and fingers open, until the object's speed is below 1 mm/s and 0.01 rad/s, for at most
3 s), per segment whether the object is held (both fingers touch it and it stayed
within 2 cm of where the grasp put it in the hand), a collision when a contact between
the arm's links above the hand and the environment, or (while carrying: ``lift``,
``move``) between the hand or the object and the environment, pushes with more than
:data:`COLLISION_FORCE` N, the executed joint-path length and a frame (the arm's
configuration and the object's pose) at the start, after the start settling, and at
each segment's end: ``len(segments) + 1`` rows, as the MuJoCo world reports them.
"""

from __future__ import annotations

import logging

import numpy as np
from scipy.spatial.transform import Rotation

from placeit.engine.body import canonical_quat
from placeit.engine.bullet import pybullet
from placeit.engine.deploy.arm import PandaModel
from placeit.engine.deploy.bullet_cell import (
    add_cell_bodies,
    body_from_object,
    object_from_body,
    scale_friction,
)
from placeit.engine.deploy.contracts import (
    CellLayout,
    EpisodeScript,
    ExecutionTrace,
    Segment,
    WorldPhysics,
)
from placeit.engine.scene import ResolvedScenario
from placeit.engine.simulation import Simulation
from placeit.schemas.grasping import HandSpec

__all__ = ["COLLISION_FORCE", "COUPLING_FORCE", "BulletWorld", "draw_world_physics"]

logger = logging.getLogger(__name__)

#: N, a contact force above which an unexpected contact is a collision.
COLLISION_FORCE = 20.0
#: N, the force of the rack that keeps the right finger at the left one's coordinate
#: (the QDGP hand's coupling, :meth:`placeit.engine.grasping.hand.Hand.step`).
COUPLING_FORCE = 2000.0
#: s⁻², s⁻¹: the computed-torque loop's gains (30 rad/s, critically damped).
KP, KD = 900.0, 60.0
#: m: the held object may drift this far in the hand and still count as held.
HELD_DRIFT = 0.02
#: s: the longest the world waits for the object to come to rest at the end.
REST_LIMIT = 3.0
#: Settling before the arm moves, s (the object comes to rest on the pick table).
_START_SETTLE = 0.3
_REST_SPEED, _REST_SPIN = 1.0e-3, 1.0e-2
#: Segments during which the hand and the object should touch nothing but each other.
_CARRYING = ("lift", "move")


def draw_world_physics(rng: np.random.Generator, *, tracking_noise: float = 0.002) -> WorldPhysics:
    """The randomised physics of one ``bullet-dr`` episode.

    Args:
        rng: the episode's generator.
        tracking_noise: rad, the standard deviation of the per-segment tracking offset.

    Returns:
        friction ×U(0.7, 1.3), mass ×U(0.8, 1.2), a horizontal pick offset uniform in a
        5 mm disc, a pick rotation about the vertical uniform in ±3°.
    """
    friction = float(rng.uniform(0.7, 1.3))
    mass = float(rng.uniform(0.8, 1.2))
    radius = 0.005 * np.sqrt(rng.uniform())
    angle = rng.uniform(0.0, 2.0 * np.pi)
    yaw = float(rng.uniform(-1.0, 1.0) * np.deg2rad(3.0))
    return WorldPhysics(
        friction_scale=friction,
        mass_scale=mass,
        pick_position_noise=np.array([radius * np.cos(angle), radius * np.sin(angle), 0.0]),
        pick_rotation_noise=np.array([0.0, 0.0, yaw]),
        tracking_noise=tracking_noise,
    )


class BulletWorld:
    """Bullet executing episodes in one scenario's cell (a fresh state per episode).

    Args:
        scenario: the resolved scenario.
        layout: the cell.
        name: the world's name (``bullet-dr``, or ``bullet`` for the nominal world).
        hand: the hand's finger force, speed and friction (the QDGP hand's defaults).
    """

    def __init__(
        self,
        scenario: ResolvedScenario,
        layout: CellLayout,
        *,
        name: str = "bullet-dr",
        hand: HandSpec | None = None,
    ) -> None:
        self.name = name
        self.scenario = scenario
        self.layout = layout
        self.hand = hand or HandSpec()
        self.dt = float(scenario.spec.sim.dt)
        self._sim: Simulation | None = None

    # -- building -----------------------------------------------------------------

    def _build(self, physics: WorldPhysics) -> Simulation:
        """A fresh client with the cell, the arm and the object (physics applied)."""
        if self._sim is not None:
            self._sim.close()
        sim = Simulation.from_scenario(self.scenario)
        self._sim = sim
        c = sim.client
        fs = physics.friction_scale
        self.model = PandaModel(c, self.layout.base_position, self.layout.base_quat)
        self.cell = add_cell_bodies(c, self.layout, friction_scale=fs)
        self.environment = (*sim.support_ids, self.cell.pick_table, self.cell.floor)
        scale_friction(c, sim.object_id, self.scenario.object_friction, fs)
        for body in sim.support_ids:
            scale_friction(c, body, self.scenario.support_friction, fs)
        mp = sim.body.mass_properties
        pybullet.changeDynamics(
            sim.object_id,
            -1,
            mass=mp.mass * physics.mass_scale,
            localInertiaDiagonal=(mp.principal_inertia * physics.mass_scale).tolist(),
            physicsClientId=c,
        )
        arm = self.model.body
        for j in range(-1, pybullet.getNumJoints(arm, physicsClientId=c)):
            pybullet.changeDynamics(
                arm, j, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0, physicsClientId=c
            )
        f = self.hand.friction
        for j in self.model.finger_joints.tolist():
            pybullet.changeDynamics(
                arm,
                j,
                lateralFriction=f.lateral * fs,
                spinningFriction=f.spinning * fs,
                rollingFriction=f.rolling * fs,
                contactStiffness=self.hand.contact_stiffness,
                contactDamping=self.hand.contact_damping,
                physicsClientId=c,
            )
        pybullet.setJointMotorControlArray(
            arm,
            self.model.arm_joints.tolist(),
            pybullet.VELOCITY_CONTROL,
            forces=[0.0] * 7,
            physicsClientId=c,
        )
        return sim

    # -- the episode ----------------------------------------------------------------

    def execute(
        self, script: EpisodeScript, physics: WorldPhysics, rng: np.random.Generator
    ) -> ExecutionTrace:
        """See `World.execute`; ``rng`` draws the tracking offsets."""
        sim = self._build(physics)
        r_pick = Rotation.from_rotvec(physics.pick_rotation_noise) * Rotation.from_quat(
            script.object_quat
        )
        p_pick = np.asarray(script.object_position) + np.asarray(physics.pick_position_noise)
        bp, bq = body_from_object(sim.body, p_pick, canonical_quat(r_pick.as_quat()))
        sim.place_body(bp, bq)
        finger = self._finger_target("open", script.open_width, 0.0)
        self.model.set_configuration(script.q_start, finger)
        q_ref = np.asarray(script.q_start, dtype=np.float64)
        self._state = _EpisodeState()
        for _ in range(round(_START_SETTLE / self.dt)):
            self._step(q_ref, np.zeros(7), np.zeros(7), finger)
        held: list[bool] = []
        frames = [self.model.configuration()]
        frame_objects = [np.concatenate(self._object_pose())]
        grasp_in_hand: np.ndarray | None = None
        for segment in script.segments:
            offset = rng.normal(0.0, physics.tracking_noise, 7) if physics.tracking_noise else 0.0
            finger = self._finger_target(segment.gripper, script.open_width, finger)
            self._run_segment(segment, offset, finger)
            if segment.name == "grasp":
                grasp_in_hand = self._object_in_hand()
            held.append(self._is_held(grasp_in_hand))
            frames.append(self.model.configuration())
            frame_objects.append(np.concatenate(self._object_pose()))
        self._settle(finger)
        p, q = self._object_pose()
        return ExecutionTrace(
            object_position=p,
            object_quat=q,
            held=tuple(held),
            collision=self._state.collision,
            executed_length=self._state.length,
            frames=np.array(frames),
            frame_objects=np.array(frame_objects),
        )

    def close(self) -> None:
        """Free the Bullet client (idempotent)."""
        if self._sim is not None:
            self._sim.close()
            self._sim = None

    # -- stepping -------------------------------------------------------------------

    def _finger_target(self, gripper: str, open_width: float, current: float) -> float:
        """Each finger's target, m: half the opening, 0 to close, unchanged to hold."""
        if gripper == "open":
            return float(np.clip(open_width / 2.0, 0.0, self.model.limits.finger_travel))
        if gripper == "close":
            return 0.0
        return current

    def _run_segment(self, segment: Segment, offset: np.ndarray | float, finger: float) -> None:
        traj = segment.trajectory
        n = int(np.ceil((traj.duration + segment.settle) / self.dt))
        carrying = segment.name in _CARRYING
        for i in range(1, n + 1):
            t = traj.time[0] + i * self.dt
            q_d, qd_d = traj.sample(t)
            if t <= traj.time[-1]:
                qdd_d = np.array(
                    [np.interp(t, traj.time, traj.acceleration[:, j]) for j in range(7)]
                )
            else:
                qdd_d = np.zeros(7)
            self._step(q_d + offset, qd_d, qdd_d, finger, carrying=carrying)

    def _step(
        self,
        q_d: np.ndarray,
        qd_d: np.ndarray,
        qdd_d: np.ndarray,
        finger: float,
        *,
        carrying: bool = False,
    ) -> None:
        c, arm = self._sim.client, self.model.body  # type: ignore[union-attr]
        joints = [*self.model.arm_joints.tolist(), *self.model.finger_joints.tolist()]
        states = pybullet.getJointStates(arm, joints, physicsClientId=c)
        q = np.array([s[0] for s in states])
        qd = np.array([s[1] for s in states])
        qdd = np.zeros(9)
        qdd[:7] = qdd_d + KP * (q_d - q[:7]) + KD * (qd_d - qd[:7])
        tau = pybullet.calculateInverseDynamics(
            arm, q.tolist(), qd.tolist(), qdd.tolist(), physicsClientId=c
        )
        effort = self.model.limits.effort
        torque = np.clip(np.asarray(tau[:7]), -effort, effort)
        pybullet.setJointMotorControlArray(
            arm,
            self.model.arm_joints.tolist(),
            pybullet.TORQUE_CONTROL,
            forces=torque.tolist(),
            physicsClientId=c,
        )
        left, right = self.model.finger_joints.tolist()
        pybullet.setJointMotorControl2(
            arm,
            left,
            pybullet.POSITION_CONTROL,
            targetPosition=finger,
            force=self.hand.finger_force,
            maxVelocity=self.hand.finger_speed,
            physicsClientId=c,
        )
        # the rack: the right finger follows the left one (as the QDGP hand, Hand.step)
        pybullet.setJointMotorControl2(
            arm,
            right,
            pybullet.POSITION_CONTROL,
            targetPosition=float(q[7]),
            force=COUPLING_FORCE,
            positionGain=1.0,
            physicsClientId=c,
        )
        pybullet.stepSimulation(physicsClientId=c)
        q_now = self.model.configuration()
        if self._state.last_q is not None:
            self._state.length += float(np.linalg.norm(q_now - self._state.last_q))
        self._state.last_q = q_now
        if not self._state.collision and self._collides(carrying):
            self._state.collision = True

    def _collides(self, carrying: bool) -> bool:
        c, arm, obj = self._sim.client, self.model.body, self._sim.object_id  # type: ignore[union-attr]
        hand_links = {self.model.hand_link, *self.model.finger_joints.tolist()}
        for env in self.environment:
            for p in pybullet.getContactPoints(arm, env, physicsClientId=c):
                if p[3] == -1:  # the fixed base may stand on the environment
                    continue
                if p[9] > COLLISION_FORCE and (p[3] not in hand_links or carrying):
                    return True
            if carrying:
                for p in pybullet.getContactPoints(obj, env, physicsClientId=c):
                    if p[9] > COLLISION_FORCE:
                        return True
        return False

    def _settle(self, finger: float) -> None:
        c, obj = self._sim.client, self._sim.object_id  # type: ignore[union-attr]
        q_hold = self.model.configuration()
        for _ in range(int(np.ceil(REST_LIMIT / self.dt))):
            self._step(q_hold, np.zeros(7), np.zeros(7), finger)
            v, w = pybullet.getBaseVelocity(obj, physicsClientId=c)
            if np.linalg.norm(v) < _REST_SPEED and np.linalg.norm(w) < _REST_SPIN:
                return

    # -- observations ------------------------------------------------------------------

    def _object_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The object mesh frame in the world: (3,) m, (4,) xyzw."""
        sim = self._sim
        p, q = pybullet.getBasePositionAndOrientation(sim.object_id, physicsClientId=sim.client)  # type: ignore[union-attr]
        return object_from_body(sim.body, np.array(p), np.array(q))  # type: ignore[union-attr]

    def _object_in_hand(self) -> np.ndarray:
        """(3,) m, the object's origin in the hand frame."""
        hand_p, hand_q = self.model.current_hand_pose()
        p, _ = self._object_pose()
        return Rotation.from_quat(hand_q).inv().apply(p - hand_p)

    def _is_held(self, grasp_in_hand: np.ndarray | None) -> bool:
        if grasp_in_hand is None:
            return False
        c, arm, obj = self._sim.client, self.model.body, self._sim.object_id  # type: ignore[union-attr]
        touching = all(
            pybullet.getContactPoints(arm, obj, linkIndexA=j, physicsClientId=c)
            for j in self.model.finger_joints.tolist()
        )
        drift = float(np.linalg.norm(self._object_in_hand() - grasp_in_hand))
        return bool(touching and drift < HELD_DRIFT)


class _EpisodeState:
    """What an episode accumulates while it runs."""

    def __init__(self) -> None:
        self.collision = False
        self.length = 0.0
        self.last_q: np.ndarray | None = None
