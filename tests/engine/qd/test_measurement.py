from __future__ import annotations

import json

import numpy as np
import pytest
from ribs.archives import GridArchive

from placeit.engine.qd.measurement import (
    MeasureGrid,
    MeasurementArchive,
    MeasurementCurve,
    resolve_resolution,
)


def hand_batch() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    # On a 2 x 2 grid: (-0.5, -0.5) is cell 0, (-0.5, 0.5) cell 1, (0.5, -0.5) cell 2,
    # (0.5, 0.5) cell 3.
    measures = np.array([[-0.5, -0.5], [0.5, 0.5], [-0.5, -0.5], [0.5, -0.5], [np.nan, 0.0]])
    fitness = np.array([-1.0, -2.0, -0.5, -3.0, np.nan])
    success = np.array([True, True, True, False, False])
    return measures, fitness, success


def test_scores_on_hand_made_batch() -> None:
    archive = MeasurementArchive([2, 2], 2, f_min=-10.0)
    assert archive.cells == 4
    assert (archive.filled, archive.coverage, archive.qd_score) == (0, 0.0, 0.0)
    assert archive.success_rate == 0.0

    new = archive.add(*hand_batch())

    assert new == 2
    assert archive.filled == 2
    assert archive.coverage == 0.5
    # Best per cell: cell 0 holds max(-1, -0.5) = -0.5, cell 3 holds -2; the failure in
    # cell 2 counts as an evaluation only.
    assert archive.qd_score == (-0.5 + 10.0) + (-2.0 + 10.0)
    assert archive.evaluations == 5
    assert archive.successes == 3
    assert archive.success_rate == 3 / 5
    data = archive.data()
    np.testing.assert_array_equal(data["cell"], [0, 3])
    np.testing.assert_array_equal(data["fitness"], [-0.5, -2.0])
    assert data["cell"].dtype == np.int64


def test_better_fitness_replaces_and_worse_does_not() -> None:
    archive = MeasurementArchive([2, 2], 2, f_min=-10.0)
    archive.add(np.array([[0.5, 0.5]]), np.array([-2.0]), np.array([True]))
    assert archive.add(np.array([[0.6, 0.9]]), np.array([-4.0]), np.array([True])) == 0
    assert archive.qd_score == 8.0
    archive.add(np.array([[0.9, 0.6]]), np.array([-1.0]), np.array([True]))
    assert archive.qd_score == 9.0
    assert archive.filled == 1


def test_default_offset_is_paper_f_min() -> None:
    archive = MeasurementArchive([4], 1)
    assert archive.f_min == -10_000.0
    archive.add(np.array([[0.1]]), np.array([-0.25]), np.array([True]))
    assert archive.qd_score == 10_000.0 - 0.25


def test_invalid_successes_raise_and_add_nothing() -> None:
    archive = MeasurementArchive([2, 2], 2, f_min=-10.0)
    with pytest.raises(ValueError, match="finite measures"):
        archive.add(np.array([[np.nan, 0.0]]), np.array([-1.0]), np.array([True]))
    with pytest.raises(ValueError, match="above f_min"):
        archive.add(np.array([[0.0, 0.0]]), np.array([-11.0]), np.array([True]))
    with pytest.raises(ValueError, match="above f_min"):
        archive.add(np.array([[0.0, 0.0]]), np.array([np.nan]), np.array([True]))
    with pytest.raises(ValueError, match="boolean"):
        archive.add(np.array([[0.0, 0.0]]), np.array([-1.0]), np.array([1]))
    with pytest.raises(ValueError, match="shape"):
        archive.add(np.array([[0.0, 0.0, 0.0]]), np.array([-1.0]), np.array([True]))
    with pytest.raises(ValueError, match="shape"):
        archive.add(np.array([[0.0, 0.0]]), np.array([-1.0, -2.0]), np.array([True]))
    assert (archive.evaluations, archive.filled) == (0, 0)


def test_cells_match_pyribs_grid_archive() -> None:
    rng = np.random.default_rng(0)
    dims = (3, 5, 7)
    boundaries = np.linspace(-1.0, 1.0, 8)
    measures = np.concatenate(
        [
            rng.uniform(-1.0, 1.0, (2000, 3)),
            rng.uniform(-3.0, 3.0, (200, 3)),  # out of range: edge cells
            np.stack([boundaries, boundaries, boundaries], axis=1),
            np.stack([boundaries - 1e-9, boundaries + 1e-9, boundaries - 1e-6], axis=1),
        ]
    )
    pyribs = GridArchive(solution_dim=1, dims=dims, ranges=[(-1.0, 1.0)] * 3)
    ours = MeasureGrid(dims).cell_of(measures)
    assert ours.dtype == np.int64
    np.testing.assert_array_equal(ours, pyribs.index_of(measures))
    np.testing.assert_array_equal(
        MeasurementArchive(dims, 3).cell_of(measures), pyribs.index_of(measures)
    )


def test_corner_cells() -> None:
    grid = MeasureGrid((4, 4))
    np.testing.assert_array_equal(
        grid.cell_of(np.array([[-1.0, -1.0], [1.0, 1.0], [-1.0, 1.0], [5.0, -5.0]])),
        [0, 15, 3, 12],
    )
    assert grid.cell_of(np.zeros((0, 2))).shape == (0,)


def test_scores_match_pyribs_on_random_data() -> None:
    rng = np.random.default_rng(1)
    measures = rng.uniform(-1.0, 1.0, (3000, 2))
    fitness = -rng.random(3000)
    success = rng.random(3000) < 0.4
    ours = MeasurementArchive([10, 10], 2)
    for start in range(0, 3000, 500):
        part = slice(start, start + 500)
        ours.add(measures[part], fitness[part], success[part])
    pyribs = GridArchive(
        solution_dim=1, dims=[10, 10], ranges=[(-1.0, 1.0)] * 2, qd_score_offset=-10_000.0
    )
    pyribs.add(np.zeros((success.sum(), 1)), fitness[success], measures[success])
    assert ours.filled == pyribs.stats.num_elites
    assert ours.coverage == pytest.approx(float(pyribs.stats.coverage))
    assert ours.qd_score == pytest.approx(float(pyribs.stats.qd_score), rel=1e-12)
    order = np.argsort(pyribs.data("index"))
    np.testing.assert_array_equal(ours.data()["cell"], pyribs.data("index")[order])
    np.testing.assert_array_equal(ours.data()["fitness"], pyribs.data("objective")[order])


def test_resolution_rules() -> None:
    assert resolve_resolution([5], 3) == (5, 5, 5)
    assert resolve_resolution(4, 2) == (4, 4)
    assert resolve_resolution((2, 3), 2) == (2, 3)
    with pytest.raises(ValueError, match="one entry per dimension"):
        resolve_resolution([2, 3], 3)
    with pytest.raises(ValueError, match="positive int"):
        resolve_resolution([0, 3], 2)
    with pytest.raises(ValueError, match="positive int"):
        resolve_resolution([2], 0)
    with pytest.raises(ValueError, match="coarser"):
        resolve_resolution([2**16], 2)


def test_state_round_trip() -> None:
    archive = MeasurementArchive([2, 2], 2, f_min=-10.0)
    archive.add(*hand_batch())
    restored = MeasurementArchive.from_state(archive.state())
    assert restored.resolution == (2, 2)
    assert restored.f_min == -10.0
    for name in ("filled", "coverage", "qd_score", "evaluations", "successes"):
        assert getattr(restored, name) == getattr(archive, name)
    for key, value in archive.data().items():
        np.testing.assert_array_equal(restored.data()[key], value)
    # The restored archive keeps working.
    restored.add(np.array([[0.5, -0.5]]), np.array([-1.0]), np.array([True]))
    assert restored.filled == 3
    with pytest.raises(ValueError, match="not a MeasurementArchive state"):
        MeasurementArchive.from_state(b"nonsense")


def test_curve_records_steps_and_exports() -> None:
    archive = MeasurementArchive([2, 2], 2, f_min=-10.0)
    curve = MeasurementCurve()
    archive.add(*hand_batch())
    first = curve.record(archive)
    assert (first.evaluations, first.filled, first.coverage) == (5, 2, 0.5)
    archive.add(np.array([[0.5, -0.5], [0.0, 0.0]]), np.array([-1.0, 0.0]), np.array([True, False]))
    curve.record(archive)
    curve.record(archive)  # same evaluation count: replaces, does not duplicate
    assert len(curve) == 2

    arrays = curve.to_numpy()
    np.testing.assert_array_equal(arrays["evaluations"], [5, 7])
    np.testing.assert_array_equal(arrays["filled"], [2, 3])
    np.testing.assert_array_equal(arrays["coverage"], [0.5, 0.75])
    np.testing.assert_array_equal(arrays["qd_score"], [17.5, 26.5])
    np.testing.assert_array_equal(arrays["success_rate"], [3 / 5, 4 / 7])
    assert arrays["evaluations"].dtype == np.int64

    as_dict = curve.to_dict()
    assert json.loads(json.dumps(as_dict)) == as_dict
    again = MeasurementCurve.from_dict(as_dict)
    assert again.points == curve.points

    at = curve.at([0, 4, 5, 6, 7, 100])
    np.testing.assert_array_equal(at["filled"], [0, 0, 2, 2, 3, 3])
    np.testing.assert_array_equal(at["coverage"], [0.0, 0.0, 0.5, 0.5, 0.75, 0.75])


def test_curve_refuses_going_back() -> None:
    big = MeasurementArchive([2], 1)
    big.add(np.zeros((3, 1)), -np.ones(3), np.ones(3, dtype=bool))
    curve = MeasurementCurve()
    curve.record(big)
    with pytest.raises(ValueError, match="one archive per curve"):
        curve.record(MeasurementArchive([2], 1))
    with pytest.raises(ValueError, match="lacks fields"):
        MeasurementCurve.from_dict({"evaluations": [1]})
