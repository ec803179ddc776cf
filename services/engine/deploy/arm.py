"""The Franka Panda of ``pybullet_data/franka_panda/panda.urdf``: limits, joints, kinematics.

:func:`panda_limits` parses the URDF with the standard library's XML parser (so the
MuJoCo world reads the same numbers); :class:`PandaModel` loads the URDF in a Bullet
client with a fixed base at the cell's base pose (:mod:`placeit.engine.deploy.cell`)
and gives the arm's forward kinematics. The hand frame is the ``panda_hand`` link
frame, the QDGP hand frame (:mod:`placeit.engine.grasping.hand`, docs/design.md §9):
+z approach, fingers closing along y, TCP at z = 0.105 m.
"""

from __future__ import annotations

import logging
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from placeit.engine.body import canonical_quat
from placeit.engine.bullet import pybullet
from placeit.engine.deploy.panda import ARM_JOINTS, FINGER_JOINTS, panda_urdf_path

__all__ = [
    "ACCELERATION_LIMITS",
    "HAND_LINK",
    "HOME",
    "JointLimits",
    "PandaModel",
    "panda_limits",
]

logger = logging.getLogger(__name__)

#: The hand link: its frame is the QDGP hand frame.
HAND_LINK = "panda_hand"
#: Joint acceleration limits, rad/s² — Franka Emika, "Robot and interface
#: specifications" (Franka Control Interface documentation, limits for Panda):
#: q̈_max = [15, 7.5, 10, 12.5, 15, 20, 20] rad/s². The URDF does not carry them.
ACCELERATION_LIMITS = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])
#: Home configuration, rad: Franka's "ready" pose (libfranka's examples and
#: franka_ros' default start): q = [0, −π/4, 0, −3π/4, 0, π/2, π/4]. The hand points
#: straight down, its fingers closing along the base's y axis, the hand frame 0.31 m in
#: front of the base and 0.59 m above it (the TCP 0.485 m above it).
HOME = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])


@dataclass(frozen=True)
class JointLimits:
    """The arm's 7 joint limits.

    Attributes:
        position: (7, 2) rad, lower and upper bound (URDF ``<limit lower upper>``).
        velocity: (7,) rad/s (URDF ``<limit velocity>``).
        acceleration: (7,) rad/s² (Franka's datasheet, :data:`ACCELERATION_LIMITS`).
        effort: (7,) N·m (URDF ``<limit effort>``).
        finger_travel: m, the finger joints' upper bound (URDF, 0.04).
    """

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    effort: np.ndarray
    finger_travel: float

    def within(self, q: np.ndarray, *, tol: float = 1e-9) -> bool:
        """Whether a (7,) configuration (rad) is inside the position limits."""
        q = np.asarray(q, dtype=np.float64)
        return bool(
            np.all(q >= self.position[:, 0] - tol) and np.all(q <= self.position[:, 1] + tol)
        )


def panda_limits(urdf: Path | None = None) -> JointLimits:
    """The Panda's joint limits, read from its URDF.

    Args:
        urdf: the URDF (default: :func:`~placeit.engine.deploy.panda.panda_urdf_path`).

    Returns:
        The limits of :data:`~placeit.engine.deploy.panda.ARM_JOINTS` (and the finger travel).

    Raises:
        ValueError: a joint or its ``<limit>`` is missing.
    """
    root = ET.parse(urdf or panda_urdf_path()).getroot()
    joints = {j.get("name"): j for j in root.iter("joint")}

    def limit(name: str) -> ET.Element:
        joint = joints.get(name)
        element = joint.find("limit") if joint is not None else None
        if element is None:
            raise ValueError(f"the Panda URDF has no <limit> for joint {name!r}")
        return element

    arm = [limit(n) for n in ARM_JOINTS]
    position = np.array([[float(e.get("lower", "nan")), float(e.get("upper", "nan"))] for e in arm])
    velocity = np.array([float(e.get("velocity", "nan")) for e in arm])
    effort = np.array([float(e.get("effort", "nan")) for e in arm])
    if not (np.all(np.isfinite(position)) and np.all(np.isfinite(velocity))):
        raise ValueError("the Panda URDF's arm joint limits are incomplete")
    finger = float(limit(FINGER_JOINTS[0]).get("upper", "nan"))
    return JointLimits(
        position=position,
        velocity=velocity,
        acceleration=ACCELERATION_LIMITS.copy(),
        effort=effort,
        finger_travel=finger,
    )


class PandaModel:
    """The Panda loaded in a Bullet client, fixed at a base pose.

    The model is a kinematic handle: :meth:`set_configuration` and :meth:`hand_pose`
    reset the joints (use it in a planning client, or between simulations).

    Args:
        client: a PyBullet client id.
        base_position: (3,) m, ``panda_link0`` in the world.
        base_quat: (4,) xyzw.
        self_collision: load with Bullet's self-collision flag (the simulating world
            wants it off: the URDF's adjacent links overlap).

    Attributes:
        body: the multibody id.
        arm_joints: (7,) joint indices of :data:`~placeit.engine.deploy.panda.ARM_JOINTS`.
        finger_joints: (2,) joint indices of :data:`~placeit.engine.deploy.panda.FINGER_JOINTS`.
        hand_link: link index of ``panda_hand``.
        limits: :func:`panda_limits`.
    """

    def __init__(
        self,
        client: int,
        base_position: np.ndarray,
        base_quat: np.ndarray,
        *,
        self_collision: bool = False,
    ) -> None:
        self.client = client
        self.base_position = np.asarray(base_position, dtype=np.float64)
        self.base_quat = canonical_quat(np.asarray(base_quat, dtype=np.float64))
        flags = pybullet.URDF_USE_INERTIA_FROM_FILE
        if self_collision:
            flags |= pybullet.URDF_USE_SELF_COLLISION
        self.body = pybullet.loadURDF(
            str(panda_urdf_path()),
            self.base_position.tolist(),
            self.base_quat.tolist(),
            useFixedBase=True,
            flags=flags,
            physicsClientId=client,
        )
        if self.body < 0:
            raise RuntimeError("PyBullet could not load the Panda URDF")
        names: dict[str, int] = {}
        links: dict[str, int] = {}
        for j in range(pybullet.getNumJoints(self.body, physicsClientId=client)):
            info = pybullet.getJointInfo(self.body, j, physicsClientId=client)
            names[info[1].decode()] = j
            links[info[12].decode()] = j
        self.arm_joints = np.array([names[n] for n in ARM_JOINTS], dtype=np.int64)
        self.finger_joints = np.array([names[n] for n in FINGER_JOINTS], dtype=np.int64)
        self.hand_link = links[HAND_LINK]
        #: Link index → name, for every link (−1 is ``panda_link0``).
        self.link_names = {v: k for k, v in links.items()} | {-1: "panda_link0"}
        self.limits = panda_limits()

    def set_configuration(self, q: np.ndarray, finger: float | None = None) -> None:
        """Reset the arm's joints to (7,) ``q`` rad (and each finger to ``finger`` m)."""
        q = np.asarray(q, dtype=np.float64)
        for j, value in zip(self.arm_joints, q, strict=True):
            pybullet.resetJointState(
                self.body, int(j), float(value), 0.0, physicsClientId=self.client
            )
        if finger is not None:
            for j in self.finger_joints:
                pybullet.resetJointState(
                    self.body, int(j), float(finger), 0.0, physicsClientId=self.client
                )

    def configuration(self) -> np.ndarray:
        """The arm's (7,) joint positions now, rad."""
        states = pybullet.getJointStates(
            self.body, self.arm_joints.tolist(), physicsClientId=self.client
        )
        return np.array([s[0] for s in states])

    def current_hand_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The ``panda_hand`` frame in the world now: (3,) m and (4,) xyzw."""
        state = pybullet.getLinkState(
            self.body, self.hand_link, computeForwardKinematics=True, physicsClientId=self.client
        )
        return np.array(state[4]), canonical_quat(np.array(state[5]))

    def hand_pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Forward kinematics: the ``panda_hand`` frame in the world at (7,) ``q`` rad.

        Resets the arm's joints to ``q``.

        Returns:
            (3,) position m and (4,) quaternion xyzw (w ≥ 0).
        """
        self.set_configuration(q)
        return self.current_hand_pose()
