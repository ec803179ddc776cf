"""Opening the catalogue: one call gives the engine, its schema and its two front doors.

:func:`open_catalogue` is what every program that uses the catalogue does first — the
API, the worker daemon, ``placeit`` commands, ``placeit keys``: build the engine for the
URL (:func:`~placeit.catalog.database.make_engine`), migrate the schema to head (or
leave it, for an API told not to), and hand back the :class:`JobQueue` and the
:class:`Repository` on that engine. A caller never sees SQLAlchemy: a database that
cannot be reached is :class:`~placeit.catalog.errors.CatalogUnavailable`, a URL that is
not a catalogue URL a ``ValueError``.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import TracebackType

from sqlalchemy import Engine, func, make_url, select, text

from placeit.catalog.clock import Clock, utcnow
from placeit.catalog.database import (
    catalogue_reachable,
    current_revision,
    head_revision,
    make_engine,
    upgrade,
)
from placeit.catalog.errors import CatalogError
from placeit.catalog.queue import JobQueue
from placeit.catalog.repository import Repository
from placeit.catalog.tables import Base


class SchemaOutOfDate(CatalogError):  # noqa: N818 - the public name is the contract
    """The catalogue's schema is not the one this code needs (run the migrations).

    Attributes:
        revision: The database's revision (``None``: never migrated).
        head: The revision this code needs.
    """

    def __init__(self, revision: str | None, head: str) -> None:
        super().__init__(
            f"the catalogue schema is at {revision or 'no revision'}, this code needs {head}; "
            "run the migrations (start `placeit serve`, or any `placeit` command that opens "
            "the catalogue)"
        )
        self.revision = revision
        self.head = head


def display_url(url: str) -> str:
    """``url`` with its password hidden, for messages and logs.

    Returns:
        The URL as SQLAlchemy renders it with ``***`` for the password, or
        ``"<unparsable URL>"``.
    """
    try:
        return make_url(url).render_as_string(hide_password=True)
    except Exception:
        return "<unparsable URL>"


@dataclass(frozen=True)
class Catalogue:
    """An open catalogue: its engine and the queue and repository on it.

    Use it as a context manager, or call :meth:`close`.

    Attributes:
        engine: The engine (for code inside ``placeit.catalog`` and tests).
        queue: The job queue.
        repository: Meshes, scenarios, datasets and API keys.
    """

    engine: Engine
    queue: JobQueue
    repository: Repository

    @property
    def dialect(self) -> str:
        """``"sqlite"`` or ``"postgresql"``."""
        return self.engine.dialect.name

    def upgrade(self) -> None:
        """Migrates the schema to head (safe from several processes at once).

        Raises:
            CatalogUnavailable: The database could not be reached.
        """
        with catalogue_reachable():
            upgrade(self.engine)

    def check(self) -> None:
        """Checks that the database answers and its schema is current (a readiness probe).

        Raises:
            CatalogUnavailable: The database could not be reached.
            SchemaOutOfDate: The schema is not at this code's head revision.
        """
        with catalogue_reachable():
            with self.engine.connect() as conn:
                conn.execute(text("SELECT 1"))
            revision = current_revision(self.engine)
        head = head_revision()
        if revision != head:
            raise SchemaOutOfDate(revision, head)

    def row_counts(self) -> dict[str, int]:
        """Rows per table, by table name (what an operator or a test checks was added).

        Raises:
            CatalogUnavailable: The database could not be reached.
        """
        with catalogue_reachable(), self.engine.connect() as conn:
            return {
                table.name: conn.execute(select(func.count()).select_from(table)).scalar_one()
                for table in Base.metadata.sorted_tables
            }

    def close(self) -> None:
        """Closes every pooled connection."""
        self.engine.dispose()

    def __enter__(self) -> Catalogue:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def open_catalogue(
    url: str,
    *,
    migrate: bool = True,
    pool_size: int | None = None,
    max_overflow: int | None = None,
    clock: Clock = utcnow,
) -> Catalogue:
    """Opens the catalogue at ``url``: engine, schema (migrated to head) and front doors.

    Args:
        url: ``sqlite:///path/catalog.sqlite`` or ``postgresql://user@host/db``.
        migrate: Migrate the schema to head now (False: leave it as it is; the API
            does so when told not to migrate on startup).
        pool_size: Connections kept in the pool (default: SQLAlchemy's).
        max_overflow: Connections beyond ``pool_size`` (default: SQLAlchemy's).
        clock: The time source of the queue and repository (tests inject one).

    Returns:
        The open catalogue; the caller closes it.

    Raises:
        ValueError: ``url`` is not a SQLite or PostgreSQL URL.
        CatalogUnavailable: ``migrate`` and the database could not be reached (nothing
            is left open).
    """
    pool: dict[str, int] = {}
    if pool_size is not None:
        pool["pool_size"] = pool_size
    if max_overflow is not None:
        pool["max_overflow"] = max_overflow
    try:
        engine = make_engine(url, **pool)
    except ValueError:
        raise
    except Exception as exc:  # an unparsable URL, a driver that will not load
        raise ValueError(f"cannot use the catalogue URL {display_url(url)}: {exc}") from exc
    try:
        if migrate:
            with catalogue_reachable():
                upgrade(engine)
        return Catalogue(
            engine=engine,
            queue=JobQueue(engine, clock=clock),
            repository=Repository(engine, clock=clock),
        )
    except BaseException:
        engine.dispose()
        raise
