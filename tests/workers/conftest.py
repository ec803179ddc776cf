"""Fixtures for the worker tests: real catalogues (SQLite file, fresh PostgreSQL)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.catalog.catalog_testing import fresh_postgres_database
from tests.workers.jobs_testing import Catalogue

BACKENDS = [
    pytest.param("sqlite", id="sqlite"),
    pytest.param("postgres", id="postgres", marks=pytest.mark.postgres),
]


@pytest.fixture(params=BACKENDS)
def catalogue(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Catalogue]:
    """A migrated catalogue: SQLite in ``tmp_path/data`` or a fresh PostgreSQL database."""
    if request.param == "sqlite":
        cat = Catalogue.sqlite(tmp_path / "data")
        yield cat
        cat.close()
        return
    with fresh_postgres_database("placeit_workers") as url:
        cat = Catalogue(url)
        yield cat
        cat.close()


@pytest.fixture
def data_dir(tmp_path: Path) -> Path:
    folder = tmp_path / "data"
    folder.mkdir(exist_ok=True)
    return folder
