"""The Ray side of the job pipeline: an actor pool that evaluates, an actor that searches.

:class:`~placeit.workers.executors.RayExecutor` gives the pipeline
(:mod:`placeit.workers.pipeline`) its two seams from here:

- :class:`RayBackend` — the evaluation backend: :class:`EvaluatorPool`, N evaluator
  actors fed with bounded, guided chunks (at most ``max_in_flight`` queued on each,
  ``ray.wait`` on all), results reassembled in input order. A dead evaluator is
  replaced and the chunks it held are sent again (none is lost, none is counted
  twice: only the reassembled batch is returned).
- :class:`RaySearch` — the search handle: the job's archive actor, pinned to the
  driver's node (its checkpoint lives in the job's working folder there). A dead
  archive actor is re-created on the same checkpoint; a tell lost with it returns the
  new actor's (earlier) progress, so the pipeline's loop asks the lost batches again —
  the same batches, since the search is deterministic.

:func:`connect` is the one way this package attaches to Ray.
"""

from __future__ import annotations

import logging
import math
import os
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import ray
from ray.actor import ActorHandle
from ray.exceptions import ObjectLostError, RayActorError
from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

from placeit.datasets.publish import SceneFacts
from placeit.engine.drops import DropResults
from placeit.engine.grasping import GraspResults
from placeit.engine.scene import ResolvedScenario
from placeit.engine.search import SearchOutcome, SearchProgress
from placeit.engine.stability import Perturbations, StabilityResults
from placeit.schemas.search import SearchParams, SearchSpaceName
from placeit.workers.checkpoints import SearchSetup
from placeit.workers.deploy import DeployTask, EpisodeInputs
from placeit.workers.local import default_processes, split_rows
from placeit.workers.qdgp import GraspTask, PairTask, PlacementPairs
from placeit.workers.ray_actors import (
    ArchiveActor,
    EvaluatorActor,
    EvaluatorInfo,
    SceneHandle,
    put_scene,
)
from placeit.workers.signals import signal_handlers_kept

if TYPE_CHECKING:
    from placeit.engine.crosscheck import CrossCheckResults
    from placeit.engine.deploy.episode import EpisodeResults

__all__ = [
    "ActorStartError",
    "BatchEvent",
    "ChunkEvent",
    "EvaluatorPool",
    "RayBackend",
    "RaySearch",
    "TooManyFailuresError",
    "connect",
    "loaded",
    "new_archive_actor",
]

logger = logging.getLogger(__name__)

_ACTOR_LOST = (RayActorError, ObjectLostError)
_SEARCH_CHUNK = (4, 64)  # guided chunk bounds, evaluations
_DR_CHUNK = (2, 8)  # guided chunk bounds, placements
_WAIT_LOG_S = 30.0  # log when nothing came back for this long
_STARTUP_TIMEOUT_S = 120.0  # wait this long for all evaluators before starting without some


class TooManyFailuresError(RuntimeError):
    """Actors kept dying (more than ``max_failures``): look at the Ray worker logs."""


class ActorStartError(RuntimeError):
    """An actor failed in its constructor (bad scene, unusable checkpoint…): not retried."""


def connect(address: str | None = None, *, num_cpus: int | None = None) -> bool:
    """Attach this process to Ray (idempotent).

    Args:
        address: a cluster address (``ray://…``, ``host:port`` or ``auto``); None →
            ``RAY_ADDRESS``; neither → an embedded local Ray with one CPU per core,
            no dashboard, worker logs not streamed (a cluster started on this machine
            with ``ray start`` is used only when asked for, e.g. ``RAY_ADDRESS=auto``).
            Inside a ``ray job submit`` entrypoint ``RAY_ADDRESS`` is set, so this
            joins that cluster.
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


def cluster_cpus() -> int:
    """CPUs of the connected Ray cluster (at least 1)."""
    return max(1, int(ray.cluster_resources().get("CPU", 1)))


def cluster_nodes() -> int:
    """Alive nodes of the connected Ray cluster."""
    return sum(1 for n in ray.nodes() if n.get("Alive"))


# --------------------------------------------------------------------------- evaluators


@dataclass(frozen=True)
class ChunkEvent:
    """A chunk came back (the ``on_chunk`` hook; for monitoring and fault tests).

    Attributes:
        stage: ``"search"`` or ``"dr"``.
        batch: call number of the pool (0-based).
        start: first row of the chunk in its call.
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


@dataclass
class _Slot:
    index: int
    actor: ActorHandle
    ready: bool = False


def _new_evaluator(index: int) -> ActorHandle:
    """A new engine evaluator actor (for any slot)."""
    return EvaluatorActor.remote()


class EvaluatorPool:
    """N evaluator actors fed with bounded, guided chunks; dead actors are replaced.

    The actors outlive a job: :meth:`load` gives them a job's scene, :meth:`unload`
    takes it back, and the started pool waits for the next job (see
    :meth:`RayExecutor.prepare <placeit.workers.executors.RayExecutor.prepare>`). Every
    call (:meth:`map`) returns results in input order. An actor takes work once its
    scene is loaded; a replacement loads the current scene as it starts, and the chunks
    its predecessor held go to whichever actor is free.

    Args:
        size: number of actors (each reserves one CPU).
        max_in_flight: chunks queued per actor (≥ 1; 2 hides the call latency).
        max_failures: actor deaths tolerated per job before :class:`TooManyFailuresError`.
        new_actor: the actor of a slot, from the slot's index (also for a replacement;
            None: a new :class:`EvaluatorActor`). Anything with the actor's methods
            (``load``, ``unload``, ``ping``, ``call``) will do: the ceiling benchmark
            (``benchmarks/ray_ceiling.py``) puts evaluators there that cost nothing or
            only sleep, to measure the driver and the archive actor alone.
    """

    def __init__(
        self,
        size: int,
        *,
        max_in_flight: int = 2,
        max_failures: int = 8,
        new_actor: Callable[[int], ActorHandle] | None = None,
    ) -> None:
        if size < 1:
            raise ValueError(f"an evaluator pool needs at least 1 actor, got {size}")
        if max_in_flight < 1:
            raise ValueError(f"max_in_flight must be at least 1, got {max_in_flight}")
        self.max_in_flight = max_in_flight
        self.max_failures = max_failures
        self.scene: SceneHandle | None = None
        self.space = SearchSpaceName.NAIVE
        self.params = SearchParams()
        self.chunk_size: int | None = None
        self.on_chunk: Callable[[ChunkEvent], None] | None = None
        self.restarts = 0
        self.resubmitted = 0
        self.calls = 0
        self.info: EvaluatorInfo | None = None
        self.scene_refs: set[str] = set()
        self._pings: dict[ray.ObjectRef, int] = {}
        self._chunks: dict[ray.ObjectRef, tuple[int, int, int]] = {}
        self._slots: list[_Slot] = []
        self._new_actor = new_actor or _new_evaluator
        for i in range(size):
            slot = _Slot(index=i, actor=self._new_actor(i))
            self._slots.append(slot)
            self._pings[slot.actor.ping.remote()] = i

    def load(
        self,
        scene: SceneHandle,
        space: SearchSpaceName,
        params: SearchParams,
        *,
        chunk_size: int | None = None,
        on_chunk: Callable[[ChunkEvent], None] | None = None,
    ) -> None:
        """Give every actor a job's scene (it answers when built; see :meth:`wait_ready`).

        Args:
            scene: the scenario in the object store.
            space: the search space of the genomes.
            params: the job's search parameters (search-space options).
            chunk_size: rows per chunk (None: guided, from 64 down to 4 as a batch
                drains, so that no actor idles long at the end of a batch). No effect on
                results.
            on_chunk: called after every chunk that came back.
        """
        if chunk_size is not None and chunk_size < 1:
            raise ValueError(f"chunk_size must be at least 1 (or None), got {chunk_size}")
        self.scene, self.space, self.params = scene, SearchSpaceName(space), params
        self.chunk_size, self.on_chunk = chunk_size, on_chunk
        self.restarts = self.resubmitted = 0
        self.info = None
        self.scene_refs = set()
        self._pings.clear()
        for slot in self._slots:
            slot.ready = False
            self._pings[self._load(slot.actor)] = slot.index

    def _load(self, actor: ActorHandle) -> ray.ObjectRef:
        return actor.load.remote(self.scene, self.space.value, self.params)

    def unload(self) -> None:
        """Take the job's scene back from every actor; the actors stay up."""
        for slot in self._slots:
            slot.actor.unload.remote()
        self.scene = None
        self.on_chunk = None
        self._chunks.clear()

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
        except ray.exceptions.RayTaskError as exc:  # the scene does not build: not retried
            raise ActorStartError(f"an evaluator could not build the scene: {exc}") from exc
        slot.ready = self.scene is not None
        if info.scene_ref is not None:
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
        slot.actor = self._new_actor(index)
        slot.ready = False
        ref = self._load(slot.actor) if self.scene is not None else slot.actor.ping.remote()
        self._pings[ref] = index

    def _map(
        self,
        n: int,
        submit: Callable[[ActorHandle, int, int], ray.ObjectRef],
        *,
        bounds: tuple[int, int],
        stage: str,
    ) -> list[Any]:
        """Run ``submit`` over rows [0, n) in chunks; the results in row order."""
        batch = self.calls
        self.calls += 1
        results: dict[int, tuple[int, Any]] = {}
        retry: list[tuple[int, int]] = []
        cursor = 0
        lo, hi = bounds

        def next_range() -> tuple[int, int]:
            nonlocal cursor
            if retry:
                return retry.pop(0)
            ready = max(1, sum(s.ready for s in self._slots))
            size = self.chunk_size or min(
                hi, max(lo, math.ceil((n - cursor) / (ready * self.max_in_flight)))
            )
            start, cursor = cursor, min(n, cursor + size)
            return start, cursor

        def fill() -> None:
            # Breadth first: every ready actor gets a chunk before any gets a second, so
            # that a batch of fewer chunks than 2 × actors (540 genomes of CMA-MAE in
            # chunks of 4 are 135) keeps min(chunks, actors) of them busy, not half.
            queued = self._queued()
            for level in range(1, self.max_in_flight + 1):
                for slot in self._slots:
                    if slot.ready and queued[slot.index] < level:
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
                raise RuntimeError(f"{stage} call {batch}: work left but no evaluator")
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
            fill()
            if self.on_chunk is not None:
                self.on_chunk(
                    ChunkEvent(stage, batch, start, stop, index, self.actors, tuple(self._queued()))
                )
        ordered, expect = [], 0
        for start in sorted(results):
            stop, value = results[start]
            if start != expect:  # pragma: no cover - a bug in the bookkeeping above
                raise RuntimeError(f"rows {expect}..{start} of {stage} call {batch} are missing")
            ordered.append(value)
            expect = stop
        if expect != n:  # pragma: no cover
            raise RuntimeError(f"{stage} call {batch}: {expect} of {n} rows came back")
        return ordered

    def _queued(self) -> list[int]:
        counts = [0] * len(self._slots)
        for index, _, _ in self._chunks.values():
            counts[index] += 1
        return counts

    def map(self, method: str, n: int, *rows: Any, stage: str = "search") -> Any:
        """``method`` of the evaluators over chunks of the row-aligned ``rows``, in order.

        Args:
            method: an :class:`~placeit.workers.local.InProcessBackend` method.
            n: rows.
            rows: row-aligned arguments (arrays, or engine values with ``rows()``).
            stage: ``"search"`` (chunks of 4–64 rows) or another stage's name
                (simulations per row cost more: chunks of 2–8).
        """
        if n == 0:  # no row: the engine's own empty result, from any evaluator
            self.wait_ready()
            return ray.get(self._slots[0].actor.call.remote(method, *rows))
        parts = self._map(
            n,
            lambda actor, a, b: actor.call.remote(
                method, *(split_rows(r, np.arange(a, b)) for r in rows)
            ),
            bounds=_SEARCH_CHUNK if stage == "search" else _DR_CHUNK,
            stage=stage,
        )
        return type(parts[0]).concatenate(parts)

    def close(self) -> None:
        """Kill every actor of the pool."""
        for slot in self._slots:
            ray.kill(slot.actor, no_restart=True)
        self._pings.clear()
        self._chunks.clear()


class RayBackend:
    """The pipeline's evaluation backend on an :class:`EvaluatorPool`.

    Args:
        pool: the job's evaluator actors.
    """

    def __init__(self, pool: EvaluatorPool) -> None:
        self.pool = pool
        self.parallelism = pool.size

    def scene(self) -> SceneFacts:
        """Measure box and object COM (from the first evaluator that started)."""
        return self.pool.wait_ready().scene

    def evaluate(self, genomes: np.ndarray) -> DropResults:
        """Drop evaluations on the actors."""
        genomes = np.ascontiguousarray(genomes, dtype=np.float64)
        return self.pool.map("evaluate", len(genomes), genomes, stage="search")

    def stability(
        self, position: np.ndarray, quat: np.ndarray, perturbations: Perturbations
    ) -> StabilityResults:
        """DR tests on the actors."""
        return self.pool.map("stability", len(position), position, quat, perturbations, stage="dr")

    def crosscheck(
        self, position: np.ndarray, quat: np.ndarray, perturbations: Perturbations | None
    ) -> CrossCheckResults:
        """The second engine's check on the actors."""
        return self.pool.map(
            "crosscheck", len(position), position, quat, perturbations, stage="crosscheck"
        )

    def evaluate_grasps(self, task: GraspTask, genomes: np.ndarray) -> GraspResults:
        """Grasp evaluations on the actors (the task travels with each chunk)."""
        genomes = np.ascontiguousarray(genomes, dtype=np.float64)
        return self.pool.map("evaluate_grasps", len(genomes), task, genomes, stage="grasps")

    def validate_pairs(
        self, task: PairTask, place_row: np.ndarray, place_pos: np.ndarray, place_quat: np.ndarray
    ) -> PlacementPairs:
        """Grasp–place pair validation of placements on the actors."""
        return self.pool.map(
            "validate_pairs", len(place_row), task, place_row, place_pos, place_quat, stage="pairs"
        )

    def deploy_episodes(self, task: DeployTask, episodes: EpisodeInputs) -> EpisodeResults:
        """Pick-and-place episodes on the actors (the task travels with each chunk)."""
        return self.pool.map("deploy_episodes", len(episodes), task, episodes, stage="deploy")

    def stats(self) -> dict[str, Any]:
        """Evaluators, restarts, resubmissions, the scene object."""
        return {
            "evaluators": self.pool.size,
            "evaluator_restarts": self.pool.restarts,
            "resubmitted_evaluations": self.pool.resubmitted,
            "scene_ref": None if self.pool.scene is None else self.pool.scene.ref.hex(),
        }


@contextmanager
def loaded(
    pool: EvaluatorPool,
    resolved: ResolvedScenario,
    space: SearchSpaceName,
    params: SearchParams,
    *,
    chunk_size: int | None = None,
    on_chunk: Callable[[ChunkEvent], None] | None = None,
) -> Iterator[RayBackend]:
    """A job's backend on ``pool``: its scene loaded (put in the object store once).

    The scene is unloaded at the end; the pool's actors stay up for the next job.

    Raises:
        RuntimeError: Ray is not connected.
    """
    if not ray.is_initialized():
        raise RuntimeError(
            "Ray is not initialised: call placeit.workers.ray_driver.connect() first "
            "(no address: an embedded local Ray; RAY_ADDRESS or an address: a cluster)"
        )
    pool.load(put_scene(resolved), space, params, chunk_size=chunk_size, on_chunk=on_chunk)
    try:
        yield RayBackend(pool)
    finally:
        pool.unload()


# --------------------------------------------------------------------------- the search


@dataclass(frozen=True)
class BatchEvent:
    """A batch was told to the archive actor (the ``on_tell`` hook).

    Attributes:
        batch: tells so far (0-based, counting re-asked batches).
        progress: the search's progress after it. If the archive actor died before the
            batch was told, the new actor's progress: the evaluations it resumed from
            (the batches since its checkpoint are asked again).
        archive: the archive actor.
    """

    batch: int
    progress: SearchProgress
    archive: ActorHandle


class _ArchiveLost(Exception):  # noqa: N818
    """The archive actor died; a new one was started on the checkpoint."""


class RaySearch:
    """The pipeline's search handle: the job's archive actor, re-created when it dies.

    Args:
        setup: the search (and its checkpoint in the job's working folder).
        host: an idle archive actor on this node to open the search in (None: start
            one; its JIT warm-up runs while the evaluators start).
        max_failures: archive deaths tolerated before :class:`TooManyFailuresError`.
        on_tell: called after every tell (monitoring, fault tests).
    """

    def __init__(
        self,
        setup: SearchSetup,
        *,
        host: ActorHandle | None = None,
        max_failures: int = 8,
        on_tell: Callable[[BatchEvent], None] | None = None,
    ) -> None:
        self.setup = setup
        self.max_failures = max_failures
        self.on_tell = on_tell
        self.restarts = 0
        self.tells = 0
        self.actor = host if host is not None else new_archive_actor()
        self._opened = self.actor.open.remote(setup)

    def _get(self, ref: ray.ObjectRef) -> Any:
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
                self.setup.checkpoint_path,
                extra={"action": "archive_replaced", "restarts": self.restarts},
            )
            if self.restarts > self.max_failures:
                raise TooManyFailuresError(
                    f"{self.restarts} archive actors died in one job (limit "
                    f"{self.max_failures}); the last error was: {exc}"
                ) from exc
            ray.kill(self.actor, no_restart=True)
            self.actor = new_archive_actor()
            self._opened = self.actor.open.remote(self.setup)
            raise _ArchiveLost from exc

    def _remote(self, method: str, *args: object) -> ray.ObjectRef:
        return self.actor.call.remote(method, *args)

    def _call(self, method: str, *args: object) -> Any:
        """A call that is simply made again on the new actor if the old one died."""
        while True:
            try:
                self._get(self._opened)  # raises the search's own errors (a bad checkpoint)
                return self._get(self._remote(method, *args))
            except _ArchiveLost:
                continue

    def progress(self) -> SearchProgress:
        """Where the search stands (the actor's warm-up has finished by then)."""
        return self._call("progress")

    def ask(self) -> np.ndarray:
        """The next genomes."""
        return self._call("ask")

    def tell(self, results: DropResults) -> SearchProgress:
        """Tell the batch; if the actor died, the new one's progress (asked again)."""
        try:
            progress: SearchProgress = self._get(self._remote("tell", results))
        except _ArchiveLost:
            progress = self.progress()  # the batches since its checkpoint come again
        if self.on_tell is not None:
            self.on_tell(BatchEvent(self.tells, progress, self.actor))
        self.tells += 1
        return progress

    def outcome(self) -> SearchOutcome:
        """The result (the budget is spent)."""
        return self._call("outcome")

    def checkpoint(self) -> int:
        """A checkpoint now; its evaluations."""
        return self._call("checkpoint")

    def stats(self) -> dict[str, Any]:
        """Archive restarts and tells (re-asked batches included)."""
        return {
            "archive_restarts": self.restarts,
            "tells": self.tells,
            "checkpointed_at": self._call("checkpointed_at"),
        }

    def release(self) -> ActorHandle | None:
        """Close the job's search and hand the actor back (None if it is not reusable)."""
        if self.restarts:
            ray.kill(self.actor, no_restart=True)
            return None
        self.actor.close_search.remote()
        return self.actor


def new_archive_actor() -> ActorHandle:
    """An archive actor on this (the driver's) node: the checkpoints are where we are."""
    node = ray.get_runtime_context().get_node_id()
    strategy = NodeAffinitySchedulingStrategy(node_id=node, soft=False)
    actor = ArchiveActor.options(scheduling_strategy=strategy).remote()
    actor.warm_up.remote()  # JIT while the evaluators start
    return actor
