"""The Ray job driver: search on N evaluator actors and one archive actor → DR → dataset.

The same pipeline as :func:`placeit.workers.local.run_job_locally`, with the same
seeding rule (``SeedSequence(seed).spawn(2)``: [0] the optimiser, [1] the DR
perturbations, all drawn up front), so a job's dataset is identical whatever the
number of evaluators, the chunk size, or the actors that died on the way:

- evaluation is pure given the genome, so a batch is split into chunks, sent to
  whichever evaluator is free (at most ``max_in_flight_per_actor`` queued on each,
  ``ray.wait`` on all), and reassembled in ask order;
- a dead evaluator is replaced and the chunks it held are sent again (none is lost,
  none is counted twice: only the reassembled batch is told);
- a dead archive actor is re-created on the same checkpoint file; the batches told
  since its last checkpoint are asked again, and are the same batches.

``should_cancel`` is polled between batches (and about once a second during DR); a
cancelled job checkpoints its search, raises :class:`JobCancelled` and writes nothing
in ``out_dir`` (a daemon draining a worker can requeue it and resume elsewhere).
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import ray
from ray.actor import ActorHandle
from ray.exceptions import ObjectLostError, RayActorError
from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

from placeit.engine.drops import DropResults
from placeit.engine.scene import resolve_scenario
from placeit.engine.search import SearchOutcome, SearchProgress
from placeit.engine.search_spaces import (
    ContactSpace,
    FaceAlignmentSpace,
    NaiveSpace,
    PcaAlignmentSpace,
)
from placeit.engine.stability import Perturbations, StabilityResults, draw_perturbations
from placeit.schemas.search import SearchSpaceName, method_parts
from placeit.workers.local import JobRequest, JobSummary, publish_outcome
from placeit.workers.pool import default_processes
from placeit.workers.ray_actors import (
    DEFAULT_CHECKPOINT_EVERY,
    DEFAULT_CHECKPOINT_MIN_INTERVAL_S,
    ArchiveActor,
    ArchiveSpec,
    ArchiveStatus,
    EvaluatorActor,
    EvaluatorInfo,
    SceneHandle,
    job_seeds,
    put_scene,
)
from placeit.workers.signals import signal_handlers_kept

__all__ = [
    "ActorStartError",
    "BatchEvent",
    "ChunkEvent",
    "EvaluatorPool",
    "JobCancelled",
    "RayJobSummary",
    "TooManyFailuresError",
    "chunk_stop",
    "connect",
    "run_job_on_ray",
]

logger = logging.getLogger(__name__)

StageFn = Callable[[str, int, int], None]

_ACTOR_LOST = (RayActorError, ObjectLostError)
_SEARCH_CHUNK = (4, 64)  # guided chunk bounds, evaluations
_DR_CHUNK = (2, 8)  # guided chunk bounds, placements
# placeit.workers.local DR-tests placements in chunks of 64: its last placement is
# tested alone when their number is 64k + 1 (see chunk_stop for why that matters).
_LOCAL_DR_CHUNK = 64
_WAIT_LOG_S = 30.0  # log when nothing came back for this long
_CANCEL_POLL_S = 1.0  # DR: poll should_cancel at most this often
_STARTUP_TIMEOUT_S = 120.0  # wait this long for all evaluators before starting without some
_GENOME_DIM = {
    SearchSpaceName.NAIVE: NaiveSpace.genome_dim,
    SearchSpaceName.CONTACT: ContactSpace.genome_dim,
    SearchSpaceName.FACE_ALIGNMENT: FaceAlignmentSpace.genome_dim,
    SearchSpaceName.PCA_ALIGNMENT: PcaAlignmentSpace.genome_dim,
}


class JobCancelled(Exception):  # noqa: N818 (a state, not an error)
    """``should_cancel()`` said so; nothing was written to the dataset folder."""


class TooManyFailuresError(RuntimeError):
    """Actors kept dying (more than ``max_failures``): look at the Ray worker logs."""


class ActorStartError(RuntimeError):
    """An actor failed in its constructor (bad scene, foreign checkpoint…): not retried."""


@dataclass(frozen=True)
class ChunkEvent:
    """A chunk came back (the ``on_chunk`` hook; for monitoring and fault tests).

    Attributes:
        stage: ``"search"`` or ``"dr"``.
        batch: search batch number (0-based; -1 during DR).
        start: first row of the chunk in its batch.
        stop: one past its last row.
        slot: evaluator slot that returned it.
        evaluators: the current actor of every slot.
        in_flight: chunks now queued on every slot (after refilling).
    """

    stage: str
    batch: int
    start: int
    stop: int
    slot: int
    evaluators: tuple[ActorHandle, ...]
    in_flight: tuple[int, ...]


@dataclass(frozen=True)
class BatchEvent:
    """A batch was told to the archive (the ``on_batch`` hook).

    Attributes:
        batch: batch number (0-based, counting re-asked batches).
        progress: the search's progress after it.
        archive: the archive actor.
        evaluators: the current actor of every slot.
    """

    batch: int
    progress: SearchProgress
    archive: ActorHandle
    evaluators: tuple[ActorHandle, ...]


@dataclass(frozen=True)
class RayJobSummary(JobSummary):
    """A :class:`JobSummary` with what happened on Ray.

    Attributes:
        evaluators: evaluator slots.
        resumed_from: evaluations restored from a checkpoint the last time the archive
            actor started (0: it started fresh).
        archive_restarts: archive actors re-created after a death.
        evaluator_restarts: evaluator actors replaced after a death.
        resubmitted_evaluations: evaluations sent again because their actor died.
        scene_ref: hex id of the one scene object every evaluator was built from.
    """

    evaluators: int
    resumed_from: int
    archive_restarts: int
    evaluator_restarts: int
    resubmitted_evaluations: int
    scene_ref: str


def connect(address: str | None = None, *, num_cpus: int | None = None) -> bool:
    """Attach this process to Ray (idempotent).

    Args:
        address: a cluster address (``ray://…``, ``host:port`` or ``auto``); None →
            ``RAY_ADDRESS``; neither → an embedded local Ray with one CPU per core,
            no dashboard, worker logs not streamed (a cluster started on this machine
            with ``ray start`` is used only when asked for, e.g. ``RAY_ADDRESS=auto``).
        num_cpus: CPUs of the embedded local Ray (default: this machine's).

    The caller's SIGTERM/SIGINT handlers survive (see :mod:`placeit.workers.signals`).

    Returns:
        True if this call initialised Ray, False if it already was.
    """
    if ray.is_initialized():
        return False
    target = address or os.environ.get("RAY_ADDRESS") or None
    if target:
        with signal_handlers_kept():
            ray.init(address=target, ignore_reinit_error=True)
        logger.info("connected to Ray at %s", target, extra={"action": "ray_connect"})
    else:
        cpus = num_cpus or default_processes()
        with signal_handlers_kept():
            ray.init(
                address="local",
                num_cpus=cpus,
                include_dashboard=False,
                log_to_driver=False,
                ignore_reinit_error=True,
            )
        logger.info(
            "started an embedded Ray with %d CPUs", cpus, extra={"action": "ray_local_start"}
        )
    return True


# --------------------------------------------------------------------------- evaluators


def chunk_stop(start: int, size: int, n: int, alone: frozenset[int] = frozenset()) -> int:
    """End of the chunk of rows that starts at ``start``: never one row unless it must be.

    The engine's results are bit-identical for any split of a batch into parts of at
    least two rows, but not for a part of one row: scipy's ``Rotation`` takes another
    code path for a single rotation, which changes poses in the last bit, and the
    simulation amplifies that. So a chunk is one row only when that row is in
    ``alone`` (the reference pipeline evaluated it alone) or the batch is one row; a
    chunk stops before a row of ``alone`` and never leaves a single row behind it.

    Args:
        start: first row of the chunk.
        size: wanted rows (≥ 1).
        n: rows in the batch.
        alone: rows to evaluate on their own.

    Returns:
        One past the chunk's last row.
    """
    if start in alone:
        return start + 1
    end = min((a for a in alone if a > start), default=n)
    stop = min(end, start + max(size, 2))
    if end - stop == 1:  # do not strand one row before ``end``
        stop = end
    return stop


@dataclass
class _Slot:
    index: int
    actor: ActorHandle
    ready: bool = False
    generation: int = 0


class EvaluatorPool:
    """N evaluator actors fed with bounded, guided chunks; dead actors are replaced.

    Every call (:meth:`evaluate`, :meth:`stability`) returns results in input order.
    An actor takes work once its ``ping()`` has answered; a replacement joins when it
    has started, and the chunks its predecessor held go to whichever actor is free.

    Args:
        scene: the scenario in the object store (every actor is built from it).
        space: the search space of the genomes.
        size: number of actors (each reserves one CPU).
        max_in_flight: chunks queued per actor (≥ 1; 2 hides the call latency).
        max_failures: actor deaths tolerated before :class:`TooManyFailuresError`.
        on_chunk: called after every chunk that came back.
    """

    def __init__(
        self,
        scene: SceneHandle,
        space: SearchSpaceName,
        size: int,
        *,
        max_in_flight: int = 2,
        max_failures: int = 8,
        on_chunk: Callable[[ChunkEvent], None] | None = None,
    ) -> None:
        if size < 1:
            raise ValueError(f"an evaluator pool needs at least 1 actor, got {size}")
        if max_in_flight < 1:
            raise ValueError(f"max_in_flight must be at least 1, got {max_in_flight}")
        self.scene = scene
        self.space = SearchSpaceName(space)
        self.max_in_flight = max_in_flight
        self.max_failures = max_failures
        self.on_chunk = on_chunk
        self.restarts = 0
        self.resubmitted = 0
        self.info: EvaluatorInfo | None = None
        self.scene_refs: set[str] = set()
        self._pings: dict[ray.ObjectRef, int] = {}
        self._chunks: dict[ray.ObjectRef, tuple[int, int, int]] = {}
        self._slots: list[_Slot] = []
        for i in range(size):
            slot = _Slot(index=i, actor=self._new_actor())
            self._slots.append(slot)
            self._pings[slot.actor.ping.remote()] = i

    def _new_actor(self) -> ActorHandle:
        return EvaluatorActor.remote(self.scene, self.space.value)

    @property
    def actors(self) -> tuple[ActorHandle, ...]:
        """The current actor of every slot."""
        return tuple(s.actor for s in self._slots)

    @property
    def size(self) -> int:
        """Number of slots."""
        return len(self._slots)

    def wait_ready(self, timeout: float = _STARTUP_TIMEOUT_S) -> EvaluatorInfo:
        """Wait until every actor answered (or ``timeout`` s passed and at least one did).

        Returns:
            The first actor's report (scene facts).

        Raises:
            ActorStartError: an actor failed to build its scene.
        """
        deadline = time.monotonic() + timeout
        while self._pings:
            remaining = deadline - time.monotonic()
            if self.info is not None and remaining <= 0:
                logger.warning(
                    "%d of %d evaluators not started after %.0f s; starting without them",
                    len(self._pings),
                    self.size,
                    timeout,
                    extra={"action": "evaluators_slow_start", "missing": len(self._pings)},
                )
                break
            wait_s = _WAIT_LOG_S if self.info is None else min(_WAIT_LOG_S, max(remaining, 0.0))
            ready, _ = ray.wait(list(self._pings), num_returns=1, timeout=wait_s)
            if not ready and self.info is None:
                logger.warning(
                    "no evaluator has started yet (are there free CPUs in the cluster?)",
                    extra={"action": "evaluators_waiting", "missing": len(self._pings)},
                )
            for ref in ready:
                self._on_ping(ref)
        if self.info is None:  # pragma: no cover - the loop only ends with one ready
            raise RuntimeError("no evaluator started")
        return self.info

    def _on_ping(self, ref: ray.ObjectRef) -> None:
        index = self._pings.pop(ref)
        slot = self._slots[index]
        try:
            info: EvaluatorInfo = ray.get(ref)
        except _ACTOR_LOST as exc:
            if isinstance(exc, RayActorError) and exc.actor_init_failed:
                raise ActorStartError(f"an evaluator actor could not start: {exc}") from exc
            self._replace(index, exc, [])
            return
        slot.ready = True
        self.scene_refs.add(info.scene_ref)
        if self.info is None:
            self.info = info
        logger.info(
            "evaluator %d ready (pid %d)",
            index,
            info.pid,
            extra={"action": "evaluator_ready", "slot": index, "pid": info.pid},
        )

    def _replace(self, index: int, exc: BaseException, retry: list[tuple[int, int]]) -> None:
        """Replace a dead actor; the chunks it held go back to ``retry``."""
        slot = self._slots[index]
        lost = [ref for ref, (s, _, _) in self._chunks.items() if s == index]
        for ref in lost:
            _, start, stop = self._chunks.pop(ref)
            retry.append((start, stop))
            self.resubmitted += stop - start
        self.restarts += 1
        logger.warning(
            "evaluator %d died (%s); replacing it, %d chunks to send again",
            index,
            type(exc).__name__,
            len(lost),
            extra={"action": "evaluator_replaced", "slot": index, "chunks": len(lost)},
        )
        if self.restarts > self.max_failures:
            raise TooManyFailuresError(
                f"{self.restarts} evaluator actors died in one job (limit {self.max_failures}); "
                f"the last error was: {exc}. Look at the Ray worker logs (out of memory? "
                "a crashing node?), or raise max_failures"
            ) from exc
        ray.kill(slot.actor, no_restart=True)
        slot.actor = self._new_actor()
        slot.ready = False
        slot.generation += 1
        self._pings[slot.actor.ping.remote()] = index

    def _map(
        self,
        n: int,
        submit: Callable[[ActorHandle, int, int], ray.ObjectRef],
        *,
        bounds: tuple[int, int],
        chunk_size: int | None,
        stage: str,
        batch: int,
        alone: frozenset[int] = frozenset(),
        poll: Callable[[], None] | None = None,
        on_rows: Callable[[int], None] | None = None,
    ) -> list[Any]:
        """Run ``submit`` over rows [0, n) in chunks; the results in row order."""
        if chunk_size is not None and chunk_size < 2:
            raise ValueError(
                f"chunk_size must be at least 2, got {chunk_size} (see chunk_stop: a "
                "one-row chunk takes another numerical path in the engine)"
            )
        results: dict[int, tuple[int, Any]] = {}
        retry: list[tuple[int, int]] = []
        cursor = 0
        done_rows = 0
        lo, hi = bounds
        last_poll = time.monotonic()

        def next_range() -> tuple[int, int]:
            nonlocal cursor
            if retry:
                return retry.pop(0)
            ready = max(1, sum(s.ready for s in self._slots))
            size = chunk_size or min(
                hi, max(lo, math.ceil((n - cursor) / (ready * self.max_in_flight)))
            )
            start, cursor = cursor, chunk_stop(cursor, size, n, alone)
            return start, cursor

        def fill() -> None:
            queued = self._queued()
            for slot in self._slots:
                while slot.ready and queued[slot.index] < self.max_in_flight:
                    if not retry and cursor >= n:
                        return
                    start, stop = next_range()
                    ref = submit(slot.actor, start, stop)
                    self._chunks[ref] = (slot.index, start, stop)
                    queued[slot.index] += 1

        fill()
        while cursor < n or retry or self._chunks:
            refs = list(self._chunks) + list(self._pings)
            if not refs:  # pragma: no cover - every slot is either ready or starting
                raise RuntimeError(f"{stage} batch {batch}: work left but no evaluator")
            ready, _ = ray.wait(refs, num_returns=1, timeout=_WAIT_LOG_S)
            if not ready:
                logger.warning(
                    "no chunk came back for %.0f s (%d in flight, %d evaluators starting)",
                    _WAIT_LOG_S,
                    len(self._chunks),
                    len(self._pings),
                    extra={"action": "evaluators_waiting", "stage": stage},
                )
                continue
            ref = ready[0]
            if ref in self._pings:
                self._on_ping(ref)
                fill()
                continue
            index, start, stop = self._chunks.pop(ref)
            try:
                value = ray.get(ref)
            except _ACTOR_LOST as exc:
                retry.append((start, stop))
                self.resubmitted += stop - start
                self._replace(index, exc, retry)
                fill()
                continue
            results[start] = (stop, value)
            done_rows += stop - start
            fill()
            if self.on_chunk is not None:
                self.on_chunk(
                    ChunkEvent(stage, batch, start, stop, index, self.actors, tuple(self._queued()))
                )
            if on_rows is not None:
                on_rows(done_rows)
            if poll is not None and time.monotonic() - last_poll >= _CANCEL_POLL_S:
                last_poll = time.monotonic()
                poll()
        ordered, expect = [], 0
        for start in sorted(results):
            stop, value = results[start]
            if start != expect:  # pragma: no cover - a bug in the bookkeeping above
                raise RuntimeError(f"rows {expect}..{start} of {stage} batch {batch} are missing")
            ordered.append(value)
            expect = stop
        if expect != n:  # pragma: no cover
            raise RuntimeError(f"{stage} batch {batch}: {expect} of {n} rows came back")
        return ordered

    def _queued(self) -> list[int]:
        counts = [0] * len(self._slots)
        for index, _, _ in self._chunks.values():
            counts[index] += 1
        return counts

    def evaluate(
        self, genomes: np.ndarray, *, batch: int = 0, chunk_size: int | None = None
    ) -> DropResults:
        """Evaluate genomes (n, d); results in input order.

        Args:
            genomes: the batch.
            batch: batch number (for the hook and the logs).
            chunk_size: genomes per chunk, ≥ 2 (None: guided, from 64 down to 4 as the
                batch drains, so that no actor idles long at the end of a batch).
        """
        genomes = np.ascontiguousarray(genomes, dtype=np.float64)
        parts = self._map(
            len(genomes),
            lambda actor, a, b: actor.evaluate.remote(genomes[a:b]),
            bounds=_SEARCH_CHUNK,
            chunk_size=chunk_size,
            stage="search",
            batch=batch,
        )
        return DropResults.concatenate(parts)

    def stability(
        self,
        position: np.ndarray,
        quat: np.ndarray,
        perturbations: Perturbations,
        *,
        poll: Callable[[], None] | None = None,
        on_rows: Callable[[int], None] | None = None,
    ) -> StabilityResults:
        """DR-test poses (n, 3), (n, 4) with their perturbations; results in input order.

        Args:
            position: final positions.
            quat: final orientations.
            perturbations: (n, M) axes and signs, drawn up front.
            poll: called about once a second (may raise :class:`JobCancelled`).
            on_rows: called with the number of poses done so far.
        """
        n, trials = perturbations.axis.shape
        if n == 0:
            empty = np.zeros(0)
            return StabilityResults(empty, empty, empty, np.zeros(0, bool), np.zeros((0, trials)))
        axis, sign = perturbations.axis, perturbations.sign
        parts = self._map(
            n,
            lambda actor, a, b: actor.stability.remote(
                position[a:b], quat[a:b], axis[a:b], sign[a:b]
            ),
            bounds=_DR_CHUNK,
            chunk_size=None,
            stage="dr",
            batch=-1,
            alone=frozenset({n - 1}) if n > 1 and n % _LOCAL_DR_CHUNK == 1 else frozenset(),
            poll=poll,
            on_rows=on_rows,
        )
        return StabilityResults.concatenate(parts)

    def close(self) -> None:
        """Kill every actor of the pool."""
        for slot in self._slots:
            ray.kill(slot.actor, no_restart=True)
        self._pings.clear()
        self._chunks.clear()


# --------------------------------------------------------------------------- archive


class _ArchiveLost(Exception):  # noqa: N818
    """The archive actor died; a new one was started on the checkpoint."""


class _ArchiveClient:
    """The job's archive actor, re-created on its checkpoint file when it dies."""

    def __init__(self, spec: ArchiveSpec, *, max_failures: int) -> None:
        self.spec = spec
        self.max_failures = max_failures
        self.restarts = 0
        # Pinned to the driver's node: the checkpoint file is where the driver is.
        self._node = ray.get_runtime_context().get_node_id()
        self.actor = self._start()

    def _start(self) -> ActorHandle:
        strategy = NodeAffinitySchedulingStrategy(node_id=self._node, soft=False)
        return ArchiveActor.options(scheduling_strategy=strategy).remote(self.spec)

    def submit(self, method: str, *args: object) -> ray.ObjectRef:
        return getattr(self.actor, method).remote(*args)

    def get(self, ref: ray.ObjectRef) -> Any:
        """The result of a call; a dead actor is re-created and ``_ArchiveLost`` raised."""
        try:
            return ray.get(ref)
        except _ACTOR_LOST as exc:
            if isinstance(exc, RayActorError) and exc.actor_init_failed:
                raise ActorStartError(f"the archive actor could not start: {exc}") from exc
            self.restarts += 1
            logger.warning(
                "archive actor died (%s); re-creating it on %s",
                type(exc).__name__,
                self.spec.checkpoint_path,
                extra={"action": "archive_replaced", "restarts": self.restarts},
            )
            if self.restarts > self.max_failures:
                raise TooManyFailuresError(
                    f"{self.restarts} archive actors died in one job (limit "
                    f"{self.max_failures}); the last error was: {exc}"
                ) from exc
            ray.kill(self.actor, no_restart=True)
            self.actor = self._start()
            raise _ArchiveLost from exc

    def call(self, method: str, *args: object) -> Any:
        return self.get(self.submit(method, *args))

    def close(self) -> None:
        ray.kill(self.actor, no_restart=True)


# --------------------------------------------------------------------------- the job


def run_job_on_ray(
    request: JobRequest,
    out_dir: Path,
    *,
    checkpoint_path: Path,
    num_evaluators: int | None = None,
    chunk_size: int | None = None,
    on_progress: Callable[[SearchProgress], None] | None = None,
    on_stage: StageFn | None = None,
    should_cancel: Callable[[], bool] | None = None,
    max_in_flight_per_actor: int = 2,
    checkpoint_every: int = DEFAULT_CHECKPOINT_EVERY,
    checkpoint_min_interval_s: float = DEFAULT_CHECKPOINT_MIN_INTERVAL_S,
    max_failures: int = 8,
    on_batch: Callable[[BatchEvent], None] | None = None,
    on_chunk: Callable[[ChunkEvent], None] | None = None,
) -> RayJobSummary:
    """Run a job on Ray and write its dataset to ``out_dir`` (Ray must be connected).

    Args:
        request: the job.
        out_dir: dataset folder (created when the files are written, not before).
        checkpoint_path: the archive actor's checkpoint (resumed if it exists and
            belongs to this job). Keep it out of ``out_dir``; it is left in place when
            the job ends, for the caller to delete once the dataset is catalogued.
        num_evaluators: evaluator actors (default: the cluster's CPUs).
        chunk_size: genomes per search chunk, ≥ 2 (None: guided, see
            :meth:`EvaluatorPool.evaluate`). No effect on the results.
        on_progress: called after every search batch. After an archive restart the
            evaluations go back to the last checkpoint.
        on_stage: called as ``(stage, done, total)`` during DR.
        should_cancel: polled between batches and during DR; True → a last checkpoint
            (during the search), then :class:`JobCancelled`.
        max_in_flight_per_actor: chunks queued on each evaluator.
        checkpoint_every: evaluations between two archive checkpoints.
        checkpoint_min_interval_s: seconds between two checkpoint starts, at least
            (caps the checkpoint rate on large clusters; see :class:`ArchiveSpec`).
        max_failures: deaths tolerated per kind of actor before :class:`TooManyFailuresError`.
        on_batch: called after every batch with the actors (monitoring, fault tests).
        on_chunk: called after every chunk that came back (monitoring, fault tests).

    Raises:
        JobCancelled: ``should_cancel()`` returned True; nothing was written.
        ActorStartError: an actor could not start (the scene does not build, or the
            checkpoint belongs to another job).
        TooManyFailuresError: actors kept dying.
        MeshError: a mesh of the scenario is missing or unusable.
        OSError: the dataset could not be written (no partial file is visible).
    """
    if not ray.is_initialized():
        raise RuntimeError(
            "Ray is not initialised: call placeit.workers.ray_runtime.connect() first "
            "(no address: an embedded local Ray; RAY_ADDRESS or an address: a cluster)"
        )
    if chunk_size is not None and chunk_size < 2:
        raise ValueError(f"chunk_size must be at least 2 genomes (or None), got {chunk_size}")
    optimizer_name, space_name = method_parts(request.method)
    _, dr_seed = job_seeds(request.seed)
    resolved = resolve_scenario(request.scenario, mesh_dir=request.mesh_dir)
    spec = resolved.spec
    size = num_evaluators or max(1, int(ray.cluster_resources().get("CPU", 1)))
    archive_spec = ArchiveSpec(
        optimizer=optimizer_name,
        genome_dim=_GENOME_DIM[space_name],
        measure_resolution=tuple(spec.measure_resolution),
        params=request.search,
        budget=request.budget,
        seed=request.seed,
        checkpoint_path=Path(checkpoint_path),
        checkpoint_every=checkpoint_every,
        checkpoint_min_interval_s=checkpoint_min_interval_s,
    )
    log_extra = {"scenario": spec.name, "method": request.method.value, "seed": request.seed}
    logger.info("job starting on %d evaluators", size, extra={"action": "job_start", **log_extra})

    def check_cancel() -> None:
        if should_cancel is not None and should_cancel():
            logger.info("job cancelled", extra={"action": "job_cancelled", **log_extra})
            raise JobCancelled(f"job {spec.name}/{request.method.value}/{request.seed} cancelled")

    scene = put_scene(resolved)
    archive = _ArchiveClient(archive_spec, max_failures=max_failures)
    pool = EvaluatorPool(
        scene,
        space_name,
        size,
        max_in_flight=max_in_flight_per_actor,
        max_failures=max_failures,
        on_chunk=on_chunk,
    )
    try:
        warm = archive.submit("warm_up")
        info = pool.wait_ready()
        if info.genome_dim != archive_spec.genome_dim:  # pragma: no cover - engine drift
            raise RuntimeError(
                f"the {space_name.value} space has {info.genome_dim} genes, the driver "
                f"expected {archive_spec.genome_dim}"
            )
        with contextlib.suppress(_ArchiveLost):  # a new actor resumes; no warm-up needed
            archive.get(warm)
        t0 = time.perf_counter()
        outcome, resumed_from = _search(
            archive, pool, chunk_size, check_cancel, on_progress, on_batch
        )
        search_s = time.perf_counter() - t0
        placements = _placements(request, outcome)
        t0 = time.perf_counter()
        stability = None
        if request.dr:
            check_cancel()
            drops = outcome.log.drops
            perturbations = draw_perturbations(
                np.random.default_rng(dr_seed), len(placements), spec.dr.trials
            )
            total = len(placements)
            stability = pool.stability(
                drops.final_pos[placements],
                drops.final_quat[placements],
                perturbations,
                poll=check_cancel,
                on_rows=(lambda done: on_stage("dr", done, total)) if on_stage else None,
            )
        dr_s = time.perf_counter() - t0
        check_cancel()
    finally:
        pool.close()
        archive.close()

    n = len(outcome.log)
    summary = RayJobSummary(
        **publish_outcome(
            request,
            resolved,
            out_dir,
            outcome,
            placements,
            stability,
            measure_box=info.measure_box,
            object_com=info.object_com,
            search_seconds=search_s,
            dr_seconds=dr_s,
            evaluations_here=n,
        ),
        evaluators=size,
        resumed_from=resumed_from,
        archive_restarts=archive.restarts,
        evaluator_restarts=pool.restarts,
        resubmitted_evaluations=pool.resubmitted,
        scene_ref=scene.ref.hex(),
    )
    logger.info(
        "job done: %d evaluations, %d placements",
        n,
        len(placements),
        extra={"action": "job_done", **log_extra, "evaluations": n},
    )
    return summary


def _placements(request: JobRequest, outcome: SearchOutcome) -> np.ndarray:
    """Eval indices of the dataset's placements, as the local pipeline chooses them."""
    if getattr(request, "all_successes", False):  # ``placeit sample``: every success
        return np.flatnonzero(outcome.log.drops.success)
    return outcome.optimizer_elites


def _search(
    archive: _ArchiveClient,
    pool: EvaluatorPool,
    chunk_size: int | None,
    check_cancel: Callable[[], None],
    on_progress: Callable[[SearchProgress], None] | None,
    on_batch: Callable[[BatchEvent], None] | None,
) -> tuple[SearchOutcome, int]:
    """Ask, evaluate on the pool, tell, until the budget is spent; (outcome, resumed_from)."""
    batch = 0
    while True:
        try:
            status: ArchiveStatus = archive.call("status")
            resumed_from = status.resumed_from
            while not status.done:
                try:
                    check_cancel()
                except JobCancelled:  # keep what was done for a later attempt
                    with contextlib.suppress(_ArchiveLost):
                        archive.call("checkpoint")
                    raise
                genomes = archive.call("ask")
                drops = pool.evaluate(genomes, batch=batch, chunk_size=chunk_size)
                progress: SearchProgress = archive.call("tell", drops)
                batch += 1
                if on_progress is not None:
                    on_progress(progress)
                if on_batch is not None:
                    on_batch(BatchEvent(batch - 1, progress, archive.actor, pool.actors))
                if progress.evaluations >= progress.budget:
                    break
            return archive.call("outcome"), resumed_from
        except _ArchiveLost:
            continue
