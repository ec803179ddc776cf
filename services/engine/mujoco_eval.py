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
- :meth:`MujocoEvaluator.crosscheck` (this module): a stored pose put at rest,
  simulated for 1 s (``mj_stays``, ``mj_pos_drift``, ``mj_rot_drift``), and DR-tested
  there with the same perturbation draws (``mj_robust``).

Both engines label by the same functions (:mod:`placeit.engine.labels`). Results are
the same bits for any split of a batch, any order and any number of threads.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from placeit.engine.body import check_poses
from placeit.engine.evaluator_base import EvaluatorBase
from placeit.engine.labels import pose_variance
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
from placeit.engine.stability import Perturbations, StabilityResults
from placeit.schemas.scenario import DRParams, ScenarioSpec, SimParams

logger = logging.getLogger(__name__)

__all__ = [
    "DEFAULT_BLOCK",
    "CrossCheckParams",
    "CrossCheckResults",
    "MujocoEvaluator",
    "MujocoRunner",
]


@dataclass(frozen=True)
class CrossCheckParams:
    """What "stays" means in the cross-check (issue 19), and its early exit.

    The object is put at rest at the stored pose and simulated for ``seconds``; it
    stays when it moved at most ``distance`` and turned at most ``angle``. With
    ``early_exit`` a run ends once the object is *still* — after ``rest_after``
    steps (past the settling of MuJoCo's soft contacts), speeds below
    ``rest_linear_speed`` and ``rest_angular_speed`` and σ over the last
    ``rest_window`` steps below ``rest_variance`` — and the drift is taken there:
    at those speeds the rest of the second adds at most ~10 µm and 0.01°, three
    orders of magnitude below the thresholds (agreement with the full run:
    RESULTS.md, issue 19 §3). A pose balanced on an unstable equilibrium never gets that
    still: it drifts away at a growing speed.

    Attributes:
        seconds: simulated time from rest at the stored pose, s.
        distance: largest displacement of the object frame's origin, m.
        angle: largest rotation, rad.
        early_exit: end a run once the object is still.
        rest_after: steps before the first stillness check.
        check_every: steps between checks.
        rest_window: steps over which σ is taken.
        rest_linear_speed: m/s.
        rest_angular_speed: rad/s.
        rest_variance: m² + rad².
    """

    seconds: float = 1.0
    distance: float = 0.005
    angle: float = math.radians(5.0)
    early_exit: bool = True
    rest_after: int = 60
    check_every: int = 10
    rest_window: int = 20
    rest_linear_speed: float = 1e-5
    rest_angular_speed: float = 1e-4
    rest_variance: float = 1e-14

    def __post_init__(self) -> None:
        if self.seconds <= 0.0 or self.distance <= 0.0 or self.angle <= 0.0:
            raise ValueError(
                "seconds, distance and angle of the cross-check must be positive; got "
                f"{self.seconds}, {self.distance}, {self.angle}"
            )
        if self.rest_window < 2 or self.rest_after < self.rest_window or self.check_every < 1:
            raise ValueError(
                "need rest_window ≥ 2, rest_after ≥ rest_window and check_every ≥ 1; got "
                f"{self.rest_window}, {self.rest_after}, {self.check_every}"
            )


@dataclass(frozen=True)
class CrossCheckResults:
    """The MuJoCo cross-check of n stored poses (object frame in the support frame).

    Attributes:
        stays: (n,) bool, at rest at the pose it moved at most ``distance`` and
            ``angle`` in ``seconds`` (``mj_stays``).
        pos_drift: (n,) displacement of the object frame's origin after ``seconds``, m.
        rot_drift: (n,) rotation after ``seconds``, rad.
        stability: the DR test at the stored pose with the given perturbations
            (``robust`` is ``mj_robust``); None when the job ran no DR test.
    """

    stays: np.ndarray
    pos_drift: np.ndarray
    rot_drift: np.ndarray
    stability: StabilityResults | None

    def __len__(self) -> int:
        return len(self.stays)

    @property
    def robust(self) -> np.ndarray | None:
        """(n,) bool: ``mj_robust`` (None without a DR test)."""
        return None if self.stability is None else self.stability.robust

    def columns(self) -> dict[str, np.ndarray | None]:
        """The dataset columns, named as in ``placements.parquet``, in input order.

        ``mj_stays`` (bool), ``mj_pos_drift`` (m), ``mj_rot_drift`` (rad),
        ``mj_robust`` (bool), ``mj_dr_variance_mean`` and ``mj_dr_variance_max``
        (m² + rad²), ``mj_dr_returned`` (fraction of trials); the DR columns are None
        without a DR test.
        """
        s = self.stability
        return {
            "mj_stays": self.stays,
            "mj_pos_drift": self.pos_drift,
            "mj_rot_drift": self.rot_drift,
            "mj_robust": None if s is None else s.robust,
            "mj_dr_variance_mean": None if s is None else s.variance_mean,
            "mj_dr_variance_max": None if s is None else s.variance_max,
            "mj_dr_returned": None if s is None else s.returned,
        }

    @staticmethod
    def concatenate(parts: list[CrossCheckResults]) -> CrossCheckResults:
        """Join batches in order."""
        dr = [p.stability for p in parts]
        return CrossCheckResults(
            stays=np.concatenate([p.stays for p in parts]),
            pos_drift=np.concatenate([p.pos_drift for p in parts]),
            rot_drift=np.concatenate([p.rot_drift for p in parts]),
            stability=None if any(d is None for d in dr) else StabilityResults.concatenate(dr),
        )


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
        """Put the object at rest at each pose and simulate ``steps`` steps.

        Args:
            position: (n, 3) object-frame positions in the support frame, m.
            quat: (n, 4) orientations ``x, y, z, w``.
            steps: steps of ``SimParams.dt``.
            params: with ``params.early_exit``, a run ends once the object is still
                (see :class:`CrossCheckParams`); None simulates every step.

        Returns:
            (n,) displacement of the object frame's origin, m (inf on a MuJoCo error),
            and (n,) rotation angle, rad (inf on an error).
        """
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

    def crosscheck(
        self,
        position: np.ndarray,
        quat: np.ndarray,
        perturbations: Perturbations | None,
        params: CrossCheckParams | None = None,
        *,
        early_exit: bool | None = None,
    ) -> CrossCheckResults:
        """Cross-check stored poses (n, 3), (n, 4): at rest for ``seconds``, then the DR test.

        Args:
            position: (n, 3) object-frame positions in the support frame, m.
            quat: (n, 4) orientations ``x, y, z, w``.
            perturbations: the DR draws of these n poses (the ones Bullet used); None:
                no DR test (only whether the poses stay).
            params: what "stays" means (default: 1 s, 5 mm, 5°).
            early_exit: override ``DRParams.early_exit`` for the DR test.

        Returns:
            The columns ``mj_*`` of the n poses, in input order; the same bits for
            any split of the batch.
        """
        params = params or CrossCheckParams()
        steps = max(1, round(params.seconds / self.sim.dt))
        distance, angle = self.resimulate_drift(position, quat, steps=steps, params=params)
        stability = (
            None
            if perturbations is None
            else self.stability_test(position, quat, perturbations, early_exit=early_exit)
        )
        return CrossCheckResults(
            stays=(distance <= params.distance) & (angle <= params.angle),
            pos_drift=distance,
            rot_drift=angle,
            stability=stability,
        )


def _still(params: CrossCheckParams) -> CheckFn:
    """The cross-check's stillness test (see :class:`CrossCheckParams`)."""
    window = params.rest_window

    def check(active: np.ndarray, t: int, runs: Runs) -> np.ndarray:
        vel = runs.qvel[active]
        slow = ((vel[:, :3] ** 2).sum(axis=1) < params.rest_linear_speed**2) & (
            (vel[:, 3:] ** 2).sum(axis=1) < params.rest_angular_speed**2
        )
        stop = np.zeros(len(active), dtype=bool)
        for j in np.flatnonzero(slow):
            tail = runs.qpos[active[j], t - window : t]
            stop[j] = pose_variance(tail[:, :3], tail[:, 3:]) < params.rest_variance
        return stop

    return check
