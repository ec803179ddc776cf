"""The catalogue's transactions, shared by the queue and the repository.

A :class:`Transactions` opens the two kinds of unit every catalogue call is made of: a
write transaction (``BEGIN IMMEDIATE`` on SQLite, so a read-then-write never fails
half-way with ``SQLITE_BUSY``; committed when the block ends) and a read connection.
Both turn a database that cannot be reached — refused, gone mid-call, a SQLite file
that cannot be opened or stays locked past the busy timeout — into
:class:`~placeit.catalog.errors.CatalogUnavailable`, so no caller outside the catalogue
has to know SQLAlchemy's or a driver's exceptions.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from sqlalchemy import Connection, Engine

from placeit.catalog.database import SQLITE_BEGIN_OPTION, catalogue_reachable, check_engine


class Transactions:
    """Write transactions and read connections on one catalogue engine.

    Both raise :class:`~placeit.catalog.errors.CatalogUnavailable` when the database
    cannot be reached.

    Args:
        engine: An engine from :func:`placeit.catalog.database.make_engine`.

    Raises:
        ValueError: If the engine is not a supported catalogue engine.
    """

    def __init__(self, engine: Engine) -> None:
        check_engine(engine)
        self.engine = engine
        self._write_engine = engine.execution_options(**{SQLITE_BEGIN_OPTION: "IMMEDIATE"})

    @property
    def dialect(self) -> str:
        """``"sqlite"`` or ``"postgresql"``."""
        return self.engine.dialect.name

    @contextmanager
    def write(self) -> Iterator[Connection]:
        """A write transaction (``BEGIN IMMEDIATE`` on SQLite), committed on success."""
        with catalogue_reachable(), self._write_engine.begin() as conn:
            yield conn

    @contextmanager
    def read(self) -> Iterator[Connection]:
        """A connection for reads; its implicit transaction ends with the block."""
        with catalogue_reachable(), self.engine.connect() as conn:
            yield conn
