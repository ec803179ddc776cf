"""End to end on SQLite: a real uvicorn process and a real worker process."""

from __future__ import annotations

from pathlib import Path

from tests.api.api_e2e_testing import rest_flow, running_stack


def test_rest_flow_against_uvicorn_and_a_worker_on_sqlite(tmp_path: Path) -> None:
    with running_stack(tmp_path) as stack:
        result = rest_flow(stack)
    assert result["job"]["status"] == "succeeded"
