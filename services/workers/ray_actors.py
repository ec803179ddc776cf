"""Ray actors of a distributed job: thin shells around the pure engine.

- :class:`EvaluatorActor` (one CPU each, N per job) wraps one engine
  :class:`~placeit.engine.evaluator.Evaluator`. It is built from a
  :class:`SceneHandle`, an ObjectRef of the resolved scenario that the driver puts in
  the object store once, so meshes travel once per node, never per batch.
- :class:`ArchiveActor` (no CPU reserved, one per job) is :class:`CheckpointedSearch`
  as an actor: it owns the job's :class:`~placeit.engine.search.Search` (optimiser,
  measurement archive, evaluation log) and checkpoints it atomically every
  ``checkpoint_every`` evaluations; a new actor on the same path resumes from the file.

:class:`CheckpointedSearch` is plain Python, so its checkpoint/resume logic is testable
without Ray. Both actors are created with ``max_restarts=0``: the driver
(:mod:`placeit.workers.ray_driver`) replaces dead actors itself, so that it knows which
chunks to re-submit and from which checkpoint the search resumes.
"""

from __future__ import annotations

import logging
import os
import pickle
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import ray

from placeit.engine.drops import MEASURE_DIM, DropResults
from placeit.engine.evaluator import Evaluator
from placeit.engine.qd import MeasurementArchive, make_optimizer
from placeit.engine.scene import ResolvedScenario
from placeit.engine.search import Search, SearchOutcome, SearchProgress
from placeit.engine.search_spaces import SearchSpace, make_search_space, space_geometry
from placeit.engine.stability import Perturbations, StabilityResults
from placeit.schemas.enums import Status, status_code
from placeit.schemas.search import OptimizerName, SearchParams, SearchSpaceName
from placeit.workers.checkpoints import (
    CheckpointError,
    LogSegment,
    PreparedCheckpoint,
    prepare_checkpoint,
    read_checkpoint,
    read_checkpoint_header,
)

__all__ = [
    "CHECKPOINT_FORMAT",
    "DEFAULT_CHECKPOINT_EVERY",
    "DEFAULT_CHECKPOINT_MIN_INTERVAL_S",
    "ArchiveActor",
    "ArchiveSpec",
    "ArchiveStatus",
    "CheckpointMismatchError",
    "CheckpointedSearch",
    "EvaluatorActor",
    "EvaluatorInfo",
    "SceneHandle",
    "job_seeds",
    "put_scene",
]

logger = logging.getLogger(__name__)

DEFAULT_CHECKPOINT_EVERY = 2000
"""Evaluations between two checkpoints of the archive actor (DESIGN.md §7)."""

DEFAULT_CHECKPOINT_MIN_INTERVAL_S = 2.0
"""Seconds between the starts of two checkpoints, at least (our choice). A checkpoint
rewrites the whole search (its size grows with the evaluations), so on a large cluster,
where 2000 evaluations take a fraction of a second, checkpoints every 2000 evaluations
would be disk-bound; this caps their rate. On one machine 2000 evaluations take longer
than this and the rule changes nothing."""

CHECKPOINT_FORMAT = "placeit.archive-checkpoint"
_CHECKPOINT_VERSION = 2
"""2: head file + log segments (:mod:`placeit.workers.checkpoints`); 1: one file, still read."""


def job_seeds(seed: int) -> tuple[np.random.SeedSequence, np.random.SeedSequence]:
    """The job's two seed streams, as in :func:`placeit.workers.local.run_job_locally`.

    Args:
        seed: the job seed (≥ 0).

    Returns:
        ``(optimiser, dr_perturbations)`` children of ``SeedSequence(seed)``.
    """
    optimizer_seed, dr_seed = np.random.SeedSequence(seed).spawn(2)
    return optimizer_seed, dr_seed


# --------------------------------------------------------------------------- evaluators


@dataclass(frozen=True)
class SceneHandle:
    """A resolved scenario in the Ray object store (put once per job).

    The ref is nested in this value on purpose: Ray resolves ObjectRefs passed as
    top-level arguments, whereas an actor built from a handle fetches the scene itself,
    from the object store, and can report which object it used.

    Attributes:
        ref: ObjectRef of the :class:`~placeit.engine.scene.ResolvedScenario`.
        name: scenario name (for logs).
        nbytes: size of the serialised scenario, bytes.
    """

    ref: ray.ObjectRef
    name: str
    nbytes: int


def put_scene(resolved: ResolvedScenario) -> SceneHandle:
    """Put a resolved scenario (meshes included) in the object store, once.

    Args:
        resolved: from :func:`placeit.engine.scene.resolve_scenario`.
    """
    blob = pickle.dumps(resolved, protocol=pickle.HIGHEST_PROTOCOL)
    ref = ray.put(resolved)
    logger.info(
        "scenario %s put in the object store (%d bytes)",
        resolved.spec.name,
        len(blob),
        extra={"action": "scene_put", "scenario": resolved.spec.name, "bytes": len(blob)},
    )
    return SceneHandle(ref=ref, name=resolved.spec.name, nbytes=len(blob))


@dataclass(frozen=True)
class EvaluatorInfo:
    """What an evaluator actor reports about itself and its scene.

    Attributes:
        pid: the actor's process id.
        node_id: the Ray node it runs on.
        scene_ref: hex id of the scene object it was built from.
        genome_dim: genome length of its search space.
        measure_box: (2, 3) the measure box (support frame, m).
        object_com: (3,) the object's centre of mass in its mesh frame, m.
        evaluations: genomes it has evaluated so far.
        engine_cpu_s: CPU seconds its thread spent inside the engine (evaluations and
            DR tests) so far; the rest of its CPU time is Ray's per-call work.
    """

    pid: int
    node_id: str
    scene_ref: str
    genome_dim: int
    measure_box: np.ndarray
    object_com: np.ndarray
    evaluations: int
    engine_cpu_s: float = 0.0


@ray.remote(num_cpus=1, max_restarts=0)
class EvaluatorActor:
    """One engine :class:`Evaluator` (one PyBullet DIRECT client) as a Ray actor.

    Args:
        scene: from :func:`put_scene` (the scene is fetched from the object store).
        space: the search space the genomes live in.

    Raises:
        TypeError: ``scene`` is not a :class:`SceneHandle` (pass ``put_scene(resolved)``
            so that meshes go through the object store once, not with every actor).
    """

    def __init__(self, scene: SceneHandle, space: SearchSpaceName | str) -> None:
        if not isinstance(scene, SceneHandle):
            raise TypeError(
                f"EvaluatorActor takes a SceneHandle from put_scene(resolved), got "
                f"{type(scene).__name__}: the scene must go through the object store once"
            )
        self._scene_ref = scene.ref.hex()
        self._evaluator = Evaluator(ray.get(scene.ref))
        self._space: SearchSpace = make_search_space(space, space_geometry(self._evaluator))
        self._evaluations = 0
        self._engine_cpu_s = 0.0

    def evaluate(self, genomes: np.ndarray) -> DropResults:
        """Evaluate genomes (n, d) in [-1, 1]; results in input order."""
        t0 = time.thread_time()
        drops = self._evaluator.evaluate(genomes, self._space)
        self._engine_cpu_s += time.thread_time() - t0
        self._evaluations += len(drops)
        return drops

    def stability(
        self, position: np.ndarray, quat: np.ndarray, axis: np.ndarray, sign: np.ndarray
    ) -> StabilityResults:
        """DR-test poses (n, 3), (n, 4) with perturbations ``axis``, ``sign`` (n, M)."""
        t0 = time.thread_time()
        results = self._evaluator.stability_test(
            position, quat, Perturbations(axis=axis, sign=sign)
        )
        self._engine_cpu_s += time.thread_time() - t0
        return results

    def ping(self) -> EvaluatorInfo:
        """Liveness and scene facts (the driver waits for it before sending work)."""
        ctx = ray.get_runtime_context()
        return EvaluatorInfo(
            pid=os.getpid(),
            node_id=ctx.get_node_id(),
            scene_ref=self._scene_ref,
            genome_dim=int(self._space.genome_dim),
            measure_box=self._evaluator.box.copy(),
            object_com=np.asarray(self._evaluator.simulation.frames.com, dtype=np.float64),
            evaluations=self._evaluations,
            engine_cpu_s=self._engine_cpu_s,
        )


# --------------------------------------------------------------------------- archive


class CheckpointMismatchError(ValueError):
    """The checkpoint file belongs to another job (different optimiser, seed, budget…)."""


@dataclass(frozen=True)
class ArchiveSpec:
    """Everything an archive actor needs to (re)build its search.

    Attributes:
        optimizer: the optimiser.
        genome_dim: genome length of the search space.
        measure_resolution: cells per measure dimension (the scenario's).
        params: optimiser hyper-parameters.
        budget: evaluations.
        seed: the job seed (the optimiser gets ``job_seeds(seed)[0]``).
        checkpoint_path: where the checkpoint lives (on the driver's node or on
            shared storage).
        checkpoint_every: evaluations between checkpoints (≥ 1).
        checkpoint_min_interval_s: seconds between the starts of two checkpoints, at
            least (≥ 0; 0: checkpoint every ``checkpoint_every`` evaluations whatever
            the rate).
    """

    optimizer: OptimizerName
    genome_dim: int
    measure_resolution: tuple[int, ...]
    params: SearchParams
    budget: int
    seed: int
    checkpoint_path: Path
    checkpoint_every: int = DEFAULT_CHECKPOINT_EVERY
    checkpoint_min_interval_s: float = DEFAULT_CHECKPOINT_MIN_INTERVAL_S

    def __post_init__(self) -> None:
        if self.checkpoint_every < 1:
            raise ValueError(
                f"checkpoint_every must be at least 1 evaluation, got {self.checkpoint_every}"
            )
        if not self.checkpoint_min_interval_s >= 0.0:
            raise ValueError(
                "checkpoint_min_interval_s must be ≥ 0 seconds, got "
                f"{self.checkpoint_min_interval_s}"
            )

    def identity(self) -> dict[str, object]:
        """What a checkpoint must match to be resumed by this job."""
        return {
            "optimizer": OptimizerName(self.optimizer).value,
            "genome_dim": int(self.genome_dim),
            "measure_resolution": [int(r) for r in self.measure_resolution],
            "params": self.params.model_dump(mode="json"),
            "budget": int(self.budget),
            "seed": int(self.seed),
        }


@dataclass(frozen=True)
class ArchiveStatus:
    """Where an archive actor stands.

    Attributes:
        progress: the search's progress.
        done: the budget is spent.
        resumed_from: evaluations restored from the checkpoint when it was built
            (0: it started fresh).
        checkpointed_at: evaluations in the last checkpoint it wrote or read (None:
            none yet).
    """

    progress: SearchProgress
    done: bool
    resumed_from: int
    checkpointed_at: int | None


class CheckpointedSearch:
    """A job's :class:`Search` that checkpoints itself to a file and resumes from it.

    After a tell, once ``checkpoint_every`` evaluations have passed since the last
    checkpoint (and at least ``checkpoint_min_interval_s`` since it started), the
    search's state is serialised (in the caller's thread: the state between two
    batches) and written by a background thread while the search goes on: each file
    to a temporary name, fsync, rename, fsync of the folder, the new log segment before
    the head file that lists it, so the files on disk always form one complete
    checkpoint. While a write is in progress no other starts (the next
    tell tries again), so checkpoints never queue up behind a slow disk; the work lost
    with the process is at most ``checkpoint_every`` evaluations, or the minimum
    interval's worth, plus those told during one write. The last checkpoint (budget
    spent) and :meth:`checkpoint` are written before they return. A failed write is
    raised by the next tell, before that tell records anything. A resumed search asks
    the lost batches again, identically.

    Files: the head file at the checkpoint path and its log folder beside it, as
    :mod:`placeit.workers.checkpoints` writes them (header: format, version, job
    identity); each checkpoint writes only the log rows since the previous one.

    Args:
        spec: the job's search and its checkpoint path.

    Raises:
        CheckpointMismatchError: the file at ``spec.checkpoint_path`` is not a
            checkpoint of this job (delete it or use another path).
    """

    def __init__(self, spec: ArchiveSpec) -> None:
        self.spec = spec
        self._path = Path(spec.checkpoint_path).absolute()
        self._lock = threading.Lock()
        self._writer: threading.Thread | None = None
        self._segments: tuple[LogSegment, ...] = ()  # the log files of the last checkpoint
        self._write_error: BaseException | None = None
        self._checkpointed_at: int | None = None  # last checkpoint on disk
        self._scheduled_at: int | None = None  # last checkpoint serialised
        self._started: float | None = None  # time.monotonic() when it was
        self.resumed_from = 0
        for stale in self._path.parent.glob(f".{self._path.name}.*.tmp"):
            stale.unlink(missing_ok=True)  # a write cut short by a killed process
        if self._path.exists():
            self._search = self._load()
            self.resumed_from = self._search.evaluations
            self._checkpointed_at = self._scheduled_at = self._search.evaluations
            logger.info(
                "search resumed from %s at %d evaluations",
                self._path,
                self.resumed_from,
                extra={"action": "archive_resumed", "evaluations": self.resumed_from},
            )
        else:
            self._search = self._fresh()

    def _fresh(self) -> Search:
        spec = self.spec
        optimizer = make_optimizer(
            spec.optimizer,
            spec.genome_dim,
            MEASURE_DIM,
            spec.measure_resolution,
            spec.params,
            job_seeds(spec.seed)[0],
        )
        archive = MeasurementArchive(spec.measure_resolution, MEASURE_DIM)
        return Search(optimizer, archive, spec.budget)

    def _load(self) -> Search:
        try:
            header = read_checkpoint_header(self._path)
        except CheckpointError as exc:
            raise CheckpointMismatchError(
                f"{self._path} is not an archive checkpoint; delete it or choose another "
                "checkpoint_path"
            ) from exc
        if header.get("format") != CHECKPOINT_FORMAT:
            raise CheckpointMismatchError(
                f"{self._path} is not an archive checkpoint; delete it or choose another "
                "checkpoint_path"
            )
        if header.get("version") not in (1, _CHECKPOINT_VERSION):
            raise CheckpointMismatchError(
                f"{self._path} has checkpoint version {header.get('version')}, this version "
                f"reads 1 and {_CHECKPOINT_VERSION}; delete it to restart the search"
            )
        expected = self.spec.identity()
        if header.get("job") != expected:
            raise CheckpointMismatchError(
                f"{self._path} is the checkpoint of another job ({header.get('job')}), not "
                f"of {expected}; delete it or give this job its own checkpoint_path"
            )
        if header["version"] == 1:
            return self._load_v1(header)
        try:
            _, search, self._segments = read_checkpoint(self._path)
        except CheckpointError as exc:
            raise CheckpointMismatchError(f"{exc}; delete it to restart the search") from exc
        return search

    def _load_v1(self, header: dict[str, Any]) -> Search:
        """Version 1: the header, then :meth:`Search.state` of the whole search."""
        state = self._path.read_bytes()
        state = state[len(state) - int(header.get("state_bytes", -1)) :]
        if len(state) != header.get("state_bytes"):
            raise CheckpointMismatchError(
                f"{self._path} is truncated ({len(state)} of {header.get('state_bytes')} "
                "state bytes); delete it to restart the search"
            )
        self._segments = ()  # the next checkpoint writes the whole log as one segment
        return Search.from_state(state)

    @property
    def evaluations(self) -> int:
        """Evaluations told so far."""
        return self._search.evaluations

    def status(self) -> ArchiveStatus:
        """Progress, whether the budget is spent, and the checkpoint state."""
        with self._lock:
            checkpointed_at = self._checkpointed_at
        return ArchiveStatus(
            progress=self._search.progress(),
            done=self._search.done,
            resumed_from=self.resumed_from,
            checkpointed_at=checkpointed_at,
        )

    def ask(self) -> np.ndarray:
        """The next genomes (n, d) to evaluate (see :meth:`Search.ask`)."""
        return self._search.ask()

    def tell(self, drops: DropResults) -> SearchProgress:
        """Record the outcomes of the last ask, in order; checkpoint when due.

        Raises:
            OSError: the previous checkpoint could not be written.
        """
        self._raise_write_error()
        progress = self._search.tell(drops)
        if self._search.done:
            self.checkpoint()
        elif self._due():
            self._start_write()
        return progress

    def _due(self) -> bool:
        spec = self.spec
        if self._search.evaluations - (self._scheduled_at or 0) < spec.checkpoint_every:
            return False
        if self._writing():
            return False
        since = None if self._started is None else time.monotonic() - self._started
        return since is None or since >= spec.checkpoint_min_interval_s

    def outcome(self) -> SearchOutcome:
        """The search's result (once the budget is spent)."""
        if not self._search.done:
            raise RuntimeError(
                f"outcome() after {self._search.evaluations} of {self._search.budget} "
                "evaluations: spend the budget first"
            )
        return self._search.outcome()

    def checkpoint(self) -> int:
        """Write the checkpoint now (between batches) and wait for it; its evaluations.

        Raises:
            OSError: this or the previous checkpoint could not be written.
        """
        self._start_write()
        self._join_writer()
        self._raise_write_error()
        return self._search.evaluations

    def _start_write(self) -> None:
        self._join_writer()
        self._raise_write_error()
        t0 = time.perf_counter()
        header = {
            "format": CHECKPOINT_FORMAT,
            "version": _CHECKPOINT_VERSION,
            "job": self.spec.identity(),
        }
        prepared = prepare_checkpoint(self._search, header, self._segments)
        self._scheduled_at, self._started = prepared.evaluations, time.monotonic()
        self._writer = threading.Thread(
            target=self._write, args=(prepared, t0), name="checkpoint-writer", daemon=True
        )
        self._writer.start()

    def _writing(self) -> bool:
        return self._writer is not None and self._writer.is_alive()

    def _write(self, prepared: PreparedCheckpoint, t0: float) -> None:
        try:
            size = prepared.write(self._path)
        except BaseException as exc:  # raised in the actor's thread by the next call
            with self._lock:
                self._write_error = exc
            return
        at = prepared.evaluations
        with self._lock:
            self._checkpointed_at = at
            self._segments = prepared.segments
        logger.info(
            "checkpoint at %d evaluations (%d bytes, %.3f s)",
            at,
            size,
            time.perf_counter() - t0,
            extra={"action": "archive_checkpoint", "evaluations": at, "bytes": size},
        )

    def _join_writer(self) -> None:
        if self._writer is not None:
            self._writer.join()
            self._writer = None

    def _raise_write_error(self) -> None:
        with self._lock:
            exc, self._write_error = self._write_error, None
        if exc is not None:
            self._scheduled_at = self._checkpointed_at  # try again at the next one due
            raise exc

    def warm_up(self) -> float:
        """Compile the optimiser's JIT code (CMA-ES) on a throwaway copy; seconds taken.

        pyribs' CMA-ES is numba code compiled in each new process (seconds of CPU);
        the driver calls this while the evaluators start, so the search does not wait
        for it. The job's own optimiser and its random streams are not touched.
        """
        t0 = time.perf_counter()
        spec = self.spec
        if OptimizerName(spec.optimizer) is OptimizerName.CMA_MAE:
            params = spec.params.model_copy(update={"n_emitters": 1, "emitter_batch": 4})
            scratch = Search(
                make_optimizer(
                    spec.optimizer,
                    spec.genome_dim,
                    MEASURE_DIM,
                    1,
                    params,
                    np.random.SeedSequence(0),
                ),
                MeasurementArchive(1, MEASURE_DIM),
                budget=8,
            )
            while not scratch.done:
                genomes = scratch.ask()
                scratch.tell(_null_drops(len(genomes)))
        return time.perf_counter() - t0


def _null_drops(n: int) -> DropResults:
    """A batch of n failed (``fell``) evaluations, for warming the optimiser up."""
    nan = np.full(n, np.nan)
    return DropResults(
        init_pos=np.zeros((n, 3)),
        init_quat=np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)),
        final_pos=np.zeros((n, 3)),
        final_quat=np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)),
        status=np.full(n, status_code(Status.FELL), dtype=np.int8),
        variance=nan,
        fitness=nan.copy(),
        measures=np.zeros((n, MEASURE_DIM)),
        steps=np.zeros(n, dtype=np.int32),
    )


ArchiveActor = ray.remote(num_cpus=0, max_restarts=0)(CheckpointedSearch)
""":class:`CheckpointedSearch` as a Ray actor (no CPU reserved; one per job)."""
