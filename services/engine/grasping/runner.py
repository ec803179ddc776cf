"""The grasp search: the placement search's ask/tell machinery run on grasps.

The grasp search is a :class:`~placeit.engine.search.Search` (same optimisers, same
ask/tell loop, same exact budget and checkpoints) whose results are
:class:`~placeit.engine.grasping.evaluation.GraspResults` and whose measurement
archive is the 5-D grasp archive (:func:`grasp_archive`). Its coverage is reported
like placement coverage: filled cells / all cells.

Seeds: the stage's ``SeedSequence`` is split by :func:`grasp_seeds` into the
optimiser's seed and the generator of the robustness perturbations, so the same stage
seed gives the same grasps, bit for bit.

Grasps depend on the object and the hand only: :func:`grasp_cache_identity` is what a
cache of grasp searches must be keyed by (object mesh sha256, scale, mass, friction,
hand, grasp parameters and the seed), shared by every scenario with that object.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from placeit.engine.grasping.evaluation import (
    GraspEvaluator,
    GraspResults,
    draw_grasp_perturbations,
)
from placeit.engine.grasping.hand import HandGeometry, hand_geometry
from placeit.engine.grasping.spaces import GraspSpace
from placeit.engine.qd import MeasurementArchive, MeasurementCurve, Optimizer, make_optimizer
from placeit.engine.scene import ResolvedScenario
from placeit.engine.search import EvaluationLog, Search, SearchProgress
from placeit.schemas.grasping import GRASP_MEASURE_DIM, QdgpOptions

__all__ = [
    "GraspSearchOutcome",
    "grasp_archive",
    "grasp_cache_identity",
    "grasp_seeds",
    "make_grasp_optimizer",
    "run_grasp_search",
    "search_grasps",
]

logger = logging.getLogger(__name__)

GraspEvaluateFn = Callable[[np.ndarray], GraspResults]


def grasp_seeds(seed: np.random.SeedSequence) -> tuple[np.random.SeedSequence, np.random.Generator]:
    """The optimiser's seed and the perturbations' generator from the stage's seed."""
    optimizer_seed, perturbation_seed = seed.spawn(2)
    return optimizer_seed, np.random.default_rng(perturbation_seed)


def grasp_archive(options: QdgpOptions) -> MeasurementArchive:
    """The fixed 5-D grasp measurement archive (``grasp_measure_resolution``)."""
    return MeasurementArchive(
        options.grasp_measure_resolution, GRASP_MEASURE_DIM, f_min=options.grasp_search.f_min
    )


def make_grasp_optimizer(
    options: QdgpOptions, genome_dim: int, seed: np.random.SeedSequence
) -> Optimizer:
    """The grasp search's optimiser (``grasp_method`` with ``grasp_search`` parameters)."""
    return make_optimizer(
        options.grasp_method,
        genome_dim,
        GRASP_MEASURE_DIM,
        options.grasp_measure_resolution,
        options.grasp_search,
        seed,
    )


def grasp_cache_identity(
    scenario: ResolvedScenario,
    options: QdgpOptions,
    seed: int,
    *,
    hand: HandGeometry | None = None,
) -> dict[str, object]:
    """What the grasps of a search depend on, JSON-ready (hash it for a cache key).

    The object (mesh sha256, scale, mass, friction), the hand (its description and
    mesh hashes), the grasp search's parameters and the seed — not the support, the
    placements or the pairing parameters.

    Args:
        scenario: the job's scenario.
        options: its QDGP options.
        seed: the job seed.
        hand: the hand's loaded geometry (default: loaded from ``options``, which
            cannot name an uploaded mesh).
    """
    hand = hand or hand_geometry(options.hand_spec())
    return {
        "object": {
            "sha256": scenario.object.sha256,
            "scale": scenario.spec.object.scale,
            "mass_kg": scenario.mass,
            "friction": scenario.object_friction.model_dump(mode="json"),
        },
        "hand": {
            "spec": hand.spec.model_dump(mode="json"),
            "palm_sha256": hand.palm_sha256,
            "finger_sha256": hand.finger_sha256,
        },
        "grasp": options.model_dump(
            mode="json",
            include={
                "grasp_method",
                "grasp_budget",
                "grasp_space",
                "grasp_measure_resolution",
                "grasp_search",
                "grasp_eval",
            },
        ),
        "seed": int(seed),
    }


@dataclass(frozen=True)
class GraspSearchOutcome:
    """What a grasp search produced.

    Attributes:
        log: every evaluation in ask order (``log.drops`` holds the GraspResults).
        archive: the grasp measurement archive after the last evaluation.
        curve: coverage, filled cells, QD-score and success rate over evaluations.
        perturbations: (K, 6) the robustness perturbations used.
    """

    log: EvaluationLog
    archive: MeasurementArchive
    curve: MeasurementCurve
    perturbations: np.ndarray

    @property
    def results(self) -> GraspResults:
        """Every evaluation's outcome, in ask order."""
        return self.log.drops  # type: ignore[return-value]

    def elite_indices(self) -> np.ndarray:
        """Eval indices of the best success per grasp cell (ties: earliest), sorted."""
        return self.log.elite_indices()


def run_grasp_search(
    evaluate: GraspEvaluateFn,
    options: QdgpOptions,
    genome_dim: int,
    seed: np.random.SeedSequence,
    perturbations: np.ndarray,
    *,
    progress: Callable[[SearchProgress], None] | None = None,
) -> GraspSearchOutcome:
    """Ask, evaluate, tell until ``options.grasp_budget`` grasp evaluations are spent.

    Args:
        evaluate: genomes (n, genome_dim) → their GraspResults, in order (e.g.
            ``lambda g: evaluator.evaluate(g, space)``, or the executor's).
        options: the QDGP options.
        genome_dim: the grasp space's genome length.
        seed: the optimiser's seed (see :func:`grasp_seeds`).
        perturbations: (K, 6) the perturbations ``evaluate`` uses (recorded).
        progress: called after every batch.
    """
    search = Search(
        make_grasp_optimizer(options, genome_dim, seed),
        grasp_archive(options),
        options.grasp_budget,
    )
    genomes: list[np.ndarray] = []
    results: list[GraspResults] = []
    cells: list[np.ndarray] = []
    while not search.done:
        batch = search.ask()
        outcome = evaluate(batch)
        snapshot = search.tell(outcome)
        c = search.archive.cell_of(outcome.measures).astype(np.int64)
        c[~np.isfinite(outcome.variance)] = -1
        genomes.append(batch)
        results.append(outcome)
        cells.append(c)
        if progress is not None:
            progress(snapshot)
    log = EvaluationLog(
        genomes=np.concatenate(genomes),
        drops=GraspResults.concatenate(results),  # type: ignore[arg-type]
        cells=np.concatenate(cells),
    )
    return GraspSearchOutcome(
        log=log,
        archive=search.archive,
        curve=search.curve,
        perturbations=np.asarray(perturbations, dtype=np.float64),
    )


def search_grasps(
    scenario: ResolvedScenario,
    space: GraspSpace,
    options: QdgpOptions,
    seed: np.random.SeedSequence,
    *,
    progress: Callable[[SearchProgress], None] | None = None,
) -> GraspSearchOutcome:
    """The whole grasp search in-process: evaluator, perturbations, ask/tell loop.

    Args:
        scenario: the scenario whose object is grasped (only the object is used).
        space: the grasp space (see :func:`~placeit.engine.grasping.spaces.make_grasp_space`).
        options: the QDGP options.
        seed: the grasp stage's seed.
        progress: called after every batch.
    """
    optimizer_seed, rng = grasp_seeds(seed)
    perturbations = draw_grasp_perturbations(rng, options.grasp_eval)
    with GraspEvaluator.from_scenario(
        scenario, options.hand_spec(), options.grasp_eval, perturbations
    ) as evaluator:
        return run_grasp_search(
            lambda g: evaluator.evaluate(g, space),
            options,
            space.genome_dim,
            optimizer_seed,
            perturbations,
            progress=progress,
        )
