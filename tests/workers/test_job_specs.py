"""Job and experiment specs: validation, scenario resolution, the stored form."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import ValidationError

from placeit.config import DataLayout
from placeit.schemas.api import JobCreate
from placeit.schemas.jobs import MAX_ATTEMPTS, ExperimentSpec, JobOptions, JobSpec
from placeit.schemas.scenario import ScenarioSpec
from placeit.workers.batch import expand, idempotency_key, load_experiment
from placeit.workers.jobs import (
    InvalidJobSpec,
    load_job_spec_file,
    parse_job_spec,
    resolve_job_spec,
)
from tests.workers.jobs_testing import TINY_SEARCH, job_spec, write_yaml


def test_the_design_example_validates_with_defaults() -> None:
    spec = JobSpec.model_validate(
        {"scenario": "mug-on-table", "method": "cma_mae", "budget": 20000, "seed": 0,
         "dr": {"trials": 10}, "qdgp": False}
    )  # fmt: skip
    assert spec.dr.enabled and spec.dr.trials == 10
    assert spec.max_attempts == 3
    assert spec.search.batch_size == 500  # SearchParams defaults
    assert not spec.is_resolved


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"budget": 0}, "budget"),
        ({"budget": 10_000_001}, "budget"),
        ({"seed": -1}, "seed"),
        ({"method": "gradient_descent"}, "method"),
        ({"qdgp": "yes"}, "qdgp must be true, false or a mapping"),
        ({"qdgp": {"grasp_budget": 0}}, "grasp_budget"),
        ({"qdgp": {"hand": "robotiq"}}, "unknown hand"),
        ({"colour": "blue"}, "colour"),
        ({"search": {"batch_sise": 5}}, "batch_sise"),
        ({"scenario": None}, "give the scenario"),
        ({"scenario_id": "abc"}, "not both"),
    ],
)
def test_invalid_specs_say_which_field(change: dict[str, object], message: str) -> None:
    data = {**job_spec(), **change}
    with pytest.raises(InvalidJobSpec, match=message):
        parse_job_spec(data)


def test_dr_false_or_zero_trials_disables_the_filter() -> None:
    assert not JobSpec.model_validate({**job_spec(), "dr": False}).dr.active
    off = JobSpec.model_validate({**job_spec(), "dr": {"trials": 0}})
    assert not off.dr.active
    assert JobSpec.model_validate({**job_spec(), "dr": {"trials": 3}}).dr.active


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"budget": "100"}, "must be a number"),
        ({"seed": "0"}, "must be a number"),
        ({"budget": True}, "must be a number"),
        ({"budget": 100.5}, "whole number"),
        ({"max_attempts": MAX_ATTEMPTS + 1}, "max_attempts"),
        ({"dr": {"trials": "3"}}, "must be a number"),
    ],
)
def test_numbers_are_numbers_and_limits_are_one(change: dict[str, object], message: str) -> None:
    with pytest.raises(InvalidJobSpec, match=message):
        parse_job_spec({**job_spec(), **change})


def test_an_integral_json_number_is_an_integer() -> None:
    assert parse_job_spec({**job_spec(), "budget": 1e3}).budget == 1000


def test_the_api_request_is_the_job_options_with_its_own_scenario_fields() -> None:
    shared = set(JobOptions.model_fields)
    assert shared <= set(JobCreate.model_fields) and shared <= set(JobSpec.model_fields)
    body = JobCreate.model_validate(
        {"scenario": "mug-on-table", "method": "cma_mae", "budget": 5_000_000}
    )  # the server checks its own budget limit, with one message
    spec = JobSpec(scenario="mug-on-table", **body.options())
    assert spec.budget == 5_000_000 and spec.placements == "elites"


def test_resolving_embeds_the_scenario_with_the_dr_override() -> None:
    spec = resolve_job_spec(JobSpec.model_validate(job_spec(dr={"trials": 4})))
    assert isinstance(spec.scenario, ScenarioSpec)
    assert spec.scenario_ref == "mug-on-table"
    stored = spec.to_catalogue()
    assert stored["scenario"]["name"] == "mug-on-table"
    again = JobSpec.model_validate(stored)  # the stored form round-trips
    assert again == spec
    assert again.scenario_spec.dr.trials == 4
    assert again.search.batch_size == TINY_SEARCH["batch_size"]


def test_scenario_paths_are_relative_to_the_spec_file(tmp_path: Path, primitive_dir: Path) -> None:
    write_yaml(
        tmp_path / "scenes" / "cube.yaml",
        {"name": "cube-on-plane", "object": {"mesh": str(primitive_dir / "cube.stl"), "mass": 0.2},
         "support": {"mesh": str(primitive_dir / "plane.stl")}},
    )  # fmt: skip
    path = write_yaml(tmp_path / "job.yaml", job_spec(scenario="scenes/cube.yaml"))
    spec = load_job_spec_file(path)
    assert spec.scenario_name == "cube-on-plane"
    assert spec.scenario_ref == "scenes/cube.yaml"


def test_unknown_scenarios_and_missing_files_are_clear(tmp_path: Path) -> None:
    with pytest.raises(InvalidJobSpec, match="built-in scenarios are"):
        load_job_spec_file(write_yaml(tmp_path / "a.yaml", job_spec(scenario="mug-on-moon")))
    with pytest.raises(InvalidJobSpec, match="scenario file not found"):
        load_job_spec_file(write_yaml(tmp_path / "b.yaml", job_spec(scenario="nope.yaml")))
    with pytest.raises(InvalidJobSpec, match="job spec file not found"):
        load_job_spec_file(tmp_path / "missing.yaml")
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    with pytest.raises(InvalidJobSpec, match="must be a YAML mapping"):
        load_job_spec_file(tmp_path / "list.yaml")


def test_scenario_id_specs_need_the_api() -> None:
    spec = JobSpec.model_validate({**job_spec(scenario=None), "scenario_id": "s1"})
    with pytest.raises(InvalidJobSpec, match="REST API"):
        resolve_job_spec(spec)


def test_an_experiment_expands_to_its_grid(tmp_path: Path) -> None:
    path = write_yaml(
        tmp_path / "exp.yaml",
        {"name": "grid", "scenarios": ["mug-on-table", "banana-on-table"],
         "methods": ["me_rand", "rand_sample"], "seeds": [0, 1, 2], "budgets": [100, 200],
         "search": TINY_SEARCH},
    )  # fmt: skip
    experiment = load_experiment(path)
    assert experiment.size == 24
    specs = expand(experiment)
    assert len(specs) == 24
    assert all(s.is_resolved for s in specs)
    assert {(s.scenario_name, s.method.value, s.seed, s.budget) for s in specs} == {
        (sc, m, seed, b)
        for sc in ("mug-on-table", "banana-on-table")
        for m in ("me_rand", "rand_sample")
        for seed in (0, 1, 2)
        for b in (100, 200)
    }
    keys = {idempotency_key(experiment, s) for s in specs}
    assert len(keys) == 24  # one job per grid point, stable across re-runs
    assert keys == {idempotency_key(experiment, s) for s in expand(experiment)}


def test_experiment_errors_are_clear(tmp_path: Path) -> None:
    with pytest.raises(ValidationError):
        ExperimentSpec.model_validate({"name": "x", "scenarios": [], "methods": ["me_rand"],
                                       "budgets": [1]})  # fmt: skip
    path = write_yaml(tmp_path / "e.yaml", {"scenarios": ["mug-on-table"], "methods": ["me_rand"],
                                            "budgets": [0]})  # fmt: skip
    with pytest.raises(InvalidJobSpec, match="budgets"):
        load_experiment(path)


def test_partial_folder_names_round_trip() -> None:
    layout = DataLayout(Path("/d"))
    partial = layout.partial_dir("job1", 3, "ds9")
    assert partial.parent == Path("/d/datasets")
    assert DataLayout.parse_partial(partial.name) == ("job1", 3, "ds9")
    assert DataLayout.parse_partial("ds9") is None


def test_qdgp_is_false_true_or_a_mapping_and_false_is_stored_as_false() -> None:
    off = JobSpec.model_validate(job_spec())
    assert off.qdgp is None
    assert off.model_dump(mode="json")["qdgp"] is False  # job identities of old jobs keep
    on = JobSpec.model_validate({**job_spec(), "qdgp": True})
    assert on.qdgp is not None and on.qdgp.grasp_budget == 2000
    custom = JobSpec.model_validate({**job_spec(), "qdgp": {"grasp_budget": 50, "hand": "panda"}})
    assert custom.qdgp is not None and custom.qdgp.grasp_budget == 50
    again = JobSpec.model_validate(custom.model_dump(mode="json"))
    assert again.qdgp == custom.qdgp


def test_an_experiment_gives_every_job_its_qdgp_options() -> None:
    grid = {"name": "x", "scenarios": ["mug-on-table"], "methods": ["me_rand"], "budgets": [10]}
    assert all(s.qdgp is None for s in ExperimentSpec.model_validate(grid).job_specs())
    on = ExperimentSpec.model_validate({**grid, "seeds": [0, 1], "qdgp": {"grasp_budget": 50}})
    assert [s.qdgp.grasp_budget for s in on.job_specs() if s.qdgp] == [50, 50]
    assert on.model_dump(mode="json")["qdgp"]["grasp_budget"] == 50
    with pytest.raises(ValidationError, match="qdgp must be true, false or a mapping"):
        ExperimentSpec.model_validate({**grid, "qdgp": "yes"})
