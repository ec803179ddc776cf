"""One way to open the catalogue, and no SQLAlchemy outside it (issue 28 §3 "Catalogue")."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest

from placeit.catalog import (
    CatalogUnavailable,
    SchemaOutOfDate,
    current_revision,
    display_url,
    head_revision,
    open_catalogue,
    upgrade,
)


def test_open_catalogue_migrates_and_gives_the_queue_and_repository(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'new' / 'catalog.sqlite'}"
    with open_catalogue(url) as catalogue:
        assert catalogue.dialect == "sqlite"
        assert current_revision(catalogue.engine) == head_revision()
        catalogue.check()
        job = catalogue.queue.submit({"scenario": "mug-on-table"}, budget=10)
        assert catalogue.queue.get(job.id).id == job.id
        assert catalogue.repository.list_datasets() == []


def test_an_unmigrated_catalogue_opens_but_its_check_says_so(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'catalog.sqlite'}"
    with open_catalogue(url, migrate=False) as catalogue:
        with pytest.raises(SchemaOutOfDate, match="run the migrations"):
            catalogue.check()
        catalogue.upgrade()
        catalogue.check()
    upgrade(url)  # idempotent beside it


def test_opening_a_refused_catalogue_is_unavailable_and_a_bad_url_a_value_error() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(CatalogUnavailable):
        open_catalogue(f"postgresql://postgres:pw@127.0.0.1:{port}/placeit")
    unmigrated = open_catalogue(f"postgresql://u@127.0.0.1:{port}/x", migrate=False)
    with unmigrated, pytest.raises(CatalogUnavailable):
        unmigrated.check()
    with pytest.raises(ValueError, match="unsupported"):
        open_catalogue("mysql://u@h/db")
    with pytest.raises(ValueError, match="catalogue URL"):
        open_catalogue("::not a url::")


def test_display_url_hides_the_password() -> None:
    assert display_url("postgresql://bob:s3cret@db:5432/placeit") == (
        "postgresql://bob:***@db:5432/placeit"
    )
    assert display_url("::not a url::") == "<unparsable URL>"
