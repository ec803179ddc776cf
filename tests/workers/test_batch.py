"""`placeit batch` without Ray: the grid runs through the catalogue, re-runs reuse it."""

from __future__ import annotations

from pathlib import Path

from typer.testing import CliRunner

from placeit.cli import app
from tests.workers.jobs_testing import (
    TINY_SEARCH,
    Catalogue,
    cli_env,
    job_spec,
    last_json,
    write_yaml,
)


def test_a_local_batch_records_every_job_and_dataset(tmp_path: Path) -> None:
    data = tmp_path / "data"
    exp = write_yaml(
        tmp_path / "exp.yaml",
        {"name": "local-grid", "scenarios": ["mug-on-table"],
         "methods": ["rand_sample", "me_rand"], "seeds": [0], "budgets": [100],
         "dr": False, "search": TINY_SEARCH, "report": False},
    )  # fmt: skip
    runner = CliRunner()
    env = cli_env(data)
    result = runner.invoke(app, ["batch", str(exp), "--executor", "local", "-q"], env=env)
    assert result.exit_code == 0, result.output
    summary = last_json(result.stdout)
    assert summary["ok"] and summary["counts"] == {"succeeded": 2}
    assert summary["executor"] == "local" and summary["concurrency"] == 1
    assert summary["workers"] == 1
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
    rerun = last_json(again.stdout)
    assert [j["id"] for j in rerun["jobs"]] == [j["id"] for j in summary["jobs"]]
    assert rerun["ok"] and rerun["workers"] == 0  # finished jobs start no worker


def test_a_batch_runs_only_its_own_jobs(tmp_path: Path) -> None:
    data = tmp_path / "data"
    runner = CliRunner()
    env = cli_env(data)
    other = write_yaml(tmp_path / "other.yaml", job_spec(budget=50))
    submitted = runner.invoke(app, ["submit", str(other), "--json"], env=env)
    assert submitted.exit_code == 0, submitted.output
    other_id = last_json(submitted.stdout)["id"]
    exp = write_yaml(
        tmp_path / "exp.yaml",
        {"name": "own-jobs", "scenarios": ["mug-on-table"], "methods": ["rand_sample"],
         "seeds": [0], "budgets": [60], "dr": False, "search": TINY_SEARCH, "report": False},
    )  # fmt: skip
    result = runner.invoke(app, ["batch", str(exp), "--executor", "local", "-q"], env=env)
    assert result.exit_code == 0, result.output
    summary = last_json(result.stdout)
    assert summary["counts"] == {"succeeded": 1}
    assert other_id not in {j["id"] for j in summary["jobs"]}
    cat = Catalogue.sqlite(data)
    try:
        assert cat.queue.get(other_id).status == "queued"
        assert [d.job_id for d in cat.repo.list_datasets()] == [summary["jobs"][0]["id"]]
    finally:
        cat.close()
