"""Local YAML files keep working with strict numbers: ``1e-6`` is a float, ``"1"`` is not."""

from __future__ import annotations

from pathlib import Path

import pytest

from placeit.schemas.scenario import ScenarioSpec
from placeit.workers.jobs import InvalidJobSpec, load_job_spec_file

SCENARIO = """\
name: yaml-numbers
object: {builtin: mug}
support: {builtin: table}
sim: {sigma_stable: 1e-6, dt: 4.1666e-3}
dr: {rest_variance: 1E-8}
"""


def test_exponents_without_a_dot_are_numbers(tmp_path: Path) -> None:
    path = tmp_path / "s.yaml"
    path.write_text(SCENARIO, encoding="utf-8")
    spec = ScenarioSpec.from_yaml(path)
    assert spec.sim.sigma_stable == 1e-6
    assert spec.dr.rest_variance == 1e-8
    job = tmp_path / "job.yaml"
    job.write_text(
        "scenario: s.yaml\nmethod: rand_sample\nbudget: 1e3\nsearch: {alpha: 1e-2}\n",
        encoding="utf-8",
    )
    loaded = load_job_spec_file(job)
    assert loaded.budget == 1000
    assert loaded.search.alpha == 0.01


def test_a_quoted_number_is_still_refused(tmp_path: Path) -> None:
    job = tmp_path / "job.yaml"
    job.write_text(
        'scenario: mug-on-table\nmethod: rand_sample\nbudget: 10\nsearch: {alpha: "0.01"}\n',
        encoding="utf-8",
    )
    with pytest.raises(InvalidJobSpec, match=r"search\.alpha"):
        load_job_spec_file(job)
