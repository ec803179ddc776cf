"""Search checkpoints: a small head file and an append-only log, written atomically.

A checkpoint of a :class:`~placeit.engine.search.Search` between two batches is

* the **head file** at the checkpoint path: ``MAGIC``, the header's length (8 bytes,
  little-endian), the header (a pickled dict: the writer's own keys — format, job
  identity … — plus ``evaluations``, ``head_bytes`` and the list of log segments), then
  :meth:`Search.head_state` (optimiser, archives, curve: a size that does not grow
  with the evaluations);
* the **log folder** beside it (``<name>.log/``): one file per checkpoint with the
  evaluation-log rows told since the previous one (:meth:`Search.log_rows`).

So a checkpoint writes O(rows since the last one), not O(all rows): a million-
evaluation job no longer rewrites its whole log every few thousand evaluations. Each
file is written to a temporary name, fsynced and renamed, the segment before the head
that lists it (with its size and sha256), so a process killed at any moment leaves the
previous checkpoint intact; segment files no head lists are deleted by the next write.
Only read checkpoints from the job's own data folder (pickle).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import pickle
import uuid
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from placeit.datasets.catalogue import remove_tree
from placeit.engine.search import Search

if TYPE_CHECKING:
    from placeit.workers.local import JobRequest

logger = logging.getLogger(__name__)

DEFAULT_CHECKPOINT_EVERY = 2000
"""Evaluations between two checkpoints of a local job."""

CHECKPOINT_FORMAT = "placeit.local-search/1"
"""The local executor's checkpoints (also the daemon's ``.format`` marker, so a job
requeued across an upgrade keeps its checkpoint). Head file + log since 2026-12-12,
told from the earlier one-pickle file by ``MAGIC``; both are read."""

MAGIC = b"PLACEIT-CKPT\n"


class CheckpointError(ValueError):
    """A checkpoint file that cannot be used, with the reason."""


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


@dataclass(frozen=True)
class PreparedCheckpoint:
    """A checkpoint serialised between two batches, ready to be written (any thread).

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


def read_checkpoint_header(path: Path) -> dict[str, Any]:
    """The header of the head file at ``path``.

    Raises:
        CheckpointError: the file is not a checkpoint head file, or is truncated.
        OSError: the file cannot be read.
    """
    data = Path(path).read_bytes()
    header: object = None
    start = len(MAGIC) + 8
    if data.startswith(MAGIC) and len(data) >= start:
        size = int.from_bytes(data[len(MAGIC) : start], "little")
        with contextlib.suppress(pickle.UnpicklingError, EOFError, AttributeError, ValueError):
            header = pickle.loads(data[start : start + size])
    if not isinstance(header, dict):
        raise CheckpointError(f"{path} is not a checkpoint")
    return header


def read_checkpoint(path: Path) -> tuple[dict[str, Any], Search, tuple[LogSegment, ...]]:
    """The header, the search and the log segments of the checkpoint at ``path``.

    Raises:
        CheckpointError: not a checkpoint, truncated, or a log segment is missing or
            does not match the head (delete the checkpoint to restart the search).
        OSError: a file cannot be read.
    """
    path = Path(path)
    data = path.read_bytes()
    header = read_checkpoint_header(path)
    size = int.from_bytes(data[len(MAGIC) : len(MAGIC) + 8], "little")
    head = data[len(MAGIC) + 8 + size :]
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


def remove_checkpoint(path: Path) -> None:
    """Delete the checkpoint at ``path``: head file, log folder, temporary files."""
    path = Path(path)
    remove_tree(path)
    remove_tree(log_folder(path))
    for stale in path.parent.glob(f".{path.name}.*.tmp"):
        stale.unlink(missing_ok=True)


def write_atomic(path: Path, parts: Sequence[bytes]) -> None:
    """Write ``parts`` in order to ``path``: temporary name, fsync, rename, fsync folder.

    Raises:
        OSError: the folder is not writable or the disk is full; nothing is left behind
            (an older file at ``path`` stays as it was).
    """
    path = Path(path).absolute()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    try:
        with tmp.open("wb") as fh:
            for part in parts:
                fh.write(part)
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


def request_fingerprint(request: JobRequest) -> str:
    """A sha256 over everything that determines a job's result (not where it runs)."""
    payload = {
        "scenario": request.scenario.model_dump(mode="json"),
        "method": str(request.method),
        "budget": request.budget,
        "seed": request.seed,
        "search": request.search.model_dump(mode="json"),
        "dr": request.dr,
        "all_successes": bool(getattr(request, "all_successes", False)),
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


class LocalCheckpoint:
    """The local executor's checkpoint of one job request (see the module docstring).

    Args:
        path: the head file (its log folder is ``<name>.log`` beside it).
        fingerprint: :func:`request_fingerprint` of the job's request.
    """

    def __init__(self, path: Path, fingerprint: str) -> None:
        self.path = Path(path)
        self.fingerprint = fingerprint
        self._segments: tuple[LogSegment, ...] = ()

    def load(self) -> Search | None:
        """The search saved here if it is a checkpoint of the same request.

        A missing file gives ``None``; an unreadable one, another format (e.g. the Ray
        runtime's) or another request's checkpoint is logged and ignored (``None``): the
        job then starts over, which is slower but correct.
        """
        if not self.path.is_file():
            return None
        try:
            search = self._read()
        except Exception as exc:  # a bad checkpoint must never fail the job
            logger.warning(
                "checkpoint ignored",
                extra={"action": "checkpoint_ignored", "path": str(self.path), "reason": str(exc)},
            )
            self._segments = ()
            return None
        return search

    def _read(self) -> Search:
        with self.path.open("rb") as fh:
            if fh.read(len(MAGIC)) != MAGIC:
                return self._read_v1()
        header = read_checkpoint_header(self.path)
        self._check(header)
        _, search, self._segments = read_checkpoint(self.path)
        return search

    def _read_v1(self) -> Search:
        """A ``placeit.local-search/1`` checkpoint: one pickle with the whole search."""
        data = pickle.loads(self.path.read_bytes())
        if not isinstance(data, dict):
            raise CheckpointError("not a local-executor checkpoint")
        self._check(data)
        self._segments = ()  # the next save writes the whole log as one segment
        return Search.from_state(data["search"])

    def _check(self, header: dict[str, Any]) -> None:
        if header.get("format") != CHECKPOINT_FORMAT:
            raise CheckpointError("not a local-executor checkpoint")
        if header.get("fingerprint") != self.fingerprint:
            raise CheckpointError("the checkpoint belongs to a different job request")

    def save(self, search: Search) -> int:
        """Write a checkpoint of ``search`` (between batches); bytes written.

        Raises:
            OSError: it could not be written (the previous one is intact).
        """
        header = {"format": CHECKPOINT_FORMAT, "fingerprint": self.fingerprint}
        prepared = prepare_checkpoint(search, header, self._segments)
        written = prepared.write(self.path)
        self._segments = prepared.segments
        return written


def checkpoint_evaluations(path: Path) -> int:
    """Evaluations held by the checkpoint at ``path`` (read from its header only).

    Raises:
        CheckpointError: not a checkpoint head file.
        OSError: the file cannot be read.
    """
    return int(read_checkpoint_header(path)["evaluations"])
