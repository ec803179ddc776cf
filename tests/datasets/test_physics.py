"""`placeit verify --physics`: a dataset's labels re-simulated from its files alone."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from placeit.cli import app
from placeit.datasets.bundle import export_bundle
from placeit.datasets.physics import verify_physics
from placeit.schemas.jobs import JobSpec
from placeit.workers.executors import LocalExecutor
from placeit.workers.jobs import resolve_job_spec
from placeit.workers.pipeline import JobContext
from tests.workers.jobs_testing import job_spec, run_mujoco_job

runner = CliRunner()


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small job's dataset: DR with 3 trials and the MuJoCo cross-check."""
    spec = resolve_job_spec(JobSpec.model_validate(job_spec(dr={"trials": 3})))
    out = tmp_path_factory.mktemp("physics") / "dataset"
    LocalExecutor().run(JobContext(spec, out))
    return out


@pytest.mark.parametrize("engine", ["bullet", "mujoco"])
def test_an_honest_dataset_re_simulates_to_its_own_labels(dataset: Path, engine: str) -> None:
    report = verify_physics(dataset, engine=engine, sample=20)  # type: ignore[arg-type]
    assert report.compared_with == engine and report.sampled == 20
    assert report.agreement == report.stays_agreement == report.robust_agreement == 1.0
    assert report.ok and report.disagreements == []


@pytest.fixture(scope="module")
def mujoco_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small job searched and DR-tested in MuJoCo, cross-checked in Bullet."""
    return run_mujoco_job(tmp_path_factory.mktemp("physics-mujoco") / "dataset", dr={"trials": 3})


@pytest.mark.parametrize("engine", ["bullet", "mujoco"])
def test_a_mujoco_dataset_re_simulates_to_its_labels_and_its_bullet_check(
    mujoco_dataset: Path, engine: str
) -> None:
    # In MuJoCo: its own labels; in Bullet: its cross-check there (bt_*).
    report = verify_physics(mujoco_dataset, engine=engine, sample=20)  # type: ignore[arg-type]
    assert report.compared_with == engine
    assert report.agreement == report.stays_agreement == report.robust_agreement == 1.0
    assert report.ok


@pytest.mark.parametrize("column", ["robust", "robust_search_engine"])
def test_a_tampered_label_is_caught_and_the_command_exits_1(
    dataset: Path, tmp_path: Path, column: str
) -> None:
    # robust_search_engine is re-simulated; robust (robust_in both_engines) must follow
    # from it and mj_robust.
    tampered = tmp_path / "tampered"
    shutil.copytree(dataset, tampered)
    path = tampered / "placements.parquet"
    table = pq.read_table(path)
    flipped = pc.invert(table.column(column))  # every DR label wrong
    table = table.set_column(table.schema.get_field_index(column), column, flipped)
    pq.write_table(table, path)
    report = verify_physics(tampered, engine="bullet", sample=10)
    assert report.robust_agreement == 0.0 and not report.ok and len(report.disagreements) == 10
    result = runner.invoke(app, ["verify", str(tampered), "--physics", "--engine", "bullet"])
    assert result.exit_code == 1, result.output


def test_a_bundle_verifies_in_a_clean_folder(dataset: Path, tmp_path: Path) -> None:
    bundle = tmp_path / "elsewhere" / "bundle"
    export_bundle(dataset, bundle)
    result = runner.invoke(app, ["verify", str(bundle), "--physics", "--sample", "10", "--json"])
    assert result.exit_code == 0, result.output
    assert '"agreement": 1.0' in result.stdout


def test_a_dataset_without_dr_checks_only_that_poses_stay(tmp_path: Path) -> None:
    spec = resolve_job_spec(JobSpec.model_validate(job_spec(dr={"trials": 0}, budget=100)))
    LocalExecutor().run(JobContext(spec, tmp_path / "d"))
    report = verify_physics(tmp_path / "d", engine="mujoco", sample=10)
    assert report.robust_agreement is None and report.agreement == report.stays_agreement
    assert pa.types.is_boolean(
        pq.read_schema(tmp_path / "d" / "placements.parquet").field("mj_stays").type
    )


@pytest.fixture(scope="module")
def many_placements(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Every success of 2000 random drops is a placement: about 400, no DR."""
    spec = resolve_job_spec(
        JobSpec.model_validate(
            job_spec(
                method="rand_sample",
                budget=2000,
                placements="successes",
                dr={"trials": 0},
                crosscheck=False,
            )
        )
    )
    out = tmp_path_factory.mktemp("physics-many") / "dataset"
    LocalExecutor().run(JobContext(spec, out))
    return out


@pytest.mark.slow
def test_three_poses_lifted_5_cm_fail_by_default_and_are_named(
    many_placements: Path, tmp_path: Path
) -> None:
    lifted = tmp_path / "lifted"
    shutil.copytree(many_placements, lifted)
    path = lifted / "placements.parquet"
    table = pq.read_table(path)
    n = table.num_rows
    assert n >= 300  # 3 rows are then within the 1 % the agreement threshold allows
    moved_rows = [0, n // 2, n - 1]
    z = table.column("pos_z").to_numpy().copy()
    z[moved_rows] += 0.05  # 5 cm into the air
    table = table.set_column(table.schema.get_field_index("pos_z"), "pos_z", pa.array(z))
    pq.write_table(table, path)
    moved = {int(table.column("eval_index")[i].as_py()) for i in moved_rows}
    every_row = ["--physics", "--engine", "bullet", "--sample", str(n)]

    result = runner.invoke(app, ["verify", str(lifted), *every_row, "--json"])
    assert result.exit_code == 1, result.output
    report = json.loads(result.stdout)
    assert report["agreement"] >= report["threshold"]  # the share alone would pass
    assert report["max_disagreements"] == 0 and report["moved"] == 3 and not report["ok"]
    rows = {d["eval_index"]: d for d in report["disagreements"]}
    assert set(rows) == moved
    for row in rows.values():
        assert row["differs"] == ["stays"] and row["stored_stays"] and not row["stays"]
        assert row["moved_m"] > 0.01 and row["moved_beyond_tolerance"]

    result = runner.invoke(app, ["verify", str(lifted), *every_row, "--max-disagreements", "3"])
    assert result.exit_code == 0, result.output
    for eval_index in moved:  # named even when they are tolerated
        assert f"eval_index {eval_index}:" in result.output
