"""Fixtures of the REST API tests: one app (TestClient, SQLite in a tmp dir) per module."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.api.api_testing import Harness, make_settings, running_app


@pytest.fixture(scope="module")
def api(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Harness]:
    """The module's app, with keys for alice, bob and a revoked one."""
    with running_app(make_settings(tmp_path_factory.mktemp("api-data"))) as harness:
        yield harness
