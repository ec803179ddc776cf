"""Evaluation in MuJoCo: drops (eq. 2–3), the DR test (eq. 4) and the cross-check of placements.

The same decisions as the Bullet evaluator (:mod:`placeit.engine.evaluator`),
computed in a second, independently written engine, split as the Bullet side is:

- the scene: :mod:`placeit.engine.mujoco_scene` (its body and support from
  :mod:`placeit.engine.body`, as the Bullet scene's), stepped in batches by
  :mod:`placeit.engine.mujoco_runner`;
- :meth:`MujocoEvaluator.evaluate` / :meth:`~MujocoEvaluator.evaluate_poses`: the
  drops of :mod:`placeit.engine.mujoco_drops`; returns
  :class:`~placeit.engine.drops.DropResults`;
- :meth:`MujocoEvaluator.stability_test`: the DR test of
  :mod:`placeit.engine.mujoco_stability` with given
  :class:`~placeit.engine.stability.Perturbations` (the same draws as Bullet's);
- :meth:`MujocoEvaluator.resimulate_drift` (this module): a stored pose put at rest
  and simulated for 1 s, the cross-check's "stays" part
  (:meth:`~placeit.engine.evaluator_base.EvaluatorBase.crosscheck`: ``mj_stays``,
  ``mj_pos_drift``, ``mj_rot_drift``, then the DR test with the same perturbation
  draws, ``mj_robust``).

Both engines label by the same functions (:mod:`placeit.engine.labels`). Results are
the same bits for any split of a batch, any order and any number of threads.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from placeit.engine.body import check_poses
from placeit.engine.crosscheck import CrossCheckParams, CrossCheckResults
from placeit.engine.evaluator_base import EvaluatorBase
from placeit.engine.mujoco_drops import MujocoDrops
from placeit.engine.mujoco_runner import (
    DEFAULT_BLOCK,
    CheckFn,
    MujocoRunner,
    Runs,
    angle_between,
    finite_or,
    route_warnings_to_logging,
)
from placeit.engine.mujoco_scene import MujocoScene, MujocoSettings
from placeit.engine.mujoco_stability import MujocoStability
from placeit.engine.scene import ResolvedScenario, resolve_scenario
from placeit.schemas.scenario import DRParams, ScenarioSpec, SimParams

logger = logging.getLogger(__name__)

# CrossCheckParams and CrossCheckResults live in placeit.engine.crosscheck; they are
# re-exported here because checkpoints pickled before issue 31 name this module.
__all__ = [
    "DEFAULT_BLOCK",
    "CrossCheckParams",
    "CrossCheckResults",
    "MujocoEvaluator",
    "MujocoRunner",
]


class MujocoEvaluator(EvaluatorBase):
    """The Bullet :class:`~placeit.engine.evaluator.Evaluator`'s interface, in MuJoCo.

    Evaluation is pure given the genome: the same genome gives the same outcome
    alone, in any batch, in any order and on any number of threads. The batch
    interface (``evaluate``, ``evaluate_poses``, ``measures``, ``stability_test``) is
    :class:`~placeit.engine.evaluator_base.EvaluatorBase`'s, over
    :class:`~placeit.engine.mujoco_drops.MujocoDrops` and
    :class:`~placeit.engine.mujoco_stability.MujocoStability`.

    Args:
        scenario: a resolved scenario (see :func:`resolve_scenario`).
        settings: MuJoCo solver and contact settings (default: :class:`MujocoSettings`).
        threads: threads MuJoCo steps the batch on (≥ 1).
        block: simulations per batch at most.
    """

    engine = "mujoco"

    def __init__(
        self,
        scenario: ResolvedScenario,
        *,
        settings: MujocoSettings | None = None,
        threads: int = 1,
        block: int = DEFAULT_BLOCK,
    ) -> None:
        route_warnings_to_logging()
        spec = scenario.spec
        self.scenario = scenario
        #: The scene (named like the Bullet evaluator's ``simulation``, whose
        #: ``frames``, ``support_rotation`` and bounds it has, for ``space_geometry``).
        self.simulation = MujocoScene(scenario, settings)
        self.scene = self.simulation
        self.sim: SimParams = spec.sim
        self.dr: DRParams = spec.dr
        self.runner = MujocoRunner(self.simulation, threads=threads, block=block)
        self._set_boxes(spec.release_height)
        self.drops = MujocoDrops(self.simulation, self.runner, self.box)
        self.stability = MujocoStability(self.simulation, self.runner, spec.dr, mass=scenario.mass)

    @classmethod
    def from_spec(
        cls,
        spec: ScenarioSpec,
        *,
        mesh_dir: Path | None = None,
        cache_dir: Path | None = None,
        settings: MujocoSettings | None = None,
        threads: int = 1,
    ) -> MujocoEvaluator:
        """Resolve the scenario's meshes and build the scene."""
        resolved = resolve_scenario(spec, mesh_dir=mesh_dir, cache_dir=cache_dir)
        return cls(resolved, settings=settings, threads=threads)

    # -- the cross-check ----------------------------------------------------------

    def resimulate_drift(
        self,
        position: np.ndarray,
        quat: np.ndarray,
        *,
        steps: int,
        params: CrossCheckParams | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Put the object at rest at each pose and simulate ``steps`` steps (see the base)."""
        position, quat = check_poses(position, quat)
        qpos = self.simulation.qpos_from_object(position, quat)
        early = params is not None and params.early_exit
        distance = np.empty(len(qpos))
        angle = np.empty(len(qpos))
        for i in range(0, len(qpos), self.runner.block):
            q = qpos[i : i + self.runner.block]
            if early and params is not None:
                runs = self.runner.run(
                    q,
                    np.zeros((len(q), 6)),
                    steps,
                    check=_still(params),
                    first_check=params.rest_after,
                    check_every=params.check_every,
                )
                last = runs.qpos[np.arange(len(q)), runs.done - 1]
            else:
                runs = self.runner.run(q, np.zeros((len(q), 6)), steps, record=False)
                last = runs.qpos[:, 0]
            bad = runs.error | ~np.all(np.isfinite(last), axis=1)
            end_pos, end_quat = self.simulation.object_from_qpos(finite_or(last, q))
            d = np.linalg.norm(end_pos - position[i : i + len(q)], axis=1)
            a = angle_between(end_quat, quat[i : i + len(q)])
            distance[i : i + len(q)] = np.where(bad, np.inf, d)
            angle[i : i + len(q)] = np.where(bad, np.inf, a)
        return distance, angle


def _still(params: CrossCheckParams) -> CheckFn:
    """The cross-check's stillness test (see :class:`CrossCheckParams`)."""
    window = params.rest_window

    def check(active: np.ndarray, t: int, runs: Runs) -> np.ndarray:
        vel = runs.qvel[active]
        slow = ((vel[:, :3] ** 2).sum(axis=1) < params.rest_linear_speed**2) & (
            (vel[:, 3:] ** 2).sum(axis=1) < params.rest_angular_speed**2
        )
        stop = np.zeros(len(active), dtype=bool)
        stop[slow] = runs.window_variance(active[slow], t, window) < params.rest_variance
        return stop

    return check
