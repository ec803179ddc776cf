"""A job's stage checkpoints: one format, one identity, whichever executor wrote them.

A job (:mod:`placeit.workers.pipeline`) checkpoints each stage into its working folder
(``jobs/<job_id>/`` in the data folder):

* ``search.ckpt`` (+ ``search.ckpt.log/``) — the search stage, written by
  :class:`CheckpointedSearch`: a **head file** (``MAGIC``, the header's length as 8
  little-endian bytes, the header — a pickled dict: format, version, stage, job
  identity, ``evaluations``, ``head_bytes``, the list of log segments — then
  :meth:`Search.head_state`: optimiser, archives, curve) and a **log folder** with one
  file per checkpoint holding the evaluation-log rows told since the previous one. A
  checkpoint therefore writes O(rows since the last one), not O(all rows).
* ``<stage>.ckpt`` — every other stage (DR, …): a :class:`StageCheckpoint`, the same
  header followed by a pickled payload (the stage's results so far).

Every file is written to a temporary name, fsynced and renamed (a log segment before
the head that lists it, with its size and sha256), so a process killed at any moment
leaves the previous checkpoint intact. The header's ``job`` is :func:`job_identity` of
the job spec — what determines the job's result, not where it runs — so a job
checkpointed by the local executor resumes on Ray and the other way round, and a
checkpoint of another job is refused (:class:`CheckpointMismatchError`). Only read
checkpoints from the job's own data folder (pickle).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import pickle
import threading
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from placeit.datasets.catalogue import remove_tree
from placeit.engine.atomic_files import write_atomic
from placeit.engine.qd import MeasurementArchive, make_optimizer
from placeit.engine.search import Search, SearchOutcome, SearchProgress
from placeit.schemas.jobs import JobSpec
from placeit.schemas.search import OptimizerName, SearchParams

__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_VERSION",
    "DEFAULT_CHECKPOINT_EVERY",
    "DEFAULT_CHECKPOINT_MIN_INTERVAL_S",
    "MAGIC",
    "CheckpointError",
    "CheckpointMismatchError",
    "CheckpointedSearch",
    "LogSegment",
    "PreparedCheckpoint",
    "SearchSetup",
    "StageCheckpoint",
    "checkpoint_evaluations",
    "job_identity",
    "log_folder",
    "prepare_checkpoint",
    "read_checkpoint",
    "read_checkpoint_header",
    "remove_checkpoint",
    "verify_checkpoint",
    "warm_up_optimizers",
    "write_atomic",
]

logger = logging.getLogger(__name__)

CHECKPOINT_FORMAT = "placeit.job-checkpoint"
"""The ``format`` of every checkpoint file, whichever executor wrote it."""

CHECKPOINT_VERSION = 3
"""3: one format for every executor and stage (2026-12-16). Earlier checkpoints (the
local executor's ``placeit.local-search/1`` and the Ray runtime's
``placeit.archive-checkpoint``) are not read: a job requeued across that upgrade
starts its search over."""

DEFAULT_CHECKPOINT_EVERY = 2000
"""Evaluations between two checkpoints of a search (DESIGN.md §7)."""

DEFAULT_CHECKPOINT_MIN_INTERVAL_S = 2.0
"""Seconds between the starts of two search checkpoints, at least (our choice). On a
large cluster 2000 evaluations take a fraction of a second and checkpoints every 2000
evaluations would be disk-bound; this caps their rate. On one machine 2000
evaluations take longer than this and the rule changes nothing."""

MAGIC = b"PLACEIT-CKPT\n"


class CheckpointError(ValueError):
    """A checkpoint file that cannot be used, with the reason."""


class CheckpointMismatchError(CheckpointError):
    """The checkpoint belongs to another job (different scenario, method, seed, budget…)."""


def job_identity(spec: JobSpec) -> str:
    """A sha256 over everything that determines a job's result (not where it runs).

    Args:
        spec: A resolved job spec.

    Raises:
        ValueError: The spec is not resolved.
    """
    payload = spec.to_catalogue()
    for display_only in ("scenario_ref", "scenario_id", "max_attempts"):
        payload.pop(display_only, None)
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


# --------------------------------------------------------------------------- file format


@dataclass(frozen=True)
class LogSegment:
    """One file of a checkpoint's log folder: rows ``[start, stop)`` of the log."""

    file: str
    start: int
    stop: int
    size: int
    sha256: str


def log_folder(path: Path) -> Path:
    """The log folder of the checkpoint at ``path`` (``<name>.log`` beside it)."""
    path = Path(path)
    return path.with_name(path.name + ".log")


def _header(stage: str, identity: str) -> dict[str, Any]:
    return {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "stage": stage,
        "job": identity,
    }


def _check_header(path: Path, header: dict[str, Any], stage: str, identity: str) -> None:
    """Raises CheckpointMismatchError unless ``header`` is ``stage`` of job ``identity``."""
    if header.get("format") != CHECKPOINT_FORMAT or header.get("version") != CHECKPOINT_VERSION:
        raise CheckpointMismatchError(
            f"{path} is not a checkpoint of this version ({header.get('format')} "
            f"{header.get('version')}); delete it to restart the job's {stage} stage"
        )
    if header.get("stage") != stage:
        raise CheckpointMismatchError(
            f"{path} is the checkpoint of the {header.get('stage')} stage, not {stage}"
        )
    if header.get("job") != identity:
        raise CheckpointMismatchError(
            f"{path} is the checkpoint of another job ({header.get('job')}), not of "
            f"{identity}; delete it or give this job its own working folder"
        )


@dataclass(frozen=True)
class PreparedCheckpoint:
    """A search checkpoint serialised between two batches, ready to be written (any thread).

    Attributes:
        header: the head file's header (with ``evaluations``, ``segments``, ``head_bytes``).
        head: :meth:`Search.head_state`.
        rows: the new log segment's bytes (empty: no row since the last checkpoint).
        segments: every segment of this checkpoint, the new one last.
    """

    header: dict[str, Any]
    head: bytes
    rows: bytes
    segments: tuple[LogSegment, ...]

    @property
    def evaluations(self) -> int:
        """Evaluations this checkpoint holds."""
        return int(self.header["evaluations"])

    def write(self, path: Path) -> int:
        """Write the new segment, then the head file; prune unlisted segments.

        Returns:
            Bytes written.

        Raises:
            OSError: the folder is not writable or the disk is full (the previous
                checkpoint is left as it was).
        """
        path = Path(path).absolute()
        folder = log_folder(path)
        written = 0
        if self.rows:
            write_atomic(folder / self.segments[-1].file, (self.rows,))
            written += len(self.rows)
        header = pickle.dumps(self.header, protocol=pickle.HIGHEST_PROTOCOL)
        write_atomic(path, (MAGIC, len(header).to_bytes(8, "little"), header, self.head))
        written += len(MAGIC) + 8 + len(header) + len(self.head)
        keep = {s.file for s in self.segments}
        if folder.is_dir():
            for entry in folder.iterdir():
                if entry.name not in keep:
                    entry.unlink(missing_ok=True)
        return written


def prepare_checkpoint(
    search: Search, header: dict[str, Any], segments: Sequence[LogSegment]
) -> PreparedCheckpoint:
    """Serialise ``search`` (between batches) on top of the segments already written.

    Args:
        search: the search.
        header: the writer's own header keys (format, identity, …).
        segments: the segments of the previous checkpoint (empty for the first).

    Raises:
        RuntimeError: a batch is being evaluated (asked, not told).
        ValueError: the segments hold more rows than the search.
    """
    start = segments[-1].stop if segments else 0
    if start > search.evaluations:
        raise ValueError(f"segments end at row {start}, the search has {search.evaluations}")
    head = search.head_state()
    all_segments = tuple(segments)
    rows = b""
    if search.evaluations > start:
        rows = search.log_rows(start)
        all_segments += (
            LogSegment(
                file=f"{start:012d}-{search.evaluations:012d}.pkl",
                start=start,
                stop=search.evaluations,
                size=len(rows),
                sha256=hashlib.sha256(rows).hexdigest(),
            ),
        )
    full_header = {
        **header,
        "evaluations": search.evaluations,
        "head_bytes": len(head),
        "segments": [asdict(s) for s in all_segments],
    }
    return PreparedCheckpoint(full_header, head, rows, all_segments)


def _split_head_file(path: Path) -> tuple[dict[str, Any], bytes]:
    """The header and the bytes after it of a head file.

    Raises:
        CheckpointError: not a checkpoint head file.
        OSError: the file cannot be read.
    """
    data = Path(path).read_bytes()
    header: object = None
    start = len(MAGIC) + 8
    size = 0
    if data.startswith(MAGIC) and len(data) >= start:
        size = int.from_bytes(data[len(MAGIC) : start], "little")
        with contextlib.suppress(pickle.UnpicklingError, EOFError, AttributeError, ValueError):
            header = pickle.loads(data[start : start + size])
    if not isinstance(header, dict):
        raise CheckpointError(f"{path} is not a checkpoint")
    return header, data[start + size :]


def read_checkpoint_header(path: Path) -> dict[str, Any]:
    """The header of the checkpoint file at ``path``.

    Raises:
        CheckpointError: the file is not a checkpoint file, or is truncated.
        OSError: the file cannot be read.
    """
    return _split_head_file(path)[0]


def read_checkpoint(path: Path) -> tuple[dict[str, Any], Search, tuple[LogSegment, ...]]:
    """The header, the search and the log segments of the search checkpoint at ``path``.

    Raises:
        CheckpointError: not a checkpoint, truncated, or a log segment is missing or
            does not match the head (delete the checkpoint to restart the search).
        OSError: a file cannot be read.
    """
    path = Path(path)
    header, head = _split_head_file(path)
    if "segments" not in header or len(head) != header.get("head_bytes"):
        raise CheckpointError(
            f"{path} is truncated ({len(head)} of {header.get('head_bytes')} head bytes)"
        )
    segments = tuple(LogSegment(**s) for s in header["segments"])
    folder = log_folder(path)
    blobs = []
    for segment in segments:
        file = folder / segment.file
        blob = file.read_bytes() if file.is_file() else b""
        if len(blob) != segment.size or hashlib.sha256(blob).hexdigest() != segment.sha256:
            raise CheckpointError(f"{file} is missing or does not match {path}")
        blobs.append(blob)
    try:
        search = Search.from_parts(head, blobs)
    except (ValueError, KeyError, pickle.UnpicklingError, EOFError) as exc:
        raise CheckpointError(f"{path} cannot be restored: {exc}") from exc
    return header, search, segments


def verify_checkpoint(path: Path) -> int:
    """Check a search checkpoint's head and log segments (sizes, sha256) without loading it.

    Returns:
        The evaluations it holds.

    Raises:
        CheckpointError: not a checkpoint, truncated, or a segment is missing or damaged.
        OSError: a file cannot be read.
    """
    path = Path(path)
    header, head = _split_head_file(path)
    if "segments" not in header or len(head) != header.get("head_bytes"):
        raise CheckpointError(f"{path} is truncated")
    for segment in (LogSegment(**s) for s in header["segments"]):
        file = log_folder(path) / segment.file
        if not file.is_file() or file.stat().st_size != segment.size:
            raise CheckpointError(f"{file} is missing or does not match {path}")
        digest = hashlib.sha256()
        with file.open("rb") as fh:
            while block := fh.read(1 << 20):
                digest.update(block)
        if digest.hexdigest() != segment.sha256:
            raise CheckpointError(f"{file} is damaged (sha256 differs from {path})")
    return int(header["evaluations"])


def checkpoint_evaluations(path: Path) -> int:
    """Evaluations held by the search checkpoint at ``path`` (read from its header only).

    Raises:
        CheckpointError: not a checkpoint head file.
        OSError: the file cannot be read.
    """
    return int(read_checkpoint_header(path)["evaluations"])


def remove_checkpoint(path: Path) -> None:
    """Delete the checkpoint at ``path``: head file, log folder, temporary files."""
    path = Path(path)
    remove_tree(path)
    remove_tree(log_folder(path))
    for stale in path.parent.glob(f".{path.name}.*.tmp"):
        stale.unlink(missing_ok=True)


# --------------------------------------------------------------------------- other stages


class StageCheckpoint:
    """The checkpoint of one non-search stage of a job: a header and a pickled payload.

    Args:
        path: the file (``<work_dir>/<stage>.ckpt``).
        stage: the stage's name (``"dr"``, …).
        identity: :func:`job_identity` of the job.
    """

    def __init__(self, path: Path, stage: str, identity: str) -> None:
        self.path = Path(path)
        self.stage = stage
        self.identity = identity

    def load(self) -> Any:
        """The payload saved here, or ``None`` when there is no checkpoint yet.

        Raises:
            CheckpointMismatchError: the file belongs to another job or stage.
            CheckpointError: the file is not a readable checkpoint (delete it).
        """
        if not self.path.is_file():
            return None
        header, payload = _split_head_file(self.path)
        _check_header(self.path, header, self.stage, self.identity)
        if len(payload) != header.get("payload_bytes"):
            raise CheckpointError(f"{self.path} is truncated; delete it to redo the stage")
        try:
            return pickle.loads(payload)
        except (pickle.UnpicklingError, EOFError, AttributeError, ValueError) as exc:
            raise CheckpointError(f"{self.path} cannot be restored: {exc}") from exc

    def save(self, payload: Any) -> int:
        """Write ``payload`` atomically; bytes written.

        Raises:
            OSError: it could not be written (the previous one is intact).
        """
        blob = pickle.dumps(payload, protocol=pickle.HIGHEST_PROTOCOL)
        header = pickle.dumps(
            {**_header(self.stage, self.identity), "payload_bytes": len(blob)},
            protocol=pickle.HIGHEST_PROTOCOL,
        )
        write_atomic(self.path, (MAGIC, len(header).to_bytes(8, "little"), header, blob))
        return len(MAGIC) + 8 + len(header) + len(blob)


# --------------------------------------------------------------------------- the search stage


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
        _check_header(path, header, self.setup.stage, self.setup.identity)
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
        header = _header(self.setup.stage, self.setup.identity)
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
