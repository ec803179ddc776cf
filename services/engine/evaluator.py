"""The engine's entry point: one scene, built once, that evaluates genomes and DR-tests poses.

Example:
    >>> from placeit.engine.evaluator import Evaluator
    >>> from placeit.engine.scenarios import builtin_scenario
    >>> with Evaluator.from_spec(builtin_scenario("mug-on-table")) as ev:
    ...     results = ev.evaluate(genomes)          # (n, 6) in [-1, 1]
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from placeit.engine.crosscheck import CrossCheckParams
from placeit.engine.drops import DropSimulator
from placeit.engine.evaluator_base import EvaluatorBase
from placeit.engine.scene import ResolvedScenario, resolve_scenario
from placeit.engine.simulation import Simulation
from placeit.engine.stability import StabilityTester
from placeit.engine.validation import resimulate_drift
from placeit.schemas.scenario import ScenarioSpec

if TYPE_CHECKING:
    from placeit.engine.mujoco_eval import MujocoEvaluator


class Evaluator(EvaluatorBase):
    """Owns one PyBullet DIRECT client with the scenario's scene.

    Evaluation is pure given the genome: the same genome gives the same outcome
    alone, in any batch and in any order (the object's contact state is cleared
    between evaluations). The batch interface (``evaluate``, ``evaluate_poses``,
    ``measures``, ``stability_test``, ``crosscheck``) is
    :class:`~placeit.engine.evaluator_base.EvaluatorBase`'s.

    Args:
        scenario: a resolved scenario (see :func:`resolve_scenario`).
    """

    engine = "bullet"

    def __init__(self, scenario: ResolvedScenario) -> None:
        self.scenario = scenario
        self.simulation = Simulation.from_scenario(scenario)
        self._set_boxes(scenario.spec.release_height)
        self.drops = DropSimulator(self.simulation, self.box)
        self.stability = StabilityTester(self.simulation, scenario.spec.dr, mass=scenario.mass)

    @classmethod
    def from_spec(
        cls, spec: ScenarioSpec, *, mesh_dir: Path | None = None, cache_dir: Path | None = None
    ) -> Evaluator:
        """Resolve the scenario's meshes and build the scene."""
        return cls(resolve_scenario(spec, mesh_dir=mesh_dir, cache_dir=cache_dir))

    def resimulate_drift(
        self,
        position: np.ndarray,
        quat: np.ndarray,
        *,
        steps: int,
        params: CrossCheckParams | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Put the object at rest at each pose and simulate ``steps`` steps (see the base)."""
        drift = resimulate_drift(self.simulation, position, quat, steps=steps, params=params)
        return drift.distance, drift.angle

    def close(self) -> None:
        """Release the PyBullet client."""
        self.simulation.close()


def open_evaluator(
    resolved: ResolvedScenario, *, engine: str | None = None
) -> Evaluator | MujocoEvaluator:
    """The evaluator of an engine for the scenario: Bullet's or MuJoCo's.

    Args:
        resolved: the scenario.
        engine: ``bullet`` or ``mujoco``; default the scenario's own (``sim.engine``).
            The cross-check opens the other one.

    The caller closes it (both are context managers).

    Raises:
        ValueError: ``engine`` is neither ``bullet`` nor ``mujoco``.
    """
    engine = resolved.spec.sim.engine if engine is None else engine
    if engine == "mujoco":
        from placeit.engine.mujoco_eval import MujocoEvaluator

        return MujocoEvaluator(resolved)
    if engine == "bullet":
        return Evaluator(resolved)
    raise ValueError(f"engine must be 'bullet' or 'mujoco', got {engine!r}")
