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
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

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

__all__ = [
    "CHECKPOINT_FORMAT",
    "DEFAULT_CHECKPOINT_EVERY",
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

CHECKPOINT_FORMAT = "placeit.archive-checkpoint"
_CHECKPOINT_VERSION = 1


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
    """

    pid: int
    node_id: str
    scene_ref: str
    genome_dim: int
    measure_box: np.ndarray
    object_com: np.ndarray
    evaluations: int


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

    def evaluate(self, genomes: np.ndarray) -> DropResults:
        """Evaluate genomes (n, d) in [-1, 1]; results in input order."""
        drops = self._evaluator.evaluate(genomes, self._space)
        self._evaluations += len(drops)
        return drops

    def stability(
        self, position: np.ndarray, quat: np.ndarray, axis: np.ndarray, sign: np.ndarray
    ) -> StabilityResults:
        """DR-test poses (n, 3), (n, 4) with perturbations ``axis``, ``sign`` (n, M)."""
        return self._evaluator.stability_test(position, quat, Perturbations(axis=axis, sign=sign))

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
    """

    optimizer: OptimizerName
    genome_dim: int
    measure_resolution: tuple[int, ...]
    params: SearchParams
    budget: int
    seed: int
    checkpoint_path: Path
    checkpoint_every: int = DEFAULT_CHECKPOINT_EVERY

    def __post_init__(self) -> None:
        if self.checkpoint_every < 1:
            raise ValueError(
                f"checkpoint_every must be at least 1 evaluation, got {self.checkpoint_every}"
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

    A checkpoint is written after a tell once ``checkpoint_every`` evaluations have
    passed since the last one, and when the budget is spent; it is written to a
    temporary name, fsynced, renamed over the old one and the folder fsynced, so the
    file is always a complete checkpoint. Batches told after the last checkpoint are
    lost with the process; a resumed search asks them again, identically.

    Args:
        spec: the job's search and its checkpoint path.

    Raises:
        CheckpointMismatchError: the file at ``spec.checkpoint_path`` is not a checkpoint of
            this job (delete it or use another path).
    """

    def __init__(self, spec: ArchiveSpec) -> None:
        self.spec = spec
        self._path = Path(spec.checkpoint_path)
        self._checkpointed_at: int | None = None
        self.resumed_from = 0
        if self._path.exists():
            self._search = self._load()
            self.resumed_from = self._search.evaluations
            self._checkpointed_at = self._search.evaluations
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
            data = pickle.loads(self._path.read_bytes())
        except (pickle.UnpicklingError, EOFError, AttributeError, ValueError) as exc:
            raise CheckpointMismatchError(
                f"{self._path} is not a readable archive checkpoint ({exc}); delete it to "
                "restart the search from scratch"
            ) from exc
        if not isinstance(data, dict) or data.get("format") != CHECKPOINT_FORMAT:
            raise CheckpointMismatchError(
                f"{self._path} is not an archive checkpoint; delete it or choose another "
                "checkpoint_path"
            )
        if data.get("version") != _CHECKPOINT_VERSION:
            raise CheckpointMismatchError(
                f"{self._path} has checkpoint version {data.get('version')}, this version "
                f"reads {_CHECKPOINT_VERSION}; delete it to restart the search"
            )
        expected = self.spec.identity()
        if data.get("job") != expected:
            raise CheckpointMismatchError(
                f"{self._path} is the checkpoint of another job ({data.get('job')}), not "
                f"of {expected}; delete it or give this job its own checkpoint_path"
            )
        return Search.from_state(data["search"])

    @property
    def evaluations(self) -> int:
        """Evaluations told so far."""
        return self._search.evaluations

    def status(self) -> ArchiveStatus:
        """Progress, whether the budget is spent, and the checkpoint state."""
        return ArchiveStatus(
            progress=self._search.progress(),
            done=self._search.done,
            resumed_from=self.resumed_from,
            checkpointed_at=self._checkpointed_at,
        )

    def ask(self) -> np.ndarray:
        """The next genomes (n, d) to evaluate (see :meth:`Search.ask`)."""
        return self._search.ask()

    def tell(self, drops: DropResults) -> SearchProgress:
        """Record the outcomes of the last ask, in order; checkpoint when due."""
        progress = self._search.tell(drops)
        since = self._search.evaluations - (self._checkpointed_at or 0)
        if since >= self.spec.checkpoint_every or self._search.done:
            self.checkpoint()
        return progress

    def outcome(self) -> SearchOutcome:
        """The search's result (once the budget is spent)."""
        if not self._search.done:
            raise RuntimeError(
                f"outcome() after {self._search.evaluations} of {self._search.budget} "
                "evaluations: spend the budget first"
            )
        return self._search.outcome()

    def checkpoint(self) -> int:
        """Write the checkpoint now (between batches); returns its evaluations."""
        t0 = time.perf_counter()
        blob = pickle.dumps(
            {
                "format": CHECKPOINT_FORMAT,
                "version": _CHECKPOINT_VERSION,
                "job": self.spec.identity(),
                "search": self._search.state(),
            },
            protocol=pickle.HIGHEST_PROTOCOL,
        )
        _write_atomic(self._path, blob)
        self._checkpointed_at = self._search.evaluations
        logger.info(
            "checkpoint at %d evaluations (%d bytes, %.3f s)",
            self._checkpointed_at,
            len(blob),
            time.perf_counter() - t0,
            extra={
                "action": "archive_checkpoint",
                "evaluations": self._checkpointed_at,
                "bytes": len(blob),
            },
        )
        return self._checkpointed_at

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


def _write_atomic(path: Path, blob: bytes) -> None:
    """Write bytes to ``path``: temporary name, fsync, rename, fsync the folder."""
    path = path.absolute()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    try:
        with tmp.open("wb") as fh:
            fh.write(blob)
            fh.flush()
            os.fsync(fh.fileno())
        tmp.replace(path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


ArchiveActor = ray.remote(num_cpus=0, max_restarts=0)(CheckpointedSearch)
""":class:`CheckpointedSearch` as a Ray actor (no CPU reserved; one per job)."""
