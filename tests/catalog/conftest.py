"""Fixtures for the catalogue tests: real SQLite and PostgreSQL databases.

Every database-backed test runs twice, on a SQLite file and on a fresh PostgreSQL
database (one per test module, dropped at teardown). The PostgreSQL variants carry the
``postgres`` marker; if the server is unreachable they fail with instructions rather
than skipping silently (CI starts the server). Deselect them with ``-m "not postgres"``.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from sqlalchemy import Engine

from placeit.catalog import JobQueue, Repository, make_engine, upgrade
from placeit.catalog.tables import Base
from tests.catalog.catalog_testing import FakeClock, fresh_postgres_database

BACKENDS = [
    pytest.param("sqlite", id="sqlite"),
    pytest.param("postgres", id="postgres", marks=pytest.mark.postgres),
]


@pytest.fixture(scope="module", params=BACKENDS)
def catalog_url(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[str]:
    """A migrated catalogue database, one per test module and backend."""
    if request.param == "sqlite":
        url = f"sqlite:///{tmp_path_factory.mktemp('catalog') / 'catalog.sqlite'}"
        upgrade(url)
        yield url
        return
    with fresh_postgres_database() as url:
        upgrade(url)
        yield url


def clear_tables(engine: Engine) -> None:
    """Deletes every row, children first."""
    with engine.begin() as conn:
        for table in reversed(Base.metadata.sorted_tables):
            conn.execute(table.delete())


@pytest.fixture
def engine(catalog_url: str) -> Iterator[Engine]:
    """An engine on the module's database, emptied before the test."""
    eng = make_engine(catalog_url)
    clear_tables(eng)
    yield eng
    eng.dispose()


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock()


@pytest.fixture
def queue(engine: Engine, clock: FakeClock) -> JobQueue:
    return JobQueue(engine, clock=clock)


@pytest.fixture
def repo(engine: Engine, clock: FakeClock) -> Repository:
    return Repository(engine, clock=clock)
