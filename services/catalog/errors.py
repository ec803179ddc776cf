"""Exceptions raised by the catalogue. Every error the REST API or CLI maps is here."""

from __future__ import annotations


class CatalogError(Exception):
    """Base class of every catalogue error."""


class NotFound(CatalogError, LookupError):  # noqa: N818 - the public name is the contract
    """A row does not exist, or exists but belongs to another owner.

    Attributes:
        kind: What was looked up (``"job"``, ``"mesh"``, ...).
        id: The identifier that was looked up.
    """

    kind = "object"

    def __init__(self, id: str) -> None:
        super().__init__(f"{self.kind} {id!r} not found")
        self.id = id


class JobNotFound(NotFound):
    """No job with this id is visible to the caller."""

    kind = "job"


class MeshNotFound(NotFound):
    """No mesh with this id (sha256) is visible to the caller."""

    kind = "mesh"


class ScenarioNotFound(NotFound):
    """No scenario with this id is visible to the caller."""

    kind = "scenario"


class DatasetNotFound(NotFound):
    """No dataset (or dataset file) with this id is visible to the caller."""

    kind = "dataset"


class ApiKeyNotFound(NotFound):
    """No API key with this id exists."""

    kind = "api key"


class StaleAttempt(CatalogError):  # noqa: N818 - the public name is the contract
    """A worker wrote with an attempt number that no longer owns the job.

    The job was requeued (lease expired), claimed again by another worker, cancelled or
    finished. The write was refused and nothing changed; the worker must stop working on
    this attempt and discard its results.

    Attributes:
        job_id: The job written to.
        attempt: The attempt number (fencing token) the worker presented.
        status: The job's status when the write was refused.
        current_attempt: The job's attempt counter when the write was refused.
    """

    def __init__(self, job_id: str, attempt: int, *, status: str, current_attempt: int) -> None:
        super().__init__(
            f"job {job_id!r}: attempt {attempt} is stale (job is {status!r} at attempt "
            f"{current_attempt}); the write was refused. Stop this attempt and discard its "
            "results — the job was requeued, re-claimed, cancelled or finished."
        )
        self.job_id = job_id
        self.attempt = attempt
        self.status = status
        self.current_attempt = current_attempt


class AlreadyExists(CatalogError):  # noqa: N818 - the public name is the contract
    """A unique name or id is already taken (e.g. an API key name)."""


class IdempotencyConflict(AlreadyExists):
    """An idempotency key was reused with a different job spec or budget.

    Attributes:
        job_id: The job that already holds the key.
    """

    def __init__(self, idempotency_key: str, job_id: str) -> None:
        super().__init__(
            f"idempotency key {idempotency_key!r} was already used for job {job_id!r} with a "
            "different spec or budget; use a new key for a different job"
        )
        self.job_id = job_id


class DatasetConflict(CatalogError):  # noqa: N818 - the public name is the contract
    """A dataset could not be recorded (duplicate id or file name); nothing was written."""


class InvalidApiKey(CatalogError):  # noqa: N818 - the public name is the contract
    """The presented API key is unknown or revoked."""


class CatalogUnavailable(CatalogError):  # noqa: N818 - the public name is the contract
    """The catalogue database cannot be reached now; the same call may work later.

    Refused or lost connections, a SQLite file that cannot be opened or stays locked
    past the busy timeout. The message names no host, path or credential.

    Attributes:
        reason: A short reason, e.g. ``"connection failed"``.
        retry_after_s: Seconds a client should wait before trying again.
    """

    retry_after_s = 5

    def __init__(self, reason: str) -> None:
        super().__init__(
            f"the catalogue database is unavailable ({reason}); try again in {self.retry_after_s} s"
        )
        self.reason = reason
