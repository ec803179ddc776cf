"""The ``mujoco`` deployment world: MuJoCo executes a planned episode with the Panda.

The model (docs/design.md §10) is the scene of the second-engine stage
(:class:`~placeit.engine.mujoco_scene.MujocoScene`: the object's free body with its
hulls, mass, inertia and friction, and the static support at its pose) with, added to
a copy of its ``MjSpec``:

- the Panda of :mod:`placeit.engine.deploy.mujoco_arm` (the URDF the Bullet side
  loads, compiled by MuJoCo), its ``panda_link0`` at the cell's base pose
  (:class:`~placeit.engine.deploy.contracts.CellLayout`), names prefixed ``arm/``;
- the pick table: a static box (:func:`~placeit.engine.deploy.cell.pick_table_spec`,
  the cell's 0.6 × 0.6 × 0.04 m table, top at z = 0 of the pick-table frame);
- the cell's floor plane at the tables' underside
  (:func:`~placeit.engine.deploy.cell.floor_height_world`);
- explicit contact pairs finger × object and object × pick table, with the pair's
  friction combined by Bullet's rule (:func:`~placeit.engine.mujoco_scene.combined_friction`).

Control, each time step: ``sim.dt / MujocoSettings.substeps``, 1/480 s by default (2
substeps of the scenario's 1/240 s; at 1/240 s the fingers' stiff drive loses the mug
of the tests' episode):

- the arm: computed torque — τ = M(q) (q̈_d + k_p (q_d − q) + k_d (q̇_d − q̇)) + b(q, q̇),
  with ``b = qfrc_bias`` (gravity, Coriolis and centrifugal terms of the arm and its
  fingers), clipped to the URDF's effort limits, tracking each segment's
  :class:`~placeit.engine.deploy.contracts.JointTrajectory` (linear interpolation of
  its samples; held at the last one during ``settle``). The gains are
  :class:`ArmGains` (a 40 rad/s, critically damped error dynamics by default). The
  held object's weight is *not* compensated: the feedback carries it, as a real
  impedance controller would.
- the fingers: the speed-commanded drive of :mod:`~placeit.engine.deploy.mujoco_arm`
  (at most ``HandSpec.finger_speed``; a blocked finger pushes with
  ``HandSpec.finger_force``); ``open`` drives each finger to half the script's
  ``open_width``, ``close`` closes them until the object stops them, pushing with the
  finger force; ``hold`` keeps the previous command.

:class:`~placeit.engine.deploy.contracts.WorldPhysics` is applied even though the
``mujoco`` world normally runs nominal: ``friction_scale`` multiplies every friction
coefficient of the model (geoms and pairs), ``mass_scale`` the object's mass and
inertia, the pick-pose noise moves the object's start pose (the position noise added
in the world, the rotation noise a rotation vector applied in the world, about the
object frame's origin), and ``tracking_noise`` draws one constant per-joint offset of
the commanded position per segment (rad, from the episode's generator — the only
randomness of the world).

An episode: the arm at ``q_start`` with the fingers at ``open_width``, the object at
the pick pose at rest; :data:`START_SETTLE` s of simulation holding that (the object
settles on the pick table); the segments in order; then simulation holding the last
configuration until the object is at rest (speeds under :data:`REST_LINEAR_SPEED` and
:data:`REST_ANGULAR_SPEED` for :data:`REST_WINDOW` s) or :data:`REST_LIMIT` s passed.

What the trace reports:

- ``held`` at each segment's end: both finger pads touch the object, and the object
  moved with the hand — its position in the hand frame drifted less than
  :data:`HELD_DRIFT` over the segment;
- ``collision``: a contact whose normal force exceeds :data:`COLLISION_FORCE` between
  an arm link or finger and a static geom (support, pick table, floor) in any
  segment, or between the object and a static geom in a segment where the object is
  attached and is not expected to touch anything (every attached segment but
  :data:`CONTACT_SEGMENTS`: grasping, lifting off, placing, releasing); contacts are
  checked every :data:`CONTACT_CHECK_EVERY` time steps;
- the final object pose: the object mesh frame in the world (converted from MuJoCo's
  body frame at this boundary by the scene's shared frame functions), ``x, y, z, w``;
- ``executed_length``: the sum of the arm's joint-space steps over every time step;
- ``frames`` / ``frame_objects``: the arm's configuration and the object's pose
  (``x, y, z`` m and ``x, y, z, w``, world) at the start (after :data:`START_SETTLE`)
  and at each segment's end: ``len(segments) + 1`` rows.

This module does not import PyBullet, directly or through another module.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Literal

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from placeit.engine.body import canonical_quat, rotate
from placeit.engine.deploy.cell import (
    PickTableSpec,
    cell_layout,
    floor_height_world,
    pick_table_spec,
)
from placeit.engine.deploy.contracts import (
    CellLayout,
    EpisodeScript,
    ExecutionTrace,
    JointTrajectory,
    Segment,
    WorldPhysics,
)
from placeit.engine.deploy.mujoco_arm import (
    FINGER_ACTUATORS,
    FINGER_CLOSED_TARGET,
    FINGER_LINKS,
    FINGER_POSITION_GAIN,
    HAND_BODY,
    PANDA_LINKS,
    panda_spec,
)
from placeit.engine.deploy.panda import ARM_JOINTS, FINGER_JOINTS
from placeit.engine.mujoco_scene import (
    OBJECT_BODY,
    MujocoScene,
    MujocoSettings,
    combined_friction,
    xyzw_to_wxyz,
)
from placeit.engine.scene import ResolvedScenario
from placeit.schemas.grasping import HandSpec

__all__ = [
    "ARM_PREFIX",
    "COLLISION_FORCE",
    "CONTACT_CHECK_EVERY",
    "CONTACT_SEGMENTS",
    "HELD_DRIFT",
    "REST_ANGULAR_SPEED",
    "REST_LIMIT",
    "REST_LINEAR_SPEED",
    "REST_WINDOW",
    "START_SETTLE",
    "ArmGains",
    "MujocoWorld",
]

logger = logging.getLogger(__name__)

#: Prefix of the arm's element names in the model.
ARM_PREFIX = "arm/"
#: Normal force above which an unexpected contact is a collision, N.
COLLISION_FORCE = 10.0
#: Contacts are checked for collisions every this many time steps (~8 ms).
CONTACT_CHECK_EVERY = 4
#: Segments during which the attached object may touch the tables or the support.
CONTACT_SEGMENTS: frozenset[str] = frozenset({"grasp", "lift", "place", "release"})
#: Largest drift of the object in the hand frame over a segment for it to be held, m.
HELD_DRIFT = 0.01
#: Simulated time before the first segment, s (the object settles at the pick pose).
START_SETTLE = 0.2
#: The object is at rest when its COM speed is below this, m/s …
REST_LINEAR_SPEED = 0.005
#: … and its angular speed below this, rad/s …
REST_ANGULAR_SPEED = 0.05
#: … for this long, s.
REST_WINDOW = 0.1
#: Longest simulation after the last segment, s.
REST_LIMIT = 3.0

# Contact classes of the model's geoms.
_OTHER, _OBJECT, _STATIC, _ARM, _FINGER_L, _FINGER_R = range(6)
# contype / conaffinity of the static geoms: they touch the object (bit 1), the arm's
# links (which have contype 2 and conaffinity 1) and the fingers (contype 4).
_STATIC_BITS = (1, 1 | 4)
# The pick table: no dynamic contact with the object (explicit pairs instead).
_PICK_TABLE_BITS = (8, 2 | 4)


@dataclass(frozen=True)
class ArmGains:
    """Gains of the computed-torque law (acceleration units).

    Attributes:
        kp: (7,) 1/s², position gain.
        kd: (7,) 1/s, velocity gain.
    """

    kp: np.ndarray = field(default_factory=lambda: np.full(7, 1600.0))
    kd: np.ndarray = field(default_factory=lambda: np.full(7, 80.0))

    def __post_init__(self) -> None:
        kp, kd = np.asarray(self.kp, dtype=np.float64), np.asarray(self.kd, dtype=np.float64)
        if kp.shape != (7,) or kd.shape != (7,) or np.any(kp <= 0.0) or np.any(kd < 0.0):
            raise ValueError("ArmGains needs (7,) positive kp and (7,) non-negative kd")
        object.__setattr__(self, "kp", kp)
        object.__setattr__(self, "kd", kd)


class MujocoWorld:
    """The ``mujoco`` world (contracts.World): MuJoCo executes an episode's plan.

    One model per world, one episode at a time: :meth:`execute` sets the model's
    friction and the object's mass for its episode (from the nominal values kept at
    construction) and simulates in a fresh ``MjData``.

    Args:
        scenario: the resolved scenario (object and support, as the data's).
        layout: where the arm base and the pick table stand (default: the cell of
            :func:`~placeit.engine.deploy.cell.cell_layout`).
        hand: the hand (default: the Panda hand, QDGP's).
        settings: MuJoCo's solver and contact settings (default: the scene's, with 2
            substeps: a 1/480 s time step for the arm's control).
        gains: the arm controller's gains.
        pick_table: the pick table's box (default: the cell's).

    Raises:
        ValueError: MuJoCo rejected the model.
    """

    name: Literal["mujoco"] = "mujoco"

    def __init__(
        self,
        scenario: ResolvedScenario,
        layout: CellLayout | None = None,
        *,
        hand: HandSpec | None = None,
        settings: MujocoSettings | None = None,
        gains: ArmGains | None = None,
        pick_table: PickTableSpec | None = None,
    ) -> None:
        self.hand = hand or HandSpec()
        self.layout = layout if layout is not None else cell_layout(scenario)
        self.gains = gains or ArmGains()
        self.pick_table = pick_table or pick_table_spec()
        self.scene = MujocoScene(scenario, settings or MujocoSettings(substeps=2))
        self.spec = self._build_spec(scenario)
        try:
            self.model = self.spec.compile()
        except ValueError as exc:
            raise ValueError(f"MuJoCo rejected the deployment cell: {exc}") from exc
        m = self.model
        self.timestep = float(m.opt.timestep)
        self._arm_q = _block([m.jnt_qposadr[m.joint(ARM_PREFIX + j).id] for j in ARM_JOINTS])
        self._arm_v = _block([m.jnt_dofadr[m.joint(ARM_PREFIX + j).id] for j in ARM_JOINTS])
        self._finger_q = _block([m.jnt_qposadr[m.joint(ARM_PREFIX + j).id] for j in FINGER_JOINTS])
        self._arm_u = _block([m.actuator(f"{ARM_PREFIX}arm_joint{i}").id for i in range(1, 8)])
        self._finger_u = _block([m.actuator(ARM_PREFIX + a).id for a in FINGER_ACTUATORS])
        self._effort = m.actuator_ctrlrange[self._arm_u, 1].copy()
        self._object_body = m.body(OBJECT_BODY).id
        self._object_q = int(m.jnt_qposadr[m.body_jntadr[self._object_body]])
        self._object_v = int(m.jnt_dofadr[m.body_jntadr[self._object_body]])
        self._hand_body = m.body(ARM_PREFIX + HAND_BODY).id
        self._geom_class = self._classify_geoms()
        # Nominal values WorldPhysics scales from.
        self._geom_friction = m.geom_friction.copy()
        self._pair_friction = m.pair_friction.copy()
        self._object_mass = float(m.body_mass[self._object_body])
        self._object_inertia = m.body_inertia[self._object_body].copy()
        logger.debug(
            "mujoco deployment world built",
            extra={
                "action": "mujoco_world",
                "scenario": scenario.spec.name,
                "timestep": self.timestep,
                "ngeom": m.ngeom,
                "npair": m.npair,
            },
        )

    # -- construction -------------------------------------------------------------

    def _build_spec(self, scenario: ResolvedScenario) -> mujoco.MjSpec:
        scene, layout, st = self.scene, self.layout, self.scene.settings
        spec = scene.spec.copy()
        spec.modelname = f"placeit-deploy-{scenario.spec.name}"
        for geom in spec.worldbody.geoms:  # the support's parts
            geom.contype, geom.conaffinity = _STATIC_BITS
        frame = spec.worldbody.add_frame(
            pos=np.asarray(layout.base_position, dtype=np.float64).tolist(),
            quat=xyzw_to_wxyz(canonical_quat(layout.base_quat)).tolist(),
        )
        spec.attach(panda_spec(self.hand), frame=frame, prefix=ARM_PREFIX)

        table = self.pick_table
        r_wt = Rotation.from_quat(layout.pick_table_quat)
        spec.worldbody.add_geom(
            name="pick_table",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=np.asarray(table.half_extents, dtype=np.float64).tolist(),
            pos=(layout.pick_table_position + r_wt.apply(table.box_center)).tolist(),
            quat=xyzw_to_wxyz(canonical_quat(r_wt.as_quat())).tolist(),
            contype=_PICK_TABLE_BITS[0],
            conaffinity=_PICK_TABLE_BITS[1],
            condim=st.condim,
        )
        floor_z = floor_height_world(layout)
        spec.worldbody.add_geom(
            name="floor",
            type=mujoco.mjtGeom.mjGEOM_PLANE,
            size=[0.0, 0.0, 1.0],
            pos=[0.0, 0.0, floor_z],
            contype=_STATIC_BITS[0],
            conaffinity=_STATIC_BITS[1],
            condim=st.condim,
        )

        obj_friction = scene.scenario.object_friction
        parts = [f"object_part_{i}" for i in range(len(scene.object_parts))]
        pairs: list[tuple[str, str, np.ndarray]] = []
        finger_friction = combined_friction(obj_friction, self.hand.friction)
        for link in FINGER_LINKS:
            pairs += [(f"{ARM_PREFIX}{link}_collision", p, finger_friction) for p in parts]
        table_friction = combined_friction(obj_friction, table.friction)
        pairs += [("pick_table", p, table_friction) for p in parts]
        for geom1, geom2, friction in pairs:
            mu = friction.tolist()
            spec.add_pair(
                geomname1=geom1,
                geomname2=geom2,
                condim=st.condim,
                friction=[mu[0], mu[0], mu[1], mu[2], mu[2]],
                solref=list(st.solref),
                solimp=list(st.solimp),
            )
        return spec

    def _classify_geoms(self) -> np.ndarray:
        m = self.model
        classes = np.full(m.ngeom, _OTHER, dtype=np.int64)
        arm_bodies = {m.body(ARM_PREFIX + link).id for link in PANDA_LINKS}
        left, right = (m.body(ARM_PREFIX + link).id for link in FINGER_LINKS)
        for g in range(m.ngeom):
            body = int(m.geom_bodyid[g])
            if body == self._object_body:
                classes[g] = _OBJECT
            elif body == 0:
                classes[g] = _STATIC
            elif body == left:
                classes[g] = _FINGER_L
            elif body == right:
                classes[g] = _FINGER_R
            elif body in arm_bodies:
                classes[g] = _ARM
        return classes

    # -- frames ---------------------------------------------------------------------

    def _object_qpos(self, position: np.ndarray, quat: np.ndarray) -> np.ndarray:
        """(7,) free-joint qpos of the object mesh frame at ``position``, ``quat`` (world)."""
        r_sw = self.scene.support_rotation.inv()
        p_s = rotate(r_sw, np.asarray(position, dtype=np.float64) - self.scene.support_position)
        q_s = (r_sw * Rotation.from_quat(quat)).as_quat()
        return self.scene.qpos_from_object(p_s, q_s)[0]

    def _object_pose(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """The object mesh frame in the world: (3,) m and (4,) ``x, y, z, w``, ``w ≥ 0``."""
        p_s, q_s = self.scene.object_from_qpos(data.qpos[self._object_q : self._object_q + 7])
        r_ws = self.scene.support_rotation
        position = self.scene.support_position + rotate(r_ws, p_s)[0]
        quat = canonical_quat((r_ws * Rotation.from_quat(q_s[0])).as_quat())
        return position, quat

    def _object_in_hand(self, data: mujoco.MjData) -> np.ndarray:
        """(3,) the object's COM in the hand frame, m."""
        hand_r = data.xmat[self._hand_body].reshape(3, 3)
        offset = data.xpos[self._object_body] - data.xpos[self._hand_body]
        return hand_r.T @ offset

    # -- physics --------------------------------------------------------------------

    def _apply_physics(self, physics: WorldPhysics) -> None:
        m = self.model
        if physics.friction_scale < 0.0 or physics.mass_scale <= 0.0:
            raise ValueError(
                "friction_scale must be ≥ 0 and mass_scale > 0, got "
                f"{physics.friction_scale} and {physics.mass_scale}"
            )
        m.geom_friction[:] = self._geom_friction * physics.friction_scale
        m.pair_friction[:] = self._pair_friction * physics.friction_scale
        m.body_mass[self._object_body] = self._object_mass * physics.mass_scale
        m.body_inertia[self._object_body] = self._object_inertia * physics.mass_scale

    # -- execution ------------------------------------------------------------------

    def execute(
        self, script: EpisodeScript, physics: WorldPhysics, rng: np.random.Generator
    ) -> ExecutionTrace:
        """See `World.execute`; the trace is described in the module docstring.

        Raises:
            ValueError: the script or the physics is malformed, or the simulation
                diverged (non-finite state).
        """
        if len(script.segments) == 0:
            raise ValueError("the episode script has no segments")
        m = self.model
        self._apply_physics(physics)
        data = mujoco.MjData(m)
        mujoco.mj_setConst(m, data)

        # The start: arm at q_start, fingers open, the object at the (noisy) pick pose.
        q_start = np.asarray(script.q_start, dtype=np.float64)
        if q_start.shape != (7,):
            raise ValueError(f"q_start must be (7,), got {q_start.shape}")
        data.qpos[self._arm_q] = q_start
        open_q = float(np.clip(0.5 * script.open_width, 0.0, self.hand.finger_travel))
        data.qpos[self._finger_q] = open_q
        r_pick = Rotation.from_rotvec(physics.pick_rotation_noise) * Rotation.from_quat(
            script.object_quat
        )
        p_pick = np.asarray(script.object_position, dtype=np.float64) + physics.pick_position_noise
        data.qpos[self._object_q : self._object_q + 7] = self._object_qpos(p_pick, r_pick.as_quat())
        mujoco.mj_forward(m, data)

        run = _Run(self, data, finger_goal=open_q)
        hold = _constant_trajectory(q_start)
        run.follow(hold, START_SETTLE, np.zeros(7), check_object=False)

        held: list[bool] = []
        frames = [data.qpos[self._arm_q].copy()]
        frame_objects = [np.concatenate(self._object_pose(data))]
        for segment in script.segments:
            offset = (
                rng.normal(0.0, physics.tracking_noise, 7)
                if physics.tracking_noise > 0.0
                else np.zeros(7)
            )
            if segment.gripper == "open":
                run.finger_goal = open_q
            elif segment.gripper == "close":
                run.finger_goal = FINGER_CLOSED_TARGET
            start_in_hand = self._object_in_hand(data)
            check_object = segment.attached and segment.name not in CONTACT_SEGMENTS
            run.follow(
                segment.trajectory,
                segment.trajectory.duration + segment.settle,
                offset,
                check_object=check_object,
            )
            drift = float(np.linalg.norm(self._object_in_hand(data) - start_in_hand))
            held.append(run.fingers_touch_object() and drift < HELD_DRIFT)
            frames.append(data.qpos[self._arm_q].copy())
            frame_objects.append(np.concatenate(self._object_pose(data)))
            logger.debug(
                "segment executed",
                extra={
                    "action": "mujoco_segment",
                    "segment": segment.name,
                    "held": held[-1],
                    "drift": drift,
                    "collision": run.collision,
                },
            )
        run.settle_object(_constant_trajectory(_last_position(script.segments[-1])))
        position, quat = self._object_pose(data)
        return ExecutionTrace(
            object_position=position,
            object_quat=quat,
            held=tuple(held),
            collision=run.collision,
            executed_length=run.length,
            frames=np.array(frames),
            frame_objects=np.array(frame_objects),
        )

    def close(self) -> None:
        """Nothing to free: MuJoCo's model and data are freed with this object."""


def _block(indices: list[int]) -> slice:
    """The consecutive indices as a slice (the arm's joints and actuators are in order).

    Raises:
        ValueError: they are not consecutive (the model is not the one this module builds).
    """
    first = int(indices[0])
    if [int(i) for i in indices] != list(range(first, first + len(indices))):
        raise ValueError(f"expected consecutive model indices, got {indices}")
    return slice(first, first + len(indices))


def _constant_trajectory(q: np.ndarray) -> JointTrajectory:
    """A one-sample trajectory holding ``q`` (7,) rad."""
    zero = np.zeros((1, 7))
    return JointTrajectory(np.zeros(1), np.asarray(q, dtype=np.float64)[None, :], zero, zero)


def _last_position(segment: Segment) -> np.ndarray:
    return np.asarray(segment.trajectory.position[-1], dtype=np.float64)


class _Run:
    """The state of one episode's simulation: the data, the finger goal, what was seen."""

    def __init__(self, world: MujocoWorld, data: mujoco.MjData, finger_goal: float) -> None:
        self.world = world
        self.data = data
        self.finger_goal = finger_goal
        self.collision = False
        self.length = 0.0
        m = world.model
        self._res = np.zeros(m.nv)
        self._acc = np.zeros(m.nv)
        self._force = np.zeros(6)

    def follow(
        self, trajectory: JointTrajectory, duration: float, offset: np.ndarray, check_object: bool
    ) -> None:
        """Track ``trajectory`` for ``duration`` s (held at its end), command offset (7,) rad."""
        w = self.world
        dt = w.timestep
        n = max(1, int(np.ceil(duration / dt - 1e-9)))
        t = trajectory.time[0] + dt * np.arange(1, n + 1)
        q_d, qd_d, qdd_d = _samples(trajectory, t)
        q_d = q_d + offset
        for k in range(n):
            self.step(q_d[k], qd_d[k], qdd_d[k])
            if k % CONTACT_CHECK_EVERY == 0:
                self._check_contacts(check_object)
        self.check_finite()

    def settle_object(self, hold: JointTrajectory) -> None:
        """Hold ``hold`` until the object is at rest (module docstring) or the limit passes."""
        w, data = self.world, self.data
        q, zero = hold.position[0], np.zeros(7)
        window = max(1, int(np.ceil(REST_WINDOW / w.timestep)))
        limit = int(np.ceil(REST_LIMIT / w.timestep))
        still = 0
        for _ in range(limit):
            self.step(q, zero, zero)
            v = data.qvel[w._object_v : w._object_v + 6]
            resting = (
                np.linalg.norm(v[:3]) < REST_LINEAR_SPEED
                and np.linalg.norm(v[3:]) < REST_ANGULAR_SPEED
            )
            still = still + 1 if resting else 0
            if still >= window:
                self.check_finite()
                return
        self.check_finite()
        logger.debug("object not at rest after the limit", extra={"action": "mujoco_rest"})

    def step(self, q_d: np.ndarray, qd_d: np.ndarray, qdd_d: np.ndarray) -> None:
        """One time step: the arm's computed torque and the fingers' drive."""
        w, m, data = self.world, self.world.model, self.data
        arm_q, arm_v = w._arm_q, w._arm_v
        mujoco.mj_step1(m, data)
        q = data.qpos[arm_q].copy()
        self._acc[arm_v] = qdd_d + w.gains.kp * (q_d - q) + w.gains.kd * (qd_d - data.qvel[arm_v])
        mujoco.mj_mulM(m, data, self._res, self._acc)
        tau = self._res[arm_v] + data.qfrc_bias[arm_v]
        data.ctrl[w._arm_u] = np.minimum(np.maximum(tau, -w._effort), w._effort)
        speed = w.hand.finger_speed
        command = FINGER_POSITION_GAIN * (self.finger_goal - data.qpos[w._finger_q])
        data.ctrl[w._finger_u] = np.minimum(np.maximum(command, -speed), speed)
        mujoco.mj_step2(m, data)
        step = data.qpos[arm_q] - q
        self.length += math.sqrt(float(step @ step))

    def check_finite(self) -> None:
        """Raise if the simulation diverged.

        Raises:
            ValueError: a non-finite state.
        """
        if not (np.all(np.isfinite(self.data.qpos)) and np.all(np.isfinite(self.data.qvel))):
            raise ValueError("the MuJoCo simulation diverged (non-finite state)")

    def _check_contacts(self, check_object: bool) -> None:
        """Record a collision: an unexpected contact above the force threshold."""
        if self.collision:
            return
        w, m, data = self.world, self.world.model, self.data
        n = data.ncon
        if n == 0:
            return
        geoms = data.contact.geom[:n]
        c1, c2 = w._geom_class[geoms[:, 0]], w._geom_class[geoms[:, 1]]
        static = (c1 == _STATIC) | (c2 == _STATIC)
        other = np.where(c1 == _STATIC, c2, c1)
        robot = (other == _ARM) | (other == _FINGER_L) | (other == _FINGER_R)
        suspects = static & (robot | ((other == _OBJECT) & check_object))
        for i in np.flatnonzero(suspects):
            mujoco.mj_contactForce(m, data, int(i), self._force)
            if self._force[0] > COLLISION_FORCE:
                self.collision = True
                logger.debug(
                    "collision",
                    extra={
                        "action": "mujoco_collision",
                        "geoms": [m.geom(int(g)).name for g in geoms[i]],
                        "force": float(self._force[0]),
                    },
                )
                return

    def fingers_touch_object(self) -> bool:
        """Whether both finger pads touch the object now."""
        w, data = self.world, self.data
        n = data.ncon
        geoms = data.contact.geom[:n]
        c1, c2 = w._geom_class[geoms[:, 0]], w._geom_class[geoms[:, 1]]
        on_object = (c1 == _OBJECT) | (c2 == _OBJECT)
        other = np.where(c1 == _OBJECT, c2, c1)[on_object]
        return bool(np.any(other == _FINGER_L) and np.any(other == _FINGER_R))


def _samples(
    trajectory: JointTrajectory, t: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(n, 7) position, velocity and acceleration at times ``t`` (n,) s, held at the ends.

    The velocity and acceleration are zero once the trajectory's end has passed.
    """
    time = np.asarray(trajectory.time, dtype=np.float64)
    tc = np.clip(t, time[0], time[-1])
    moving = (t <= time[-1])[:, None]

    def interp(values: np.ndarray) -> np.ndarray:
        v = np.asarray(values, dtype=np.float64)
        return np.stack([np.interp(tc, time, v[:, j]) for j in range(7)], axis=1)

    q = interp(trajectory.position)
    qd = interp(trajectory.velocity) * moving
    qdd = interp(trajectory.acceleration) * moving
    return q, qd, qdd
