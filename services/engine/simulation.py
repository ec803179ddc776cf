"""One PyBullet DIRECT world holding a static support and a dynamic object.

Frames (DESIGN.md §3). The *support frame* is the support mesh's own frame; the
*object frame* is the object mesh's own frame. PyBullet simulates the object in its
*body frame*: origin at the centre of mass, axes along the principal axes of inertia
(so that the inertia tensor is diagonal, as Bullet requires). This module is the only
place that converts between the object frame in the support frame — what datasets
store — and the body frame in the world — what PyBullet reports.
"""

from __future__ import annotations

import contextlib
import logging
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from placeit.engine.bullet import connect_direct, pybullet
from placeit.engine.meshes import BodyGeometry, MassProperties, mass_properties, union_of_hulls
from placeit.schemas.scenario import Friction, Pose, SimParams

logger = logging.getLogger(__name__)

_FAR_AWAY = (0.0, 0.0, 1.0e4)
#: PyBullet's MAX_COMPOUND_COLLISION_SHAPES: createCollisionShapeArray drops the rest.
_MAX_SHAPE_ARRAY = 16


@dataclass(frozen=True)
class RigidTransform:
    """A batch of rigid transforms.

    Attributes:
        position: (n, 3) translation, m.
        rotation: n rotations (scipy ``Rotation``).
    """

    position: np.ndarray
    rotation: Rotation

    def quat(self) -> np.ndarray:
        """(n, 4) quaternions ``x, y, z, w``, normalised, with ``w ≥ 0``."""
        return canonical_quat(self.rotation.as_quat())


def rotate(rotation: Rotation, vectors: np.ndarray | list[float]) -> np.ndarray:
    """Rotate vectors, bit-for-bit the same whatever the batch size.

    scipy's ``Rotation.apply`` takes another code path for one rotation than for
    many, which changes the last bit of the result; a simulation amplifies that into
    a different outcome. This computes R·v from ``as_matrix()`` with a fixed order of
    operations, so a pose evaluated alone equals the same pose evaluated in a batch.

    Args:
        rotation: one rotation or n rotations.
        vectors: (3,) or (n, 3) vectors (broadcast against the rotations).

    Returns:
        (n, 3) rotated vectors (n = 1 for a single rotation and a single vector).
    """
    m = rotation.as_matrix()
    if m.ndim == 2:
        m = m[None, :, :]
    v = np.atleast_2d(np.asarray(vectors, dtype=np.float64))[:, None, :]
    return m[..., 0] * v[..., 0] + m[..., 1] * v[..., 1] + m[..., 2] * v[..., 2]


def canonical_quat(quat: np.ndarray) -> np.ndarray:
    """Normalise quaternions (…, 4) ``x, y, z, w`` and flip them so that ``w ≥ 0``."""
    q = np.asarray(quat, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., 3:4] < 0, -q, q)


@dataclass(frozen=True)
class ObjectFrames:
    """The fixed transform between the object frame and its body frame.

    Attributes:
        com: (3,) centre of mass in the object frame, m.
        principal: rotation of the principal axes in the object frame.
        radius: largest distance from the COM to the collision geometry, m.
    """

    com: np.ndarray
    principal: Rotation
    radius: float


def _world_from_pose(pose: Pose) -> tuple[np.ndarray, Rotation]:
    return np.asarray(pose.position, dtype=np.float64), Rotation.from_quat(pose.quaternion)


class Simulation:
    """A PyBullet DIRECT client with the scene built once.

    Args:
        obj: geometry of the dynamic object (its hulls are simulated).
        support: geometry of the static support: a convex support is simulated as its
            convex hull (exact); a concave one as the compound of its hulls
            (``sim.support_collision == "hulls"``) or its triangles (``"trimesh"``).
        mass: object mass, kg.
        object_friction: object friction.
        support_friction: support friction.
        support_pose: pose of the support frame in the world (gravity is world -z).
        sim: simulation parameters.
    """

    def __init__(
        self,
        obj: BodyGeometry,
        support: BodyGeometry,
        *,
        mass: float,
        object_friction: Friction,
        support_friction: Friction,
        support_pose: Pose,
        sim: SimParams,
    ) -> None:
        self.sim = sim
        self.client = connect_direct()
        try:
            self._build(obj, support, mass, object_friction, support_friction, support_pose)
        except Exception:
            pybullet.disconnect(self.client)
            raise

    # -- construction -------------------------------------------------------------

    def _build(
        self,
        obj: BodyGeometry,
        support: BodyGeometry,
        mass: float,
        object_friction: Friction,
        support_friction: Friction,
        support_pose: Pose,
    ) -> None:
        c = self.client
        pybullet.setGravity(0.0, 0.0, -self.sim.gravity, physicsClientId=c)
        pybullet.setPhysicsEngineParameter(
            fixedTimeStep=self.sim.dt,
            numSolverIterations=self.sim.solver_iterations,
            deterministicOverlappingPairs=1,
            physicsClientId=c,
        )
        self.support_position, self.support_rotation = _world_from_pose(support_pose)
        self.mass_properties = _object_mass_properties(obj, mass)
        mp = self.mass_properties
        principal = Rotation.from_quat(mp.principal_quat)
        hull_vertices = np.concatenate([np.asarray(h.vertices) for h in obj.hulls])
        radius = float(np.linalg.norm(hull_vertices - mp.com, axis=1).max())
        self.frames = ObjectFrames(com=mp.com, principal=principal, radius=radius)

        #: The support's static bodies: one, or one per 16 convex parts.
        self.support_ids = self._create_support(support)
        self.object_id = self._create_object(obj)
        bodies = [(self.object_id, object_friction)]
        bodies += [(body, support_friction) for body in self.support_ids]
        for body, fr in bodies:
            pybullet.changeDynamics(
                body,
                -1,
                lateralFriction=fr.lateral,
                spinningFriction=fr.spinning,
                rollingFriction=fr.rolling,
                restitution=0.0,
                collisionMargin=0.0,
                physicsClientId=c,
            )
        pybullet.changeDynamics(
            self.object_id,
            -1,
            mass=mass,
            localInertiaDiagonal=mp.principal_inertia.tolist(),
            linearDamping=0.0,
            angularDamping=0.0,
            activationState=pybullet.ACTIVATION_STATE_DISABLE_SLEEPING,
            physicsClientId=c,
        )
        # Support geometry in the support frame, for measures and the fall test.
        sup_vertices = np.asarray(support.mesh.vertices, dtype=np.float64)
        self.support_bounds = np.stack([sup_vertices.min(axis=0), sup_vertices.max(axis=0)])
        world_vertices = rotate(self.support_rotation, sup_vertices) + self.support_position
        self.fall_height = float(world_vertices[:, 2].min()) - radius
        #: (2, 3) world AABB of the support grown by the object's radius: outside it
        #: (in x or y) the object's COM cannot be touching the support.
        self.reach_box = np.stack(
            [world_vertices.min(axis=0) - radius, world_vertices.max(axis=0) + radius]
        )
        # Inside-the-solid test for concave supports (Bullet sees a convex one whole).
        self._support_convex = support.is_convex
        self._support_mesh = support.mesh if support.mesh.is_watertight else None
        self._support_hull_planes = [_hull_planes(h) for h in support.hulls]

    def _create_support(self, support: BodyGeometry) -> tuple[int, ...]:
        c = self.client
        mesh = support.mesh
        position = self.support_position.tolist()
        orientation = self.support_rotation.as_quat().tolist()
        if not support.is_convex and self.sim.support_collision == "hulls":
            if not support.hulls:
                raise ValueError(
                    f"support {support.source} has no convex parts to simulate; resolve the "
                    "scenario with resolve_scenario (it decomposes the support when "
                    "sim.support_collision is 'hulls') or use support_collision='trimesh'"
                )
            parts = [np.asarray(h.vertices) for h in support.hulls]
            return self._static_compound(parts, support, position, orientation)
        if support.is_convex:
            hull = mesh.convex_hull
            shape = pybullet.createCollisionShape(
                pybullet.GEOM_MESH, vertices=np.asarray(hull.vertices).tolist(), physicsClientId=c
            )
        else:
            limit = self.sim.support_max_faces
            if limit and len(mesh.faces) > limit:
                mesh = mesh.simplify_quadric_decimation(face_count=limit)
            shape = pybullet.createCollisionShape(
                pybullet.GEOM_MESH,
                vertices=np.asarray(mesh.vertices).tolist(),
                indices=np.asarray(mesh.faces, dtype=np.int64).ravel().tolist(),
                flags=pybullet.GEOM_FORCE_CONCAVE_TRIMESH,
                physicsClientId=c,
            )
        if shape < 0:
            raise RuntimeError(f"PyBullet rejected the support mesh {support.source}")
        body = pybullet.createMultiBody(
            baseMass=0.0,
            baseCollisionShapeIndex=shape,
            basePosition=position,
            baseOrientation=orientation,
            physicsClientId=c,
        )
        return (body,)

    def _create_object(self, obj: BodyGeometry) -> int:
        com, principal = self.frames.com, self.frames.principal
        parts = [rotate(principal.inv(), np.asarray(h.vertices) - com) for h in obj.hulls]
        if len(parts) > _MAX_SHAPE_ARRAY:
            raise ValueError(
                f"the object {obj.source} has {len(parts)} convex parts; PyBullet simulates "
                f"at most {_MAX_SHAPE_ARRAY} in one rigid body. Give a coarser decomposition "
                "(object.hulls) or simplify the mesh"
            )
        with tempfile.TemporaryDirectory(prefix="placeit-hulls-") as tmp:
            files = _write_parts(Path(tmp), parts, obj)
            shape = pybullet.createCollisionShapeArray(
                shapeTypes=[pybullet.GEOM_MESH] * len(files),
                fileNames=files,
                physicsClientId=self.client,
            )
        if shape < 0:
            raise RuntimeError(f"PyBullet rejected the object's convex hulls ({obj.source})")
        return pybullet.createMultiBody(
            baseMass=self.mass_properties.mass,
            baseCollisionShapeIndex=shape,
            basePosition=_FAR_AWAY,
            physicsClientId=self.client,
        )

    def _static_compound(
        self,
        parts: list[np.ndarray],
        body: BodyGeometry,
        position: list[float],
        orientation: list[float],
    ) -> tuple[int, ...]:
        """Static bodies whose union is the union of convex ``parts`` (support frame).

        PyBullet's ``createCollisionShapeArray`` keeps only its first 16 shapes
        (``MAX_COMPOUND_COLLISION_SHAPES``) without a word, so the parts go 16 at a time
        into separate static bodies at the same pose. (Not links of one multibody:
        ``changeDynamics`` cannot zero a link collider's 1 mm collision margin, which
        would lift everything resting on it by 1 mm.)
        """
        c = self.client
        bodies = []
        with tempfile.TemporaryDirectory(prefix="placeit-hulls-") as tmp:
            files = _write_parts(Path(tmp), parts, body)
            for i in range(0, len(files), _MAX_SHAPE_ARRAY):
                group = files[i : i + _MAX_SHAPE_ARRAY]
                shape = pybullet.createCollisionShapeArray(
                    shapeTypes=[pybullet.GEOM_MESH] * len(group), fileNames=group, physicsClientId=c
                )
                if shape < 0:
                    raise RuntimeError(f"PyBullet rejected the convex parts of {body.source}")
                bodies.append(
                    pybullet.createMultiBody(
                        baseMass=0.0,
                        baseCollisionShapeIndex=shape,
                        basePosition=position,
                        baseOrientation=orientation,
                        physicsClientId=c,
                    )
                )
        return tuple(bodies)

    # -- frame conversion ---------------------------------------------------------

    def body_world_from_object(self, position: np.ndarray, quat: np.ndarray) -> RigidTransform:
        """Body frame in the world, from the object frame in the support frame.

        Args:
            position: (n, 3) object-frame origins in the support frame, m.
            quat: (n, 4) object-frame orientations in the support frame, ``x, y, z, w``.
        """
        r_so = Rotation.from_quat(np.asarray(quat, dtype=np.float64))
        r_wb = self.support_rotation * r_so * self.frames.principal
        p_wb = self.support_position + rotate(
            self.support_rotation,
            np.asarray(position, dtype=np.float64) + rotate(r_so, self.frames.com),
        )
        return RigidTransform(np.atleast_2d(p_wb), r_wb)

    def object_from_body_world(self, position: np.ndarray, quat: np.ndarray) -> RigidTransform:
        """Object frame in the support frame, from the body frame in the world.

        Args:
            position: (n, 3) body (COM) positions in the world, m.
            quat: (n, 4) body orientations in the world, ``x, y, z, w``.
        """
        r_wb = Rotation.from_quat(np.asarray(quat, dtype=np.float64))
        r_so = self.support_rotation.inv() * r_wb * self.frames.principal.inv()
        p_so = rotate(
            self.support_rotation.inv(),
            np.asarray(position, dtype=np.float64) - self.support_position,
        ) - rotate(r_so, self.frames.com)
        return RigidTransform(np.atleast_2d(p_so), r_so)

    def com_in_support(self, position: np.ndarray, quat: np.ndarray) -> np.ndarray:
        """(n, 3) centre of mass in the support frame for object-frame poses (n, 3), (n, 4)."""
        return np.asarray(position) + rotate(Rotation.from_quat(np.asarray(quat)), self.frames.com)

    # -- state --------------------------------------------------------------------

    def place_body(self, position: np.ndarray, quat: np.ndarray) -> None:
        """Put the body frame at a world pose with zero velocity, with no contact memory.

        The object is first moved far away and collision detection is run, so that
        Bullet drops the contact manifold (and its warm-starting impulses) of the
        previous evaluation: an evaluation's outcome never depends on what ran before.
        """
        c, body = self.client, self.object_id
        pybullet.resetBasePositionAndOrientation(body, _FAR_AWAY, (0, 0, 0, 1), physicsClientId=c)
        pybullet.performCollisionDetection(physicsClientId=c)
        pybullet.resetBasePositionAndOrientation(
            body, position.tolist(), quat.tolist(), physicsClientId=c
        )
        pybullet.resetBaseVelocity(body, (0, 0, 0), (0, 0, 0), physicsClientId=c)

    def penetrates_support(self) -> bool:
        """Whether the object, where it stands now, overlaps the support.

        True when Bullet reports a penetration deeper than the overlap tolerance, or
        when the centre of mass lies inside the support's solid (a body entirely
        inside a concave support touches none of its triangles).
        """
        c = self.client
        for support in self.support_ids:
            points = pybullet.getClosestPoints(
                self.object_id, support, distance=0.0, physicsClientId=c
            )
            if any(p[8] < -self.sim.overlap_tolerance for p in points):
                return True
        if self._support_convex:
            return False
        com_world, _ = pybullet.getBasePositionAndOrientation(self.object_id, physicsClientId=c)
        com = rotate(self.support_rotation.inv(), np.asarray(com_world) - self.support_position)[0]
        lo, hi = self.support_bounds
        if np.any(com < lo) or np.any(com > hi):
            return False
        if self._support_mesh is not None:
            return bool(self._support_mesh.contains(com[None, :])[0])
        return any(
            bool(np.all(normals @ com <= offsets)) for normals, offsets in self._support_hull_planes
        )

    def touching_support(self) -> bool:
        """Whether the last step produced a contact between object and support."""
        return any(
            pybullet.getContactPoints(self.object_id, support, physicsClientId=self.client)
            for support in self.support_ids
        )

    def close(self) -> None:
        """Disconnect the PyBullet client (idempotent)."""
        if self.client >= 0:
            with contextlib.suppress(pybullet.error):  # already disconnected
                pybullet.disconnect(self.client)
            self.client = -1

    def __enter__(self) -> Simulation:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _hull_planes(hull: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """Outward face normals (k, 3) and offsets (k,) so that inside ⇔ normals @ x ≤ offsets."""
    convex = hull.convex_hull
    normals = np.asarray(convex.face_normals, dtype=np.float64)
    offsets = np.einsum("ij,ij->i", normals, np.asarray(convex.triangles_center))
    return normals, offsets


def _object_mass_properties(obj: BodyGeometry, mass: float) -> MassProperties:
    """Mass properties from the full mesh if it is a closed volume, else from its hulls."""
    if obj.mesh.is_watertight and obj.mesh.is_volume:
        return mass_properties(obj.mesh, mass)
    return mass_properties(union_of_hulls(list(obj.hulls)), mass)


def _write_parts(folder: Path, parts: list[np.ndarray], body: BodyGeometry) -> list[str]:
    """Write convex parts (vertices (k, 3) with ``body.hulls``' faces) as OBJ files."""
    files = []
    for i, (vertices, hull) in enumerate(zip(parts, body.hulls, strict=True)):
        path = folder / f"hull_{i}.obj"
        trimesh.Trimesh(vertices, np.asarray(hull.faces), process=False).export(path)
        files.append(str(path))
    return files
