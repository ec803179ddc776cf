"""Engines and schema migrations for the catalogue.

``make_engine`` builds a correctly configured engine for SQLite (the embedded default)
or PostgreSQL; ``upgrade`` runs the Alembic migrations shipped inside this package to
head, with no ``alembic.ini``. Nothing here is created at import time.

SQLite notes: the stdlib ``sqlite3`` driver's legacy transaction handling (no ``BEGIN``
before ``SELECT``) is switched off and SQLAlchemy emits ``BEGIN`` itself, so a
transaction's reads and writes are one serialisable unit. Connections or engines with
the execution option ``{SQLITE_BEGIN_OPTION: "IMMEDIATE"}`` start with
``BEGIN IMMEDIATE``, which takes the write lock up front (waiting up to
``busy_timeout``), so read-then-write transactions never fail half-way with
``SQLITE_BUSY``. The queue uses it for every write.
"""

from __future__ import annotations

import logging
import sqlite3
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import Connection, Engine, create_engine, event, make_url, text
from sqlalchemy.engine import URL
from sqlalchemy.exc import DBAPIError, InterfaceError, OperationalError
from sqlalchemy.exc import TimeoutError as PoolTimeout

from placeit.catalog.errors import CatalogUnavailable

logger = logging.getLogger(__name__)

SQLITE_BEGIN_OPTION = "placeit_sqlite_begin"
"""Execution option selecting the SQLite ``BEGIN`` mode (DEFERRED, IMMEDIATE, EXCLUSIVE)."""

_SQLITE_BEGIN_MODES = frozenset({"DEFERRED", "IMMEDIATE", "EXCLUSIVE"})

DEFAULT_SQLITE_BUSY_TIMEOUT_MS = 30_000
"""How long a SQLite connection waits for the write lock before failing."""

MIGRATIONS_DIR = Path(__file__).resolve().parent / "migrations"
"""The Alembic script folder shipped inside the package."""

CATALOG_FILENAME = "catalog.sqlite"

_PG_MIGRATION_LOCK = 0x706C6163  # "plac": serialises concurrent upgrades on PostgreSQL

SUPPORTED_DIALECTS = frozenset({"sqlite", "postgresql"})


def default_url(data_dir: Path) -> str:
    """Returns the embedded default database URL, a SQLite file in the data folder.

    Args:
        data_dir: The Placeit data folder (``PLACEIT_DATA_DIR``).

    Returns:
        ``sqlite:////abs/path/to/data_dir/catalog.sqlite``.
    """
    path = (Path(data_dir).expanduser() / CATALOG_FILENAME).resolve()
    return URL.create("sqlite", database=str(path)).render_as_string()


def _normalise_url(url: str | URL) -> URL:
    parsed = make_url(url)
    # `postgresql://` and `postgres://` default to psycopg2, which is not a dependency.
    if parsed.drivername in ("postgresql", "postgres"):
        parsed = parsed.set(drivername="postgresql+psycopg")
    if parsed.get_backend_name() not in SUPPORTED_DIALECTS:
        raise ValueError(
            f"unsupported catalogue database {parsed.render_as_string()!r}: use a "
            "sqlite:///path/catalog.sqlite or postgresql+psycopg://user@host/db URL"
        )
    return parsed


def _is_sqlite_file(url: URL) -> bool:
    database = url.database or ""
    return database not in ("", ":memory:") and not database.startswith("file:")


def make_engine(
    url: str | URL,
    *,
    sqlite_busy_timeout_ms: int = DEFAULT_SQLITE_BUSY_TIMEOUT_MS,
    **engine_kwargs: Any,
) -> Engine:
    """Creates an engine configured for the catalogue.

    SQLite: WAL journal (readers never block the writer), ``foreign_keys=ON``,
    ``busy_timeout``, ``synchronous=FULL`` (a commit is on disk when it returns), and
    SQLAlchemy-controlled ``BEGIN`` (see the module docstring). The parent folder of a
    database file is created if missing. PostgreSQL: ``pool_pre_ping`` and the psycopg 3
    driver (``postgresql://`` URLs are rewritten to ``postgresql+psycopg://``).

    Args:
        url: Database URL.
        sqlite_busy_timeout_ms: SQLite only: how long to wait for a lock, in ms.
        **engine_kwargs: Passed to :func:`sqlalchemy.create_engine`.

    Returns:
        A new engine; the caller owns it and should ``dispose()`` it.

    Raises:
        ValueError: For a database other than SQLite or PostgreSQL.
    """
    parsed = _normalise_url(url)
    if parsed.get_backend_name() == "postgresql":
        engine_kwargs.setdefault("pool_pre_ping", True)
        return create_engine(parsed, **engine_kwargs)

    if _is_sqlite_file(parsed):
        Path(parsed.database or "").expanduser().parent.mkdir(parents=True, exist_ok=True)
    engine = create_engine(parsed, **engine_kwargs)
    timeout = int(sqlite_busy_timeout_ms)

    @event.listens_for(engine, "connect")
    def _sqlite_connect(dbapi_connection: Any, _record: Any) -> None:
        # Take transaction control away from the sqlite3 module (see module docstring).
        dbapi_connection.isolation_level = None
        cursor = dbapi_connection.cursor()
        try:
            cursor.execute(f"PRAGMA busy_timeout = {timeout}")
            cursor.execute("PRAGMA foreign_keys = ON")
            _switch_to_wal(cursor, timeout / 1000.0)
            cursor.execute("PRAGMA synchronous = FULL")
        finally:
            cursor.close()

    event.listen(engine, "begin", _sqlite_begin)
    return engine


_WAL_RETRY_FIRST_S = 0.002
"""First pause between two tries of the switch to WAL (doubling up to the next)."""
_WAL_RETRY_MAX_S = 0.05
"""Longest pause between two tries of the switch to WAL."""


def _switch_to_wal(cursor: sqlite3.Cursor, timeout_s: float) -> None:
    """``PRAGMA journal_mode = WAL``, retried while another connection holds the file.

    The busy timeout does not cover this step: while another connection holds a
    rollback-journal write lock — which is what another process's own first switch to
    WAL of a new file takes, for a moment — SQLite answers ``SQLITE_BUSY`` at once
    without calling the busy handler. So the switch is retried here, with pauses of
    2 ms doubling to 50 ms, for as long as the busy timeout.

    Args:
        cursor: A cursor of the new DB-API connection.
        timeout_s: How long to keep trying (the busy timeout), in seconds.

    Raises:
        sqlite3.OperationalError: Still busy after ``timeout_s``, or any other error.
    """
    deadline = time.monotonic() + timeout_s
    pause = _WAL_RETRY_FIRST_S
    while True:
        try:
            cursor.execute("PRAGMA journal_mode = WAL")
            return
        except sqlite3.OperationalError as exc:
            busy = getattr(exc, "sqlite_errorcode", 0) & 0xFF == sqlite3.SQLITE_BUSY
            if not busy or time.monotonic() + pause > deadline:
                raise
        time.sleep(pause)
        pause = min(2 * pause, _WAL_RETRY_MAX_S)


def _sqlite_begin(conn: Connection) -> None:
    """Emits ``BEGIN <mode>`` with the mode from the connection's execution options."""
    mode = str(conn.get_execution_options().get(SQLITE_BEGIN_OPTION, "DEFERRED")).upper()
    if mode not in _SQLITE_BEGIN_MODES:
        raise ValueError(
            f"{SQLITE_BEGIN_OPTION}={mode!r}; use one of {sorted(_SQLITE_BEGIN_MODES)}"
        )
    conn.exec_driver_sql(f"BEGIN {mode}")


_SQLITE_UNAVAILABLE = {
    sqlite3.SQLITE_BUSY: "database busy",
    sqlite3.SQLITE_LOCKED: "table locked",
    sqlite3.SQLITE_CANTOPEN: "cannot open the database file",
    sqlite3.SQLITE_IOERR: "disk I/O error",
    sqlite3.SQLITE_PROTOCOL: "locking protocol error",
}
"""SQLite primary result codes that mean "cannot use the file now", not a bad query."""


def unavailable_reason(exc: BaseException) -> str | None:
    """Why ``exc`` means the catalogue database cannot be reached, or ``None`` if not.

    Args:
        exc: An exception raised by SQLAlchemy while talking to the catalogue.

    Returns:
        A short reason without host names, paths or credentials (e.g.
        ``"connection failed"``), or ``None`` for any other error (a bad query, a
        constraint), which must keep its own meaning.
    """
    if isinstance(exc, PoolTimeout):
        return "no free connection in the pool"
    if not isinstance(exc, DBAPIError):
        return None
    if exc.connection_invalidated:
        return "connection lost"
    orig = exc.orig
    if isinstance(orig, sqlite3.Error):
        code = int(getattr(orig, "sqlite_errorcode", 0) or 0) & 0xFF
        if code in _SQLITE_UNAVAILABLE:
            return f"SQLite {_SQLITE_UNAVAILABLE[code]}"
        return None
    if isinstance(exc, OperationalError | InterfaceError):
        return "connection failed"
    return None


@contextmanager
def catalogue_reachable() -> Iterator[None]:
    """Turns "database unreachable" errors raised in the block into CatalogUnavailable.

    Raises:
        CatalogUnavailable: The database could not be reached (the original error is
            its ``__cause__`` and is logged).
    """
    try:
        yield
    except (DBAPIError, PoolTimeout) as exc:
        reason = unavailable_reason(exc)
        if reason is None:
            raise
        logger.warning(
            "catalogue unavailable",
            extra={"action": "catalogue_unavailable", "reason": reason, "error": str(exc)},
        )
        raise CatalogUnavailable(reason) from exc


def check_engine(engine: Engine) -> None:
    """Checks that ``engine`` is a supported catalogue engine made by :func:`make_engine`.

    Raises:
        ValueError: With how to fix it, when the dialect is unsupported or a SQLite engine
            was made with plain ``create_engine`` (its transactions would not be safe).
    """
    name = engine.dialect.name
    if name not in SUPPORTED_DIALECTS:
        raise ValueError(f"unsupported catalogue database {name!r}: use SQLite or PostgreSQL")
    # `dispatch.begin` also holds a parent engine's listeners for execution_options() copies.
    if name == "sqlite" and _sqlite_begin not in list(engine.dispatch.begin):
        raise ValueError(
            "this SQLite engine was not created by placeit.catalog.make_engine(url); "
            "create it with make_engine so transactions use BEGIN IMMEDIATE, WAL and "
            "foreign keys"
        )


def alembic_config(connection: Connection | None = None) -> Config:
    """Builds an in-memory Alembic config pointing at the package's migrations.

    Args:
        connection: A connection for ``env.py`` to run on, if any.

    Returns:
        The config; no ``alembic.ini`` is read.
    """
    config = Config()
    # ConfigParser interpolates `%`; escape it in the path.
    config.set_main_option("script_location", str(MIGRATIONS_DIR).replace("%", "%%"))
    if connection is not None:
        config.attributes["connection"] = connection
    return config


def head_revision() -> str:
    """Returns the newest migration revision shipped with the package."""
    head = ScriptDirectory.from_config(alembic_config()).get_current_head()
    if head is None:
        raise RuntimeError(f"no migrations found in {MIGRATIONS_DIR}")
    return head


def current_revision(engine: Engine) -> str | None:
    """Returns the database's migration revision, or ``None`` if never migrated.

    SQLAlchemy's errors pass through (:meth:`Catalogue.check
    <placeit.catalog.catalogue.Catalogue.check>` turns an outage into
    ``CatalogUnavailable``).
    """
    with engine.connect() as conn:
        return MigrationContext.configure(conn).get_current_revision()


def upgrade(engine_or_url: Engine | str, revision: str = "head") -> None:
    """Migrates the catalogue schema to ``revision`` (default: the newest).

    Safe to call from several processes at once: the migration runs in one transaction
    holding the SQLite write lock (``BEGIN IMMEDIATE``) or a PostgreSQL advisory lock,
    so one process migrates and the others then find the schema current.

    Args:
        engine_or_url: An engine from :func:`make_engine`, or a URL (an engine is made
            and disposed).
        revision: Target Alembic revision.

    SQLAlchemy's errors pass through (:func:`~placeit.catalog.catalogue.open_catalogue`
    and ``Catalogue.upgrade`` turn an outage into ``CatalogUnavailable``).
    """
    owns_engine = isinstance(engine_or_url, str)
    engine = make_engine(engine_or_url) if isinstance(engine_or_url, str) else engine_or_url
    check_engine(engine)
    try:
        locked = engine.execution_options(**{SQLITE_BEGIN_OPTION: "IMMEDIATE"})
        with locked.connect() as conn, conn.begin():
            if conn.dialect.name == "postgresql":
                conn.execute(
                    text("SELECT pg_advisory_xact_lock(:key)"), {"key": _PG_MIGRATION_LOCK}
                )
            command.upgrade(alembic_config(conn), revision)
        logger.info(
            "catalogue schema upgraded",
            extra={"action": "migrate", "revision": revision, "dialect": engine.dialect.name},
        )
    finally:
        if owns_engine:
            engine.dispose()
