"""The built-in scenario library and scenario files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh
import yaml
from pydantic import ValidationError

from placeit.engine.evaluator import Evaluator
from placeit.engine.scenarios import builtin_scenario, builtin_scenario_names, load_scenario
from placeit.schemas.scenario import ScenarioSpec

PAPER_SCENARIOS = {
    "banana-on-table",
    "mug-on-table",
    "power-drill-on-table",
    "stack-bowl",
    "peg-in-hole",
    "spoon-in-mug",
    "screwdriver-on-support",
    "hanging-mug",
}


def test_library_has_the_papers_scenarios_and_bowl_on_plate() -> None:
    assert set(builtin_scenario_names()) == PAPER_SCENARIOS | {"bowl-on-plate"}


@pytest.mark.parametrize("name", sorted(PAPER_SCENARIOS | {"bowl-on-plate"}))
def test_every_builtin_scenario_builds_and_evaluates(name: str) -> None:
    with Evaluator.from_spec(builtin_scenario(name)) as ev:
        assert ev.scenario.mass > 0
        assert len(ev.scenario.object.hulls) >= 1
        res = ev.evaluate(np.random.default_rng(0).uniform(-1, 1, size=(40, 6)))
    assert len(res) == 40
    assert np.all(res.steps >= 0)
    assert res.status.max() < 6


def test_unknown_scenario_lists_the_valid_names() -> None:
    with pytest.raises(KeyError, match="mug-on-table"):
        builtin_scenario("mug-on-moon")


def test_yaml_scenario_with_relative_mesh_path(tmp_path: Path) -> None:
    (tmp_path / "meshes").mkdir()
    trimesh.creation.icosphere(radius=0.04).export(tmp_path / "meshes" / "apple.obj")
    path = tmp_path / "apple.yaml"
    path.write_text(
        yaml.safe_dump(
            {
                "name": "apple-on-table",
                "object": {
                    "mesh": "meshes/apple.obj",
                    "scale": 1.0,
                    "mass": 0.1,
                    "friction": [1.0, 0.01, 0.001],
                },
                "support": {"builtin": "table"},
            }
        )
    )
    spec = load_scenario(str(path))
    assert Path(spec.object.mesh.mesh or "") == (tmp_path / "meshes" / "apple.obj").resolve()
    assert spec.object.friction is not None and spec.object.friction.spinning == 0.01
    with Evaluator.from_spec(spec) as ev:
        res = ev.evaluate(np.random.default_rng(0).uniform(-1, 1, size=(30, 6)))
    assert res.success.any()


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"object": {"builtin": "mug", "scale": -1}}, "greater than 0"),
        ({"object": {"builtin": "mug", "mesh": "x.obj"}}, "exactly one"),
        ({"object": {"builtin": "mug", "friction": [1, 2]}}, "lateral, spinning, rolling"),
        ({"sim": {"window": 600, "max_steps": 480}}, "shorter than max_steps"),
        ({"colour": "red"}, "Extra inputs"),
        ({"support": {"builtin": "table", "pose": {"quaternion": [0, 0, 0, 2]}}}, "unit"),
    ],
)
def test_bad_scenarios_fail_with_a_clear_message(change: dict, match: str) -> None:
    data = {"name": "x", "object": {"builtin": "mug"}, "support": {"builtin": "table"}, **change}
    with pytest.raises(ValidationError, match=match):
        ScenarioSpec.model_validate(data)


def test_mass_is_required_for_a_mesh_file(tmp_path: Path) -> None:
    from placeit.engine.meshes import MeshError

    trimesh.creation.box((0.05,) * 3).export(tmp_path / "box.stl")
    spec = ScenarioSpec.model_validate(
        {
            "name": "x",
            "object": {"mesh": str(tmp_path / "box.stl")},
            "support": {"builtin": "table"},
        }
    )
    with pytest.raises(MeshError, match="mass"):
        Evaluator.from_spec(spec)


def test_an_object_with_more_hulls_than_pybullet_simulates_is_refused(tmp_path: Path) -> None:
    from placeit.engine.meshes import MeshError

    # A bar of 17 cubes given as 17 hulls: PyBullet would silently drop the 17th.
    cubes = []
    for i in range(17):
        cube = trimesh.creation.box((0.01,) * 3)
        cube.apply_translation((0.01 * i, 0.0, 0.0))
        cube.export(tmp_path / f"hull_{i}.stl")
        cubes.append(cube)
    trimesh.util.concatenate(cubes).convex_hull.export(tmp_path / "bar.stl")
    spec = ScenarioSpec.model_validate(
        {
            "name": "bar",
            "object": {
                "mesh": str(tmp_path / "bar.stl"),
                "hulls": [str(tmp_path / f"hull_{i}.stl") for i in range(17)],
                "mass": 0.1,
            },
            "support": {"builtin": "table"},
        }
    )
    with pytest.raises(MeshError, match="at most 16"):
        Evaluator.from_spec(spec)
