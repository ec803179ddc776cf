"""PyBullet worlds for QDGP: the object alone with the hand, and the placement with the hand.

:class:`GraspScene` holds the object floating in the world with its *mesh frame at the
world origin* (so a hand pose in the world is the grasp pose, hand frame in the object
frame) and the hand; gravity is off until the test switches it on. The object is
simulated exactly as in the placement scene (:mod:`placeit.engine.simulation`): the
compound of its convex hulls in its body frame (centre of mass, principal axes), with
the same mass properties and friction.

:class:`PlaceScene` is a :class:`~placeit.engine.simulation.Simulation` (static
support and dynamic object, gravity along world −z) with the hand added to its client.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from placeit.engine.body import RigidTransform, canonical_quat, object_body, rotate
from placeit.engine.bullet import BulletClient, pybullet
from placeit.engine.grasping.hand import FAR_AWAY, Hand, HandGeometry
from placeit.engine.meshes import BodyGeometry
from placeit.engine.records import Closing
from placeit.engine.scene import ResolvedScenario
from placeit.engine.simulation import Simulation, create_object
from placeit.schemas.grasping import GraspEvalParams
from placeit.schemas.scenario import Friction

__all__ = ["GraspScene", "PlaceScene"]


class GraspScene(BulletClient):
    """One PyBullet DIRECT client: the object (mesh frame at the world origin) and the hand.

    Args:
        obj: the object's geometry (its hulls are simulated).
        mass: object mass, kg.
        friction: object friction.
        hand: the hand's geometry.
        params: grasp test parameters (time step, solver, gravity).
    """

    def __init__(
        self,
        obj: BodyGeometry,
        *,
        mass: float,
        friction: Friction,
        hand: HandGeometry,
        params: GraspEvalParams,
    ) -> None:
        self.params = params
        super().__init__(dt=params.dt, solver_iterations=params.solver_iterations)
        try:
            self.set_gravity(on=False)
            body = object_body(obj, mass)
            self.frames = body.frames
            self.object_id = create_object(
                self.client, body, obj.source, friction, FAR_AWAY.tolist()
            )
            self.hand = Hand(self.client, hand)
        except Exception:
            self.close()
            raise
        #: (2, 3) the object's axis-aligned box in its own frame, m.
        vertices = np.asarray(obj.mesh.vertices, dtype=np.float64)
        self.object_box = np.stack([vertices.min(axis=0), vertices.max(axis=0)])

    def set_gravity(self, *, on: bool) -> None:
        """Switch gravity (world −z) on or off."""
        g = -self.params.gravity if on else 0.0
        pybullet.setGravity(0.0, 0.0, g, physicsClientId=self.client)

    def place_object(self) -> None:
        """The object at rest with its mesh frame at the world origin, no contact memory."""
        c, body = self.client, self.object_id
        pybullet.resetBasePositionAndOrientation(
            body, FAR_AWAY.tolist(), (0, 0, 0, 1), physicsClientId=c
        )
        pybullet.performCollisionDetection(physicsClientId=c)
        quat = canonical_quat(self.frames.principal.as_quat())
        pybullet.resetBasePositionAndOrientation(
            body, self.frames.com.tolist(), quat.tolist(), physicsClientId=c
        )
        pybullet.resetBaseVelocity(body, (0, 0, 0), (0, 0, 0), physicsClientId=c)

    def object_pose(self) -> RigidTransform:
        """The object's mesh frame in the world now (one transform)."""
        pos, orn = pybullet.getBasePositionAndOrientation(
            self.object_id, physicsClientId=self.client
        )
        r_wb = Rotation.from_quat(orn)
        r_wo = r_wb * self.frames.principal.inv()
        p_wo = np.asarray(pos) - rotate(r_wo, self.frames.com)[0]
        return RigidTransform(p_wo[None, :], r_wo)


class PlaceScene(Closing):
    """The placement scene (support, object, gravity) of a scenario with the hand added.

    Args:
        scenario: the resolved scenario.
        hand: the hand's geometry.
    """

    def __init__(self, scenario: ResolvedScenario, hand: HandGeometry) -> None:
        self.scenario = scenario
        self.simulation = Simulation.from_scenario(scenario)
        try:
            self.hand = Hand(self.simulation.client, hand)
        except Exception:
            self.simulation.close()
            raise
        #: (3,) the world's up direction (against gravity) in the support frame.
        self.up = rotate(self.simulation.support_rotation.inv(), [0.0, 0.0, 1.0])[0]

    @property
    def client(self) -> int:
        """The PyBullet client id."""
        return self.simulation.client

    def world_from_support(self, position: np.ndarray, quat: np.ndarray) -> RigidTransform:
        """Frames given in the support frame, (n, 3) and (n, 4), as world transforms."""
        sim = self.simulation
        rot = sim.support_rotation * Rotation.from_quat(np.asarray(quat, dtype=np.float64))
        pos = sim.support_position + rotate(
            sim.support_rotation, np.asarray(position, dtype=np.float64)
        )
        return RigidTransform(np.atleast_2d(pos), rot)

    def close(self) -> None:
        """Disconnect the PyBullet client (idempotent)."""
        self.simulation.close()
