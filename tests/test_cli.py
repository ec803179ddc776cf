"""The command line, end to end on small runs."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from placeit.cli import app
from placeit.schemas.datasets import EVALUATIONS_SCHEMA, LABEL_FIELDS, PLACEMENTS_SCHEMA

runner = CliRunner()

REQUIRED = [
    "scenario", "method", "seed", "eval_index", "pos_x", "pos_y", "pos_z",
    "quat_x", "quat_y", "quat_z", "quat_w", "init_pos_x", "init_pos_y", "init_pos_z",
    "init_quat_x", "init_quat_y", "init_quat_z", "init_quat_w", "fitness", "variance",
    "cell", "robust", "dr_variance_mean",
]  # fmt: skip


def test_scenarios_list_json_is_machine_readable() -> None:
    result = runner.invoke(app, ["scenarios", "list", "--json"])
    assert result.exit_code == 0, result.output
    rows = json.loads(result.stdout)
    assert {r["name"] for r in rows} >= {"mug-on-table", "peg-in-hole", "hanging-mug"}


def test_scenarios_show_reports_meshes() -> None:
    result = runner.invoke(app, ["scenarios", "show", "peg-in-hole"])
    assert result.exit_code == 0, result.output
    info = json.loads(result.stdout)
    assert info["object_mesh"]["watertight"] is True
    assert len(info["resolved"]["support"]["sha256"]) == 64


def test_unknown_scenario_is_a_clear_error() -> None:
    result = runner.invoke(app, ["sample", "mug-on-moon", "--n", "10"])
    assert result.exit_code == 2
    assert "built-in scenarios are" in result.output


@pytest.fixture(scope="module")
def sample_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sample")
    result = runner.invoke(
        app, ["sample", "mug-on-table", "--n", "150", "--seed", "3", "--out", str(out)]
    )  # with its report (the other runs here skip it)
    assert result.exit_code == 0, result.output
    return out


def test_sample_writes_both_files_with_the_contract_columns(sample_dir: Path) -> None:
    placements = pq.read_table(sample_dir / "placements.parquet")
    evaluations = pq.read_table(sample_dir / "evaluations.parquet")
    for col in REQUIRED:
        assert col in placements.schema.names
        assert col in evaluations.schema.names
    assert "status" in evaluations.schema.names
    expected = pa.schema([*PLACEMENTS_SCHEMA, *LABEL_FIELDS])  # the labels stage's, appended
    assert placements.schema.remove_metadata().equals(expected.remove_metadata())
    assert evaluations.schema.remove_metadata().equals(EVALUATIONS_SCHEMA.remove_metadata())
    assert evaluations.num_rows == 150
    assert 0 < placements.num_rows <= evaluations.num_rows


def test_sample_placements_are_all_the_successful_evaluations(sample_dir: Path) -> None:
    placements = pq.read_table(sample_dir / "placements.parquet").to_pandas()
    evaluations = pq.read_table(sample_dir / "evaluations.parquet").to_pandas()
    joined = placements.merge(evaluations, on="eval_index", suffixes=("", "_e"))
    assert (joined["status"] == "success").all()
    np.testing.assert_array_equal(joined["pos_x"], joined["pos_x_e"])
    assert len(placements) == int((evaluations["status"] == "success").sum())
    assert placements["robust"].notna().all()
    quat = placements[["quat_x", "quat_y", "quat_z", "quat_w"]].to_numpy()
    np.testing.assert_allclose(np.linalg.norm(quat, axis=1), 1.0, atol=1e-12)
    assert (quat[:, 3] >= 0).all()


def test_metadata_records_conventions_scenario_and_versions(sample_dir: Path) -> None:
    meta = json.loads(pq.read_schema(sample_dir / "placements.parquet").metadata[b"placeit"])
    assert meta["quaternion_order"] == "xyzw"
    assert meta["seed"] == 3
    assert meta["scenario"]["object"]["mass_kg"] == pytest.approx(0.118)
    assert len(meta["scenario"]["object"]["sha256"]) == 64
    assert "pybullet" in meta["versions"]
    assert meta["sim"]["dt"] == pytest.approx(1 / 240)


def _sample(*args: str) -> Any:
    """``placeit sample mug-on-table ARGS --no-report``."""
    return runner.invoke(app, ["sample", "mug-on-table", *args, "--no-report"])


def test_same_seed_same_dataset(sample_dir: Path, tmp_path: Path) -> None:
    result = _sample("--n", "150", "--seed", "3", "--out", str(tmp_path))
    assert result.exit_code == 0, result.output
    a = pq.read_table(sample_dir / "placements.parquet")
    b = pq.read_table(tmp_path / "placements.parquet")
    assert a.equals(b)


def test_absurd_budget_is_refused(tmp_path: Path) -> None:
    result = runner.invoke(app, ["sample", "mug-on-table", "--n", "0", "--out", str(tmp_path)])
    assert result.exit_code == 2
    assert "budget" in result.output
    assert not any(tmp_path.iterdir())


def test_a_non_empty_out_is_refused_and_overwrite_replaces_it_whole(
    sample_dir: Path, tmp_path: Path
) -> None:
    import shutil

    out = tmp_path / "mug"
    shutil.copytree(sample_dir, out)
    before = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    result = _sample("--n", "30", "--out", str(out))
    assert result.exit_code == 2
    assert "is not empty" in result.output and "--overwrite" in result.output
    assert {p.name: p.stat().st_mtime_ns for p in out.iterdir()} == before  # untouched

    result = _sample("--n", "30", "--out", str(out), "--overwrite", "--json")
    assert result.exit_code == 0, result.output
    assert pq.read_table(out / "evaluations.parquet").num_rows == 30
    assert (out / "README.md").is_file() and (out / "meta" / "info.json").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mug"]  # no staging folder left


def test_overwrite_never_replaces_a_folder_that_is_not_a_dataset(tmp_path: Path) -> None:
    (tmp_path / "notes.txt").write_text("mine")
    result = _sample("--n", "10", "--out", str(tmp_path), "--overwrite")
    assert result.exit_code == 2 and "not a placeit dataset" in result.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]


def test_sample_ends_with_a_self_contained_report(sample_dir: Path) -> None:
    html = (sample_dir / "report" / "report.html").read_text(encoding="utf-8")
    assert "http://" not in html and "https://" not in html.replace("https://www.ycb", "")
    report = json.loads((sample_dir / "report" / "report.json").read_text())
    placements = pq.read_table(sample_dir / "placements.parquet")
    assert report["statistics"]["placements"] == placements.num_rows


def test_version_and_export_of_a_dataset_folder(sample_dir: Path, tmp_path: Path) -> None:
    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0 and result.output.startswith("placeit ")
    result = runner.invoke(app, ["export", str(sample_dir), str(tmp_path / "bundle"), "--json"])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "bundle" / "scenario.yaml").is_file()
    assert (tmp_path / "bundle" / "data" / "placements.parquet").is_file()


def test_render_and_report_commands_work_on_a_dataset_folder(
    sample_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    result = runner.invoke(
        app,
        [
            "render",
            str(sample_dir),
            "--n",
            "4",
            "--robust",
            "--out",
            str(tmp_path / "g.png"),
            "--json",
        ],
    )
    assert result.exit_code == 0, result.output
    shown = json.loads(result.stdout)
    assert len(shown["eval_index"]) == 4 and all(shown["robust"])
    assert (tmp_path / "g.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    result = runner.invoke(
        app, ["report", str(sample_dir), "--out", str(tmp_path / "r"), "--no-3d"]
    )
    assert result.exit_code == 0, result.output
    assert (tmp_path / "r" / "report.html").is_file() and (tmp_path / "r" / "report.json").is_file()
    # The README's form: a relative --out (the heatmap once came back absolute and
    # `report` failed on it), with the 3-D heatmap files.
    monkeypatch.chdir(tmp_path)
    result = runner.invoke(app, ["report", str(sample_dir), "--out", "rel/report"])
    assert result.exit_code == 0, result.output
    numbers = json.loads((tmp_path / "rel" / "report" / "report.json").read_text())
    assert numbers["files"]["heatmap"]["parquet"] == "heatmap.parquet"


def test_a_misspelt_key_names_the_key_the_file_and_the_fix(tmp_path: Path) -> None:
    scenario = tmp_path / "typo.yaml"
    scenario.write_text("name: t\nobject: {builtin: mug, scael: 1}\nsupport: {builtin: table}\n")
    result = runner.invoke(app, ["sample", str(scenario), "--n", "5", "--out", str(tmp_path / "o")])
    assert result.exit_code == 2
    assert "unknown key `object.scael`; did you mean `scale`?" in result.output
    assert str(scenario) in result.output and "errors.pydantic.dev" not in result.output
    assert not (tmp_path / "o").exists()


def test_mesh_warnings_are_printed_for_user_meshes_only(capsys: pytest.CaptureFixture) -> None:
    # The built-in library's own meshes have known, handled warnings (the YCB mug is not
    # watertight): logged, not printed. A user's mesh warning is printed.
    from placeit.cli import _print_mesh_event
    from placeit.engine.library import MeshEvent

    message = "mesh is not watertight: mass properties come from its convex decomposition"
    _print_mesh_event(
        MeshEvent("warning", "object", "builtin:mug (YCB 025_mug)", "0" * 64, "mug: " + message)
    )
    assert "warning" not in capsys.readouterr().err
    user = MeshEvent("warning", "object", "file:/data/torus.obj", "1" * 64, "torus: " + message)
    _print_mesh_event(user)
    assert "warning: torus: mesh is not watertight" in capsys.readouterr().err.replace("\n", " ")


def test_without_a_terminal_a_long_stage_prints_a_line_every_30_s(
    capsys: pytest.CaptureFixture,
) -> None:
    from placeit.cli import _StageBars
    from placeit.workers.pipeline import JobProgress

    now = [0.0]
    bars = _StageBars(None, every_s=30.0, clock=lambda: now[0])
    for t, done in ((0.0, 0), (10.0, 100), (31.0, 300), (45.0, 450), (62.0, 620)):
        now[0] = t
        bars(JobProgress("pairs", stage_done=done, stage_total=1000, eta_seconds=60.0))
    now[0] = 70.0
    bars(JobProgress("dataset"))
    now[0] = 200.0
    bars(JobProgress("search", 0, 20000, stage_done=0, stage_total=20000))
    now[0] = 240.0
    bars(JobProgress("search", 8000, 20000, 0.0123, 576, 900, 8000, 20000, eta_seconds=60.0))
    bars(JobProgress("done"))  # the summary line follows: no "done …"
    lines = capsys.readouterr().err.splitlines()
    assert lines == [
        "grasp–place pairs (QDGP) …",
        "  grasp–place pairs (QDGP): 300/1000 (30 %) after 31 s, about 60 s left",
        "  grasp–place pairs (QDGP): 620/1000 (62 %) after 62 s, about 60 s left",
        "writing the dataset …",
        "search …",
        "  search: 8000/20000 (40 %) after 40 s, about 60 s left · cvg 0.0123 · 576 cells · "
        "900 successes · 200 evals/s",
    ]


def test_run_with_qdgp_writes_the_pair_files_and_caches_grasps_beside_out(
    tmp_path: Path,
) -> None:
    out = tmp_path / "mug"
    args = ["run", "mug-on-table", "--budget", "150", "--dr-trials", "1", "--workers", "1"]
    qdgp = ["--qdgp", "--grasp-budget", "100", "--pairs-per-placement", "2"]
    result = runner.invoke(
        app, [*args, *qdgp, "--pair-placements", "5", "--no-report", "--out", str(out), "--json"]
    )
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout.strip().splitlines()[-1])
    assert summary["qdgp"]["grasp_evaluations"] == 100
    assert summary["qdgp"]["placements_paired"] <= 5
    for name in ("grasps.parquet", "grasp_place_pairs.parquet"):
        assert (out / name).is_file()
        assert f"`{name}`" in (out / "README.md").read_text(encoding="utf-8")
    assert "valid_grasps" in pq.read_schema(out / "placements.parquet").names
    assert len(list((tmp_path / ".placeit-grasps").iterdir())) == 1  # the grasp cache


def test_qdgp_options_without_qdgp_are_refused(tmp_path: Path) -> None:
    result = runner.invoke(
        app, ["run", "mug-on-table", "--grasp-budget", "10", "--out", str(tmp_path / "x")]
    )
    assert result.exit_code == 2
    assert "--qdgp" in result.output


def test_keys_create_list_revoke(tmp_path: Path) -> None:
    data = ["--data-dir", str(tmp_path / "data")]
    created = runner.invoke(app, ["keys", "create", "alice", "--json", *data])
    assert created.exit_code == 0, created.output
    key = json.loads(created.stdout)
    assert key["name"] == "alice" and key["key"]
    shown = runner.invoke(app, ["keys", "create", "bob", *data])
    assert shown.exit_code == 0, shown.output
    assert shown.stdout.strip().splitlines()[-1] not in ("", key["key"])  # bob's key, once
    listed = runner.invoke(app, ["keys", "list", "--json", *data])
    rows = sorted((r["name"], r["revoked_at"]) for r in json.loads(listed.stdout))
    assert rows == [("alice", None), ("bob", None)]
    assert key["key"] not in listed.stdout
    revoked = runner.invoke(app, ["keys", "revoke", "alice", *data])
    assert revoked.exit_code == 0, revoked.output
    assert "revoked 'alice' at" in revoked.output
    table = runner.invoke(app, ["keys", "list", *data])
    assert table.exit_code == 0 and "alice" in table.stdout and "bob" in table.stdout
    missing = runner.invoke(app, ["keys", "revoke", "carol", *data])
    assert missing.exit_code == 2
    assert "no API key named or with id 'carol'" in missing.output
    taken = runner.invoke(app, ["keys", "create", "bob", "--json", *data])
    assert taken.exit_code == 2 and "error:" in taken.output
