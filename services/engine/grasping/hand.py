"""A parallel-jaw hand as a free-floating PyBullet body, built from a :class:`HandSpec`.

Hand frame convention (docs/design.md §9; also :func:`hand_frame_convention`, which goes
into the dataset metadata): the ``panda_hand`` link frame of
``pybullet_data/franka_panda/panda.urdf``. +z is the approach axis, pointing from the
palm towards the fingertips; the fingers close along y: the left finger
(``panda_leftfinger``) moves along +y, the right one (``panda_rightfinger``) along
−y, each 0–0.04 m from the centre plane y = 0, so the opening between the pads is
0–0.08 m; the finger joints are at z = 0.0584 m and the grasp centre (TCP, between
the fingertip pads) is at z = 0.105 m. A grasp pose is this frame in the object mesh
frame; a pair pose is this frame in the support frame.

The body: the palm is the multibody's base (the convex hull of ``palm_mesh``), the two
fingers are links on prismatic joints (convex hulls of ``finger_mesh``), coupled by a
rigid follower (:meth:`Hand.step`) so that they move symmetrically as the Franka hand's
rack does, and driven by one position motor limited to the finger force and speed.
The hand is moved by a fixed constraint to the world whose force is limited
(``HandSpec.max_force``): it is driven, never teleported, while a simulation runs.
:meth:`Hand.reset` puts it somewhere between simulations (and for geometric checks),
with no contact memory.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from placeit.engine.body import canonical_quat, rotate
from placeit.engine.bullet import pybullet
from placeit.engine.library import uploaded_mesh_path
from placeit.engine.meshes import MeshError
from placeit.schemas.grasping import BUILTIN_HANDS, HandSpec
from placeit.schemas.references import uploaded_mesh_id

__all__ = [
    "FAR_AWAY",
    "Hand",
    "HandGeometry",
    "builtin_hand",
    "hand_frame_convention",
    "hand_geometry",
    "resolve_hand",
    "resolve_mesh_path",
]

logger = logging.getLogger(__name__)

#: Where bodies wait between evaluations, m (far from any scene).
FAR_AWAY = np.array([0.0, 0.0, 1.0e4])
_PYBULLET_DATA = "pybullet_data:"
_LEFT, _RIGHT = 0, 1
#: Force of the coupling that keeps the fingers symmetric, N (a rigid rack).
_COUPLING_FORCE = 2000.0


def resolve_mesh_path(path: str, *, mesh_dir: Path | None = None) -> Path:
    """A hand mesh's file.

    ``pybullet_data:REL`` is ``REL`` inside the pybullet_data package; ``mesh_id:<id>``
    is an uploaded mesh in ``mesh_dir`` (the server's mesh store); anything else is a
    file path (local specs only: the API refuses paths).

    Raises:
        FileNotFoundError: the file does not exist, or no upload has that id (the
            message names the reference, never the store's folder).
    """
    upload = uploaded_mesh_id(path)
    if upload is not None:
        try:
            return uploaded_mesh_path(upload, mesh_dir)
        except MeshError as exc:
            raise FileNotFoundError(f"hand mesh {path!r}: {exc}") from None
    if path.startswith(_PYBULLET_DATA):
        import pybullet_data

        resolved = Path(pybullet_data.getDataPath()) / path[len(_PYBULLET_DATA) :]
    else:
        resolved = Path(path).expanduser()
    if not resolved.is_file():
        raise FileNotFoundError(
            f"hand mesh {path!r} not found (resolved to {resolved}); give an existing file "
            "or a 'pybullet_data:' path"
        )
    return resolved


def builtin_hand(name: str) -> HandSpec:
    """A built-in hand by name (``panda``).

    Raises:
        KeyError: unknown name; the message lists the built-in hands.
    """
    if name not in BUILTIN_HANDS:
        raise KeyError(
            f"unknown hand {name!r}; built-in hands: {', '.join(BUILTIN_HANDS)} (or describe "
            "one with a HandSpec)"
        )
    return BUILTIN_HANDS[name]


def resolve_hand(hand: str | HandSpec) -> HandSpec:
    """A :class:`HandSpec` from a built-in name or a spec (returned unchanged)."""
    return hand if isinstance(hand, HandSpec) else builtin_hand(hand)


@dataclass(frozen=True, eq=False)
class HandGeometry:
    """The hand's collision geometry as simulated, in its link frames.

    Attributes:
        spec: the description.
        palm: convex hull of the palm mesh, hand frame, m.
        finger: convex hull of the finger mesh, left finger link frame, m.
        palm_sha256: sha256 of the palm mesh file's bytes.
        finger_sha256: sha256 of the finger mesh file's bytes.
    """

    spec: HandSpec
    palm: trimesh.Trimesh
    finger: trimesh.Trimesh
    palm_sha256: str
    finger_sha256: str

    @property
    def palm_front(self) -> float:
        """Largest z of the palm (towards the fingertips), m."""
        return float(self.palm.vertices[:, 2].max())

    def finger_pose(self, side: int, opening: float) -> tuple[np.ndarray, Rotation]:
        """Link frame of finger ``side`` (0 left, 1 right) in the hand frame at ``opening``.

        Returns:
            position (3,), m, and the rotation of the finger mesh in the hand frame.
        """
        spec = self.spec
        axis = np.asarray(spec.joint_axis)
        q = 0.5 * float(opening)
        sign = 1.0 if side == _LEFT else -1.0
        position = np.asarray(spec.joint_origin) + sign * q * axis
        rot = (
            Rotation.identity() if side == _LEFT else Rotation.from_quat(spec.right_finger_rotation)
        )
        return position, rot

    def meshes_at(self, opening: float) -> list[trimesh.Trimesh]:
        """Palm, left and right finger hulls in the hand frame at ``opening`` (m)."""
        out = [self.palm.copy()]
        for side in (_LEFT, _RIGHT):
            position, rot = self.finger_pose(side, opening)
            out.append(
                trimesh.Trimesh(
                    rotate(rot, self.finger.vertices) + position,
                    np.asarray(self.finger.faces),
                    process=False,
                )
            )
        return out


def hand_geometry(spec: HandSpec, *, mesh_dir: Path | None = None) -> HandGeometry:
    """Load the hand's meshes and take their convex hulls (what Bullet simulates).

    Only the geometry is read (materials and textures are skipped, so an uploaded mesh's
    texture is never decoded here).

    Args:
        spec: the hand.
        mesh_dir: the server's mesh store, for ``mesh_id:`` meshes.

    Raises:
        FileNotFoundError: a mesh file does not exist.
        ValueError: a mesh has no volume to take a hull of.
    """
    parts = {}
    for role, path in (("palm", spec.palm_mesh), ("finger", spec.finger_mesh)):
        file = resolve_mesh_path(path, mesh_dir=mesh_dir)
        data = file.read_bytes()
        mesh = trimesh.load(file, force="mesh", skip_materials=True)
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.vertices) < 4:
            raise ValueError(f"hand {spec.name}: {role} mesh {path!r} has no usable geometry")
        parts[role] = (mesh.convex_hull, hashlib.sha256(data).hexdigest())
    return HandGeometry(
        spec=spec,
        palm=parts["palm"][0],
        finger=parts["finger"][0],
        palm_sha256=parts["palm"][1],
        finger_sha256=parts["finger"][1],
    )


def hand_frame_convention(hand: HandSpec | HandGeometry | None = None) -> dict[str, object]:
    """The hand frame convention and the hand's description, JSON-ready (dataset metadata).

    Args:
        hand: the hand, or its loaded geometry (default: the Panda hand).
    """
    geometry = hand if isinstance(hand, HandGeometry) else hand_geometry(hand or HandSpec())
    spec = geometry.spec
    return {
        "hand": spec.name,
        "frame": (
            "panda_hand link frame of pybullet_data/franka_panda/panda.urdf: +z is the "
            "approach axis (palm towards fingertips); the fingers close along y (left "
            "finger +y, right finger -y, each 0 to finger_travel from the plane y = 0); "
            "finger joints at joint_origin; grasp centre at grasp_centre"
        ),
        "grasp_pose": "hand frame in the object mesh frame (grasps.parquet)",
        "pair_pose": "hand frame in the support frame = placement pose x grasp pose",
        "preplace_pose": "the pair pose moved back by retract_distance along the hand's -z",
        "finger_width": "distance between the finger pads, m (0 to max_opening)",
        "units": "m, kg, s, N; quaternions x, y, z, w",
        "spec": spec.model_dump(mode="json"),
        "max_opening": spec.max_opening,
        "mesh_sha256": {"palm": geometry.palm_sha256, "finger": geometry.finger_sha256},
    }


class Hand:
    """The hand in one PyBullet client: a base (palm) and two prismatic fingers.

    Args:
        client: the PyBullet client.
        geometry: the hand (see :func:`hand_geometry`).

    Raises:
        RuntimeError: PyBullet rejected a shape or the body.
    """

    def __init__(self, client: int, geometry: HandGeometry) -> None:
        self.client = client
        self.geometry = geometry
        self.spec = spec = geometry.spec
        c = client
        palm = pybullet.createCollisionShape(
            pybullet.GEOM_MESH,
            vertices=np.asarray(geometry.palm.vertices).tolist(),
            physicsClientId=c,
        )
        finger_vertices = np.asarray(geometry.finger.vertices).tolist()
        left = pybullet.createCollisionShape(
            pybullet.GEOM_MESH, vertices=finger_vertices, physicsClientId=c
        )
        right = pybullet.createCollisionShape(
            pybullet.GEOM_MESH,
            vertices=finger_vertices,
            collisionFrameOrientation=list(spec.right_finger_rotation),
            physicsClientId=c,
        )
        if min(palm, left, right) < 0:
            raise RuntimeError(f"PyBullet rejected the meshes of hand {spec.name}")
        axis = np.asarray(spec.joint_axis, dtype=np.float64)
        com_left = np.asarray(spec.finger_com, dtype=np.float64)
        com_right = com_left - 2.0 * np.dot(com_left, axis) * axis
        self._palm_com = np.asarray(spec.palm_com, dtype=np.float64)
        self.body = pybullet.createMultiBody(
            baseMass=spec.palm_mass,
            baseCollisionShapeIndex=palm,
            baseInertialFramePosition=self._palm_com.tolist(),
            basePosition=FAR_AWAY.tolist(),
            linkMasses=[spec.finger_mass, spec.finger_mass],
            linkCollisionShapeIndices=[left, right],
            linkVisualShapeIndices=[-1, -1],
            linkPositions=[list(spec.joint_origin)] * 2,
            linkOrientations=[[0.0, 0.0, 0.0, 1.0]] * 2,
            linkInertialFramePositions=[com_left.tolist(), com_right.tolist()],
            linkInertialFrameOrientations=[[0.0, 0.0, 0.0, 1.0]] * 2,
            linkParentIndices=[0, 0],
            linkJointTypes=[pybullet.JOINT_PRISMATIC] * 2,
            linkJointAxis=[axis.tolist(), (-axis).tolist()],
            physicsClientId=c,
        )
        if self.body < 0:
            raise RuntimeError(f"PyBullet rejected the body of hand {spec.name}")
        fr = spec.friction
        for link in (-1, _LEFT, _RIGHT):
            pybullet.changeDynamics(
                self.body,
                link,
                lateralFriction=fr.lateral,
                spinningFriction=fr.spinning,
                rollingFriction=fr.rolling,
                restitution=0.0,
                collisionMargin=0.0,
                linearDamping=0.0,
                angularDamping=0.0,
                activationState=pybullet.ACTIVATION_STATE_DISABLE_SLEEPING,
                physicsClientId=c,
            )
        for link in (_LEFT, _RIGHT):
            pybullet.changeDynamics(
                self.body,
                link,
                jointLowerLimit=0.0,
                jointUpperLimit=spec.finger_travel,
                physicsClientId=c,
            )
            if spec.contact_stiffness > 0.0:
                pybullet.changeDynamics(
                    self.body,
                    link,
                    contactStiffness=spec.contact_stiffness,
                    contactDamping=spec.contact_damping,
                    physicsClientId=c,
                )
        # The Franka hand's fingers are coupled by a rack: q_right follows q_left (see step).
        pybullet.setJointMotorControl2(
            self.body,
            _RIGHT,
            pybullet.VELOCITY_CONTROL,
            targetVelocity=0.0,
            force=0.0,
            physicsClientId=c,
        )
        # The arm: a fixed constraint from the hand frame's origin to a world target.
        self._arm = pybullet.createConstraint(
            self.body,
            -1,
            -1,
            -1,
            jointType=pybullet.JOINT_FIXED,
            jointAxis=[0.0, 0.0, 0.0],
            parentFramePosition=(-self._palm_com).tolist(),
            childFramePosition=FAR_AWAY.tolist(),
            physicsClientId=c,
        )
        pybullet.changeConstraint(self._arm, maxForce=spec.max_force, physicsClientId=c)
        self._target = 0.0

    # -- frames ---------------------------------------------------------------------

    def _base_from_hand(self, position: np.ndarray, quat: np.ndarray) -> tuple[list, list]:
        """Base inertial frame (what PyBullet resets and reports) from the hand frame.

        One pose, (3,) and (4,), or n poses, (n, 3) and (n, 4) (then lists of n rows).
        """
        rot = Rotation.from_quat(quat)
        base = np.asarray(position, dtype=np.float64) + rotate(rot, self._palm_com)
        if np.ndim(position) == 1:
            base = base[0]
        return base.tolist(), canonical_quat(np.asarray(quat, dtype=np.float64)).tolist()

    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The hand frame in the world now: position (3,), m, and quaternion (4,)."""
        pos, orn = pybullet.getBasePositionAndOrientation(self.body, physicsClientId=self.client)
        rot = Rotation.from_quat(orn)
        return np.asarray(pos) - rotate(rot, self._palm_com)[0], canonical_quat(np.asarray(orn))

    # -- state ----------------------------------------------------------------------

    def reset(self, position: np.ndarray, quat: np.ndarray, opening: float) -> None:
        """Put the hand frame at a world pose with the fingers at ``opening`` (m), at rest.

        The hand is first moved far away and collision detection is run, so that no
        contact memory of an earlier use survives. The arm constraint's target is set
        to the pose and the finger motors hold the opening.
        """
        c, body = self.client, self.body
        q = 0.5 * float(np.clip(opening, 0.0, self.spec.max_opening))
        pybullet.resetBasePositionAndOrientation(
            body, FAR_AWAY.tolist(), (0.0, 0.0, 0.0, 1.0), physicsClientId=c
        )
        pybullet.performCollisionDetection(physicsClientId=c)
        base, orn = self._base_from_hand(position, quat)
        pybullet.resetBasePositionAndOrientation(body, base, orn, physicsClientId=c)
        pybullet.resetBaseVelocity(body, (0, 0, 0), (0, 0, 0), physicsClientId=c)
        for link in (_LEFT, _RIGHT):
            pybullet.resetJointState(body, link, q, targetVelocity=0.0, physicsClientId=c)
        self.drive(position, quat)
        self.command_opening(2.0 * q)

    def base_from_hand(self, position: np.ndarray, quat: np.ndarray) -> tuple[np.ndarray, list]:
        """The base frame PyBullet places, (3,) position and quaternion, for a hand pose.

        Also for n poses at once: (n, 3) and (n, 4) give (n, 3) and a list of n quaternions.
        """
        base, orn = self._base_from_hand(position, quat)
        return np.asarray(base), orn

    def set_base(self, base: np.ndarray, orn: list, opening: float) -> None:
        """Put the hand's base frame (:meth:`base_from_hand`) at a world pose, for queries.

        Geometric queries only (``getClosestPoints`` reads the pose as set): no contact
        memory is dropped and the arm constraint and finger motors keep their targets,
        so call :meth:`reset` before simulating. The fingers are set to ``opening`` (m).
        """
        pybullet.resetBasePositionAndOrientation(
            self.body, np.asarray(base).tolist(), orn, physicsClientId=self.client
        )
        self.set_opening(opening)

    def set_pose(self, position: np.ndarray, quat: np.ndarray, opening: float) -> None:
        """The hand frame at a world pose, fingers at ``opening`` (m), for queries only.

        See :meth:`set_base`.
        """
        self.set_base(*self.base_from_hand(position, quat), opening)

    def park(self) -> None:
        """Move the hand far away (between uses)."""
        self.reset(FAR_AWAY, np.array([0.0, 0.0, 0.0, 1.0]), self.spec.max_opening)

    def drive(self, position: np.ndarray, quat: np.ndarray) -> None:
        """Set the arm constraint's target: the hand frame's world pose (force-limited)."""
        self.drive_canonical(
            np.asarray(position, dtype=np.float64).tolist(),
            canonical_quat(np.asarray(quat, dtype=np.float64)).tolist(),
        )

    def drive_canonical(self, position: list[float], quat: list[float]) -> None:
        """:meth:`drive` to a pose given as lists, the quaternion already canonical.

        For loops that drive the hand along a precomputed path at every step (no
        conversion per step; :func:`~placeit.engine.body.canonical_quat` the path once).
        """
        pybullet.changeConstraint(
            self._arm,
            jointChildPivot=position,
            jointChildFrameOrientation=quat,
            maxForce=self.spec.max_force,
            physicsClientId=self.client,
        )

    def command_opening(self, opening: float) -> None:
        """Drive both fingers towards ``opening`` (m) at ≤ finger speed, ≤ finger force."""
        spec = self.spec
        self._target = 0.5 * float(np.clip(opening, 0.0, spec.max_opening))
        # One drive, as the Franka hand's single motor: the left finger's joint is
        # driven with the finger force; the right one follows it rigidly (step()).
        pybullet.setJointMotorControl2(
            self.body,
            _LEFT,
            pybullet.POSITION_CONTROL,
            targetPosition=self._target,
            force=spec.finger_force,
            maxVelocity=spec.finger_speed,
            physicsClientId=self.client,
        )

    def step(self) -> None:
        """One simulation step of the client, with the fingers' coupling enforced.

        The right finger is position-driven to the left finger's joint coordinate
        (force up to :data:`_COUPLING_FORCE`), so the fingers stay symmetric about the
        hand's centre plane whatever pushes on them — a rack-coupled hand. Bullet's gear
        constraint gives way under the finger force, hence this.
        """
        c, body = self.client, self.body
        q_left = pybullet.getJointState(body, _LEFT, physicsClientId=c)[0]
        pybullet.setJointMotorControl2(
            body,
            _RIGHT,
            pybullet.POSITION_CONTROL,
            targetPosition=q_left,
            force=_COUPLING_FORCE,
            positionGain=1.0,
            physicsClientId=c,
        )
        pybullet.stepSimulation(physicsClientId=c)

    def set_opening(self, opening: float) -> None:
        """Put both fingers at ``opening`` (m) at rest, without moving the palm (no step)."""
        q = 0.5 * float(np.clip(opening, 0.0, self.spec.max_opening))
        for link in (_LEFT, _RIGHT):
            pybullet.resetJointState(
                self.body, link, q, targetVelocity=0.0, physicsClientId=self.client
            )

    def finger_distances(self, body: int, max_distance: float) -> tuple[float, float]:
        """Smallest distance of the left and the right finger to ``body``, m (≤ max_distance)."""
        c = self.client
        out = []
        for link in (_LEFT, _RIGHT):
            points = pybullet.getClosestPoints(
                self.body, body, distance=max_distance, linkIndexA=link, physicsClientId=c
            )
            out.append(min([max_distance, *(p[8] for p in points)]))
        return out[0], out[1]

    def opening(self) -> float:
        """Distance between the finger pads now, m."""
        states = pybullet.getJointStates(self.body, [_LEFT, _RIGHT], physicsClientId=self.client)
        return float(states[0][0] + states[1][0])

    def finger_speed(self) -> float:
        """Largest finger joint speed now, m/s."""
        states = pybullet.getJointStates(self.body, [_LEFT, _RIGHT], physicsClientId=self.client)
        return max(abs(states[0][1]), abs(states[1][1]))

    def opening_and_speed(self) -> tuple[float, float]:
        """:meth:`opening` (m) and :meth:`finger_speed` (m/s) from one joint-state query."""
        states = pybullet.getJointStates(self.body, [_LEFT, _RIGHT], physicsClientId=self.client)
        return float(states[0][0] + states[1][0]), max(abs(states[0][1]), abs(states[1][1]))

    # -- contacts -------------------------------------------------------------------

    def finger_contacts(self, body: int) -> tuple[bool, bool]:
        """Whether the left and the right finger touched ``body`` in the last step."""
        c = self.client
        return tuple(  # type: ignore[return-value]
            bool(pybullet.getContactPoints(self.body, body, linkIndexA=link, physicsClientId=c))
            for link in (_LEFT, _RIGHT)
        )

    def penetrates(self, bodies: tuple[int, ...] | list[int], tolerance: float) -> bool:
        """Whether any part of the hand, where it stands, overlaps a body deeper than ``tolerance``.

        Args:
            bodies: PyBullet body ids.
            tolerance: allowed penetration depth, m.
        """
        c = self.client
        for body in bodies:
            for link in (-1, _LEFT, _RIGHT):
                points = pybullet.getClosestPoints(
                    self.body, body, distance=0.0, linkIndexA=link, physicsClientId=c
                )
                if any(p[8] < -tolerance for p in points):
                    return True
        return False

    def distance_to(self, body: int, max_distance: float) -> float:
        """Smallest distance from the hand to ``body``, m (``max_distance`` when farther).

        Signed: negative is the depth of the deepest overlap.
        """
        c = self.client
        best = max_distance
        for link in (-1, _LEFT, _RIGHT):
            points = pybullet.getClosestPoints(
                self.body, body, distance=max_distance, linkIndexA=link, physicsClientId=c
            )
            for p in points:
                best = min(best, p[8])
        return best

    def remove(self) -> None:
        """Remove the body from its client (idempotent; ignores a closed client)."""
        if self.body >= 0:
            with contextlib.suppress(pybullet.error):
                pybullet.removeBody(self.body, physicsClientId=self.client)
            self.body = -1
