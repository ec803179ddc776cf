"""SQLAlchemy 2 declarative tables of the catalogue (the job queue and source of truth).

Portable across SQLite and PostgreSQL: ``JSON``, ``String``, ``BigInteger`` and a
UTC-only timestamp type; the job status is a non-native enum (``VARCHAR`` + ``CHECK``),
so no ``CREATE TYPE`` is needed on PostgreSQL. ``migrations/versions`` must match this
module exactly; ``tests/catalog`` checks it with Alembic's autogenerate comparison.

Ownership: ``owner`` columns hold an API key id, or ``NULL`` for CLI/batch use. They
are deliberately not foreign keys, so the queue works without the auth subsystem; the
REST layer only ever passes ids of verified keys.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    CheckConstraint,
    DateTime,
    Dialect,
    Enum,
    ForeignKey,
    Index,
    Integer,
    MetaData,
    String,
    Table,
    Text,
    UniqueConstraint,
    text,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column
from sqlalchemy.types import TypeDecorator

from placeit.catalog.clock import as_utc, utcnow
from placeit.catalog.records import JobStatus

NAMING_CONVENTION = {
    "ix": "ix_%(table_name)s_%(column_0_N_name)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}
"""Deterministic constraint names, so later migrations can address them on both databases."""

ID_LENGTH = 64
"""Length of id columns: uuid4 hex (32) and sha256 hex (64) both fit."""

PATH_LENGTH = 1024
NAME_LENGTH = 255
FINGERPRINT_LENGTH = 128
"""``dev:inode:size:mtime_ns:ctime_ns`` of a file when its sha256 was taken."""


class UTCDateTime(TypeDecorator[datetime]):
    """A timezone-aware UTC timestamp on every backend.

    PostgreSQL stores ``timestamptz``. SQLite has no timestamp type: SQLAlchemy stores
    ISO text and drops the zone, so this type normalises to UTC, stores the naive UTC
    text (fixed-width, so ``<``/``>`` in SQL compare correctly) and re-attaches UTC on
    the way out. Naive datetimes are refused rather than guessed.
    """

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        """Converts to UTC; naive UTC for SQLite."""
        if value is None:
            return None
        utc = as_utc(value)
        return utc.replace(tzinfo=None) if dialect.name == "sqlite" else utc

    def process_result_value(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        """Returns an aware UTC datetime."""
        if value is None:
            return None
        if value.tzinfo is None:
            return value.replace(tzinfo=UTC)
        return as_utc(value)


JOB_STATUS = Enum(
    JobStatus,
    name="job_status",
    native_enum=False,
    create_constraint=True,
    length=16,
    values_callable=lambda enum: [member.value for member in enum],
    validate_strings=True,
)
"""The status column type: ``VARCHAR(16)`` with a ``CHECK`` of the allowed values."""


class Base(DeclarativeBase):
    """Declarative base of the catalogue tables."""

    metadata = MetaData(naming_convention=NAMING_CONVENTION)
    type_annotation_map = {datetime: UTCDateTime(), dict[str, Any]: JSON()}  # noqa: RUF012


class ApiKeyRow(Base):
    """An API key: only the sha256 of the key is stored, never the key."""

    __tablename__ = "api_keys"

    id: Mapped[str] = mapped_column(String(ID_LENGTH), primary_key=True)
    name: Mapped[str] = mapped_column(String(NAME_LENGTH), unique=True)
    key_hash: Mapped[str] = mapped_column(String(64), unique=True)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    revoked_at: Mapped[datetime | None]


class MeshRow(Base):
    """The bytes of an uploaded mesh, stored once: content-addressed by their sha256.

    Internal only: nothing of it but ``format`` and ``bytes`` is ever shown, and only
    through an owner's record (:class:`MeshOwnerRow`). ``stored_path`` is the first
    stored copy; later uploads of the same bytes are hard links of it.
    """

    __tablename__ = "meshes"

    id: Mapped[str] = mapped_column(String(ID_LENGTH), primary_key=True)
    stored_path: Mapped[str] = mapped_column(String(PATH_LENGTH))
    format: Mapped[str] = mapped_column(String(32))
    bytes: Mapped[int] = mapped_column(BigInteger)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)

    __table_args__ = (CheckConstraint("bytes >= 0", name="bytes_nonnegative"),)


class MeshOwnerRow(Base):
    """One owner's record of an uploaded mesh: its id, name, file, report and time.

    Everyone who uploads the same bytes (``mesh_id``: their sha256) gets a record of
    their own here, and sees only it: ``upload_id`` is a random id (64 hex characters,
    the form of a sha256, but not derived from the bytes), so an id tells nothing
    about the content and no tenant can learn that another holds the same file.
    ``stored_path`` is the owner's own file, named by ``upload_id`` (a hard link of the
    stored bytes). Records migrated from before revision 0003 keep the sha256 as their
    ``upload_id``, so their existing scenarios and jobs still resolve.
    """

    __tablename__ = "mesh_owners"

    mesh_id: Mapped[str] = mapped_column(
        String(ID_LENGTH), ForeignKey("meshes.id", ondelete="CASCADE"), primary_key=True
    )
    owner: Mapped[str] = mapped_column(String(ID_LENGTH), primary_key=True)
    upload_id: Mapped[str] = mapped_column(String(ID_LENGTH))
    filename: Mapped[str] = mapped_column(String(NAME_LENGTH))
    stored_path: Mapped[str] = mapped_column(String(PATH_LENGTH))
    report: Mapped[dict[str, Any]] = mapped_column(default=dict)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)

    __table_args__ = (Index("uq_mesh_owners_owner_upload_id", "owner", "upload_id", unique=True),)


class ScenarioRow(Base):
    """A scenario created through the API or CLI."""

    __tablename__ = "scenarios"

    id: Mapped[str] = mapped_column(String(ID_LENGTH), primary_key=True)
    owner: Mapped[str | None] = mapped_column(String(ID_LENGTH), index=True)
    name: Mapped[str] = mapped_column(String(NAME_LENGTH))
    spec: Mapped[dict[str, Any]]
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class JobRow(Base):
    """A job: the queue entry, its lease and its progress (docs/design.md §7).

    ``attempts`` is the fencing token: every worker write is an
    ``UPDATE … WHERE id = ? AND attempts = ? AND status = 'running'``. ``requeues``
    counts the attempts handed back gracefully (a worker stopping); they do not use up
    ``max_attempts``: a job is out of attempts when ``attempts - requeues`` reaches it.
    ``dataset_id`` is a plain column, not a foreign key, to avoid a cycle with
    ``datasets.job_id`` (which is the foreign key, and unique).
    """

    __tablename__ = "jobs"

    id: Mapped[str] = mapped_column(String(ID_LENGTH), primary_key=True)
    owner: Mapped[str | None] = mapped_column(String(ID_LENGTH), index=True)
    spec: Mapped[dict[str, Any]]
    status: Mapped[JobStatus] = mapped_column(JOB_STATUS)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    max_attempts: Mapped[int] = mapped_column(Integer)
    requeues: Mapped[int] = mapped_column(Integer, default=0, server_default=text("0"))
    lease_owner: Mapped[str | None] = mapped_column(String(NAME_LENGTH))
    lease_expires_at: Mapped[datetime | None]
    heartbeat_at: Mapped[datetime | None]
    progress: Mapped[dict[str, Any]] = mapped_column(default=dict)
    evaluations: Mapped[int] = mapped_column(BigInteger, default=0)
    budget: Mapped[int] = mapped_column(BigInteger)
    last_error: Mapped[str | None] = mapped_column(Text)
    cancel_requested: Mapped[bool] = mapped_column(Boolean, default=False)
    checkpoint_path: Mapped[str | None] = mapped_column(String(PATH_LENGTH))
    dataset_id: Mapped[str | None] = mapped_column(String(ID_LENGTH))
    idempotency_key: Mapped[str | None] = mapped_column(String(NAME_LENGTH))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    started_at: Mapped[datetime | None]
    finished_at: Mapped[datetime | None]
    updated_at: Mapped[datetime] = mapped_column(default=utcnow)

    __table_args__ = (
        CheckConstraint("attempts >= 0", name="attempts_nonnegative"),
        CheckConstraint("requeues >= 0", name="requeues_nonnegative"),
        CheckConstraint("max_attempts >= 1", name="max_attempts_positive"),
        CheckConstraint("budget >= 1", name="budget_positive"),
        CheckConstraint("evaluations >= 0", name="evaluations_nonnegative"),
        # The claim query: oldest queued job first.
        Index("ix_jobs_status_created_at", "status", "created_at"),
        # The reaper: running jobs by lease expiry.
        Index("ix_jobs_status_lease_expires_at", "status", "lease_expires_at"),
        # Idempotency keys are unique per owner. NULLs are distinct in unique indexes
        # on both backends, so CLI jobs (owner NULL) get their own partial index.
        Index("uq_jobs_owner_idempotency_key", "owner", "idempotency_key", unique=True),
        Index(
            "uq_jobs_idempotency_key_no_owner",
            "idempotency_key",
            unique=True,
            sqlite_where=text("owner IS NULL"),
            postgresql_where=text("owner IS NULL"),
        ),
    )


class DatasetRow(Base):
    """A dataset, committed only after its files were renamed into place."""

    __tablename__ = "datasets"

    id: Mapped[str] = mapped_column(String(ID_LENGTH), primary_key=True)
    job_id: Mapped[str] = mapped_column(String(ID_LENGTH), ForeignKey("jobs.id"))
    owner: Mapped[str | None] = mapped_column(String(ID_LENGTH), index=True)
    path: Mapped[str] = mapped_column(String(PATH_LENGTH))
    meta: Mapped[dict[str, Any]] = mapped_column(default=dict)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)

    __table_args__ = (UniqueConstraint("job_id"),)


class DatasetFileRow(Base):
    """One file of a dataset; ``(dataset_id, name)`` is the primary key.

    ``fingerprint`` is the file's stat identity when its ``sha256`` was taken (NULL for
    rows recorded before it existed): while the file still has it, it was not written
    since, and a reader need not hash it again to trust the digest.
    """

    __tablename__ = "dataset_files"

    dataset_id: Mapped[str] = mapped_column(
        String(ID_LENGTH), ForeignKey("datasets.id", ondelete="CASCADE"), primary_key=True
    )
    name: Mapped[str] = mapped_column(String(NAME_LENGTH), primary_key=True)
    path: Mapped[str] = mapped_column(String(PATH_LENGTH))
    rows: Mapped[int] = mapped_column(BigInteger)
    bytes: Mapped[int] = mapped_column(BigInteger)
    sha256: Mapped[str] = mapped_column(String(64))
    fingerprint: Mapped[str | None] = mapped_column(String(FINGERPRINT_LENGTH))

    __table_args__ = (
        CheckConstraint("rows >= 0", name="rows_nonnegative"),
        CheckConstraint("bytes >= 0", name="bytes_nonnegative"),
    )


def table_of(model: type[Base]) -> Table:
    """Returns the Core ``Table`` of a mapped class (typed, for Core statements)."""
    table = model.__table__
    if not isinstance(table, Table):
        raise TypeError(f"{model.__name__} is not mapped to a Table")
    return table


api_keys_table = table_of(ApiKeyRow)
meshes_table = table_of(MeshRow)
mesh_owners_table = table_of(MeshOwnerRow)
scenarios_table = table_of(ScenarioRow)
jobs_table = table_of(JobRow)
datasets_table = table_of(DatasetRow)
dataset_files_table = table_of(DatasetFileRow)
"""The Core tables, for the queue's and the repository's statements."""
