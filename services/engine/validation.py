"""Re-simulation check of stored placements: do they stay put?

A dataset promises that a pose labelled successful is at rest: placing the object
mesh at the stored pose (object frame in the support frame) and simulating gravity
for a while must leave it where it was. This module measures that.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from placeit.engine.bullet import pybullet
from placeit.engine.crosscheck import CrossCheckParams
from placeit.engine.labels import pose_variance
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
    simulation: Simulation,
    position: np.ndarray,
    quat: np.ndarray,
    *,
    steps: int,
    params: CrossCheckParams | None = None,
) -> Drift:
    """Place the object at each pose with zero velocity, simulate ``steps`` steps.

    With ``params.early_exit`` a run ends once the object is still (the cross-check's
    rule, :class:`~placeit.engine.crosscheck.CrossCheckParams`: after
    ``rest_after`` steps, every ``check_every`` steps, speeds below
    ``rest_linear_speed`` and ``rest_angular_speed`` and σ over the last
    ``rest_window`` steps below ``rest_variance``), and the drift is taken there.

    Args:
        simulation: the scene.
        position: (n, 3) object-frame positions in the support frame, m.
        quat: (n, 4) orientations ``x, y, z, w``.
        steps: steps to simulate (e.g. 240 for 1 s at 240 Hz).
        params: the early exit; None (or ``early_exit`` false) simulates every step.

    Returns:
        The drift of each pose; inf where Bullet's state became non-finite.
    """
    position = np.atleast_2d(np.asarray(position, dtype=np.float64))
    quat = canonical_quat(np.atleast_2d(np.asarray(quat, dtype=np.float64)))
    start = simulation.body_world_from_object(position, quat)
    start_quat = start.quat()
    end_pos = np.empty_like(position)
    end_quat = np.empty_like(quat)
    still = params if params is not None and params.early_exit else None
    for i in range(len(position)):
        simulation.place_body(start.position[i], start_quat[i])
        end_pos[i], end_quat[i] = _run_at_rest(simulation, steps, still)
    bad = ~(np.all(np.isfinite(end_pos), axis=1) & np.all(np.isfinite(end_quat), axis=1))
    end_pos[bad], end_quat[bad] = start.position[bad], start_quat[bad]
    end = simulation.object_from_body_world(end_pos, end_quat)
    origin = simulation.object_from_body_world(start.position, start_quat)
    distance = np.linalg.norm(end.position - origin.position, axis=1)
    angle = (end.rotation * origin.rotation.inv()).magnitude()
    return Drift(distance=np.where(bad, np.inf, distance), angle=np.where(bad, np.inf, angle))


def _run_at_rest(
    simulation: Simulation, steps: int, still: CrossCheckParams | None
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Step the placed body ``steps`` times (fewer once still); its last body pose."""
    c, body = simulation.client, simulation.object_id
    step, get_pose = pybullet.stepSimulation, pybullet.getBasePositionAndOrientation
    if still is None:
        for _ in range(steps):
            step(physicsClientId=c)
        return get_pose(body, physicsClientId=c)
    window, every, after = still.rest_window, still.check_every, still.rest_after
    v2, w2 = still.rest_linear_speed**2, still.rest_angular_speed**2
    trajectory = np.empty((steps, 7))
    pos, orn = get_pose(body, physicsClientId=c)
    for t in range(steps):
        step(physicsClientId=c)
        pos, orn = get_pose(body, physicsClientId=c)
        trajectory[t, :3] = pos
        trajectory[t, 3:] = orn
        done = t + 1
        if done < after or (done - after) % every:
            continue
        lin, ang = pybullet.getBaseVelocity(body, physicsClientId=c)
        if lin[0] ** 2 + lin[1] ** 2 + lin[2] ** 2 >= v2:
            continue
        if ang[0] ** 2 + ang[1] ** 2 + ang[2] ** 2 >= w2:
            continue
        tail = trajectory[done - window : done]
        if pose_variance(tail[:, :3], tail[:, 3:]) < still.rest_variance:
            break
    return pos, orn
