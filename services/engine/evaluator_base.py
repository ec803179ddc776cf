"""What both engines' evaluators share: the boxes, the naive space and the batch interface.

:class:`~placeit.engine.evaluator.Evaluator` (PyBullet) and
:class:`~placeit.engine.mujoco_eval.MujocoEvaluator` (MuJoCo) each build a scene, a
drop loop and a DR test; the interface around them — genomes through a search space,
poses, measures, the DR test, ``with`` — is this one class. No engine is imported.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from placeit.engine.body import SceneGeometry
from placeit.engine.crosscheck import CrossCheckParams, CrossCheckResults, Engine
from placeit.engine.labels import drop_measures
from placeit.engine.records import Closing
from placeit.engine.search_spaces import NaiveSpace, SearchSpace

if TYPE_CHECKING:
    from placeit.engine.drops import DropResults, DropSimulator
    from placeit.engine.mujoco_drops import MujocoDrops
    from placeit.engine.mujoco_stability import MujocoStability
    from placeit.engine.scene import ResolvedScenario
    from placeit.engine.stability import Perturbations, StabilityResults, StabilityTester

__all__ = ["EvaluatorBase"]


class EvaluatorBase(Closing):
    """The evaluator's interface over an engine's scene, drop loop and DR test.

    A subclass names its ``engine``, builds ``simulation``, then calls
    :meth:`_set_boxes`, sets ``drops`` and ``stability``, and implements
    :meth:`resimulate_drift`.

    Attributes:
        engine: ``bullet`` or ``mujoco`` (the cross-check's column prefix).
        scenario: the resolved scenario.
        simulation: the scene (its body frame and support).
        box: (2, 3) the support's box grown by the object's radius (support frame, m).
        release_box: (2, 3) where the naive space puts the centre of mass: ``box``
            raised at the top.
        naive_space: the naive search space over ``release_box``.
        drops: the drop loop.
        stability: the DR test.
    """

    engine: Engine
    scenario: ResolvedScenario
    simulation: SceneGeometry
    box: np.ndarray
    release_box: np.ndarray
    naive_space: NaiveSpace
    drops: DropSimulator | MujocoDrops
    stability: StabilityTester | MujocoStability

    def _set_boxes(self, release_height: float) -> None:
        """Set ``box``, ``release_box`` and ``naive_space`` from the scene."""
        self.box = self.simulation.measure_box()
        self.release_box = self.simulation.release_box(release_height)
        self.naive_space = NaiveSpace(self.release_box, self.simulation.frames.com)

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
        """Drop from initial object-frame poses in the support frame: (n, 3), (n, 4).

        ``early_exit`` overrides ``SimParams.early_exit`` (the benchmark's naive loop).
        """
        return self.drops.evaluate(position, quat, early_exit=early_exit)

    def measures(self, final_pos: np.ndarray, final_quat: np.ndarray) -> np.ndarray:
        """(n, 6) measures of object-frame poses (n, 3), (n, 4) in the support frame."""
        com = self.simulation.com_in_support(final_pos, final_quat)
        return drop_measures(com, final_quat, self.box)

    def stability_test(
        self,
        position: np.ndarray,
        quat: np.ndarray,
        perturbations: Perturbations,
        *,
        early_exit: bool | None = None,
    ) -> StabilityResults:
        """DR-test object-frame poses in the support frame; see :mod:`placeit.engine.stability`.

        Each pose's statistics depend only on that pose and its own perturbations: the
        same bits alone or in any batch.

        Args:
            position: (n, 3) positions, m.
            quat: (n, 4) orientations ``x, y, z, w``.
            perturbations: from :func:`~placeit.engine.stability.draw_perturbations` with
                the same n.
            early_exit: override ``DRParams.early_exit`` (False: the full-length test,
                the benchmark's reference).

        Raises:
            ValueError: poses and perturbations of different lengths, or an axis
                outside 0-5.
        """
        from placeit.engine.stability import dr_batch  # here: this module loads no engine

        fast = self.stability.params.early_exit if early_exit is None else early_exit
        return self.stability.test(dr_batch(position, quat, perturbations, fast=fast))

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
                (see :class:`~placeit.engine.crosscheck.CrossCheckParams`); None
                simulates every step.

        Returns:
            (n,) displacement of the object frame's origin, m, and (n,) rotation
            angle, rad (inf where the state became non-finite).
        """
        raise NotImplementedError

    def crosscheck(
        self,
        position: np.ndarray,
        quat: np.ndarray,
        perturbations: Perturbations | None,
        params: CrossCheckParams | None = None,
        *,
        early_exit: bool | None = None,
    ) -> CrossCheckResults:
        """Cross-check stored poses (n, 3), (n, 4) in this engine: at rest, then DR.

        The poses are put at rest and simulated for ``params.seconds``
        (:meth:`resimulate_drift`), then DR-tested with the search engine's draws.

        Args:
            position: (n, 3) object-frame positions in the support frame, m.
            quat: (n, 4) orientations ``x, y, z, w``.
            perturbations: the DR draws of these n poses (the ones the search
                engine's DR stage used); None: no DR test (only whether they stay).
            params: what "stays" means and when a run is still (default: 1 s, 5 mm,
                5°; this engine's stillness, :meth:`CrossCheckParams.for_engine`).
            early_exit: override ``DRParams.early_exit`` for the DR test.

        Returns:
            The columns ``mj_*`` (MuJoCo) or ``bt_*`` (Bullet) of the n poses, in
            input order; the same bits for any split of the batch.
        """
        params = params or CrossCheckParams.for_engine(self.engine)
        steps = max(1, round(params.seconds / self.scenario.spec.sim.dt))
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
            engine=self.engine,
        )
