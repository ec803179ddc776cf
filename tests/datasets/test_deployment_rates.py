"""The deployment outcome table: its keyframe columns, per-world rates and median costs."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pytest

from placeit.datasets.deployments import DeploymentRows, deployments_table, outcome_rates
from placeit.engine.deploy.episode import N_KEYFRAMES, EpisodeResults
from placeit.schemas.datasets import DEPLOYMENTS_SCHEMA, KEYFRAMES


def _table(rows: list[dict[str, object]]) -> pa.Table:
    """A deployments table: the given columns, every other column a typed placeholder."""
    cols: dict[str, list[object]] = {}
    for field in DEPLOYMENTS_SCHEMA:
        if pa.types.is_string(field.type):
            filler: object = "robust"
        elif pa.types.is_boolean(field.type):
            filler = True
        elif pa.types.is_integer(field.type):
            filler = 0
        elif pa.types.is_fixed_size_list(field.type):
            filler = None
        else:
            filler = 0.0
        cols[field.name] = [row.get(field.name, filler) for row in rows]
    return pa.Table.from_pydict(cols, schema=DEPLOYMENTS_SCHEMA)


def _episode(outcome: str, keyframes: np.ndarray, tried: int = 1) -> dict[str, object]:
    nan = float("nan")
    return {
        "outcome": outcome, "position_error": nan, "rotation_error": nan,
        "final_position": np.zeros(3), "final_quat": np.array([0.0, 0.0, 0.0, 1.0]),
        "ik_seconds": 0.1, "planning_seconds": 0.2, "execution_seconds": 0.3,
        "planned_length": 1.0, "trajectory_length": 1.0, "grasps_tried": tried,
        "keyframes_q": keyframes, "keyframes_object": keyframes + 100.0,
    }  # fmt: skip


def test_keyframes_are_fixed_size_lists_null_when_not_executed() -> None:
    k = len(KEYFRAMES)
    assert N_KEYFRAMES == k == 8
    executed = np.arange(k * 7, dtype=float).reshape(k, 7)
    executed[-1] = np.nan  # an instant the world did not report
    results = EpisodeResults.one_of(
        [
            _episode("success", executed),
            _episode("ik_failed", np.full((k, 7), np.nan), tried=3),
        ]
    )
    n = len(results)
    table = deployments_table(
        DeploymentRows(
            world=np.array(["mujoco", "mujoco"], dtype=object), episode=np.arange(n),
            select="random", eval_index=np.arange(n), grasp_id=np.arange(n), robust=None,
            pick_eval_index=np.arange(n), pick_position=np.zeros((n, 3)),
            pick_quat=np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)), seed=np.arange(n),
            results=results,
        )
    )  # fmt: skip
    assert table.schema == DEPLOYMENTS_SCHEMA
    for name, offset in (("keyframes_q", 0.0), ("keyframes_object", 100.0)):
        assert table.schema.field(name).type == pa.list_(pa.float64(), k * 7)
        assert "instant" in table.schema.field(name).metadata[b"doc"].decode()
        first, second = table[name].to_pylist()
        assert second is None  # not executed: null
        values = np.asarray(first, dtype=float).reshape(k, 7)  # instant-major
        np.testing.assert_array_equal(values[:-1], executed[:-1] + offset)
        assert np.isnan(values[-1]).all()  # not reported: NaN, the row itself not null
    # the empty table keeps its types
    empty = EpisodeResults.empty()
    assert empty.keyframes_q.shape == (0, k, 7)


def test_median_costs_count_only_the_episodes_that_reached_each_step() -> None:
    def row(world: str, outcome: str, ik: float, plan: float, run: float) -> dict[str, object]:
        return {
            "world": world, "outcome": outcome, "ik_seconds": ik,
            "planning_seconds": plan, "execution_seconds": run,
        }  # fmt: skip

    table = _table(
        [
            row("mujoco", "ik_failed", 0.1, 0.0, 0.0),
            row("mujoco", "ik_failed", 0.1, 0.0, 0.0),
            row("mujoco", "plan_failed", 0.2, 1.5, 0.0),
            row("mujoco", "success", 0.3, 0.5, 0.8),
            row("bullet-dr", "ik_failed", 0.4, 0.0, 0.0),
        ]
    )
    rates = outcome_rates(table)
    assert list(rates) == ["mujoco", "bullet-dr"]
    mujoco = rates["mujoco"]
    assert mujoco["episodes"] == 4 and mujoco["success_rate"] == pytest.approx(0.25)
    assert mujoco["outcomes"]["ik_failed"] == 2  # type: ignore[index]
    # planning over the 2 planned episodes, execution over the 1 executed one
    medians = mujoco["median_seconds"]
    assert medians == {"ik": pytest.approx(0.15), "planning": 1.0, "execution": 0.8}
    assert rates["bullet-dr"]["median_seconds"] == {"ik": 0.4, "planning": None, "execution": None}
    # executed: neither ik_failed nor plan_failed — 1 of mujoco's 4, 0 of bullet-dr's 1
    assert mujoco["executed"] == 1 and mujoco["success_rate_executed"] == 1.0
    assert rates["bullet-dr"]["executed"] == 0
    assert rates["bullet-dr"]["success_rate_executed"] is None
    assert rates["bullet-dr"]["success_interval_executed"] is None
    low, high = mujoco["success_interval"]  # type: ignore[misc]
    assert low < 0.25 < high


def test_wilson_intervals_match_their_closed_form() -> None:
    from placeit.datasets.deployments import wilson_interval

    # Reference values (Wilson 1927; e.g. Agresti & Coull 1998, table 1 style), z = 1.96
    assert wilson_interval(0, 20) == pytest.approx((0.0, 0.16113), abs=1e-4)
    assert wilson_interval(18, 20) == pytest.approx((0.69897, 0.97211), abs=1e-4)
    assert wilson_interval(10, 20) == pytest.approx((0.29930, 0.70070), abs=1e-4)
    assert wilson_interval(20, 20) == pytest.approx((0.83887, 1.0), abs=1e-4)
    assert wilson_interval(0, 0) is None
    with pytest.raises(ValueError, match="successes"):
        wilson_interval(3, 2)
