"""A search: an optimiser's ask/tell loop, scored on the fixed measurement archive.

Pure orchestration: how genomes are evaluated (in-process, a process pool, Ray
actors) is the caller's ``evaluate`` function.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from placeit.engine.drops import MEASURE_DIM, DropResults
from placeit.engine.qd import MeasurementArchive, MeasurementCurve, Optimizer
from placeit.engine.stability import StabilityResults, draw_perturbations

logger = logging.getLogger(__name__)

EvaluateFn = Callable[[np.ndarray], DropResults]
ProgressFn = Callable[["SearchProgress"], None]


@dataclass(frozen=True)
class SearchProgress:
    """A snapshot for progress bars and heartbeats."""

    evaluations: int
    budget: int
    coverage: float
    filled: int
    successes: int


@dataclass(frozen=True)
class EvaluationLog:
    """Every evaluation of a search, in ask order.

    Attributes:
        genomes: (n, d) genomes.
        drops: their n outcomes.
        cells: (n,) int64 measurement-archive cell of each final pose (-1 if not simulated).
    """

    genomes: np.ndarray
    drops: DropResults
    cells: np.ndarray

    def __len__(self) -> int:
        return len(self.cells)

    def elite_indices(self) -> np.ndarray:
        """Indices of the best success per measurement cell (ties: earliest), sorted."""
        success = np.flatnonzero(self.drops.success)
        if len(success) == 0:
            return success
        # Sort by cell, then fitness descending, then index ascending; take each cell's first.
        order = np.lexsort((success, -self.drops.fitness[success], self.cells[success]))
        ranked = success[order]
        first = np.ones(len(ranked), dtype=bool)
        first[1:] = self.cells[ranked][1:] != self.cells[ranked][:-1]
        return np.sort(ranked[first])


@dataclass(frozen=True)
class SearchOutcome:
    """What a search produced.

    Attributes:
        log: every evaluation.
        archive: the measurement archive after the last evaluation.
        curve: coverage, filled cells, QD-score and success rate over evaluations.
        optimizer_elites: eval indices of the optimiser's final archive elites that
            are successes (the dataset's placements).
    """

    log: EvaluationLog
    archive: MeasurementArchive
    curve: MeasurementCurve
    optimizer_elites: np.ndarray


def run_search(
    optimizer: Optimizer,
    evaluate: EvaluateFn,
    archive: MeasurementArchive,
    budget: int,
    *,
    progress: ProgressFn | None = None,
) -> SearchOutcome:
    """Ask, evaluate, tell until ``budget`` evaluations are spent.

    The last batch is truncated to the budget; the truncated genomes are evaluated
    and told (failures are padded so the optimiser sees its whole batch) but not
    recorded, so exactly ``budget`` evaluations are logged.

    Args:
        optimizer: a fresh or restored optimiser.
        evaluate: genomes (n, d) → their outcomes, in order.
        archive: the scenario's measurement archive (mutated).
        budget: evaluations to spend (≥ 1).
        progress: called after every batch.
    """
    if budget < 1:
        raise ValueError(f"budget must be at least 1 evaluation, got {budget}")
    genomes_parts: list[np.ndarray] = []
    drops_parts: list[DropResults] = []
    cells_parts: list[np.ndarray] = []
    curve = MeasurementCurve()
    done = 0
    while done < budget:
        genomes = optimizer.ask()
        take = min(len(genomes), budget - done)
        drops = evaluate(genomes[:take])
        if len(drops) != take:
            raise RuntimeError(f"evaluate returned {len(drops)} results for {take} genomes")
        fitness = np.full(len(genomes), np.nan)
        measures = np.full((len(genomes), MEASURE_DIM), np.nan)
        success = np.zeros(len(genomes), dtype=bool)
        fitness[:take], measures[:take], success[:take] = (
            drops.fitness,
            drops.measures,
            drops.success,
        )
        optimizer.tell(genomes, fitness, measures, success)
        archive.add(drops.measures, drops.fitness, drops.success)
        cells = archive.cell_of(drops.measures)
        cells[~np.isfinite(drops.variance)] = -1
        genomes_parts.append(genomes[:take])
        drops_parts.append(drops)
        cells_parts.append(cells.astype(np.int64))
        done += take
        curve.record(archive)
        if progress is not None:
            progress(
                SearchProgress(
                    evaluations=done,
                    budget=budget,
                    coverage=archive.coverage,
                    filled=archive.filled,
                    successes=archive.successes,
                )
            )
    log = EvaluationLog(
        genomes=np.concatenate(genomes_parts),
        drops=DropResults.concatenate(drops_parts),
        cells=np.concatenate(cells_parts),
    )
    return SearchOutcome(
        log=log,
        archive=archive,
        curve=curve,
        optimizer_elites=_match_elites(optimizer, log),
    )


def _match_elites(optimizer: Optimizer, log: EvaluationLog) -> np.ndarray:
    """Eval indices of the optimiser's successful elites (matched by genome)."""
    elites = optimizer.elites().successful()
    if len(elites.genomes) == 0:
        return np.zeros(0, dtype=np.int64)
    index = {g.tobytes(): i for i, g in enumerate(log.genomes)}
    found = [index.get(np.ascontiguousarray(g, dtype=np.float64).tobytes()) for g in elites.genomes]
    return np.sort(np.array([i for i in found if i is not None], dtype=np.int64))


def stability_of(
    test: Callable[[np.ndarray, np.ndarray, object], StabilityResults],
    position: np.ndarray,
    quat: np.ndarray,
    trials: int,
    rng: np.random.Generator,
) -> StabilityResults:
    """DR-test poses with perturbations drawn from ``rng`` (all drawn up front, in order)."""
    return test(position, quat, draw_perturbations(rng, len(position), trials))
