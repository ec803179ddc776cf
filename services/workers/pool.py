"""Evaluate genome batches on all local cores with a process pool.

Each worker process builds the scenario's :class:`Evaluator` once (in the pool's
initializer) and then evaluates the chunks it is sent. Evaluation is pure given the
genome, so splitting a batch into chunks changes no result; chunks are reassembled
in ask order.
"""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from placeit.engine.drops import DropResults
from placeit.engine.evaluator import Evaluator
from placeit.engine.search_spaces import make_search_space, space_geometry
from placeit.engine.stability import Perturbations, StabilityResults
from placeit.schemas.scenario import ScenarioSpec
from placeit.schemas.search import SearchSpaceName


class _WorkerState:
    """The evaluator of one pool process (set by the initializer, one per process)."""

    evaluator: Evaluator | None = None
    space: object = None


def _init_worker(spec_json: str, space: str, mesh_dir: str | None) -> None:
    spec = ScenarioSpec.model_validate_json(spec_json)
    evaluator = Evaluator.from_spec(spec, mesh_dir=Path(mesh_dir) if mesh_dir else None)
    _WorkerState.evaluator = evaluator
    _WorkerState.space = make_search_space(SearchSpaceName(space), space_geometry(evaluator))


def _evaluate_chunk(genomes: np.ndarray) -> DropResults:
    evaluator = _WorkerState.evaluator
    if evaluator is None:
        raise RuntimeError("pool worker used before its initializer ran")
    return evaluator.evaluate(genomes, _WorkerState.space)  # type: ignore[arg-type]


def _stability_chunk(
    args: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
) -> StabilityResults:
    evaluator = _WorkerState.evaluator
    if evaluator is None:
        raise RuntimeError("pool worker used before its initializer ran")
    position, quat, axis, sign = args
    return evaluator.stability_test(position, quat, Perturbations(axis=axis, sign=sign))


def default_processes() -> int:
    """One process per available core."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


class PoolEvaluator:
    """A callable ``genomes (n, d) → DropResults`` backed by worker processes.

    Args:
        spec: the scenario (sent once to each worker).
        space: the search space the genomes live in.
        processes: worker processes (default: one per core).
        mesh_dir: uploaded-mesh store for ``mesh_id`` references.
    """

    def __init__(
        self,
        spec: ScenarioSpec,
        space: SearchSpaceName,
        *,
        processes: int | None = None,
        mesh_dir: Path | None = None,
    ) -> None:
        self.processes = processes or default_processes()
        self._pool = ProcessPoolExecutor(
            max_workers=self.processes,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_init_worker,
            initargs=(spec.model_dump_json(), space.value, str(mesh_dir) if mesh_dir else None),
        )

    def __call__(self, genomes: np.ndarray) -> DropResults:
        """Evaluate a batch; results come back in input order."""
        chunks = np.array_split(genomes, min(len(genomes), self.processes * 4))
        return DropResults.concatenate(list(self._pool.map(_evaluate_chunk, chunks)))

    def stability_test(
        self, position: np.ndarray, quat: np.ndarray, perturbations: Perturbations
    ) -> StabilityResults:
        """DR-test poses (n, 3), (n, 4) across the workers; results in input order."""
        n = len(position)
        if n == 0:
            trials = perturbations.axis.shape[1]
            empty = np.zeros(0)
            return StabilityResults(empty, empty, empty, np.zeros(0, bool), np.zeros((0, trials)))
        bounds = np.array_split(np.arange(n), min(n, self.processes * 4))
        jobs = [
            (position[b], quat[b], perturbations.axis[b], perturbations.sign[b]) for b in bounds
        ]
        return StabilityResults.concatenate(list(self._pool.map(_stability_chunk, jobs)))

    def close(self) -> None:
        """Stop the worker processes."""
        self._pool.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> PoolEvaluator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
