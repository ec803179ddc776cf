"""End to end on PostgreSQL (a fresh database): a real uvicorn process and a real worker."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.api.api_e2e_testing import rest_flow, running_stack
from tests.catalog.catalog_testing import fresh_postgres_database

pytestmark = pytest.mark.postgres


def test_rest_flow_against_uvicorn_and_a_worker_on_postgres(tmp_path: Path) -> None:
    with fresh_postgres_database("placeit_api_e2e") as url, running_stack(tmp_path, url) as stack:
        result = rest_flow(stack)
    assert result["job"]["status"] == "succeeded"
