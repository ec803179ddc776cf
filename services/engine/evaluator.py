"""The engine's entry point: one scene, built once, that evaluates genomes and DR-tests poses.

Example:
    >>> from placeit.engine.evaluator import Evaluator
    >>> from placeit.engine.scenarios import builtin_scenario
    >>> with Evaluator.from_spec(builtin_scenario("mug-on-table")) as ev:
    ...     results = ev.evaluate(genomes)          # (n, 6) in [-1, 1]
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from placeit.engine.drops import DropResults, DropSimulator
from placeit.engine.scene import ResolvedScenario, resolve_scenario
from placeit.engine.search_spaces import NaiveSpace, SearchSpace
from placeit.engine.simulation import Simulation
from placeit.engine.stability import Perturbations, StabilityResults, StabilityTester
from placeit.schemas.scenario import ScenarioSpec


class Evaluator:
    """Owns one PyBullet DIRECT client with the scenario's scene.

    Evaluation is pure given the genome: the same genome gives the same outcome
    alone, in any batch and in any order (the object's contact state is cleared
    between evaluations).

    Args:
        scenario: a resolved scenario (see :func:`resolve_scenario`).
    """

    def __init__(self, scenario: ResolvedScenario) -> None:
        spec = scenario.spec
        self.scenario = scenario
        self.simulation = Simulation(
            scenario.object,
            scenario.support,
            mass=scenario.mass,
            object_friction=scenario.object_friction,
            support_friction=scenario.support_friction,
            support_pose=spec.support.pose,
            sim=spec.sim,
        )
        #: (2, 3) the support's box grown by the object's radius (support frame, m).
        self.box = self.simulation.measure_box()
        self.drops = DropSimulator(self.simulation, self.box)
        self.stability = StabilityTester(self.simulation, spec.dr, mass=scenario.mass)
        #: (2, 3) where the naive space puts the centre of mass: ``box`` raised at the top.
        self.release_box = self.simulation.release_box(spec.release_height)
        self.naive_space = NaiveSpace(self.release_box, self.simulation.frames.com)

    @classmethod
    def from_spec(
        cls, spec: ScenarioSpec, *, mesh_dir: Path | None = None, cache_dir: Path | None = None
    ) -> Evaluator:
        """Resolve the scenario's meshes and build the scene."""
        return cls(resolve_scenario(spec, mesh_dir=mesh_dir, cache_dir=cache_dir))

    def evaluate(
        self,
        genomes: np.ndarray,
        space: SearchSpace | None = None,
        *,
        early_exit: bool | None = None,
    ) -> DropResults:
        """Evaluate genomes (n, d) in [-1, 1] through a search space (default: naive)."""
        space = space or self.naive_space
        position, quat = space.initial_poses(genomes)
        return self.drops.evaluate(position, quat, early_exit=early_exit)

    def evaluate_poses(
        self, position: np.ndarray, quat: np.ndarray, *, early_exit: bool | None = None
    ) -> DropResults:
        """Drop from initial object-frame poses in the support frame: (n, 3), (n, 4)."""
        return self.drops.evaluate(position, quat, early_exit=early_exit)

    def stability_test(
        self,
        position: np.ndarray,
        quat: np.ndarray,
        perturbations: Perturbations,
        *,
        early_exit: bool | None = None,
    ) -> StabilityResults:
        """DR-test final poses (n, 3), (n, 4); see :mod:`placeit.engine.stability`.

        ``early_exit`` overrides ``DRParams.early_exit`` (False: the full-length test).
        """
        return self.stability.test(position, quat, perturbations, early_exit=early_exit)

    def close(self) -> None:
        """Release the PyBullet client."""
        self.simulation.close()

    def __enter__(self) -> Evaluator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
