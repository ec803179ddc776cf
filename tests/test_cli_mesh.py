"""``placeit mesh repair``: a holed cube file comes out watertight, with a report."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from placeit.cli import app
from placeit.engine.meshes import load_mesh_file
from tests.engine.test_repair import SIDE_M, holed_cube_soup

runner = CliRunner()


def test_mesh_repair_writes_a_watertight_mesh_and_reports_it(tmp_path: Path) -> None:
    source = tmp_path / "open_cube.obj"
    source.write_text(holed_cube_soup().export(file_type="obj"))
    result = runner.invoke(app, ["mesh", "repair", str(source)])
    assert result.exit_code == 0, result.output
    out = tmp_path / "open_cube.repaired.obj"
    assert f"-> {out}" in result.output.replace("\n", "")
    assert "watertight: False -> True" in result.output
    assert "added 4 in 1 holes" in result.output
    repaired, _ = load_mesh_file(out)
    assert repaired.is_watertight
    assert repaired.volume == pytest.approx(SIDE_M**3, rel=1e-6)
    assert not load_mesh_file(source)[0].is_watertight  # the input is untouched


def test_mesh_repair_json_and_out(tmp_path: Path) -> None:
    source = tmp_path / "open_cube.stl"
    source.write_bytes(holed_cube_soup().export(file_type="stl"))
    out = tmp_path / "fixed" / "cube.ply"
    result = runner.invoke(app, ["mesh", "repair", str(source), "--out", str(out), "--json"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.output)
    assert (report["watertight_before"], report["watertight_after"]) == (False, True)
    assert report["faces_added"] == 4 and report["out"] == str(out)
    assert report["volume_after"] == pytest.approx(SIDE_M**3, rel=1e-6)
    assert load_mesh_file(out)[0].is_watertight


def test_mesh_repair_refuses_bad_arguments(tmp_path: Path) -> None:
    source = tmp_path / "open_cube.stl"
    source.write_bytes(holed_cube_soup().export(file_type="stl"))
    same = runner.invoke(app, ["mesh", "repair", str(source), "--out", str(source)])
    assert same.exit_code == 2 and "is the input file" in same.output
    bad = runner.invoke(app, ["mesh", "repair", str(source), "--out", str(tmp_path / "x.txt")])
    assert bad.exit_code == 2 and "suffix must be one of" in bad.output
    missing = runner.invoke(app, ["mesh", "repair", str(tmp_path / "none.obj")])
    assert missing.exit_code == 2 and "mesh file not found" in missing.output
