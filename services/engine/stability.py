"""Domain-randomisation stability test (paper §III-B "Domain randomization", eq. 4).

For a final pose X, M trials each perturb the object's state on ONE random axis of
the six (three translations, three rotations; paper appendix A-II) and let it evolve
under gravity for δt_DR steps; σ_DR is the pose variance over those steps. The pose
is ``robust`` when the mean σ_DR over the trials is below σ^DR.

Our choice for ε (the paper says only that its magnitude depends on the mass so
that perturbations are comparable across objects): ε perturbs the velocity part of
the state, a kick of ``linear_speed`` (m/s) along a world axis or ``angular_speed``
(rad/s) about a world axis through the centre of mass, with a random sign. The
impulse is therefore mass × speed (inertia × angular speed), proportional to the
mass, and every object gets the same perturbation of its motion. A kick tests the
equilibrium directly: at a minimum of potential energy the object rocks and comes
back; at a maximum (a cube on its edge) it falls away.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from placeit.engine.bullet import pybullet
from placeit.engine.drops import pose_variance
from placeit.engine.simulation import Simulation, canonical_quat
from placeit.schemas.scenario import DRParams

_AXES = 6
_REST_WINDOW = 60
_REST_LINEAR_SPEED = 1e-3  # m/s
_REST_ANGULAR_SPEED = 1e-2  # rad/s
_REST_VARIANCE = 1e-9  # m² + rad² over the last window


@dataclass(frozen=True)
class Perturbations:
    """M perturbations for each of n poses.

    Attributes:
        axis: (n, M) int, 0-2 translation along world x/y/z, 3-5 rotation about them.
        sign: (n, M) ±1.
    """

    axis: np.ndarray
    sign: np.ndarray


def draw_perturbations(rng: np.random.Generator, n: int, trials: int) -> Perturbations:
    """Draw the random axis and sign of every trial (all randomness of the DR test)."""
    return Perturbations(
        axis=rng.integers(0, _AXES, size=(n, trials)),
        sign=rng.choice(np.array([-1.0, 1.0]), size=(n, trials)),
    )


@dataclass(frozen=True)
class StabilityResults:
    """DR statistics of n poses.

    Attributes:
        variance_mean: (n,) mean σ_DR over the trials, m² + rad².
        variance_max: (n,) max σ_DR.
        returned: (n,) fraction of trials after which the object came back to its pose.
        robust: (n,) bool, ``variance_mean < σ^DR``.
        trials: (n, M) σ_DR of each trial.
    """

    variance_mean: np.ndarray
    variance_max: np.ndarray
    returned: np.ndarray
    robust: np.ndarray
    trials: np.ndarray

    @staticmethod
    def concatenate(parts: list[StabilityResults]) -> StabilityResults:
        """Join batches in order."""
        fields = StabilityResults.__dataclass_fields__
        return StabilityResults(
            **{k: np.concatenate([getattr(p, k) for p in parts]) for k in fields}
        )


class StabilityTester:
    """Runs the DR test in a :class:`Simulation`.

    Args:
        simulation: the scene (shared with the drop evaluation).
        params: DR parameters.
    """

    def __init__(self, simulation: Simulation, params: DRParams) -> None:
        self.simulation = simulation
        self.params = params

    def test(
        self, position: np.ndarray, quat: np.ndarray, perturbations: Perturbations
    ) -> StabilityResults:
        """DR-test object-frame poses in the support frame.

        Args:
            position: (n, 3) positions, m.
            quat: (n, 4) orientations ``x, y, z, w``.
            perturbations: from :func:`draw_perturbations` with the same n.
        """
        position = np.atleast_2d(np.asarray(position, dtype=np.float64))
        quat = canonical_quat(np.atleast_2d(np.asarray(quat, dtype=np.float64)))
        n, trials = perturbations.axis.shape
        if len(position) != n or len(quat) != n:
            raise ValueError(f"{len(position)} poses but perturbations for {n}")
        start = self.simulation.body_world_from_object(position, quat)
        start_quat = start.quat()
        sigma = np.empty((n, trials))
        came_back = np.zeros((n, trials), dtype=bool)
        for i in range(n):
            for j in range(trials):
                sigma[i, j], came_back[i, j] = self._trial(
                    start.position[i],
                    start_quat[i],
                    int(perturbations.axis[i, j]),
                    float(perturbations.sign[i, j]),
                )
        mean = sigma.mean(axis=1)
        return StabilityResults(
            variance_mean=mean,
            variance_max=sigma.max(axis=1),
            returned=came_back.mean(axis=1),
            robust=mean < self.params.sigma_robust,
            trials=sigma,
        )

    def _trial(
        self, position: np.ndarray, quat: np.ndarray, axis: int, sign: float
    ) -> tuple[float, bool]:
        sim, prm = self.simulation, self.params
        c, body = sim.client, sim.object_id
        sim.place_body(position, quat)
        linear, angular = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
        if axis < 3:
            linear[axis] = sign * prm.linear_speed
        else:
            angular[axis - 3] = sign * prm.angular_speed
        pybullet.resetBaseVelocity(body, linear, angular, physicsClientId=c)
        trajectory = np.empty((prm.steps, 7))
        fall_z = sim.fall_height
        done = prm.steps
        for t in range(prm.steps):
            pybullet.stepSimulation(physicsClientId=c)
            pos, orn = pybullet.getBasePositionAndOrientation(body, physicsClientId=c)
            trajectory[t, :3] = pos
            trajectory[t, 3:] = orn
            if t % 10 == 9:
                if pos[2] < fall_z:
                    done = t + 1
                    break
                if t + 1 >= _REST_WINDOW and self._at_rest(
                    trajectory[t + 1 - _REST_WINDOW : t + 1]
                ):
                    done = t + 1
                    break
        if done < prm.steps:
            # At rest (or gone): the remaining steps repeat the last pose.
            trajectory[done:] = trajectory[done - 1]
        if not np.all(np.isfinite(trajectory)):
            return float("inf"), False
        sigma = pose_variance(trajectory[:, :3], trajectory[:, 3:])
        final = sim.object_from_body_world(trajectory[-1:, :3], trajectory[-1:, 3:])
        origin = sim.object_from_body_world(position[None, :], quat[None, :])
        distance = float(np.linalg.norm(final.position[0] - origin.position[0]))
        angle = float((final.rotation * origin.rotation.inv()).magnitude()[0])
        came_back = distance <= prm.return_position and angle <= prm.return_angle
        return sigma, came_back

    def _at_rest(self, tail: np.ndarray) -> bool:
        """Slow now and still over the last window (not merely at a turning point)."""
        sim = self.simulation
        lin, ang = pybullet.getBaseVelocity(sim.object_id, physicsClientId=sim.client)
        if np.dot(lin, lin) >= _REST_LINEAR_SPEED**2 or np.dot(ang, ang) >= _REST_ANGULAR_SPEED**2:
            return False
        return pose_variance(tail[:, :3], tail[:, 3:]) < _REST_VARIANCE
