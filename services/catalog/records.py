"""Frozen value types returned and accepted by the catalogue.

Rows never leave the catalogue as ORM objects: callers get these immutable records,
detached from any session, so a job or dataset can be passed across threads, logged or
serialised without touching the database again. Mapping fields (``spec``, ``progress``,
``meta``, ``report``) are plain ``dict`` copies; the records themselves are frozen.
"""

from __future__ import annotations

import json
import re
import uuid
from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import datetime
from enum import StrEnum
from typing import Any, NamedTuple

_SHA256_HEX = re.compile(r"[0-9a-f]{64}")


def new_id() -> str:
    """Returns a new random identifier (uuid4, 32 lowercase hex characters)."""
    return uuid.uuid4().hex


def is_sha256_hex(value: str) -> bool:
    """Whether ``value`` is a lowercase hex sha256 digest (64 characters)."""
    return _SHA256_HEX.fullmatch(value) is not None


class JobStatus(StrEnum):
    """Lifecycle of a job (docs/design.md §6c, §7).

    ``queued → running → succeeded | failed | cancelled``; a running job whose attempt
    failed or whose lease expired goes back to ``queued`` while attempts remain.
    """

    QUEUED = "queued"
    RUNNING = "running"
    SUCCEEDED = "succeeded"
    FAILED = "failed"
    CANCELLED = "cancelled"

    @property
    def is_terminal(self) -> bool:
        """Whether the job has finished for good."""
        return self in _TERMINAL


_TERMINAL = frozenset({JobStatus.SUCCEEDED, JobStatus.FAILED, JobStatus.CANCELLED})


_ERROR_CODE = re.compile(r"^([a-z][a-z0-9_]*[a-z0-9]): ")
"""The code at the front of a job's ``last_error``."""


def _iso(value: datetime | None) -> str | None:
    return None if value is None else value.isoformat()


@dataclass(frozen=True, slots=True, kw_only=True)
class Job:
    """A job as stored in the catalogue at the moment it was read.

    The attempt number that fences a worker's writes is ``attempts`` of the ``Job`` that
    :meth:`placeit.catalog.queue.JobQueue.claim` returned.

    Attributes:
        id: Job id (uuid4 hex).
        owner: API key id of the submitter, or ``None`` for CLI/batch use.
        spec: The job spec (docs/design.md §6c).
        status: Current status.
        attempts: How many times the job has been claimed; the current fencing token.
        max_attempts: Claims allowed before the job fails (graceful requeues excepted).
        lease_owner: Worker id holding the lease while running.
        lease_expires_at: When the lease expires unless renewed (UTC).
        heartbeat_at: Last heartbeat (UTC).
        progress: Last reported progress (``evaluations``, ``budget``, ``coverage``, …).
        evaluations: Evaluations done so far (mirrors ``progress["evaluations"]``).
        budget: Evaluation budget.
        last_error: The last error reported by a worker or the reaper.
        cancel_requested: Whether a cancel was requested while running.
        checkpoint_path: Last checkpoint saved by a worker; a new attempt resumes from it.
        dataset_id: The dataset produced, once succeeded.
        idempotency_key: The submitter's idempotency key, if any.
        created_at: Submission time (UTC).
        started_at: First claim time (UTC).
        finished_at: Time it reached a terminal status (UTC).
        updated_at: Last write (UTC).
        requeues: Attempts handed back by a stopping worker
            (:meth:`~placeit.catalog.queue.JobQueue.requeue`); they do not count
            against ``max_attempts``.
    """

    id: str
    owner: str | None
    spec: dict[str, Any]
    status: JobStatus
    attempts: int
    max_attempts: int
    lease_owner: str | None
    lease_expires_at: datetime | None
    heartbeat_at: datetime | None
    progress: dict[str, Any]
    evaluations: int
    budget: int
    last_error: str | None
    cancel_requested: bool
    checkpoint_path: str | None
    dataset_id: str | None
    idempotency_key: str | None
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    updated_at: datetime
    requeues: int = 0

    @property
    def counted_attempts(self) -> int:
        """Attempts that count against ``max_attempts`` (claims minus graceful requeues)."""
        return self.attempts - self.requeues

    @property
    def error_code(self) -> str | None:
        """The code of ``last_error`` (``"<code>: <reason>"``, e.g. ``"mesh_error"``).

        ``None`` when there is no error, or for an error written without a code (a row
        from before codes were recorded).
        """
        match = _ERROR_CODE.match(self.last_error or "")
        return match.group(1) if match else None

    def as_dict(self) -> dict[str, Any]:
        """Returns a JSON-serialisable dict (ISO 8601 timestamps, status as a string).

        It carries at least the keys of ``placeit status --json`` (docs/design.md §6c):
        ``id, status, evaluations, budget, dataset_id``.
        """
        return {
            "id": self.id,
            "status": str(self.status),
            "evaluations": self.evaluations,
            "budget": self.budget,
            "dataset_id": self.dataset_id,
            "owner": self.owner,
            "spec": dict(self.spec),
            "attempts": self.attempts,
            "max_attempts": self.max_attempts,
            "requeues": self.requeues,
            "progress": dict(self.progress),
            "last_error": self.last_error,
            "cancel_requested": self.cancel_requested,
            "checkpoint_path": self.checkpoint_path,
            "lease_owner": self.lease_owner,
            "lease_expires_at": _iso(self.lease_expires_at),
            "heartbeat_at": _iso(self.heartbeat_at),
            "idempotency_key": self.idempotency_key,
            "created_at": _iso(self.created_at),
            "started_at": _iso(self.started_at),
            "finished_at": _iso(self.finished_at),
            "updated_at": _iso(self.updated_at),
        }


@dataclass(frozen=True, slots=True)
class HeartbeatResult:
    """What a worker learns from a heartbeat.

    Attributes:
        cancel_requested: A cancel was requested: stop, then call ``mark_cancelled``.
        lease_expires_at: The renewed lease expiry (UTC).
    """

    cancel_requested: bool
    lease_expires_at: datetime


@dataclass(frozen=True, slots=True, kw_only=True)
class DatasetFileRecord:
    """One file of a dataset, as written (after the atomic rename).

    Attributes:
        name: File name inside the dataset, e.g. ``"placements.parquet"``.
        path: Where the file is stored.
        rows: Row count.
        bytes: Size in bytes.
        sha256: Lowercase hex sha256 of the file's bytes.
        fingerprint: The file's stat identity (``dev:inode:size:mtime_ns:ctime_ns``,
            see :func:`placeit.datasets.catalogue.file_fingerprint`) when ``sha256``
            was taken, or ``None`` if unknown; while the file still has it, it was not
            written since.
    """

    name: str
    path: str
    rows: int
    bytes: int
    sha256: str
    fingerprint: str | None = None

    def __post_init__(self) -> None:
        if not self.name or "/" in self.name or "\\" in self.name:
            raise ValueError(f"dataset file name {self.name!r} must be a bare, non-empty name")
        if not self.path:
            raise ValueError(f"dataset file {self.name!r}: path must not be empty")
        if self.rows < 0 or self.bytes < 0:
            raise ValueError(f"dataset file {self.name!r}: rows and bytes must be >= 0")
        if not is_sha256_hex(self.sha256):
            raise ValueError(
                f"dataset file {self.name!r}: sha256 must be 64 lowercase hex characters "
                "(hashlib.sha256(data).hexdigest())"
            )


@dataclass(frozen=True, slots=True, kw_only=True)
class DatasetRecord:
    """A dataset to record when a job completes (see ``JobQueue.complete``).

    Attributes:
        path: The dataset's folder.
        files: Its files; at least one, names unique.
        meta: Free-form metadata (the Parquet ``placeit`` metadata, counts, …).
        id: Dataset id; a new uuid4 hex by default.
    """

    path: str
    files: tuple[DatasetFileRecord, ...]
    meta: dict[str, Any] = field(default_factory=dict)
    id: str = field(default_factory=new_id)

    def __post_init__(self) -> None:
        files = tuple(self.files)
        if not files:
            raise ValueError("a dataset needs at least one file")
        names = [f.name for f in files]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise ValueError(f"dataset file names must be unique; repeated: {duplicates}")
        if not self.path:
            raise ValueError("dataset path must not be empty")
        object.__setattr__(self, "files", files)
        object.__setattr__(self, "meta", json_object(self.meta, what="dataset meta"))


@dataclass(frozen=True, slots=True, kw_only=True)
class Dataset:
    """A catalogued dataset with its files.

    Attributes:
        id: Dataset id.
        job_id: The job that produced it.
        owner: Owner (copied from the job).
        path: The dataset's folder.
        meta: Metadata recorded at completion.
        created_at: When it was catalogued (UTC).
        files: Its files, sorted by name.
    """

    id: str
    job_id: str
    owner: str | None
    path: str
    meta: dict[str, Any]
    created_at: datetime
    files: tuple[DatasetFileRecord, ...]

    def file(self, name: str) -> DatasetFileRecord:
        """Returns the file called ``name``.

        Raises:
            KeyError: If the dataset has no such file (the message lists the names).
        """
        for f in self.files:
            if f.name == name:
                return f
        raise KeyError(f"dataset {self.id!r} has no file {name!r}; it has {self.file_names()}")

    def file_names(self) -> list[str]:
        """Names of the dataset's files."""
        return [f.name for f in self.files]


@dataclass(frozen=True, slots=True, kw_only=True)
class Mesh:
    """One owner's record of an uploaded mesh.

    Attributes:
        id: The owner's id of the mesh: random, 64 hex characters, not derived from the
            bytes (records from before revision 0003 keep the sha256 as their id).
        owner: The owner whose record this is.
        sha256: Hex sha256 of the file's bytes (the owner's own bytes: never shown as
            another tenant's).
        filename: The name this owner uploaded it with (display only, never a path).
        stored_path: This owner's file, ``<id>.<format>`` in the mesh store.
        format: File format, e.g. ``"obj"``.
        bytes: Size in bytes.
        report: The mesh report of this owner's upload (at its scale).
        created_at: This owner's upload time (UTC).
    """

    id: str
    owner: str | None
    sha256: str
    filename: str
    stored_path: str
    format: str
    bytes: int
    report: dict[str, Any]
    created_at: datetime


@dataclass(frozen=True, slots=True, kw_only=True)
class Scenario:
    """A stored scenario.

    Attributes:
        id: Scenario id (uuid4 hex).
        owner: Owner, or ``None`` for CLI use.
        name: Display name.
        spec: The scenario (docs/design.md §6b/§6c).
        created_at: Creation time (UTC).
    """

    id: str
    owner: str | None
    name: str
    spec: dict[str, Any]
    created_at: datetime


@dataclass(frozen=True, slots=True, kw_only=True)
class ApiKey:
    """An API key's public record (never the key or its hash).

    Attributes:
        id: Key id; this is the ``owner`` of what the key creates.
        name: Unique name.
        created_at: Creation time (UTC).
        revoked_at: Revocation time, or ``None`` while valid.
    """

    id: str
    name: str
    created_at: datetime
    revoked_at: datetime | None

    @property
    def revoked(self) -> bool:
        """Whether the key was revoked."""
        return self.revoked_at is not None


class CreatedApiKey(NamedTuple):
    """A newly created API key: unpacks as ``(key_id, key)``.

    Attributes:
        key_id: The key's id (its ``owner`` id).
        key: The plaintext key. Shown once; only its hash is stored.
    """

    key_id: str
    key: str


def json_object(value: Mapping[str, Any] | None, *, what: str) -> dict[str, Any]:
    """Validates and deep-copies a JSON object by a JSON round trip.

    The round trip is what the database stores, so the returned dict equals what a
    later read returns (tuples become lists, keys must be strings, no NaN/inf — which
    PostgreSQL's ``json`` type rejects).

    Args:
        value: The mapping, or ``None`` for an empty dict.
        what: What it is, for the error message.

    Returns:
        A new plain dict.

    Raises:
        TypeError: If ``value`` is not a mapping or is not JSON-serialisable.
        ValueError: If it holds NaN or infinity.
    """
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise TypeError(f"{what} must be a mapping (a JSON object), got {type(value).__name__}")
    try:
        text = json.dumps(dict(value), allow_nan=False)
    except TypeError as exc:
        raise TypeError(f"{what} is not JSON-serialisable: {exc}") from exc
    except ValueError as exc:
        raise ValueError(f"{what} holds NaN or infinity, which JSON cannot store: {exc}") from exc
    result: dict[str, Any] = json.loads(text)
    return result
