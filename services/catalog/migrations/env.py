"""Alembic environment of the catalogue, run by ``placeit.catalog.database.upgrade``.

The caller passes an open connection (already in a transaction, holding the migration
lock) in ``config.attributes["connection"]``; no ``alembic.ini`` is involved. Without a
connection, ``sqlalchemy.url`` is used (online) or SQL is printed (offline mode).
"""

from __future__ import annotations

from alembic import context
from sqlalchemy import Connection

from placeit.catalog.database import make_engine
from placeit.catalog.tables import Base

config = context.config
target_metadata = Base.metadata


def _configure(connection: Connection) -> None:
    context.configure(
        connection=connection,
        target_metadata=target_metadata,
        compare_type=True,
        # SQLite cannot ALTER most things; batch mode recreates tables instead.
        render_as_batch=connection.dialect.name == "sqlite",
    )


def run_migrations_offline() -> None:
    """Emits the migration SQL for ``sqlalchemy.url`` without connecting."""
    context.configure(
        url=config.get_main_option("sqlalchemy.url"),
        target_metadata=target_metadata,
        literal_binds=True,
    )
    with context.begin_transaction():
        context.run_migrations()


def run_migrations_online() -> None:
    """Runs the migrations on the given connection, or on ``sqlalchemy.url``."""
    connection = config.attributes.get("connection")
    if connection is not None:
        _configure(connection)
        with context.begin_transaction():
            context.run_migrations()
        return
    url = config.get_main_option("sqlalchemy.url")
    if not url:
        raise RuntimeError(
            "no connection: call placeit.catalog.database.upgrade(url) or set sqlalchemy.url"
        )
    engine = make_engine(url)
    try:
        with engine.begin() as conn:
            _configure(conn)
            with context.begin_transaction():
                context.run_migrations()
    finally:
        engine.dispose()


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
