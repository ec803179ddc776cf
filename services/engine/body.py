"""The simulated body and its support, as both engines see them (no engine imported).

One home for what the Bullet scene (:mod:`placeit.engine.simulation`), the MuJoCo
scene (:mod:`placeit.engine.mujoco_scene`) and the grasp scene
(:mod:`placeit.engine.grasping.scene`) must compute alike, so that the engines
simulate the same body:

- the mass rule (:func:`object_mass_properties`): the scenario's mass spread
  uniformly over the closed mesh, else over the union of its convex hulls;
- the object's *body frame* (:class:`ObjectFrames`, :func:`object_body`): origin at
  the centre of mass, axes along the principal axes of inertia, and the convex parts
  expressed in it;
- the conversion between the object frame in the support frame — what datasets
  store — and the body frame in the world — what the engines integrate
  (:func:`body_world_from_object`, :func:`object_from_body_world`);
- the support's extent (:class:`SupportGeometry`): its box, the fall height, the
  reach box and the inside-the-solid test of a concave support.

Every function gives the same bits for a pose alone or in any batch (see
:func:`rotate`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from placeit.engine.meshes import BodyGeometry, MassProperties, mass_properties, union_of_hulls
from placeit.schemas.scenario import Pose

__all__ = [
    "ObjectBody",
    "ObjectFrames",
    "RigidTransform",
    "SceneGeometry",
    "SupportGeometry",
    "canonical_quat",
    "check_poses",
    "object_body",
    "object_mass_properties",
    "rotate",
    "support_geometry",
]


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


def check_poses(position: np.ndarray, quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Poses as float arrays (n, 3), (n, 4) with canonical quaternions.

    Args:
        position: (n, 3) or (3,) positions, m.
        quat: (n, 4) or (4,) orientations ``x, y, z, w``.

    Raises:
        ValueError: the shapes do not match.
    """
    position = np.atleast_2d(np.asarray(position, dtype=np.float64))
    quat = canonical_quat(np.atleast_2d(np.asarray(quat, dtype=np.float64)))
    if position.shape[1] != 3 or quat.shape[1] != 4 or len(position) != len(quat):
        raise ValueError(
            f"expected positions (n, 3) and quaternions (n, 4); got {position.shape} "
            f"and {quat.shape}"
        )
    return position, quat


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


def object_mass_properties(obj: BodyGeometry, mass: float) -> MassProperties:
    """The mass rule: ``mass`` kg spread uniformly over the object's solid.

    The solid is the full mesh if it is a closed volume, else the union of its convex
    hulls (what is simulated).

    Args:
        obj: the object's geometry.
        mass: kg.

    Returns:
        Mass, COM (object frame, m), principal axes and moments (kg·m²).

    Raises:
        MeshError: the solid has no positive volume.
    """
    if obj.mesh.is_watertight and obj.mesh.is_volume:
        return mass_properties(obj.mesh, mass)
    return mass_properties(union_of_hulls(list(obj.hulls)), mass)


@dataclass(frozen=True, eq=False)
class ObjectBody:
    """The simulated object: mass properties, body frame and convex parts.

    Attributes:
        mass_properties: from :func:`object_mass_properties`.
        frames: the body frame in the object frame.
        parts: convex parts, vertices (k, 3) in the body frame, m.
        faces: each part's faces (f, 3), vertex indices.
    """

    mass_properties: MassProperties
    frames: ObjectFrames
    parts: tuple[np.ndarray, ...]
    faces: tuple[np.ndarray, ...]


def object_body(obj: BodyGeometry, mass: float) -> ObjectBody:
    """The object of ``mass`` kg as both engines simulate it (its convex hulls)."""
    mp = object_mass_properties(obj, mass)
    principal = Rotation.from_quat(mp.principal_quat)
    hull_vertices = np.concatenate([np.asarray(h.vertices) for h in obj.hulls])
    radius = float(np.linalg.norm(hull_vertices - mp.com, axis=1).max())
    return ObjectBody(
        mass_properties=mp,
        frames=ObjectFrames(com=mp.com, principal=principal, radius=radius),
        parts=tuple(rotate(principal.inv(), np.asarray(h.vertices) - mp.com) for h in obj.hulls),
        faces=tuple(np.asarray(h.faces) for h in obj.hulls),
    )


# -- the support ----------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class SupportGeometry:
    """The static support's extent, for the measures, the fall test and overlaps.

    Attributes:
        position: (3,) the support frame's origin in the world, m.
        rotation: the support frame's orientation in the world.
        bounds: (2, 3) lower/upper corners of the support mesh in the support frame, m.
        fall_height: world z below which the object's COM can never touch again, m
            (the support's lowest point minus the object's radius).
        reach_box: (2, 3) world AABB of the support grown by the object's radius: outside
            it (in x or y) the object's COM cannot be touching the support.
        convex: the support is one convex solid (the engines see a body inside it).
        mesh: the support mesh when watertight (its inside is a ray test), else None.
        hull_planes: each convex part's outward normals (k, 3) and offsets (k,).
    """

    position: np.ndarray
    rotation: Rotation
    bounds: np.ndarray
    fall_height: float
    reach_box: np.ndarray
    convex: bool
    mesh: trimesh.Trimesh | None
    hull_planes: tuple[tuple[np.ndarray, np.ndarray], ...] = field(default=())

    def inside_solid(self, com: np.ndarray) -> np.ndarray:
        """(n,) bool: points (n, 3, support frame) inside a concave support's solid.

        A body entirely inside a concave support touches none of its surface; both
        engines count it as an overlap by this test (always False for a convex
        support, whose collision shape sees such a body).
        """
        com = np.atleast_2d(np.asarray(com, dtype=np.float64))
        out = np.zeros(len(com), dtype=bool)
        if self.convex:
            return out
        lo, hi = self.bounds
        candidates = np.flatnonzero(np.all((com >= lo) & (com <= hi), axis=1))
        if len(candidates) == 0:
            return out
        if self.mesh is not None:
            out[candidates] = self.mesh.contains(com[candidates])
            return out
        for normals, offsets in self.hull_planes:
            out[candidates] |= np.all(com[candidates] @ normals.T <= offsets, axis=1)
        return out


def support_geometry(support: BodyGeometry, pose: Pose, object_radius: float) -> SupportGeometry:
    """The support's extent at ``pose`` for an object of radius ``object_radius`` (m)."""
    position = np.asarray(pose.position, dtype=np.float64)
    rotation = Rotation.from_quat(pose.quaternion)
    vertices = np.asarray(support.mesh.vertices, dtype=np.float64)
    world = rotate(rotation, vertices) + position
    return SupportGeometry(
        position=position,
        rotation=rotation,
        bounds=np.stack([vertices.min(axis=0), vertices.max(axis=0)]),
        fall_height=float(world[:, 2].min()) - object_radius,
        reach_box=np.stack([world.min(axis=0) - object_radius, world.max(axis=0) + object_radius]),
        convex=support.is_convex,
        mesh=support.mesh if support.mesh.is_watertight else None,
        hull_planes=tuple(_hull_planes(h) for h in support.hulls),
    )


class SceneGeometry:
    """The body and the support of a scene: the base of the Bullet and the MuJoCo scene.

    A subclass sets :attr:`body` (:func:`object_body`) and :attr:`support`
    (:func:`support_geometry`) when it builds its scene; the rest derives from them.

    Attributes:
        body: the simulated object.
        support: the support's extent.
    """

    body: ObjectBody
    support: SupportGeometry
    #: The object's mass properties (object frame).
    mass_properties: MassProperties
    #: The object's body frame.
    frames: ObjectFrames
    #: (3,) the support frame's origin in the world, m.
    support_position: np.ndarray
    #: The support frame's orientation in the world.
    support_rotation: Rotation
    #: (2, 3) the support mesh's box in the support frame, m.
    support_bounds: np.ndarray
    #: World z below which the object can no longer touch the support, m.
    fall_height: float
    #: (2, 3) world AABB of the support grown by the object's radius, m.
    reach_box: np.ndarray

    def _set_geometry(
        self, obj: BodyGeometry, mass: float, support: BodyGeometry, support_pose: Pose
    ) -> None:
        """Compute the body (``mass`` kg) and the support at its pose, and their parts."""
        self.body = body = object_body(obj, mass)
        self.support = extent = support_geometry(support, support_pose, body.frames.radius)
        self.mass_properties, self.frames = body.mass_properties, body.frames
        self.support_position, self.support_rotation = extent.position, extent.rotation
        self.support_bounds, self.fall_height = extent.bounds, extent.fall_height
        self.reach_box = extent.reach_box

    def com_in_support(self, position: np.ndarray, quat: np.ndarray) -> np.ndarray:
        """(n, 3) centre of mass in the support frame for object-frame poses (n, 3), (n, 4)."""
        r_so = Rotation.from_quat(np.atleast_2d(quat))
        return np.atleast_2d(position) + rotate(r_so, self.frames.com)

    def measure_box(self) -> np.ndarray:
        """(2, 3) the support's box grown by the object's radius (support frame, m).

        The box the COM measures are normalised to.
        """
        lo, hi = self.support.bounds
        radius = self.frames.radius
        return np.stack([lo - radius, hi + radius])

    def release_box(self, release_height: float) -> np.ndarray:
        """(2, 3) where the naive space puts the COM: :meth:`measure_box` raised at the top.

        Args:
            release_height: how far the top is raised, in object radii.
        """
        box = self.measure_box()
        box[1, 2] += release_height * self.frames.radius
        return box

    def body_transform_from_object(self, position: np.ndarray, quat: np.ndarray) -> RigidTransform:
        """Body frame in the world, from the object frame in the support frame.

        Args:
            position: (n, 3) object-frame origins in the support frame, m.
            quat: (n, 4) object-frame orientations in the support frame, ``x, y, z, w``.

        Returns:
            (n,) body (COM) poses in the world.
        """
        r_ws = self.support_rotation
        r_so = Rotation.from_quat(np.atleast_2d(np.asarray(quat, dtype=np.float64)))
        p_so = np.atleast_2d(np.asarray(position, dtype=np.float64))
        p_wb = self.support_position + rotate(r_ws, p_so + rotate(r_so, self.frames.com))
        return RigidTransform(p_wb, r_ws * r_so * self.frames.principal)

    def object_transform_from_body(self, position: np.ndarray, quat: np.ndarray) -> RigidTransform:
        """Object frame in the support frame, from the body frame in the world.

        Args:
            position: (n, 3) body (COM) positions in the world, m.
            quat: (n, 4) body orientations in the world, ``x, y, z, w``.

        Returns:
            (n,) object-frame poses in the support frame.
        """
        r_sw = self.support_rotation.inv()
        r_wb = Rotation.from_quat(np.atleast_2d(np.asarray(quat, dtype=np.float64)))
        r_so = r_sw * r_wb * self.frames.principal.inv()
        p_wb = np.atleast_2d(np.asarray(position, dtype=np.float64))
        p_so = rotate(r_sw, p_wb - self.support_position) - rotate(r_so, self.frames.com)
        return RigidTransform(p_so, r_so)


def _hull_planes(hull: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """Outward face normals (k, 3) and offsets (k,) so that inside ⇔ normals @ x ≤ offsets."""
    convex = hull.convex_hull
    normals = np.asarray(convex.face_normals, dtype=np.float64)
    offsets = np.einsum("ij,ij->i", normals, np.asarray(convex.triangles_center))
    return normals, offsets
