"""Evaluation on this machine: in this process, or on a pool of worker processes.

The two local :class:`~placeit.workers.pipeline.EvaluationBackend` implementations:

* :class:`InProcessBackend` — one engine :class:`~placeit.engine.evaluator.Evaluator`
  (one PyBullet DIRECT client; a :class:`~placeit.engine.mujoco_eval.MujocoEvaluator`
  when the scenario says ``sim: {engine: mujoco}``) in this process;
* :class:`PoolBackend` — one Evaluator per worker process (built once, in the pool's
  initializer, from the resolved scenario: meshes are not loaded or decomposed
  again); a batch is split into chunks across the processes and reassembled in order.
  The processes die with the one that started them
  (:func:`~placeit.workers.signals.die_with_parent`): a killed ``placeit run`` leaves
  no worker computing on.

A pool process that ends while it holds work (killed, crashed, out of memory, or
failed to start) fails the call with :class:`EvaluationProcessError`, naming the exit
codes and what usually causes them. A pool cannot be opened while Python is still
starting a pool process: its spawn start method runs the parent's main script again in
every new process, so a script that opens a pool at its top level without an
``if __name__ == "__main__":`` guard gets a :class:`RuntimeError` saying so in the child,
and the parent an :class:`EvaluationProcessError` naming the guard. The scenario reaches
the processes in a file, not in their start-up message: Python writes that message
into a pipe whose read end it keeps open until the write ends, so a message over the
pipe's 64 KiB to a process that died starting blocked the parent for ever.

The engine's results are bit-identical for any split of a batch, so both give the
same dataset (and the same as the Ray evaluators). The QDGP stages' grasp evaluations
and pair validations run on the same processes (:class:`~placeit.workers.qdgp.QdgpBench`,
built on first use).
"""

from __future__ import annotations

import multiprocessing
import os
import pickle
import signal
import tempfile
import weakref
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np

from placeit.datasets.publish import SceneFacts
from placeit.engine.crosscheck import other_engine
from placeit.engine.drops import DropResults
from placeit.engine.evaluator import Evaluator, open_evaluator
from placeit.engine.grasping import GraspResults
from placeit.engine.scene import ResolvedScenario
from placeit.engine.search_spaces import SearchSpace, make_search_space, space_geometry
from placeit.engine.stability import Perturbations, StabilityResults
from placeit.schemas.search import SearchParams, SearchSpaceName
from placeit.workers.deploy import DeployBench, DeployTask, EpisodeInputs
from placeit.workers.qdgp import GraspTask, PairTask, PlacementPairs, QdgpBench
from placeit.workers.signals import die_with_parent

if TYPE_CHECKING:  # MuJoCo is imported only where a cross-check runs
    from placeit.engine.crosscheck import CrossCheckResults
    from placeit.engine.deploy.episode import EpisodeResults
    from placeit.engine.mujoco_eval import MujocoEvaluator

__all__ = [
    "EvaluationProcessError",
    "InProcessBackend",
    "PoolBackend",
    "default_processes",
    "scene_facts",
    "split_rows",
]

T = TypeVar("T")

MAIN_GUARD_HINT = (
    "a process pool cannot be opened while Python is starting a pool process: Python "
    "starts each pool process by running the main script again, and this script opens a "
    'pool at its top level. Put the script\'s code under `if __name__ == "__main__":` '
    "(see 'Safe importing of main module' in the multiprocessing docs), or use one "
    "process (processes=1 / --workers 1)."
)


class EvaluationProcessError(RuntimeError):
    """A pool process ended while it held work; the call's results are lost."""


def _starting_a_pool_process() -> bool:
    """Whether this process is a new pool process still running its parent's main script."""
    # How multiprocessing itself tells (spawn._check_not_importing_main): the flag is set
    # while the child prepares, before its parent_process() is known.
    return bool(getattr(multiprocessing.current_process(), "_inheriting", False))


def _write_private_file(data: bytes) -> Path:
    """``data`` in a new file only this user can read (in the temporary folder)."""
    fd, name = tempfile.mkstemp(prefix="placeit-pool-", suffix=".pickle")
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    return Path(name)


def _describe_exit(code: int | None) -> str:
    if code is None:
        return "still running"
    if code < 0:
        try:
            return f"{code} ({signal.Signals(-code).name})"
        except ValueError:
            return str(code)
    return str(code)


def default_processes() -> int:
    """One process per available core."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def scene_facts(evaluator: Evaluator | MujocoEvaluator) -> SceneFacts:
    """What a dataset records about an evaluator's scene."""
    return SceneFacts(
        measure_box=evaluator.box.copy(),
        object_com=np.asarray(evaluator.simulation.frames.com, dtype=np.float64),
    )


def _space(
    evaluator: Evaluator | MujocoEvaluator, name: SearchSpaceName, params: SearchParams
) -> SearchSpace:
    return make_search_space(name, space_geometry(evaluator), params=params)


class InProcessBackend:
    """The engine in this process.

    Args:
        resolved: the scenario, meshes loaded.
        space: the search space of the genomes.
        params: the job's search parameters (search-space options).
    """

    parallelism = 1

    def __init__(
        self, resolved: ResolvedScenario, space: SearchSpaceName, params: SearchParams
    ) -> None:
        self.evaluator: Evaluator | MujocoEvaluator = open_evaluator(resolved)
        self.space = _space(self.evaluator, SearchSpaceName(space), params)
        self._check_engine = other_engine(self.evaluator.engine)
        self._checker: Evaluator | MujocoEvaluator | None = None
        self._qdgp = QdgpBench(resolved)
        self._deploy = DeployBench(resolved)

    def scene(self) -> SceneFacts:
        """Measure box and object COM."""
        return scene_facts(self.evaluator)

    def evaluate(self, genomes: np.ndarray) -> DropResults:
        """Drop evaluations of genomes (n, d)."""
        return self.evaluator.evaluate(genomes, self.space)

    def stability(
        self, position: np.ndarray, quat: np.ndarray, perturbations: Perturbations
    ) -> StabilityResults:
        """DR tests of poses (n, 3), (n, 4)."""
        return self.evaluator.stability_test(position, quat, perturbations)

    def crosscheck(
        self, position: np.ndarray, quat: np.ndarray, perturbations: Perturbations | None
    ) -> CrossCheckResults:
        """The other engine's check of poses (n, 3), (n, 4) (its evaluator built on first use).

        MuJoCo checks a Bullet scenario, Bullet a MuJoCo one.
        """
        if self._checker is None:
            self._checker = open_evaluator(self.evaluator.scenario, engine=self._check_engine)
        return self._checker.crosscheck(position, quat, perturbations)

    def evaluate_grasps(self, task: GraspTask, genomes: np.ndarray) -> GraspResults:
        """Grasp evaluations of genomes (n, d) of the task's grasp space."""
        return self._qdgp.evaluate_grasps(task, genomes)

    def validate_pairs(
        self, task: PairTask, place_row: np.ndarray, place_pos: np.ndarray, place_quat: np.ndarray
    ) -> PlacementPairs:
        """The grasp–place pairs of placements (k,) rows, (k, 3), (k, 4)."""
        return self._qdgp.validate_pairs(task, place_row, place_pos, place_quat)

    def deploy_episodes(self, task: DeployTask, episodes: EpisodeInputs) -> EpisodeResults:
        """Pick-and-place episodes (n rows), in this process."""
        return self._deploy.deploy_episodes(task, episodes)

    def stats(self) -> dict[str, Any]:
        """Processes used."""
        return {"processes": 1}

    def close(self) -> None:
        """Release the engine's scenes (the PyBullet clients, the deployment's worlds)."""
        self._deploy.close()
        self._qdgp.close()
        if self._checker is not None:
            self._checker.close()
        self.evaluator.close()


class _WorkerState:
    """The evaluator of one pool process (set by the initializer, one per process)."""

    backend: InProcessBackend | None = None


def _init_worker(parent_pid: int, scenario_file: str, space: str, params_json: str) -> None:
    die_with_parent(parent_pid)  # no orphans computing on when the program is killed
    resolved: ResolvedScenario = pickle.loads(Path(scenario_file).read_bytes())
    params = SearchParams.model_validate_json(params_json)
    _WorkerState.backend = InProcessBackend(resolved, SearchSpaceName(space), params)


def _worker() -> InProcessBackend:
    backend = _WorkerState.backend
    if backend is None:
        raise RuntimeError("pool worker used before its initializer ran")
    return backend


def split_rows(value: Any, rows: np.ndarray) -> Any:
    """The rows of a row-aligned argument: an array, or an engine value with ``rows()``.

    None (an argument a call may omit) stays None; a task shared by every row
    (:class:`~placeit.workers.qdgp.GraspTask`, :class:`~placeit.workers.qdgp.PairTask`,
    :class:`~placeit.workers.deploy.DeployTask`)
    is passed whole to every chunk.
    """
    if value is None or isinstance(value, np.ndarray):
        return None if value is None else value[rows]
    if isinstance(value, GraspTask | PairTask | DeployTask):
        return value
    return value.rows(rows)


def _call_chunk(job: tuple[str, tuple[Any, ...]]) -> Any:
    method, args = job
    return getattr(_worker(), method)(*args)


def _scene_chunk(_: object) -> SceneFacts:
    return _worker().scene()


#: Chunks per process for rows that cost seconds each and vary a lot: a grasp that
#: holds is tested 6 times, one that collides not at all; a placement has 0–20 releases.
#: Finer chunks keep both processes busy to the end of a batch (1 000 grasp evaluations
#: in batches of 100 on 2 processes: 5–6 % less wall time than 4 chunks per process,
#: RESULTS §12i); the chunks' messages cost ~1 ms against the seconds they carry.
_FINE_CHUNKS_PER_PROCESS = 16


class PoolBackend:
    """The engine in ``processes`` worker processes (spawned; one scene each).

    Args:
        resolved: the scenario, meshes loaded (sent once to each process).
        space: the search space of the genomes.
        params: the job's search parameters.
        processes: worker processes (≥ 1).
        chunks_per_process: a batch is split into about this many chunks per process,
            so that no process idles long at the end of a batch.
    """

    def __init__(
        self,
        resolved: ResolvedScenario,
        space: SearchSpaceName,
        params: SearchParams,
        *,
        processes: int,
        chunks_per_process: int = 4,
    ) -> None:
        if processes < 1:
            raise ValueError(f"a process pool needs at least 1 process, got {processes}")
        if _starting_a_pool_process():
            raise RuntimeError(MAIN_GUARD_HINT)
        self.parallelism = processes
        self._chunks = processes * max(1, chunks_per_process)
        # The scenario (0.1-2 MB) goes in a file, not in the start-up message (module doc).
        self._scenario_file = _write_private_file(
            pickle.dumps(resolved, protocol=pickle.HIGHEST_PROTOCOL)
        )
        self._remove_scenario_file = weakref.finalize(
            self, self._scenario_file.unlink, missing_ok=True
        )
        self._pool = ProcessPoolExecutor(
            max_workers=processes,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_init_worker,
            initargs=(
                os.getpid(),
                str(self._scenario_file),
                SearchSpaceName(space).value,
                params.model_dump_json(),
            ),
        )
        self._scene: SceneFacts | None = None

    def _split(self, n: int, chunks: int) -> list[np.ndarray]:
        return np.array_split(np.arange(n), min(n, chunks)) if n else []

    def scene(self) -> SceneFacts:
        """Measure box and object COM (asked of one worker once)."""
        if self._scene is None:
            self._scene = self._collect(lambda: self._pool.submit(_scene_chunk, None).result())
        return self._scene

    def _collect(self, results: Callable[[], T]) -> T:
        """``results()``, a dead pool process turned into :class:`EvaluationProcessError`."""
        try:
            return results()
        except BrokenProcessPool as exc:
            raise self._died() from exc

    def _died(self) -> EvaluationProcessError:
        processes = dict(getattr(self._pool, "_processes", None) or {})  # before shutdown
        self._pool.shutdown(wait=True, cancel_futures=True)  # the survivors are stopped
        codes = [p.exitcode for p in processes.values()]
        stopped = -int(signal.SIGTERM)
        first = [c for c in codes if c != stopped] or codes
        shown = ", ".join(_describe_exit(c) for c in first) or "unknown"
        return EvaluationProcessError(
            f"an evaluation process ended while it held work (exit code {shown}; the pool's "
            f"other processes were stopped), so this batch's results are lost. "
            "A negative code is the signal that ended it: SIGKILL (-9) is often the "
            "out-of-memory killer — use fewer processes (--workers); SIGSEGV (-11) a crash "
            "in the physics engine. A process that ended at start-up with code 1 in your "
            'own script usually means the script lacks an `if __name__ == "__main__":` '
            "guard (Python starts pool processes by running the main script again)."
        )

    def _map(self, method: str, n: int, *rows: Any, fine: bool = False) -> Any:
        """``method`` of every process's backend over chunks of the row-aligned ``rows``.

        ``fine``: rows that cost seconds each and vary a lot (grasp tests, pairs,
        episodes) go out in :data:`_FINE_CHUNKS_PER_PROCESS` chunks per process.
        """
        count = self.parallelism * _FINE_CHUNKS_PER_PROCESS if fine else self._chunks
        chunks = self._split(n, count) or [np.arange(0)]  # no row: the engine's own empty result
        jobs = [(method, tuple(split_rows(a, c) for a in rows)) for c in chunks]
        parts = self._collect(lambda: list(self._pool.map(_call_chunk, jobs)))
        return type(parts[0]).concatenate(parts)

    def evaluate(self, genomes: np.ndarray) -> DropResults:
        """Drop evaluations of genomes (n, d), split across the processes."""
        return self._map("evaluate", len(genomes), genomes)

    def stability(
        self, position: np.ndarray, quat: np.ndarray, perturbations: Perturbations
    ) -> StabilityResults:
        """DR tests of poses (n, 3), (n, 4), split across the processes."""
        return self._map("stability", len(position), position, quat, perturbations)

    def crosscheck(
        self, position: np.ndarray, quat: np.ndarray, perturbations: Perturbations | None
    ) -> CrossCheckResults:
        """The second engine's check of poses, split across the processes."""
        return self._map("crosscheck", len(position), position, quat, perturbations)

    def evaluate_grasps(self, task: GraspTask, genomes: np.ndarray) -> GraspResults:
        """Grasp evaluations of genomes (n, d), split across the processes."""
        return self._map("evaluate_grasps", len(genomes), task, genomes, fine=True)

    def validate_pairs(
        self, task: PairTask, place_row: np.ndarray, place_pos: np.ndarray, place_quat: np.ndarray
    ) -> PlacementPairs:
        """The grasp–place pairs of placements, split across the processes."""
        return self._map(
            "validate_pairs", len(place_row), task, place_row, place_pos, place_quat, fine=True
        )

    def deploy_episodes(self, task: DeployTask, episodes: EpisodeInputs) -> EpisodeResults:
        """Pick-and-place episodes, split across the processes."""
        return self._map("deploy_episodes", len(episodes), task, episodes, fine=True)

    def stats(self) -> dict[str, Any]:
        """Processes used."""
        return {"processes": self.parallelism}

    def close(self) -> None:
        """Stop the worker processes and remove the scenario file."""
        self._pool.shutdown(wait=True, cancel_futures=True)
        self._remove_scenario_file()
