"""One PyBullet DIRECT world holding a static support and a dynamic object.

Frames (docs/design.md §3). The *support frame* is the support mesh's own frame; the
*object frame* is the object mesh's own frame. PyBullet simulates the object in its
*body frame*: origin at the centre of mass, axes along the principal axes of inertia
(so that the inertia tensor is diagonal, as Bullet requires). The body, its frames and
the conversion between the object frame in the support frame — what datasets store —
and the body frame in the world — what PyBullet reports — are those of
:mod:`placeit.engine.body`, the same for the MuJoCo scene and the grasp scene.
"""

from __future__ import annotations

import logging
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import trimesh

from placeit.engine.body import (
    ObjectBody,
    ObjectFrames,
    RigidTransform,
    SceneGeometry,
    canonical_quat,
    rotate,
)
from placeit.engine.bullet import BulletClient, pybullet
from placeit.engine.meshes import BodyGeometry
from placeit.engine.scene import ResolvedScenario
from placeit.schemas.scenario import Friction, Pose, SimParams

logger = logging.getLogger(__name__)

_FAR_AWAY = (0.0, 0.0, 1.0e4)
#: PyBullet's MAX_COMPOUND_COLLISION_SHAPES: createCollisionShapeArray drops the rest.
_MAX_SHAPE_ARRAY = 16

__all__ = [
    "ObjectFrames",
    "RigidTransform",
    "Simulation",
    "canonical_quat",
    "create_object",
    "rotate",
]


class Simulation(SceneGeometry, BulletClient):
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
        self._set_geometry(obj, mass, support, support_pose)
        super().__init__(dt=sim.dt, solver_iterations=sim.solver_iterations)
        try:
            self._build(obj, support, object_friction, support_friction)
        except Exception:
            self.close()
            raise

    @classmethod
    def from_scenario(cls, scenario: ResolvedScenario) -> Simulation:
        """The placement scene of a resolved scenario (its object, support and physics)."""
        return cls(
            scenario.object,
            scenario.support,
            mass=scenario.mass,
            object_friction=scenario.object_friction,
            support_friction=scenario.support_friction,
            support_pose=scenario.spec.support.pose,
            sim=scenario.spec.sim,
        )

    # -- construction -------------------------------------------------------------

    def _build(
        self,
        obj: BodyGeometry,
        support: BodyGeometry,
        friction: Friction,
        support_friction: Friction,
    ) -> None:
        """Gravity, the support's static bodies and the object (``friction`` is the object's)."""
        c = self.client
        pybullet.setGravity(0.0, 0.0, -self.sim.gravity, physicsClientId=c)
        #: The support's static bodies: one, or one per 16 convex parts.
        self.support_ids = self._create_support(support)
        #: Their bounding boxes in the world (static: computed once), m.
        self._support_aabbs = tuple(
            pybullet.getAABB(body, physicsClientId=c) for body in self.support_ids
        )
        self.object_id = create_object(c, self.body, obj.source, friction, _FAR_AWAY)
        for body in self.support_ids:
            _set_contact_dynamics(c, body, support_friction)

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
            files = _write_parts(Path(tmp), parts, [np.asarray(h.faces) for h in body.hulls])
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

    #: Body frames in the world of object-frame poses (n, 3), (n, 4) in the support frame.
    body_world_from_object = SceneGeometry.body_transform_from_object
    #: Object frames in the support frame of body poses (n, 3), (n, 4) in the world.
    object_from_body_world = SceneGeometry.object_transform_from_body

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
        lower, upper = pybullet.getAABB(self.object_id, physicsClientId=c)
        for support, (s_lower, s_upper) in zip(self.support_ids, self._support_aabbs, strict=True):
            if not _boxes_overlap(lower, upper, s_lower, s_upper):
                continue  # disjoint bounding boxes: no closest point at distance 0
            points = pybullet.getClosestPoints(
                self.object_id, support, distance=0.0, physicsClientId=c
            )
            if any(p[8] < -self.sim.overlap_tolerance for p in points):
                return True
        if self.support.convex:
            return False
        com_world, _ = pybullet.getBasePositionAndOrientation(self.object_id, physicsClientId=c)
        com = rotate(self.support_rotation.inv(), np.asarray(com_world) - self.support_position)
        return bool(self.support.inside_solid(com)[0])

    def touching_support(self) -> bool:
        """Whether the last step produced a contact between object and support."""
        return any(
            pybullet.getContactPoints(self.object_id, support, physicsClientId=self.client)
            for support in self.support_ids
        )


def create_object(
    client: int,
    body: ObjectBody,
    source: str,
    friction: Friction,
    position: Sequence[float],
) -> int:
    """The object as a PyBullet rigid body: its convex parts in its body frame.

    The compound of the parts, the body's mass and principal moments, the object's
    friction, no restitution, collision margin or damping, never asleep. Shared by
    the placement scene and the grasp scene, so that both simulate the same body.

    Args:
        client: the PyBullet client.
        body: from :func:`~placeit.engine.body.object_body`.
        source: the mesh's name (for error messages).
        friction: the object's friction.
        position: (3,) where to park it in the world, m.

    Raises:
        ValueError: more convex parts than PyBullet simulates in one body.
        RuntimeError: PyBullet rejected the parts.
    """
    if len(body.parts) > _MAX_SHAPE_ARRAY:
        raise ValueError(
            f"the object {source} has {len(body.parts)} convex parts; PyBullet simulates "
            f"at most {_MAX_SHAPE_ARRAY} in one rigid body. Give a coarser decomposition "
            "(object.hulls) or simplify the mesh"
        )
    with tempfile.TemporaryDirectory(prefix="placeit-hulls-") as tmp:
        files = _write_parts(Path(tmp), list(body.parts), list(body.faces))
        shape = pybullet.createCollisionShapeArray(
            shapeTypes=[pybullet.GEOM_MESH] * len(files),
            fileNames=files,
            physicsClientId=client,
        )
    if shape < 0:
        raise RuntimeError(f"PyBullet rejected the object's convex hulls ({source})")
    mp = body.mass_properties
    object_id = pybullet.createMultiBody(
        baseMass=mp.mass,
        baseCollisionShapeIndex=shape,
        basePosition=list(position),
        physicsClientId=client,
    )
    _set_contact_dynamics(client, object_id, friction)
    pybullet.changeDynamics(
        object_id,
        -1,
        mass=mp.mass,
        localInertiaDiagonal=mp.principal_inertia.tolist(),
        linearDamping=0.0,
        angularDamping=0.0,
        activationState=pybullet.ACTIVATION_STATE_DISABLE_SLEEPING,
        physicsClientId=client,
    )
    return object_id


def _boxes_overlap(
    lower_a: Sequence[float],
    upper_a: Sequence[float],
    lower_b: Sequence[float],
    upper_b: Sequence[float],
) -> bool:
    """Whether two axis-aligned boxes (lower and upper corners (3,), m) intersect."""
    corners = zip(lower_a, upper_a, lower_b, upper_b, strict=True)
    return all(la <= ub and lb <= ua for la, ua, lb, ub in corners)


def _set_contact_dynamics(client: int, body: int, friction: Friction) -> None:
    """A body's friction, with no restitution and no collision margin."""
    pybullet.changeDynamics(
        body,
        -1,
        lateralFriction=friction.lateral,
        spinningFriction=friction.spinning,
        rollingFriction=friction.rolling,
        restitution=0.0,
        collisionMargin=0.0,
        physicsClientId=client,
    )


def _write_parts(folder: Path, parts: list[np.ndarray], faces: list[np.ndarray]) -> list[str]:
    """Write convex parts (vertices (k, 3), faces (f, 3)) as OBJ files."""
    files = []
    for i, (vertices, part_faces) in enumerate(zip(parts, faces, strict=True)):
        path = folder / f"hull_{i}.obj"
        trimesh.Trimesh(vertices, part_faces, process=False).export(path)
        files.append(str(path))
    return files
