"""Re-binning a run's measures on another grid (``benchmarks/resolution.py``): analytic cases."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from placeit.engine.qd.measurement import MeasureGrid

ROOT = Path(__file__).resolve().parents[2]


sys.path.insert(0, str(ROOT / "benchmarks"))  # the scripts import their siblings, as when run
import resolution  # noqa: E402  (benchmarks/resolution.py)

# Six successes in two measure dimensions, in shuffled evaluation order. On 4 × 4 cells
# (boundaries at -0.5, 0, 0.5) they fill (0, 0) at evaluation 0, (1, 0) at 3, (3, 3) at
# 5 and (3, 2) at 9; evaluation 2 repeats (0, 0) and evaluation 7, at the grid's corner
# (1, 1), is clipped into the edge cell (3, 3). On 2 × 2 cells only (0, 0) at 0 and
# (1, 1) at 5 remain; on one cell, that cell at 0.
EVAL_INDEX = np.array([5, 0, 9, 2, 7, 3])
MEASURES = np.array([[0.9, 0.9], [-0.9, -0.9], [0.6, 0.1], [-0.9, -0.8], [1.0, 1.0], [-0.4, -0.9]])
AT = np.array([0, 1, 4, 6, 10])


@pytest.mark.parametrize(
    ("cells", "expected"),
    [(4, [0, 1, 2, 3, 4]), (2, [0, 1, 1, 2, 2]), (1, [0, 1, 1, 1, 1])],
)
def test_filled_cells_at_each_evaluation_count(cells: int, expected: list[int]) -> None:
    filled = resolution.filled_along(EVAL_INDEX, MEASURES, cells, AT)
    assert filled.tolist() == expected


def test_the_order_of_the_successes_does_not_matter() -> None:
    order = np.argsort(EVAL_INDEX)
    shuffled = resolution.filled_along(EVAL_INDEX[order], MEASURES[order], 4, AT)
    assert shuffled.tolist() == resolution.filled_along(EVAL_INDEX, MEASURES, 4, AT).tolist()


def test_mismatched_measures_are_refused() -> None:
    with pytest.raises(ValueError, match="do not match"):
        resolution.filled_along(EVAL_INDEX[:-1], MEASURES, 4, AT)


def test_coarsening_merges_fine_cells_into_the_coarse_cell_that_holds_them() -> None:
    dims = (6, 6)
    fine = np.ravel_multi_index(([0, 1, 5, 4, 2], [0, 1, 5, 5, 3]), dims)
    # factor 2: (0,0) (0,0) (2,2) (2,2) (1,1) on 3 × 3; factor 3: (0,0) (0,0) (1,1) (1,1)
    # (0,1) on 2 × 2.
    assert resolution.coarsened(fine, dims, 2).tolist() == [0, 4, 8]
    assert resolution.coarsened(fine, dims, 3).tolist() == [0, 1, 3]
    assert resolution.coarsened(fine, dims, 1).tolist() == sorted(fine.tolist())
    with pytest.raises(ValueError, match="does not divide"):
        resolution.coarsened(fine, dims, 4)


def test_coarsened_cells_are_the_cells_of_binning_the_measures_directly() -> None:
    measures = np.random.default_rng(0).uniform(-1.0, 1.0, size=(2000, 6))
    fine = MeasureGrid((6,) * 6).cell_of(measures)
    for factor, coarse in ((2, 3), (3, 2)):
        direct = np.unique(MeasureGrid((coarse,) * 6).cell_of(measures))
        assert resolution.coarsened(fine, (6,) * 6, factor).tolist() == direct.tolist()


def test_stored_measures_round_trip_bit_for_bit() -> None:
    methods = resolution.methods
    values = np.random.default_rng(1).uniform(-1.0, 1.0, size=(50, 6))
    index = np.sort(np.random.default_rng(2).choice(1000, 50, replace=False))
    record = methods.encode_measures(index, values)
    got_index, got_values = methods.decode_measures(record)
    assert got_index.tolist() == index.tolist()
    assert np.array_equal(got_values, values)
