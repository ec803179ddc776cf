"""Engines, migrations and the package's import boundary."""

from __future__ import annotations

import socket
import sqlite3
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import Column, Engine, Integer, MetaData, create_engine, inspect, text
from sqlalchemy.exc import IntegrityError

from placeit.catalog import (
    CatalogUnavailable,
    JobQueue,
    Repository,
    current_revision,
    default_url,
    head_revision,
    make_engine,
    upgrade,
)
from placeit.catalog.tables import Base
from tests.catalog.catalog_testing import fresh_postgres_database


def _diffs(engine: Engine, metadata: MetaData) -> list[object]:
    with engine.connect() as conn:
        context = MigrationContext.configure(conn, opts={"compare_type": True})
        return list(compare_metadata(context, metadata))


def test_migrations_match_the_table_metadata(engine: Engine) -> None:
    assert current_revision(engine) == head_revision()
    assert _diffs(engine, Base.metadata) == []
    assert set(inspect(engine).get_table_names()) == set(Base.metadata.tables) | {"alembic_version"}


def test_the_comparison_would_see_a_difference(engine: Engine) -> None:
    """Guards the test above: an extra table and column are reported."""
    extra = MetaData()
    for table in Base.metadata.tables.values():
        table.to_metadata(extra)
    extra.tables["jobs"].append_column(Column("surprise", Integer))
    diffs = _diffs(engine, extra)
    assert any(d[0] == "add_column" and d[3].name == "surprise" for d in diffs)  # type: ignore[index]


def test_upgrade_is_idempotent(engine: Engine) -> None:
    upgrade(engine)
    upgrade(engine)
    assert current_revision(engine) == head_revision()


def _concurrent_upgrades(url: str, n: int = 4) -> list[BaseException]:
    errors: list[BaseException] = []

    def run() -> None:
        try:
            upgrade(url)
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=run) for _ in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    return errors


def test_concurrent_upgrades_of_a_fresh_sqlite_database(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'fresh.sqlite'}"
    assert _concurrent_upgrades(url) == []
    eng = make_engine(url)
    try:
        assert current_revision(eng) == head_revision()
        assert _diffs(eng, Base.metadata) == []
    finally:
        eng.dispose()


def test_opening_a_new_file_waits_for_another_processs_switch_to_wal(tmp_path: Path) -> None:
    """The first switch of a new file to WAL waits for a lock the busy timeout ignores.

    Another process's own first switch holds, for a moment, a rollback-journal write lock
    on the new file; SQLite then answers ``PRAGMA journal_mode = WAL`` with "database is
    locked" at once, without the busy handler (issue 32 item 9: two processes opening a
    fresh data folder). Here a plain connection holds that lock and lets go a moment after
    the engine first tries to connect (today's code failed at once).
    """
    path = tmp_path / "fresh.sqlite"
    holder = sqlite3.connect(path, isolation_level=None, check_same_thread=False)
    holder.execute("BEGIN IMMEDIATE")
    holder.execute("CREATE TABLE other_process (x INTEGER)")
    probe = sqlite3.connect(path, isolation_level=None)
    with pytest.raises(sqlite3.OperationalError, match="locked"):
        probe.execute("PRAGMA journal_mode = WAL")  # the lock the busy timeout ignores
    probe.close()
    releaser = threading.Timer(0.5, lambda: holder.execute("COMMIT"))
    eng = make_engine(f"sqlite:///{path}")
    try:
        releaser.start()
        with eng.connect() as conn:
            assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
            assert conn.exec_driver_sql("SELECT count(*) FROM other_process").scalar() == 0
    finally:
        releaser.join(60)
        eng.dispose()
        holder.close()


@pytest.mark.postgres
def test_concurrent_upgrades_of_a_fresh_postgres_database() -> None:
    with fresh_postgres_database("placeit_migrate") as url:
        assert _concurrent_upgrades(url) == []
        eng = make_engine(url)
        try:
            assert current_revision(eng) == head_revision()
            assert _diffs(eng, Base.metadata) == []
        finally:
            eng.dispose()


def test_sqlite_engine_settings(tmp_path: Path) -> None:
    url = default_url(tmp_path / "new" / "data")
    assert url == f"sqlite:///{(tmp_path / 'new' / 'data' / 'catalog.sqlite').resolve()}"
    eng = make_engine(url)
    try:
        with eng.connect() as conn:
            assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
            assert conn.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
            assert conn.exec_driver_sql("PRAGMA busy_timeout").scalar() == 30_000
            assert conn.exec_driver_sql("PRAGMA synchronous").scalar() == 2  # FULL
        assert (tmp_path / "new" / "data" / "catalog.sqlite").exists()
    finally:
        eng.dispose()


def test_sqlite_foreign_keys_are_enforced(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'fk.sqlite'}"
    upgrade(url)
    eng = make_engine(url)
    try:
        with pytest.raises(Exception, match="FOREIGN KEY"), eng.begin() as conn:
            conn.execute(
                text(
                    "INSERT INTO datasets (id, job_id, path, meta, created_at) "
                    "VALUES ('d', 'no-such-job', '/p', '{}', '2030-01-01 00:00:00.000000')"
                )
            )
    finally:
        eng.dispose()


def test_plain_sqlite_engines_are_refused_with_a_fix(tmp_path: Path) -> None:
    plain = create_engine(f"sqlite:///{tmp_path / 'plain.sqlite'}")
    try:
        with pytest.raises(ValueError, match="make_engine"):
            JobQueue(plain)
    finally:
        plain.dispose()


def test_urls_are_normalised_and_checked() -> None:
    eng = make_engine("postgresql://postgres@127.0.0.1:5432/postgres")
    try:
        assert eng.dialect.driver == "psycopg"
    finally:
        eng.dispose()
    with pytest.raises(ValueError, match="unsupported"):
        make_engine("mysql://u@h/db")


def test_catalog_does_not_import_ray_fastapi_or_the_engine() -> None:
    code = (
        "import sys, placeit.catalog, placeit.catalog.queue, placeit.catalog.repository;"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('ray', 'fastapi')"
        " or m.startswith('placeit.engine'));"
        "print(bad)"
    )
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
    assert out.stdout.strip() == "[]"


def test_a_refused_connection_is_catalog_unavailable_and_names_no_server() -> None:
    """A real refused TCP connection (nothing listens on the port) is CatalogUnavailable."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    eng = make_engine(f"postgresql://postgres:secret@127.0.0.1:{port}/placeit")
    try:
        queue = JobQueue(eng)
        for call in (lambda: queue.get("j"), lambda: Repository(eng).list_datasets()):
            with pytest.raises(CatalogUnavailable) as caught:
                call()
            message = str(caught.value)
            assert "secret" not in message and "127.0.0.1" not in message
            assert caught.value.retry_after_s > 0
    finally:
        eng.dispose()


def test_a_bad_write_is_not_mistaken_for_an_outage(engine: Engine) -> None:
    """A constraint violation keeps its own meaning (it is not "try again later")."""
    queue = JobQueue(engine)
    with pytest.raises(IntegrityError), queue._write() as conn:
        conn.execute(
            text(
                "INSERT INTO datasets (id, job_id, path, meta, created_at) "
                "VALUES ('d', 'no-such-job', '/p', '{}', '2030-01-01 00:00:00.000000')"
            )
        )
