"""`placeit batch` without Ray: the grid runs through the catalogue, re-runs reuse it."""

from __future__ import annotations

from pathlib import Path

from typer.testing import CliRunner

from placeit.cli import app
from tests.workers.jobs_testing import TINY_SEARCH, Catalogue, cli_env, last_json, write_yaml


def test_a_local_batch_records_every_job_and_dataset(tmp_path: Path) -> None:
    data = tmp_path / "data"
    exp = write_yaml(
        tmp_path / "exp.yaml",
        {"name": "local-grid", "scenarios": ["mug-on-table"],
         "methods": ["rand_sample", "me_rand"], "seeds": [0], "budgets": [100],
         "dr": False, "search": TINY_SEARCH},
    )  # fmt: skip
    runner = CliRunner()
    env = cli_env(data)
    result = runner.invoke(app, ["batch", str(exp), "--executor", "local", "-q"], env=env)
    assert result.exit_code == 0, result.output
    summary = last_json(result.stdout)
    assert summary["ok"] and summary["counts"] == {"succeeded": 2}
    assert summary["executor"] == "local" and summary["concurrency"] == 1
    assert [(j["method"], j["budget"]) for j in summary["jobs"]] == [
        ("rand_sample", 100),
        ("me_rand", 100),
    ]
    cat = Catalogue.sqlite(data)
    try:
        datasets = {d.job_id: d for d in cat.repo.list_datasets()}
        assert set(datasets) == {j["id"] for j in summary["jobs"]}
        for d in datasets.values():
            assert d.file("evaluations.parquet").rows == 100
            assert d.meta["job_spec"]["dr"]["enabled"] is False
    finally:
        cat.close()

    again = runner.invoke(app, ["batch", str(exp), "--executor", "local", "-q"], env=env)
    assert again.exit_code == 0, again.output
    assert [j["id"] for j in last_json(again.stdout)["jobs"]] == [j["id"] for j in summary["jobs"]]
