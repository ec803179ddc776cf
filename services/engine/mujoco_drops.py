"""Drops in MuJoCo (paper eq. 2–3): the Bullet drop loop of :mod:`placeit.engine.drops`.

A drop per initial pose — overlap check, gravity for at most T steps, σ over the last
window, success when σ < σ_st and touching (``SimParams.contact_window``: at the
window's last step, or at all of its steps), then the re-placement check — with the
early exits of the Bullet loop (at rest over a window, fell below the support, flying
away) and its statuses. The drops of a batch run together on a
:class:`~placeit.engine.mujoco_runner.MujocoRunner`; the labels are those of
:mod:`placeit.engine.labels`, as in the Bullet loop.
"""

from __future__ import annotations

import numpy as np

from placeit.engine import labels
from placeit.engine.body import check_poses
from placeit.engine.drops import DropResults, drop_results
from placeit.engine.mujoco_runner import CheckFn, MujocoRunner, Runs, angle_between, finite_or
from placeit.engine.mujoco_scene import MujocoScene, wxyz_to_xyzw
from placeit.schemas.scenario import SimParams

__all__ = ["MujocoDrops"]


class MujocoDrops:
    """Evaluates drops in a :class:`~placeit.engine.mujoco_scene.MujocoScene`.

    Args:
        scene: the scene.
        runner: steps the scene's simulations.
        measure_box: (2, 3) lower/upper corners (support frame, m) of the box the COM
            position measures are normalised to.
    """

    def __init__(self, scene: MujocoScene, runner: MujocoRunner, measure_box: np.ndarray) -> None:
        self.scene, self.runner = scene, runner
        self.measure_box = np.asarray(measure_box, dtype=np.float64)
        self.params: SimParams = scene.sim

    def evaluate(
        self, position: np.ndarray, quat: np.ndarray, *, early_exit: bool | None = None
    ) -> DropResults:
        """Drop from initial object-frame poses in the support frame.

        Args:
            position: (n, 3) positions, m.
            quat: (n, 4) orientations ``x, y, z, w``.
            early_exit: override ``SimParams.early_exit``.

        Returns:
            The outcomes, in input order, with the statuses of the Bullet loop.
        """
        init_pos, init_quat = check_poses(position, quat)
        use_early = self.params.early_exit if early_exit is None else early_exit
        block = self.runner.block
        parts = [
            self._block(init_pos[i : i + block], init_quat[i : i + block], use_early)
            for i in range(0, len(init_pos), block)
        ]
        if not parts:
            return drop_results(
                self.scene,
                self.measure_box,
                init_pos,
                init_quat,
                np.zeros((0, 3)),
                np.zeros((0, 4)),
                np.zeros(0, dtype=np.int8),
                np.zeros(0),
                np.zeros(0, dtype=np.int32),
            )
        return DropResults.concatenate(parts)

    def _block(self, init_pos: np.ndarray, init_quat: np.ndarray, early_exit: bool) -> DropResults:
        scene, prm, runner = self.scene, self.params, self.runner
        n = len(init_pos)
        status = np.full(n, -1, dtype=np.int8)
        variance = np.full(n, np.nan)
        steps = np.zeros(n, dtype=np.int64)
        qpos0 = scene.qpos_from_object(init_pos, init_quat)
        final_qpos = qpos0.copy()

        found, dist = runner.contacts(qpos0)
        com = scene.com_in_support(init_pos, init_quat)
        overlap = ((found > 0) & (dist < -prm.overlap_tolerance)) | scene.com_inside_support(com)
        status[overlap] = labels.OVERLAP
        live = np.flatnonzero(~overlap)
        if len(live):
            fell_early = np.zeros(len(live), dtype=bool)
            check = self._check(fell_early) if early_exit else None
            runs = runner.run(
                qpos0[live],
                np.zeros((len(live), 6)),
                prm.max_steps,
                check=check,
                first_check=1,
                check_every=prm.check_every,
            )
            window = prm.window
            if prm.contact_window == "all":  # eq. 2 as written: every step of the window

                def lost_contact(touching: np.ndarray, done: int) -> bool:
                    return not touching[done - window : done].all()

            else:  # "last": the window's last step

                def lost_contact(touching: np.ndarray, done: int) -> bool:
                    return not touching[done - 1]

            verify: list[int] = []
            for k, i in enumerate(live):
                done = int(runs.done[k])
                steps[i] = done
                if runs.error[k]:
                    status[i] = labels.ERROR
                    continue
                last = runs.qpos[k, done - 1]
                if fell_early[k]:
                    status[i], final_qpos[i] = labels.FELL, last
                    continue
                tail = runs.qpos[k, done - prm.window : done]
                if not np.all(np.isfinite(tail)):
                    status[i] = labels.ERROR
                    continue
                sigma = labels.pose_variance(tail[:, :3], tail[:, 3:])
                variance[i], final_qpos[i] = sigma, last
                lost = lost_contact(runs.touching[k], done)
                status[i] = labels.drop_status(last[2], scene.fall_height, lost, sigma, prm)
                if status[i] == labels.SUCCESS:  # provisional: the re-placement check decides
                    verify.append(int(i))
            if verify:
                idx = np.array(verify)
                stays = self._stays_when_replaced(final_qpos[idx])
                status[idx] = np.where(stays, labels.SUCCESS, labels.UNSTABLE)
                steps[idx] += prm.verify_steps
        final_pos, final_quat = scene.object_from_qpos(final_qpos)
        return drop_results(
            scene,
            self.measure_box,
            init_pos,
            init_quat,
            final_pos,
            final_quat,
            status,
            variance,
            steps.astype(np.int32),
        )

    def _check(self, fell_early: np.ndarray) -> CheckFn:
        """The drop loop's early exits (drops.py), vectorised over the running drops."""
        scene, prm = self.scene, self.params
        (x_lo, y_lo, _), (x_hi, y_hi, _) = scene.reach_box
        rest_threshold = prm.early_rest_factor * prm.sigma_stable
        every_step = prm.contact_window == "all"

        def check(active: np.ndarray, t: int, runs: Runs) -> np.ndarray:
            pos = runs.qpos[active, t - 1, :3]
            vel = runs.qvel[active]
            x, y, vx, vy = pos[:, 0], pos[:, 1], vel[:, 0], vel[:, 1]
            outside = (x < x_lo) | (x > x_hi) | (y < y_lo) | (y > y_hi)
            back = (
                ((x < x_lo) & (vx > 0))
                | ((x > x_hi) & (vx < 0))
                | ((y < y_lo) & (vy > 0))
                | ((y > y_hi) & (vy < 0))
            )
            fell = (pos[:, 2] < scene.fall_height) | (outside & ~back)
            fell_early[active[fell]] = True
            stop = fell.copy()
            if t >= prm.window:
                lin = (vel[:, :3] ** 2).sum(axis=1)
                ang = (vel[:, 3:] ** 2).sum(axis=1)
                slow = (
                    ~fell
                    & (lin < labels.REST_LINEAR_SPEED**2)
                    & (ang < labels.REST_ANGULAR_SPEED**2)
                )
                if every_step:  # wait for a window without a step out of contact
                    slow &= runs.touching[active, t - prm.window : t].all(axis=1)
                stop[slow] = runs.window_variance(active[slow], t, prm.window) < rest_threshold
            return stop

        return check

    def _stays_when_replaced(self, qpos: np.ndarray) -> np.ndarray:
        """Re-place bodies (m, 7) at rest; (m,) bool, each stays for ``verify_steps``."""
        prm = self.params
        if prm.verify_steps == 0:
            return np.ones(len(qpos), dtype=bool)
        stays = np.zeros(len(qpos), dtype=bool)
        for i in range(0, len(qpos), self.runner.block):
            q = qpos[i : i + self.runner.block]
            runs = self.runner.run(q, np.zeros((len(q), 6)), prm.verify_steps, record=False)
            bad = runs.error | ~np.all(np.isfinite(runs.qpos[:, 0]), axis=1)
            end = finite_or(runs.qpos[:, 0], q)
            moved = np.linalg.norm(end[:, :3] - q[:, :3], axis=1)
            turned = angle_between(wxyz_to_xyzw(end[:, 3:7]), wxyz_to_xyzw(q[:, 3:7]))
            stays[i : i + len(q)] = ~bad & labels.stays_put(moved, turned, prm)
        return stays
