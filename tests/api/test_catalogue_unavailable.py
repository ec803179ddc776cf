"""A catalogue database that refuses connections answers 503 ``unavailable`` (issue 32 §6).

The app's catalogue URL points at a TCP port on 127.0.0.1 where nothing listens, so every
connection is really refused by the kernel; no database code is replaced. The README
promises ``503 unavailable`` with ``Retry-After`` for a dependency that is down — not
``500 internal_error``.
"""

from __future__ import annotations

import socket
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from placeit.api.context import ApiContext
from placeit.api.main import create_app
from tests.api.api_testing import error_of, make_settings

KEY = "a-key-verified-before-the-outage"
OWNER = "owner-of-the-key"
JOB = {"scenario": "mug-on-table", "method": "rand_sample", "budget": 200, "seed": 1}


def _closed_port() -> int:
    """A port of 127.0.0.1 on which nothing listens (bound, then released)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def refused(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    """An app whose PostgreSQL catalogue refuses every connection."""
    url = f"postgresql+psycopg://postgres@127.0.0.1:{_closed_port()}/placeit"
    settings = make_settings(
        tmp_path_factory.mktemp("refused"),
        database_url=url,
        migrate_on_startup=False,
        auth_cache_seconds=3600.0,
    )
    app = create_app(settings)
    ctx: ApiContext = app.state.placeit
    ctx.keys.put(KEY, OWNER)  # as after a verification made while the database was up
    with TestClient(app, raise_server_exceptions=False) as client:
        yield client


def _assert_unavailable(response: object) -> None:
    assert response.status_code == 503, response.text  # type: ignore[attr-defined]
    assert response.headers["Retry-After"].isdigit()  # type: ignore[attr-defined]
    error = error_of(response)
    assert error["code"] == "unavailable"
    assert "127.0.0.1" not in error["message"] and "postgres" not in error["message"]


@pytest.mark.parametrize(
    ("method", "path", "body"),
    [
        ("GET", "/v1/jobs/0123456789abcdef", None),
        ("GET", "/v1/datasets", None),
        ("POST", "/v1/jobs", JOB),
    ],
)
def test_a_refused_catalogue_answers_503_with_retry_after(
    refused: TestClient, method: str, path: str, body: dict[str, object] | None
) -> None:
    headers = {"Authorization": f"Bearer {KEY}"}
    _assert_unavailable(refused.request(method, path, headers=headers, json=body))


def test_checking_a_key_against_a_refused_catalogue_answers_503(refused: TestClient) -> None:
    r = refused.get("/v1/jobs", headers={"Authorization": "Bearer a-key-never-seen"})
    _assert_unavailable(r)


def test_a_sqlite_catalogue_that_cannot_be_opened_answers_503(tmp_path: Path) -> None:
    """The catalogue file's path is a folder: SQLite cannot open it (SQLITE_CANTOPEN)."""
    (tmp_path / "catalog.sqlite").mkdir()
    settings = make_settings(tmp_path, migrate_on_startup=False, auth_cache_seconds=3600.0)
    app = create_app(settings)
    app.state.placeit.keys.put(KEY, OWNER)
    with TestClient(app, raise_server_exceptions=False) as client:
        _assert_unavailable(client.get("/v1/datasets", headers={"Authorization": f"Bearer {KEY}"}))
