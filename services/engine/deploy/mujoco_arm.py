"""The Franka Panda of ``pybullet_data/franka_panda/panda.urdf`` compiled by MuJoCo.

MuJoCo reads the very URDF the Bullet side loads (docs/design.md §10): its mesh paths
(``package://meshes/...``) are rewritten to absolute paths, the visual meshes are
dropped, and the collision meshes are simulated as their convex hulls (MuJoCo
collides every mesh as its hull).
Static links are *not* fused (``fusestatic="false"``), so ``panda_hand`` stays a body
of its own whose frame is the URDF link frame — the QDGP hand frame (docs/design.md
§4: +z approach, fingers closing along y, TCP at z = 0.105 m).

What this module adds to the URDF, all of it named here:

- seven ``motor`` actuators (``arm_joint1`` … ``arm_joint7``), gear 1, control range
  the URDF's effort limits (87 N·m for joints 1–4, 12 N·m for 5–7): the world computes
  the torques (:mod:`placeit.engine.deploy.mujoco_world`);
- two ``velocity`` actuators, one per finger (``finger_left``, ``finger_right``): a
  speed-commanded drive whose blocked force is the finger force, like the Bullet motor
  of the QDGP hand. The control is the finger's speed (at most
  ``HandSpec.finger_speed``) and the gain is ``finger_force / finger_speed``: a finger
  blocked at full speed command pushes with exactly ``HandSpec.finger_force`` (N), a
  free one moves at the commanded speed. MuJoCo integrates the gain implicitly
  (``implicitfast``), so the stiff drive is stable at the world's time step — but only
  while its force is not clipped (a clipped force has no velocity derivative): the
  actuator has no force limit, and the joint's (the URDF's 20 N effort, replaced) is a
  safety bound of twice the finger force, reached only by a finger pushed open faster
  than the finger speed. The world turns a position goal into the speed
  (:data:`FINGER_POSITION_GAIN`). The URDF's ``<mimic>`` of the right finger becomes
  MuJoCo's joint equality (the hand's rack);
- contact filtering (``contype`` / ``conaffinity`` bits, :data:`ARM_BITS`,
  :data:`FINGER_BITS`): the arm's links collide with the object and the static
  geoms but not with each other; the fingers collide with the static geoms only — the
  world adds explicit finger × object contact pairs with Bullet's combined friction;
- the fingers' friction (``HandSpec.friction``).
"""

from __future__ import annotations

from pathlib import Path

import mujoco

from placeit.engine.deploy.panda import ARM_JOINTS, FINGER_JOINTS, panda_urdf_path
from placeit.schemas.grasping import HandSpec

__all__ = [
    "ARM_BITS",
    "FINGER_ACTUATORS",
    "FINGER_BITS",
    "FINGER_CLOSED_TARGET",
    "FINGER_LINKS",
    "FINGER_POSITION_GAIN",
    "HAND_BODY",
    "PANDA_LINKS",
    "panda_spec",
]

#: The finger links (bodies), left then right.
FINGER_LINKS: tuple[str, str] = ("panda_leftfinger", "panda_rightfinger")
#: The QDGP hand frame's body.
HAND_BODY = "panda_hand"
#: Every link with collision geometry, base to fingers.
PANDA_LINKS: tuple[str, ...] = (
    *(f"panda_link{i}" for i in range(8)),
    HAND_BODY,
    *FINGER_LINKS,
)
#: The finger actuators' names, left then right.
FINGER_ACTUATORS: tuple[str, str] = ("finger_left", "finger_right")
#: A closing finger's position goal, m: below the closed limit (0), so the drive
#: pushes on an object at full speed command, hence with its full force.
FINGER_CLOSED_TARGET = -0.05
#: Speed per metre of position error of a finger's goal, 1/s (the speed is clipped to
#: the finger speed).
FINGER_POSITION_GAIN = 20.0
#: (contype, conaffinity) of the arm's link geoms: they touch the object and the
#: static geoms (``conaffinity`` 1 / 5 of the scene) but not each other.
ARM_BITS = (2, 1)
#: (contype, conaffinity) of the finger geoms: they touch the static geoms (whose
#: ``conaffinity`` has bit 4) and nothing else dynamically.
FINGER_BITS = (4, 0)
#: A finger joint's force bound, in finger forces (a safety bound, never reached by a
#: finger moving slower than the finger speed).
_FORCE_BOUND = 2.0


def _urdf_text(urdf: Path) -> str:
    """The URDF with absolute mesh paths and MuJoCo's compiler options inserted."""
    text = urdf.read_text()
    text = text.replace("package://", f"{urdf.parent}/")
    options = (
        '<mujoco><compiler fusestatic="false" discardvisual="true" strippath="false" '
        'balanceinertia="false"/></mujoco>'
    )
    start = text.index("<robot")
    end = text.index(">", start) + 1
    return text[:end] + options + text[end:]


def panda_spec(hand: HandSpec, urdf: Path | None = None) -> mujoco.MjSpec:
    """The Panda as an ``MjSpec``, ready to attach to a scene.

    Args:
        hand: the hand's description (finger force and friction; the geometry is the
            URDF's, which is QDGP's Panda hand).
        urdf: the URDF (default :func:`~placeit.engine.deploy.panda.panda_urdf_path`).

    Returns:
        The spec: ``panda_link0`` at the spec's world origin, the actuators of the
        module docstring, every collision geom named ``<link>_collision``.

    Raises:
        ValueError: MuJoCo could not read the URDF.
    """
    path = urdf or panda_urdf_path()
    try:
        spec = mujoco.MjSpec.from_string(_urdf_text(path))
    except ValueError as exc:
        raise ValueError(f"MuJoCo could not read {path}: {exc}") from exc
    friction = [hand.friction.lateral, hand.friction.spinning, hand.friction.rolling]
    for link in PANDA_LINKS:
        body = spec.body(link)
        for i, geom in enumerate(body.geoms):
            geom.name = f"{link}_collision" if i == 0 else f"{link}_collision_{i}"
            geom.contype, geom.conaffinity = FINGER_BITS if link in FINGER_LINKS else ARM_BITS
            if link in FINGER_LINKS:
                geom.friction = friction
                geom.condim = 6
    for i, name in enumerate(ARM_JOINTS):
        effort = float(spec.joint(name).actfrcrange[1])  # MuJoCo reads the URDF's effort
        spec.add_actuator(
            name=f"arm_joint{i + 1}",
            target=name,
            trntype=mujoco.mjtTrn.mjTRN_JOINT,
            gear=[1.0, 0, 0, 0, 0, 0],
            ctrllimited=True,
            ctrlrange=[-effort, effort],
        )
    kv = hand.finger_force / hand.finger_speed
    for name, joint in zip(FINGER_ACTUATORS, FINGER_JOINTS, strict=True):
        spec.joint(joint).actfrcrange = [
            -_FORCE_BOUND * hand.finger_force,
            _FORCE_BOUND * hand.finger_force,
        ]
        actuator = spec.add_actuator(
            name=name,
            target=joint,
            trntype=mujoco.mjtTrn.mjTRN_JOINT,
            ctrllimited=True,
            ctrlrange=[-hand.finger_speed, hand.finger_speed],
        )
        actuator.set_to_velocity(kv=float(kv))
    return spec
