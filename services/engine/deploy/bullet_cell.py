"""The cell's static bodies in a Bullet client, and the object's frame conversions.

Shared by the planning scene (:mod:`placeit.engine.deploy.planning`) and the Bullet
world (:mod:`placeit.engine.deploy.bullet_world`), so both hold the same cell: the
pick table (:func:`placeit.engine.deploy.cell.pick_table_spec`) at its layout pose and
a floor plane at :func:`placeit.engine.deploy.cell.floor_height_world`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from placeit.engine.body import ObjectBody, canonical_quat, rotate
from placeit.engine.bullet import pybullet
from placeit.engine.deploy.cell import floor_height_world, pick_table_spec
from placeit.engine.deploy.contracts import CellLayout
from placeit.schemas.scenario import Friction

__all__ = [
    "CellBodies",
    "add_cell_bodies",
    "body_from_object",
    "object_from_body",
    "scale_friction",
    "set_friction",
]


@dataclass(frozen=True)
class CellBodies:
    """The cell's static bodies' ids.

    Attributes:
        pick_table: the pick table's box.
        floor: the floor plane.
    """

    pick_table: int
    floor: int


def add_cell_bodies(client: int, layout: CellLayout, *, friction_scale: float = 1.0) -> CellBodies:
    """Create the pick table and the floor in ``client``.

    Args:
        client: a PyBullet client.
        layout: the cell.
        friction_scale: factor on the pick table's friction.

    Returns:
        Their body ids.
    """
    spec = pick_table_spec()
    r_table = Rotation.from_quat(layout.pick_table_quat)
    center = layout.pick_table_position + rotate(r_table, spec.box_center)[0]
    shape = pybullet.createCollisionShape(
        pybullet.GEOM_BOX, halfExtents=spec.half_extents.tolist(), physicsClientId=client
    )
    table = pybullet.createMultiBody(
        baseMass=0.0,
        baseCollisionShapeIndex=shape,
        basePosition=center.tolist(),
        baseOrientation=canonical_quat(layout.pick_table_quat).tolist(),
        physicsClientId=client,
    )
    set_friction(client, table, spec.friction, friction_scale)
    plane = pybullet.createCollisionShape(pybullet.GEOM_PLANE, physicsClientId=client)
    floor = pybullet.createMultiBody(
        baseMass=0.0,
        baseCollisionShapeIndex=plane,
        basePosition=[0.0, 0.0, floor_height_world(layout)],
        physicsClientId=client,
    )
    set_friction(client, floor, spec.friction, friction_scale)
    return CellBodies(pick_table=table, floor=floor)


def scale_friction(client: int, body: int, friction: Friction, scale: float = 1.0) -> None:
    """Set a body's (base link's) friction coefficients to ``friction`` times ``scale``."""
    pybullet.changeDynamics(
        body,
        -1,
        lateralFriction=friction.lateral * scale,
        spinningFriction=friction.spinning * scale,
        rollingFriction=friction.rolling * scale,
        physicsClientId=client,
    )


def set_friction(client: int, body: int, friction: Friction, scale: float = 1.0) -> None:
    """A static body's friction (times ``scale``), no restitution, no collision margin."""
    scale_friction(client, body, friction, scale)
    pybullet.changeDynamics(body, -1, restitution=0.0, collisionMargin=0.0, physicsClientId=client)


def body_from_object(
    body: ObjectBody, position: np.ndarray, quat: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The body (COM, principal axes) frame in the world of an object-frame world pose.

    Args:
        body: the object's body.
        position: (3,) m, the object mesh frame in the world.
        quat: (4,) xyzw.

    Returns:
        (3,) m and (4,) xyzw of the body frame in the world.
    """
    r = Rotation.from_quat(quat)
    p = np.asarray(position, dtype=np.float64) + rotate(r, body.frames.com)[0]
    return p, canonical_quat((r * body.frames.principal).as_quat())


def object_from_body(
    body: ObjectBody, position: np.ndarray, quat: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The object mesh frame in the world of a body-frame world pose (the inverse)."""
    r = Rotation.from_quat(quat) * body.frames.principal.inv()
    p = np.asarray(position, dtype=np.float64) - rotate(r, body.frames.com)[0]
    return p, canonical_quat(r.as_quat())
