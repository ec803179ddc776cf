"""Strict and finite numbers at every depth of POST /v1/jobs and POST /v1/scenarios.

Issue 32 items 4 and 5: ``qdgp.grasp_budget: "100"``, ``search.alpha: "0.01"``,
``crosscheck: "true"`` or ``1`` and ``report: "no"`` were accepted and silently
converted; ``sim.sigma_stable: 1e999`` gave a 500 and ``qdgp.hand.palm_com:
[1e999, 0, 0]`` was stored as ``[null, 0, 0]``. The walks below send a wrong value to
every number and boolean field the two request models reach, through the real app, and
expect a 422 naming that field with nothing stored.
"""

from __future__ import annotations

import json
from typing import Any

import pytest

from placeit.schemas.api import JobCreate, ScenarioCreate
from tests.api.api_testing import Harness, error_of
from tests.schemas.schema_walking import Leaf, body_with, leaves

JOB = {"scenario": "mug-on-table", "method": "rand_sample", "budget": 100}
SCENARIO = {"name": "strict", "object": {"builtin": "mug"}, "support": {"builtin": "table"}}
ROOTS: dict[str, tuple[type, dict[str, Any]]] = {
    "/v1/jobs": (JobCreate, JOB),
    "/v1/scenarios": (ScenarioCreate, SCENARIO),
}


def _cases(kinds: tuple[type, ...]) -> list[tuple[str, Leaf]]:
    return [
        (route, leaf)
        for route, (model, _) in ROOTS.items()
        for leaf in leaves(model)
        if leaf.kind in kinds
    ]


NUMBERS = _cases((int, float))
BOOLEANS = _cases((bool,))
FLOATS = _cases((float,))


def _id(case: tuple[str, Leaf]) -> str:
    return f"{case[0].rsplit('/', 1)[-1]}:{case[1].dotted}"


def _refused(api: Harness, route: str, leaf: Leaf, value: Any) -> dict[str, Any]:
    """Posts the route's valid body with ``value`` at the leaf; asserts a 422 naming it."""
    body = body_with(ROOTS[route][1], leaf, value)
    before = api.counts()
    r = api.client.post(  # json.dumps writes inf as the JSON literal Infinity
        route,
        headers={**api.auth(), "Content-Type": "application/json"},
        content=json.dumps(body).encode(),
    )
    assert r.status_code == 422, f"{leaf.dotted} = {value!r}: {r.status_code} {r.text}"
    error = error_of(r)
    assert error["code"] == "validation_error", error
    assert error["field"] is not None and error["field"].startswith(leaf.dotted), (
        f"{leaf.dotted} = {value!r}: the error names {error['field']!r}: {error}"
    )
    assert api.counts() == before
    return dict(error)


def test_the_walk_finds_the_fields_of_the_issue() -> None:
    paths = {leaf.dotted for _, leaf in NUMBERS + BOOLEANS}
    assert {
        "budget",
        "qdgp.grasp_budget",
        "qdgp.pairs_per_placement",
        "search.alpha",
        "search.batch_size",
        "crosscheck",
        "report",
        "qdgp.hand.palm_com.0",
        "sim.sigma_stable",
        "dr.sigma_robust",
        "dr.return_angle",
        "object.scale",
        "measure_resolution.5",
    } <= paths
    assert len(NUMBERS) > 140, len(NUMBERS)


@pytest.mark.parametrize("case", NUMBERS, ids=_id)
def test_a_string_for_a_number_is_refused(api: Harness, case: tuple[str, Leaf]) -> None:
    route, leaf = case
    _refused(api, route, leaf, "1")


@pytest.mark.parametrize("case", BOOLEANS, ids=_id)
@pytest.mark.parametrize("value", ["true", "no", 1, 0])
def test_a_string_or_number_for_a_boolean_is_refused(
    api: Harness, case: tuple[str, Leaf], value: Any
) -> None:
    route, leaf = case
    _refused(api, route, leaf, value)


@pytest.mark.parametrize("case", FLOATS, ids=_id)
def test_an_infinite_float_is_refused(api: Harness, case: tuple[str, Leaf]) -> None:
    route, leaf = case
    error = _refused(api, route, leaf, float("inf"))
    assert "finite" in error["message"], error


@pytest.mark.parametrize(
    ("route", "literal", "field"),
    [
        ("/v1/jobs", '"qdgp": {"hand": {"palm_com": [1e999, 0, 0]}}', "qdgp.hand.palm_com.0"),
        ("/v1/jobs", '"search": {"alpha": NaN}', "search.alpha"),
        ("/v1/jobs", '"search": {"sigma0": -Infinity}', "search.sigma0"),
        (
            "/v1/jobs",
            '"qdgp": {"grasp_eval": {"lift_time": Infinity}}',
            "qdgp.grasp_eval.lift_time",
        ),
        ("/v1/jobs", '"budget": 1e999', "budget"),
        ("/v1/scenarios", '"sim": {"sigma_stable": 1e999}', "sim.sigma_stable"),
        ("/v1/scenarios", '"sim": {"sigma_stable": Infinity}', "sim.sigma_stable"),
        ("/v1/scenarios", '"dr": {"sigma_robust": NaN}', "dr.sigma_robust"),
        ("/v1/scenarios", '"dr": {"return_angle": Infinity}', "dr.return_angle"),
        ("/v1/scenarios", '"dr": {"return_position": 1e999}', "dr.return_position"),
        ("/v1/scenarios", '"release_height": NaN', "release_height"),
        (
            "/v1/scenarios",
            '"support": {"builtin": "table", "pose": {"position": [0, NaN, 0]}}',
            "support.pose.position.1",
        ),
    ],
)
def test_non_finite_json_literals_are_a_422_naming_the_field(
    api: Harness, route: str, literal: str, field: str
) -> None:
    base = json.dumps(ROOTS[route][1])
    body = base[:-1] + ", " + literal + "}"
    before = api.counts()
    r = api.client.post(
        route, headers={**api.auth(), "Content-Type": "application/json"}, content=body.encode()
    )
    assert r.status_code == 422, r.text
    error = error_of(r)
    assert error["field"] == field, error
    assert api.counts() == before


def test_integral_numbers_and_lists_still_work(api: Harness) -> None:
    """JSON has one number type and no tuples: ``1`` for a float, lists for tuples."""
    job = {
        **JOB,
        "budget": 1e2,
        "search": {"alpha": 1, "contact_axis": [0, 0, 1]},
        "qdgp": {"hand": {"palm_com": [0, 0, 0.04], "finger_force": 70}, "grasp_budget": 50},
        "crosscheck": False,
        "report": False,
    }
    r = api.client.post("/v1/jobs", headers=api.auth(), json=job)
    assert r.status_code == 202, r.text
    scenario = {
        **SCENARIO,
        "name": "strict-ok",
        "object": {"builtin": "mug", "scale": 1, "friction": [1, 0, 0]},
        "sim": {"sigma_stable": 1e-6, "early_exit": False},
        "measure_resolution": [6, 6, 6, 6, 6, 6],
    }
    r = api.client.post("/v1/scenarios", headers=api.auth(), json=scenario)
    assert r.status_code == 201, r.text
    assert r.json()["spec"]["sim"]["early_exit"] is False
