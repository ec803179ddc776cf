"""Domain-randomisation stability test (paper §III-B "Domain randomization", eq. 4).

For a final pose X, M trials each perturb the object's state on ONE random axis of
the six (three translations, three rotations; paper appendix A-II) and let it evolve
under gravity for δt_DR steps; σ_DR is the pose variance over those steps. The pose
is ``robust`` when the mean σ_DR over the trials is below σ^DR.

Two perturbations (``DRParams.perturbation``; the paper says only that the magnitude
depends on the mass so that perturbations are comparable across objects):

- ``"kick"`` (default): ε perturbs the velocity part of the state, a kick of
  ``linear_speed`` (m/s) along a world axis or ``angular_speed`` (rad/s) about a
  world axis through the centre of mass, with a random sign. The impulse is
  mass × speed (inertia × angular speed), proportional to the mass, and every object
  gets the same perturbation of its motion. A kick tests the equilibrium directly: at
  a minimum of potential energy the object rocks and comes back; at a maximum (a cube
  on its edge) it falls away.
- ``"paper"``: ε displaces the pose, X̃ = X + ε, along one world axis: a translation
  of ``paper_translation`` · (m / ``paper_reference_mass``)^(1/3) metres, or a
  rotation of ``paper_rotation`` radians about a world axis through the centre of
  mass; released at rest. See :func:`paper_magnitudes` for why the cube root.

Two ways to run it (``DRParams.early_exit``):

- full length (``early_exit=False``): every trial simulates all δt_DR steps; σ_DR is
  eq. 4 as written.
- fast (``early_exit=True``, default): the same statistic with three shortcuts,
  each either exact or a decision the full-length test takes the same way on our
  benchmark (``benchmarks/dr.py``):

  1. *identical trials are simulated once.* A trial is a deterministic function of
     (pose, axis, sign) — the object's contact state is cleared before each —, so a
     trial that repeats an earlier one of the same pose reuses its σ_DR (exact).
  2. *a trial ends once the object is at rest* — speeds below ``rest_linear_speed``
     and ``rest_angular_speed`` and σ over the last ``rest_window`` steps below
     ``rest_variance`` —, and its σ_DR is computed as if it stayed there for the
     remaining steps; *or once it fell* below the support (it can never come back),
     the rest of the fall extrapolated ballistically (positions as Bullet integrates
     a free body; orientation at its last angular velocity).
  3. *a sequential decision:* the pose is labelled non-robust, and its remaining
     trials skipped, as soon as the σ_DR of its trials so far sum to M · σ^DR or
     more. σ_DR ≥ 0, so the mean over all M trials could only be larger: the label
     is the one running every trial would give (this never changes a label). (No
     early decision for "robust": nothing bounds a trial not yet run. Cutting the
     running trial short with a lower bound of its σ_DR saved 4 % more steps on
     mug-on-table, not worth a trial without a final pose.)

What the statistics mean when the fast test stopped early (``trials_run < M``):
``trials`` holds NaN for the trials not run; ``variance_mean`` is the sum of the
σ_DR of the trials run divided by M — a lower bound of the mean over all M trials,
and ≥ σ^DR —, so
``robust == (variance_mean < σ^DR)`` in both modes; ``variance_max`` is the largest
σ_DR of the trials run; ``returned`` is the share of the trials run that came back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np
from scipy.spatial.transform import Rotation

from placeit.engine.body import check_poses
from placeit.engine.bullet import pybullet
from placeit.engine.labels import dr_labels, pose_variance, returned_to, surely_not_robust
from placeit.engine.simulation import Simulation, canonical_quat
from placeit.schemas.scenario import DRParams

__all__ = [
    "DRBatch",
    "DRTestBase",
    "Perturbations",
    "StabilityResults",
    "StabilityTester",
    "dr_batch",
    "draw_perturbations",
    "paper_magnitudes",
]

_AXES = 6


@dataclass(frozen=True)
class Perturbations:
    """M perturbations for each of n poses.

    Attributes:
        axis: (n, M) int, 0-2 translation along world x/y/z, 3-5 rotation about them.
        sign: (n, M) ±1.
    """

    axis: np.ndarray
    sign: np.ndarray

    def __len__(self) -> int:
        return len(self.axis)

    def rows(self, index: slice | np.ndarray) -> Perturbations:
        """The perturbations of the poses at ``index`` (a slice or an index array)."""
        return Perturbations(axis=self.axis[index], sign=self.sign[index])


def draw_perturbations(rng: np.random.Generator, n: int, trials: int) -> Perturbations:
    """Draw the random axis and sign of every trial (all randomness of the DR test).

    The magnitudes are not random (see :func:`paper_magnitudes` and ``DRParams``), so
    both perturbations use the same draws and chunking the poses changes nothing.
    """
    return Perturbations(
        axis=rng.integers(0, _AXES, size=(n, trials)),
        sign=rng.choice(np.array([-1.0, 1.0]), size=(n, trials)),
    )


def paper_magnitudes(mass: float, params: DRParams) -> tuple[float, float]:
    """The ``"paper"`` perturbation's displacement for an object of ``mass`` kg.

    Translation: ``paper_translation`` · (mass / ``paper_reference_mass``)^(1/3) m.
    At a fixed density the cube root of the mass is proportional to the object's
    size, so every object is displaced by the same fraction of its size — "such that
    the perturbations on each object are comparable" (paper, appendix A-II). Rotation:
    ``paper_rotation`` rad whatever the mass: turning by a fixed angle already moves
    every point of an object by a distance proportional to its size.

    Returns:
        (translation, m; rotation, rad).
    """
    scale = (mass / params.paper_reference_mass) ** (1.0 / 3.0)
    return params.paper_translation * scale, params.paper_rotation


@dataclass(frozen=True)
class StabilityResults:
    """DR statistics of n poses (see the module docstring for early-stopped tests).

    Attributes:
        variance_mean: (n,) Σ of the trials' σ_DR / M, m² + rad² (the mean when all
            trials ran; a lower bound ≥ σ^DR when the test stopped early).
        variance_max: (n,) largest σ_DR counted.
        returned: (n,) share of the trials run after which the object came back
            to its pose.
        robust: (n,) bool, ``variance_mean < σ^DR``.
        trials: (n, M) σ_DR of each trial (NaN: not run).
        trials_run: (n,) int, trials counted (M unless the sequential decision
            stopped the test). Defaults to the non-NaN entries of ``trials``.
        steps_run: (n,) int, steps actually simulated for the pose (its cost);
            defaults to 0 (not recorded).
    """

    variance_mean: np.ndarray
    variance_max: np.ndarray
    returned: np.ndarray
    robust: np.ndarray
    trials: np.ndarray
    trials_run: np.ndarray = field(default=None)  # type: ignore[arg-type]
    steps_run: np.ndarray = field(default=None)  # type: ignore[arg-type]

    def __post_init__(self) -> None:
        if self.trials_run is None:
            counted = (~np.isnan(self.trials)).sum(axis=1)
            object.__setattr__(self, "trials_run", counted.astype(np.int64))
        if self.steps_run is None:
            object.__setattr__(self, "steps_run", np.zeros(len(self.trials), dtype=np.int64))

    def __len__(self) -> int:
        return len(self.robust)

    @staticmethod
    def empty(trials: int) -> StabilityResults:
        """No pose: zero-length arrays (``trials`` columns in ``trials``)."""
        none = np.zeros(0)
        return StabilityResults(none, none, none, np.zeros(0, bool), np.zeros((0, trials)))

    def rows(self, index: slice | np.ndarray) -> StabilityResults:
        """The statistics of the poses at ``index``, in that order."""
        return StabilityResults(**{f.name: getattr(self, f.name)[index] for f in fields(self)})

    @staticmethod
    def concatenate(parts: list[StabilityResults]) -> StabilityResults:
        """Join batches in order."""
        names = [f.name for f in fields(StabilityResults)]
        return StabilityResults(
            **{k: np.concatenate([getattr(p, k) for p in parts]) for k in names}
        )


@dataclass(frozen=True)
class DRBatch:
    """A DR test's checked input: n poses and their M perturbations each.

    Attributes:
        position: (n, 3) object-frame positions in the support frame, m.
        quat: (n, 4) orientations ``x, y, z, w``, canonical.
        axis: (n, M) int64 perturbation axes 0-5.
        sign: (n, M) ±1.
        fast: run the fast test (``DRParams.early_exit``, or its override).
    """

    position: np.ndarray
    quat: np.ndarray
    axis: np.ndarray
    sign: np.ndarray
    fast: bool


def dr_batch(
    position: np.ndarray, quat: np.ndarray, perturbations: Perturbations, *, fast: bool
) -> DRBatch:
    """Checks poses and their perturbations: the batch a DR test runs.

    Args:
        position: (n, 3) object-frame positions in the support frame, m.
        quat: (n, 4) orientations ``x, y, z, w``.
        perturbations: from :func:`draw_perturbations` with the same n.
        fast: run the fast test (``DRParams.early_exit``, or its override).

    Raises:
        ValueError: poses and perturbations of different lengths, or an axis outside 0-5.
    """
    position, quat = check_poses(position, quat)
    axis = np.asarray(perturbations.axis, dtype=np.int64)
    sign = np.asarray(perturbations.sign, dtype=np.float64)
    n = len(axis)
    if len(position) != n:
        raise ValueError(f"{len(position)} poses but perturbations for {n}")
    if np.any((axis < 0) | (axis >= _AXES)):
        raise ValueError(f"perturbation axes must be in 0..{_AXES - 1}, got {axis.min()}")
    return DRBatch(position, quat, axis, sign, fast)


class DRTestBase:
    """The DR test's interface, one for both engines: :meth:`test` of a checked batch.

    A subclass sets ``params`` and implements :meth:`test`; the evaluators
    (:meth:`~placeit.engine.evaluator_base.EvaluatorBase.stability_test`) check the
    input with :func:`dr_batch`.
    """

    params: DRParams

    def test(self, batch: DRBatch) -> StabilityResults:
        """DR-test the batch's poses.

        Each pose's statistics depend only on that pose and its own perturbations: the
        same bits alone or in any batch.
        """
        raise NotImplementedError


@dataclass(frozen=True)
class _Trial:
    """One trial's outcome.

    Attributes:
        sigma: σ_DR, m² + rad² (inf when the simulation diverged).
        final: (7,) the body's last pose in the world (position, quaternion).
        gone: the object fell, or the simulation diverged: it did not come back.
        steps: steps simulated.
    """

    sigma: float
    final: np.ndarray
    gone: bool
    steps: int


class StabilityTester(DRTestBase):
    """Runs the DR test in a :class:`Simulation`.

    Args:
        simulation: the scene (shared with the drop evaluation).
        params: DR parameters.
        mass: the object's mass, kg (sets the ``"paper"`` displacement).
    """

    def __init__(self, simulation: Simulation, params: DRParams, *, mass: float) -> None:
        self.simulation = simulation
        self.params = params
        self.mass = float(mass)
        #: the ``"paper"`` displacement: (translation, m; rotation, rad).
        self.displacement = paper_magnitudes(self.mass, params)

    def test(self, batch: DRBatch) -> StabilityResults:
        """The test of checked poses: each pose's trials in turn, in this client."""
        position, quat, fast = batch.position, batch.quat, batch.fast
        n, trials = batch.axis.shape
        start = self.simulation.body_world_from_object(position, quat)
        start_quat = start.quat()
        sigma = np.full((n, trials), np.nan)
        final = np.zeros((n, trials, 7))
        final[..., 6] = 1.0
        gone = np.ones((n, trials), dtype=bool)
        trials_run = np.zeros(n, dtype=np.int64)
        steps_run = np.zeros(n, dtype=np.int64)
        totals = np.empty(n)
        for i in range(n):
            done: dict[tuple[int, float], _Trial] = {}
            total = 0.0
            for j in range(trials):
                key = (int(batch.axis[i, j]), float(batch.sign[i, j]))
                trial = done.get(key) if fast else None
                if trial is None:
                    trial = self._trial(start.position[i], start_quat[i], *key, fast)
                    steps_run[i] += trial.steps
                    done[key] = trial
                sigma[i, j], final[i, j], gone[i, j] = trial.sigma, trial.final, trial.gone
                total += trial.sigma
                trials_run[i] = j + 1
                if fast and surely_not_robust(total, trials, self.params):
                    break  # the other trials can only add to it
            totals[i] = total
        came_back = self._came_back(position, quat, final, ~gone)
        return StabilityResults(
            **dr_labels(totals, sigma, came_back, trials_run, self.params),
            trials=sigma,
            trials_run=trials_run,
            steps_run=steps_run,
        )

    # -- one trial ----------------------------------------------------------------

    def perturbed_start(
        self, position: np.ndarray, quat: np.ndarray, axis: int, sign: float
    ) -> tuple[np.ndarray, np.ndarray, list[float], list[float]]:
        """The perturbed state a trial starts from (ε added to X, paper eq. 4).

        Args:
            position: (3,) body (COM) position in the world, m.
            quat: (4,) body orientation in the world, ``x, y, z, w``.
            axis: 0-2 translation along world x/y/z, 3-5 rotation about them.
            sign: ±1.

        Returns:
            position (3,), m, and quaternion (4,) of the body, linear (m/s) and
            angular (rad/s) velocity: a kick changes only the velocities, ``"paper"``
            only the pose.
        """
        prm = self.params
        linear, angular = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
        if prm.perturbation == "kick":
            if axis < 3:
                linear[axis] = sign * prm.linear_speed
            else:
                angular[axis - 3] = sign * prm.angular_speed
            return position, quat, linear, angular
        translation, rotation = self.displacement
        if axis < 3:
            moved = position.copy()
            moved[axis] += sign * translation
            return moved, quat, linear, angular
        turn = np.zeros((1, 3))
        turn[0, axis - 3] = sign * rotation
        turned = Rotation.from_rotvec(turn) * Rotation.from_quat(quat[None, :])
        return position, canonical_quat(turned.as_quat())[0], linear, angular

    def _trial(
        self,
        position: np.ndarray,
        quat: np.ndarray,
        axis: int,
        sign: float,
        fast: bool,
    ) -> _Trial:
        """One trial from a body-frame world pose.

        Args:
            position: (3,) COM position in the world, m.
            quat: (4,) body orientation in the world.
            axis: perturbation axis 0-5.
            sign: ±1.
            fast: end the trial once the object is at rest or fell.
        """
        sim, prm = self.simulation, self.params
        c, body = sim.client, sim.object_id
        start_pos, start_quat, linear, angular = self.perturbed_start(position, quat, axis, sign)
        sim.place_body(start_pos, start_quat)
        pybullet.resetBaseVelocity(body, linear, angular, physicsClientId=c)
        total, window, every = prm.steps, prm.rest_window, prm.check_every
        trajectory = np.empty((total, 7))
        step, get_pose, get_vel = (
            pybullet.stepSimulation,
            pybullet.getBasePositionAndOrientation,
            pybullet.getBaseVelocity,
        )
        fall_z = sim.fall_height
        rest_v2, rest_w2 = prm.rest_linear_speed**2, prm.rest_angular_speed**2
        done, fell = total, False
        for t in range(total):
            step(physicsClientId=c)
            pos, orn = get_pose(body, physicsClientId=c)
            trajectory[t, :3] = pos
            trajectory[t, 3:] = orn
            if not fast or t % every != every - 1:
                continue
            if pos[2] < fall_z:
                done, fell = t + 1, True
                break
            lin, ang = get_vel(body, physicsClientId=c)
            if (
                t + 1 >= window
                and lin[0] ** 2 + lin[1] ** 2 + lin[2] ** 2 < rest_v2
                and ang[0] ** 2 + ang[1] ** 2 + ang[2] ** 2 < rest_w2
            ):
                tail = trajectory[t + 1 - window : t + 1]
                if pose_variance(tail[:, :3], tail[:, 3:]) < prm.rest_variance:
                    done = t + 1
                    break
        steps = done
        if done < total:
            if fell:
                self._extrapolate_fall(trajectory, done)
            else:
                # At rest: the remaining steps repeat the last pose.
                trajectory[done:] = trajectory[done - 1]
        if not np.all(np.isfinite(trajectory)):
            return _Trial(math.inf, np.array([0.0, 0, 0, 0, 0, 0, 1]), True, steps)
        sigma = pose_variance(trajectory[:, :3], trajectory[:, 3:])
        return _Trial(sigma, trajectory[-1].copy(), fell, steps)

    def _came_back(
        self, position: np.ndarray, quat: np.ndarray, final: np.ndarray, counted: np.ndarray
    ) -> np.ndarray:
        """(n, M) whether each trial ended within the return tolerances of its pose.

        Args:
            position: (n, 3) the poses tested (object frame in the support frame), m.
            quat: (n, 4) their orientations.
            final: (n, M, 7) each trial's last body pose in the world.
            counted: (n, M) the trials to check (run, and the object did not fall).
        """
        came_back = np.zeros(counted.shape, dtype=bool)
        rows, cols = np.nonzero(counted)
        if len(rows) == 0:
            return came_back
        end = self.simulation.object_from_body_world(final[rows, cols, :3], final[rows, cols, 3:])
        distance = np.linalg.norm(end.position - position[rows], axis=1)
        angle = (end.rotation * Rotation.from_quat(quat[rows]).inv()).magnitude()
        came_back[rows, cols] = returned_to(distance, angle, self.params)
        return came_back

    def _extrapolate_fall(self, trajectory: np.ndarray, done: int) -> None:
        """Fill steps ``done:`` of a body in free fall below the support (in place).

        Positions as Bullet integrates a free body (semi-implicit Euler: the velocity
        gains g·dt, then the position moves by the new velocity · dt); orientation at
        the last angular velocity. Nothing is below the support, so nothing stops it.
        """
        sim = self.simulation
        dt, g = sim.sim.dt, sim.sim.gravity
        lin, ang = pybullet.getBaseVelocity(sim.object_id, physicsClientId=sim.client)
        k = np.arange(1, len(trajectory) - done + 1, dtype=np.float64)
        velocity = np.asarray(lin, dtype=np.float64)
        # Σ_{i=1..k} (v − i g dt) dt = k v dt − g dt² k (k + 1) / 2 along z.
        trajectory[done:, :3] = trajectory[done - 1, :3] + k[:, None] * velocity * dt
        trajectory[done:, 2] -= g * dt * dt * k * (k + 1.0) / 2.0
        spin = Rotation.from_rotvec(k[:, None] * (np.asarray(ang, dtype=np.float64) * dt))
        last = Rotation.from_quat(trajectory[done - 1, 3:][None, :])
        trajectory[done:, 3:] = (spin * last).as_quat()
