"""The DR test in MuJoCo (paper eq. 4): the Bullet test of :mod:`placeit.engine.stability`.

Trial for trial: the same perturbation (``DRParams.perturbation``: a kick, or the
paper's displacement released at rest), the same δt_DR steps and σ_DR, and with
``DRParams.early_exit`` the same fast test — identical trials simulated once, a trial
ended at rest (its last pose repeated) or once fallen (the fall extrapolated
ballistically), and the sequential decision. The trials of all poses run together on
a :class:`~placeit.engine.mujoco_runner.MujocoRunner`, one round per trial index, so
that each pose's sequence of trials is the Bullet test's; the labels are those of
:mod:`placeit.engine.labels`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from placeit.engine.labels import dr_labels, pose_variance, returned_to, surely_not_robust
from placeit.engine.mujoco_runner import MujocoRunner, Runs, angle_between, finite_or
from placeit.engine.mujoco_scene import MujocoScene, canonical_quat, wxyz_to_xyzw, xyzw_to_wxyz
from placeit.engine.stability import DRBatch, DRTestBase, StabilityResults, paper_magnitudes
from placeit.schemas.scenario import DRParams

__all__ = ["MujocoStability"]


@dataclass(frozen=True)
class _TrialResults:
    """Outcomes of m DR trials: σ_DR (m,), came back (m,), steps simulated (m,)."""

    sigma: np.ndarray
    came_back: np.ndarray
    steps: np.ndarray


class MujocoStability(DRTestBase):
    """Runs the DR test in a :class:`~placeit.engine.mujoco_scene.MujocoScene`.

    Args:
        scene: the scene (shared with the drops).
        runner: steps the scene's simulations.
        params: DR parameters.
        mass: the object's mass, kg (sets the ``"paper"`` displacement).
    """

    def __init__(
        self, scene: MujocoScene, runner: MujocoRunner, params: DRParams, *, mass: float
    ) -> None:
        self.scene = scene
        self.runner = runner
        self.params = params
        self.mass = float(mass)

    def test(self, batch: DRBatch) -> StabilityResults:
        """The test of checked poses, trial for trial the Bullet test's.

        The trials of all poses run together on the runner, one round per trial
        index, so that each pose's sequence of trials is the Bullet test's (the
        sequential decision included).
        """
        prm, axis, sign, fast = self.params, batch.axis, batch.sign, batch.fast
        n, trials = axis.shape
        start = self.scene.qpos_from_object(batch.position, batch.quat)
        sigma = np.full((n, trials), np.nan)
        came_back = np.zeros((n, trials), dtype=bool)
        trials_run = np.zeros(n, dtype=np.int64)
        steps_run = np.zeros(n, dtype=np.int64)
        if not fast:
            rows = np.repeat(np.arange(n), trials)
            out = self._trials(start[rows], axis.ravel(), sign.ravel(), fast)
            sigma[:] = out.sigma.reshape(n, trials)
            came_back[:] = out.came_back.reshape(n, trials)
            trials_run[:] = trials
            steps_run[:] = out.steps.reshape(n, trials).sum(axis=1)
            total = sigma.sum(axis=1)
        else:
            total = np.zeros(n)
            undecided = np.ones(n, dtype=bool)
            cache: list[dict[tuple[int, float], tuple[float, bool]]] = [{} for _ in range(n)]
            for j in range(trials):
                todo = np.flatnonzero(undecided)
                if len(todo) == 0:
                    break
                repeat = np.zeros(len(todo), dtype=bool)
                for k, i in enumerate(todo):  # a repeat of an earlier trial: its σ_DR again
                    key = (int(axis[i, j]), float(sign[i, j]))
                    if key in cache[i]:
                        sigma[i, j], came_back[i, j] = cache[i][key]
                        repeat[k] = True
                run = todo[~repeat]
                if len(run):
                    out = self._trials(start[run], axis[run, j], sign[run, j], fast)
                    sigma[run, j], came_back[run, j] = out.sigma, out.came_back
                    steps_run[run] += out.steps
                    for k, i in enumerate(run):
                        key = (int(axis[i, j]), float(sign[i, j]))
                        cache[i][key] = (float(out.sigma[k]), bool(out.came_back[k]))
                total[todo] += sigma[todo, j]
                trials_run[todo] = j + 1
                undecided[todo] = ~surely_not_robust(total[todo], trials, prm)
        return StabilityResults(
            **dr_labels(total, sigma, came_back, trials_run, prm),
            trials=sigma,
            trials_run=trials_run,
            steps_run=steps_run,
        )

    def _perturbed(
        self, qpos: np.ndarray, axis: np.ndarray, sign: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Start states (m, 7), (m, 6) of trials from the body poses ``qpos`` (m, 7).

        ``"kick"``: the pose, with a kick of ``linear_speed`` along the world axis or
        ``angular_speed`` about it (through the COM). ``"paper"``: the pose moved by
        the paper displacement along the world axis, or turned about it through the
        COM (:func:`~placeit.engine.stability.paper_magnitudes`), at rest.
        """
        prm = self.params
        m = len(axis)
        rows = np.arange(m)
        lin, ang = axis < 3, axis >= 3
        if prm.perturbation == "kick":
            linear = np.zeros((m, 3))
            angular = np.zeros((m, 3))
            linear[rows[lin], axis[lin]] = sign[lin] * prm.linear_speed
            angular[rows[ang], axis[ang] - 3] = sign[ang] * prm.angular_speed
            return qpos.copy(), self.scene.qvel_from_world(qpos, linear, angular)
        translation, rotation = paper_magnitudes(self.mass, prm)
        moved = qpos.copy()
        moved[rows[lin], axis[lin]] += sign[lin] * translation
        turn = np.zeros((m, 3))
        turn[rows[ang], axis[ang] - 3] = sign[ang] * rotation
        turned = Rotation.from_rotvec(turn[ang]) * Rotation.from_quat(wxyz_to_xyzw(qpos[ang, 3:7]))
        moved[ang, 3:7] = xyzw_to_wxyz(canonical_quat(turned.as_quat()))
        return moved, np.zeros((m, 6))

    def _trials(
        self, start: np.ndarray, axis: np.ndarray, sign: np.ndarray, fast: bool
    ) -> _TrialResults:
        """Trials from unperturbed body poses ``start`` (m, 7), in blocks.

        Args:
            start: (m, 7) the poses under test.
            axis: (m,) perturbation axes 0-5.
            sign: (m,) ±1.
            fast: end a trial once the object is at rest or fell.
        """
        parts = []
        for i in range(0, len(start), self.runner.block):
            rows = slice(i, i + self.runner.block)
            parts.append(self._trial_block(start[rows], axis[rows], sign[rows], fast))
        names = _TrialResults.__dataclass_fields__
        return _TrialResults(*(np.concatenate([getattr(p, f) for p in parts]) for f in names))

    def _trial_block(
        self, start: np.ndarray, axis: np.ndarray, sign: np.ndarray, fast: bool
    ) -> _TrialResults:
        prm, scene = self.params, self.scene
        total, window = prm.steps, prm.rest_window
        m = len(start)
        fell = np.zeros(m, dtype=bool)

        def check(active: np.ndarray, t: int, runs: Runs) -> np.ndarray:
            """The Bullet trial's checks after step t, in its order: fell, then at rest."""
            z = runs.qpos[active, t - 1, 2]
            gone = z < scene.fall_height
            fell[active[gone]] = True
            stop = gone.copy()
            if t >= window:
                vel = runs.qvel[active]
                slow = (
                    ~gone
                    & ((vel[:, :3] ** 2).sum(axis=1) < prm.rest_linear_speed**2)
                    & ((vel[:, 3:] ** 2).sum(axis=1) < prm.rest_angular_speed**2)
                )
                stop[slow] = runs.window_variance(active[slow], t, window) < prm.rest_variance
            return stop

        qpos, qvel = self._perturbed(start, axis, sign)
        runs = self.runner.run(
            qpos,
            qvel,
            total,
            check=check if fast else None,
            first_check=prm.check_every,
            check_every=prm.check_every,
        )
        sigma = np.empty(m)
        for k in range(m):
            done = int(runs.done[k])
            trajectory = runs.qpos[k]
            if runs.error[k]:
                sigma[k] = np.inf
                continue
            if done < total:
                if fell[k]:
                    self._extrapolate_fall(trajectory, done, runs.qvel[k])
                else:  # at rest: the remaining steps repeat the last pose
                    trajectory[done:] = trajectory[done - 1]
            finite = np.all(np.isfinite(trajectory))
            sigma[k] = pose_variance(trajectory[:, :3], trajectory[:, 3:]) if finite else np.inf
        end_pos, end_quat = scene.object_from_qpos(finite_or(runs.qpos[:, -1], start))
        org_pos, org_quat = scene.object_from_qpos(start)
        with np.errstate(invalid="ignore"):
            distance = np.linalg.norm(end_pos - org_pos, axis=1)
            angle = angle_between(end_quat, org_quat)
        came_back = np.isfinite(sigma) & ~fell & returned_to(distance, angle, prm)
        return _TrialResults(sigma=sigma, came_back=came_back, steps=runs.done.copy())

    def _extrapolate_fall(self, trajectory: np.ndarray, done: int, qvel: np.ndarray) -> None:
        """Fill steps ``done:`` of a body (k, 7) in free fall below the support (in place).

        As the Bullet test: positions integrated as a free body (semi-implicit Euler,
        which is also how MuJoCo integrates a free fall), orientation at the last
        angular velocity (``qvel`` (6,) after step ``done``).
        """
        dt, g = self.scene.sim.dt, self.scene.sim.gravity
        k = np.arange(1, len(trajectory) - done + 1, dtype=np.float64)
        last = trajectory[done - 1]
        trajectory[done:, :3] = last[:3] + k[:, None] * qvel[:3] * dt
        trajectory[done:, 2] -= g * dt * dt * k * (k + 1.0) / 2.0
        r_last = Rotation.from_quat(wxyz_to_xyzw(last[3:7]))
        omega = r_last.apply(qvel[3:6])  # MuJoCo's angular velocity is in the body frame
        spin = Rotation.from_rotvec(k[:, None] * (omega * dt))
        trajectory[done:, 3:] = xyzw_to_wxyz((spin * r_last).as_quat())
