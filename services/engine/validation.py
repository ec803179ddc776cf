"""Re-simulation check of stored placements: do they stay put?

A dataset promises that a pose labelled successful is at rest: placing the object
mesh at the stored pose (object frame in the support frame) and simulating gravity
for a while must leave it where it was. This module measures that.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from placeit.engine.bullet import pybullet
from placeit.engine.simulation import Simulation, canonical_quat


@dataclass(frozen=True)
class Drift:
    """How far each pose moved when re-simulated.

    Attributes:
        distance: (n,) displacement of the object frame's origin, m.
        angle: (n,) rotation angle, rad.
    """

    distance: np.ndarray
    angle: np.ndarray

    def within(self, distance: float, angle: float) -> np.ndarray:
        """(n,) bool: moved at most ``distance`` (m) and ``angle`` (rad)."""
        return (self.distance <= distance) & (self.angle <= angle)


def resimulate_drift(
    simulation: Simulation, position: np.ndarray, quat: np.ndarray, *, steps: int
) -> Drift:
    """Place the object at each pose with zero velocity, simulate ``steps`` steps.

    Args:
        simulation: the scene.
        position: (n, 3) object-frame positions in the support frame, m.
        quat: (n, 4) orientations ``x, y, z, w``.
        steps: steps to simulate (e.g. 240 for 1 s at 240 Hz).
    """
    position = np.atleast_2d(np.asarray(position, dtype=np.float64))
    quat = canonical_quat(np.atleast_2d(np.asarray(quat, dtype=np.float64)))
    start = simulation.body_world_from_object(position, quat)
    start_quat = start.quat()
    end_pos = np.empty_like(position)
    end_quat = np.empty_like(quat)
    c, body = simulation.client, simulation.object_id
    for i in range(len(position)):
        simulation.place_body(start.position[i], start_quat[i])
        for _ in range(steps):
            pybullet.stepSimulation(physicsClientId=c)
        pos, orn = pybullet.getBasePositionAndOrientation(body, physicsClientId=c)
        end_pos[i], end_quat[i] = pos, orn
    end = simulation.object_from_body_world(end_pos, end_quat)
    origin = simulation.object_from_body_world(start.position, start_quat)
    return Drift(
        distance=np.linalg.norm(end.position - origin.position, axis=1),
        angle=(end.rotation * origin.rotation.inv()).magnitude(),
    )
