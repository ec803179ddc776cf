"""The checkpointed search: a job's :class:`Search` that checkpoints and resumes itself."""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from placeit.engine.qd import MeasurementArchive, make_optimizer
from placeit.engine.search import Search, SearchOutcome, SearchProgress
from placeit.schemas.search import OptimizerName, SearchParams
from placeit.workers.checkpoints.format import (
    CheckpointMismatchError,
    LogSegment,
    PreparedCheckpoint,
    check_header,
    checkpoint_header,
    prepare_checkpoint,
    read_checkpoint,
)

__all__ = [
    "DEFAULT_CHECKPOINT_EVERY",
    "DEFAULT_CHECKPOINT_MIN_INTERVAL_S",
    "CheckpointedSearch",
    "SearchSetup",
    "warm_up_optimizers",
]

logger = logging.getLogger(__name__)

DEFAULT_CHECKPOINT_EVERY = 2000
"""Evaluations between two checkpoints of a search (docs/design.md §7)."""

DEFAULT_CHECKPOINT_MIN_INTERVAL_S = 2.0
"""Seconds between the starts of two search checkpoints, at least (our choice). On a
large cluster 2000 evaluations take a fraction of a second and checkpoints every 2000
evaluations would be disk-bound; this caps their rate. On one machine 2000
evaluations take longer than this and the rule changes nothing."""


@dataclass(frozen=True)
class SearchSetup:
    """Everything needed to build — or resume — one search of a job.

    Plain data, so it travels to a Ray actor as it is.

    Attributes:
        stage: the stage's name (``"search"``; the checkpoint header says it).
        identity: :func:`job_identity` of the job.
        optimizer: the optimiser.
        genome_dim: genome length of the search space.
        measure_resolution: cells per measure dimension.
        params: optimiser hyper-parameters.
        budget: evaluations.
        seed: the stage's seed (a child of the job seed, see
            :func:`placeit.workers.pipeline.stage_seed`).
        checkpoint_path: where the checkpoint lives (None: no checkpoint at all).
        checkpoint_every: evaluations between checkpoints (≥ 1).
        checkpoint_min_interval_s: seconds between the starts of two checkpoints, at
            least (≥ 0).
        f_min: the measurement archive's QD-score offset (None: the archive's default;
            the grasp search passes its own).
    """

    stage: str
    identity: str
    optimizer: OptimizerName
    genome_dim: int
    measure_resolution: tuple[int, ...]
    params: SearchParams
    budget: int
    seed: np.random.SeedSequence
    checkpoint_path: Path | None
    checkpoint_every: int = DEFAULT_CHECKPOINT_EVERY
    checkpoint_min_interval_s: float = DEFAULT_CHECKPOINT_MIN_INTERVAL_S
    f_min: float | None = None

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

    def fresh(self) -> Search:
        """A new search (nothing evaluated)."""
        optimizer = make_optimizer(
            self.optimizer,
            self.genome_dim,
            len(self.measure_resolution),
            self.measure_resolution,
            self.params,
            self.seed,
        )
        dim = len(self.measure_resolution)
        archive = (
            MeasurementArchive(self.measure_resolution, dim)
            if self.f_min is None
            else MeasurementArchive(self.measure_resolution, dim, f_min=self.f_min)
        )
        return Search(optimizer, archive, self.budget)


class CheckpointedSearch:
    """A job's :class:`Search` that checkpoints itself and resumes from its checkpoint.

    The search handle of the pipeline (ask / tell / progress / outcome / checkpoint):
    used in-process by the local executors and, as :class:`ArchiveActor
    <placeit.workers.ray_actors.ArchiveActor>`, by the Ray executor.

    After a tell, once ``checkpoint_every`` evaluations have passed since the last
    checkpoint (and at least ``checkpoint_min_interval_s`` since it started), the
    search's state is serialised (in the caller's thread: the state between two
    batches) and written by a background thread while the search goes on: the files on
    disk always form one complete checkpoint. While a write is in progress no other
    starts (the next tell tries again), so checkpoints never queue up behind a slow
    disk; the work lost with the process is at most ``checkpoint_every`` evaluations
    (or the minimum interval's worth) plus those told during one write. The last
    checkpoint (budget spent) and :meth:`checkpoint` are written before they return. A
    failed write is raised by the next tell, before that tell records anything. A
    resumed search asks the lost batches again, identically.

    Args:
        setup: the search and its checkpoint path.

    Raises:
        CheckpointMismatchError: the file at the checkpoint path is a checkpoint of
            another job or stage (delete it or use another working folder).
        CheckpointError: the file is not a readable checkpoint (delete it).
    """

    def __init__(self, setup: SearchSetup) -> None:
        self.setup = setup
        self._path = None if setup.checkpoint_path is None else Path(setup.checkpoint_path)
        self._lock = threading.Lock()
        self._writer: threading.Thread | None = None
        self._segments: tuple[LogSegment, ...] = ()  # the log files of the last checkpoint
        self._write_error: BaseException | None = None
        self._checkpointed_at: int | None = None  # last checkpoint on disk
        self._scheduled_at: int | None = None  # last checkpoint serialised
        self._started: float | None = None  # time.monotonic() when it was
        self.resumed_from = 0
        if self._path is not None:
            self._path = self._path.absolute()
            for stale in self._path.parent.glob(f".{self._path.name}.*.tmp"):
                stale.unlink(missing_ok=True)  # a write cut short by a killed process
        if self._path is not None and self._path.exists():
            self._search = self._load(self._path)
            self.resumed_from = self._search.evaluations
            self._checkpointed_at = self._scheduled_at = self._search.evaluations
            logger.info(
                "search resumed from %s at %d evaluations",
                self._path,
                self.resumed_from,
                extra={
                    "action": "search_resumed",
                    "stage": setup.stage,
                    "evaluations": self.resumed_from,
                },
            )
        else:
            self._search = setup.fresh()

    def _load(self, path: Path) -> Search:
        header, search, self._segments = read_checkpoint(path)
        check_header(path, header, self.setup.stage, self.setup.identity)
        if search.budget != self.setup.budget:  # pragma: no cover - the identity covers it
            raise CheckpointMismatchError(f"{path} has budget {search.budget}")
        return search

    def progress(self) -> SearchProgress:
        """Where the search stands."""
        return self._search.progress()

    def ask(self) -> np.ndarray:
        """The next genomes (n, d) to evaluate (see :meth:`Search.ask`)."""
        return self._search.ask()

    def tell(self, results: Any) -> SearchProgress:
        """Record the outcomes of the last ask, in order; checkpoint when due.

        Raises:
            OSError: the previous checkpoint could not be written.
        """
        self._raise_write_error()
        progress = self._search.tell(results)
        if self._path is not None:
            if self._search.done:
                self.checkpoint()
            elif self._due():
                self._start_write()
        return progress

    def outcome(self) -> SearchOutcome:
        """The search's result (once the budget is spent).

        Raises:
            RuntimeError: the budget is not spent yet.
        """
        if not self._search.done:
            raise RuntimeError(
                f"outcome() after {self._search.evaluations} of {self._search.budget} "
                "evaluations: spend the budget first"
            )
        return self._search.outcome()

    def checkpoint(self) -> int:
        """Write the checkpoint now (between batches) and wait for it; its evaluations.

        Without a checkpoint path this does nothing.

        Raises:
            OSError: this or the previous checkpoint could not be written.
        """
        if self._path is not None:
            self._start_write()
            self._join_writer()
            self._raise_write_error()
        return self._search.evaluations

    def stats(self) -> dict[str, Any]:
        """What the job summary says about the search: its last checkpoint."""
        return {"checkpointed_at": self.checkpointed_at()}

    def checkpointed_at(self) -> int | None:
        """Evaluations in the last checkpoint written or read (None: none yet)."""
        with self._lock:
            return self._checkpointed_at

    def _due(self) -> bool:
        setup = self.setup
        if self._search.evaluations - (self._scheduled_at or 0) < setup.checkpoint_every:
            return False
        if self._writer is not None and self._writer.is_alive():
            return False
        since = None if self._started is None else time.monotonic() - self._started
        return since is None or since >= setup.checkpoint_min_interval_s

    def _start_write(self) -> None:
        self._join_writer()
        self._raise_write_error()
        t0 = time.perf_counter()
        header = checkpoint_header(self.setup.stage, self.setup.identity)
        prepared = prepare_checkpoint(self._search, header, self._segments)
        self._scheduled_at, self._started = prepared.evaluations, time.monotonic()
        self._writer = threading.Thread(
            target=self._write, args=(prepared, t0), name="checkpoint-writer", daemon=True
        )
        self._writer.start()

    def _write(self, prepared: PreparedCheckpoint, t0: float) -> None:
        path = self._path
        if path is None:  # pragma: no cover - only started with a path
            return
        try:
            size = prepared.write(path)
        except BaseException as exc:  # raised in the caller's thread by the next call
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
            extra={
                "action": "checkpoint_write",
                "stage": self.setup.stage,
                "evaluations": at,
                "bytes": size,
            },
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


def warm_up_optimizers() -> float:
    """Compile pyribs' CMA-ES (numba) code in this process on a throwaway search; seconds.

    The JIT compilation takes seconds of CPU in each new process; a Ray archive actor
    does it while the evaluators start (or once, when it is kept warm between jobs), so
    a search does not wait for it. No job's optimiser or random stream is touched.
    """
    from placeit.engine.drops import MEASURE_DIM, DropResults
    from placeit.schemas.enums import Status, status_code

    t0 = time.perf_counter()
    params = SearchParams(n_emitters=1, emitter_batch=4)
    scratch = Search(
        make_optimizer(OptimizerName.CMA_MAE, 6, MEASURE_DIM, 1, params, np.random.SeedSequence(0)),
        MeasurementArchive(1, MEASURE_DIM),
        budget=8,
    )
    while not scratch.done:
        n = len(scratch.ask())
        nan = np.full(n, np.nan)
        scratch.tell(
            DropResults(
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
        )
    return time.perf_counter() - t0
