"""The checkpoint file format: head files, log segments and stage checkpoints.

A search checkpoint is a **head file** (``MAGIC``, the header's length as 8
little-endian bytes, the header — a pickled dict: format, version, stage, job
identity, ``evaluations``, ``head_bytes``, the list of log segments — then
:meth:`Search.head_state`) and a **log folder** (``<name>.log`` beside it) with one file
per checkpoint holding the evaluation-log rows told since the previous one. Every other
stage's checkpoint (:class:`StageCheckpoint`) is the same header followed by a pickled
payload. Every file is written to a temporary name, fsynced and renamed (a log segment
before the head that lists it). Only read checkpoints from the job's own data folder
(pickle).
"""

from __future__ import annotations

import contextlib
import hashlib
import pickle
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from placeit.datasets.catalogue import remove_tree
from placeit.engine.atomic_files import write_atomic
from placeit.engine.search import Search

# Its public names are re-exported by the package (placeit.workers.checkpoints).

CHECKPOINT_FORMAT = "placeit.job-checkpoint"
"""The ``format`` of every checkpoint file, whichever executor wrote it."""

CHECKPOINT_VERSION = 3
"""3: one format for every executor and stage (2026-12-16). Earlier checkpoints (the
local executor's ``placeit.local-search/1`` and the Ray runtime's
``placeit.archive-checkpoint``) are not read: a job requeued across that upgrade
starts its search over."""

MAGIC = b"PLACEIT-CKPT\n"


class CheckpointError(ValueError):
    """A checkpoint file that cannot be used, with the reason."""


class CheckpointMismatchError(CheckpointError):
    """The checkpoint belongs to another job (different scenario, method, seed, budget…)."""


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


def checkpoint_header(stage: str, identity: str) -> dict[str, Any]:
    """The header keys every checkpoint of ``stage`` of job ``identity`` starts with."""
    return {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "stage": stage,
        "job": identity,
    }


def check_header(path: Path, header: dict[str, Any], stage: str, identity: str) -> None:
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
        check_header(self.path, header, self.stage, self.identity)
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
            {**checkpoint_header(self.stage, self.identity), "payload_bytes": len(blob)},
            protocol=pickle.HIGHEST_PROTOCOL,
        )
        write_atomic(self.path, (MAGIC, len(header).to_bytes(8, "little"), header, blob))
        return len(MAGIC) + 8 + len(header) + len(blob)
