"""Domain-randomisation stability test on analytic and real scenes."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from placeit.engine.evaluator import Evaluator
from placeit.engine.scenarios import builtin_scenario
from placeit.engine.stability import draw_perturbations
from tests.conftest import CUBE_SIDE, analytic_spec


@pytest.fixture(scope="module")
def cube(primitive_dir: Path) -> Evaluator:
    with Evaluator.from_spec(analytic_spec(primitive_dir, "cube.stl")) as ev:
        yield ev


def _rest_on_face(ev: Evaluator) -> tuple[np.ndarray, np.ndarray]:
    res = ev.evaluate_poses(
        np.array([[0.0, 0.0, CUBE_SIDE / 2 + 0.002]]), np.array([[0.0, 0, 0, 1]])
    )
    assert res.success[0]
    return res.final_pos, res.final_quat


def test_cube_resting_on_a_face_is_robust(cube: Evaluator) -> None:
    pos, quat = _rest_on_face(cube)
    result = cube.stability_test(pos, quat, draw_perturbations(np.random.default_rng(0), 1, 10))
    assert result.robust[0]
    assert result.returned[0] == 1.0
    assert result.variance_max[0] < cube.scenario.spec.dr.sigma_robust


def test_cube_balanced_on_an_edge_is_not_robust(cube: Evaluator) -> None:
    # Rotated 45° about x, the cube stands on one edge with its centre right above it:
    # an equilibrium, but a maximum of potential energy.
    quat = Rotation.from_euler("x", 45.0, degrees=True).as_quat()[None, :]
    pos = np.array([[0.0, 0.0, CUBE_SIDE / math.sqrt(2.0)]])
    result = cube.stability_test(pos, quat, draw_perturbations(np.random.default_rng(0), 1, 10))
    assert not result.robust[0]
    assert result.returned[0] < 1.0
    assert result.variance_mean[0] > 10 * cube.scenario.spec.dr.sigma_robust


def test_upright_mug_is_robust() -> None:
    with Evaluator.from_spec(builtin_scenario("mug-on-table")) as ev:
        res = ev.evaluate_poses(np.array([[0.0, 0.0, 0.003]]), np.array([[0.0, 0, 0, 1]]))
        assert res.success[0]
        upright = Rotation.from_quat(res.final_quat[0]).apply([0, 0, 1.0])
        assert upright[2] > math.cos(math.radians(2.0))
        result = ev.stability_test(
            res.final_pos, res.final_quat, draw_perturbations(np.random.default_rng(1), 1, 10)
        )
    assert result.robust[0]


def test_same_perturbations_same_statistics(cube: Evaluator) -> None:
    pos, quat = _rest_on_face(cube)
    a = cube.stability_test(pos, quat, draw_perturbations(np.random.default_rng(5), 1, 4))
    b = cube.stability_test(pos, quat, draw_perturbations(np.random.default_rng(5), 1, 4))
    np.testing.assert_array_equal(a.trials, b.trials)


def test_perturbations_use_one_axis_each_and_the_generator_only() -> None:
    p1 = draw_perturbations(np.random.default_rng(9), 50, 10)
    p2 = draw_perturbations(np.random.default_rng(9), 50, 10)
    np.testing.assert_array_equal(p1.axis, p2.axis)
    assert p1.axis.shape == (50, 10)
    assert set(np.unique(p1.axis)) == set(range(6))
    assert set(np.unique(p1.sign)) == {-1.0, 1.0}


def test_mismatched_batch_is_rejected(cube: Evaluator) -> None:
    pos, quat = _rest_on_face(cube)
    with pytest.raises(ValueError, match="perturbations"):
        cube.stability_test(pos, quat, draw_perturbations(np.random.default_rng(0), 2, 3))
