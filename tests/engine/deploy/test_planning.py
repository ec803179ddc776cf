"""Joint-space planning in the cell: collision-free paths, failures, seeds, timing."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from placeit.engine.deploy.arm import HOME
from placeit.engine.deploy.cell import cell_layout
from placeit.engine.deploy.ik import solve_ik
from placeit.engine.deploy.planning import (
    CHECK_STEP,
    PlanFailed,
    PlanningScene,
    interpolate_path,
    plan_path,
    time_parameterize,
)
from placeit.engine.scenarios import builtin_scenario
from placeit.engine.scene import resolve_scenario

DOWN = Rotation.from_euler("x", 180.0, degrees=True).as_quat()


@pytest.fixture(scope="module")
def scene() -> PlanningScene:
    # the mug tree (0.3 m tall) stands between the two hand poses
    scenario = resolve_scenario(builtin_scenario("hanging-mug"))
    with PlanningScene(scenario, cell_layout(scenario)) as s:
        yield s


@pytest.fixture(scope="module")
def ends(scene: PlanningScene) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    qa = solve_ik(
        scene.model, np.array([-0.2, 0.0, 0.25]), DOWN, HOME, rng, is_valid=scene.is_valid
    )
    qb = solve_ik(scene.model, np.array([0.2, 0.0, 0.2]), DOWN, qa, rng, is_valid=scene.is_valid)
    return qa, qb


def test_the_straight_line_is_blocked(
    scene: PlanningScene, ends: tuple[np.ndarray, np.ndarray]
) -> None:
    assert not scene.path_is_valid(np.stack(ends))


def test_the_planned_path_is_collision_free(
    scene: PlanningScene, ends: tuple[np.ndarray, np.ndarray]
) -> None:
    qa, qb = ends
    path = plan_path(scene, qa, qb, 7)
    assert np.allclose(path[0], qa) and np.allclose(path[-1], qb) and len(path) > 2
    states = interpolate_path(path, CHECK_STEP / 2)
    assert all(scene.is_valid(q) for q in states)


def test_the_same_seed_gives_the_same_path(
    scene: PlanningScene, ends: tuple[np.ndarray, np.ndarray]
) -> None:
    a = plan_path(scene, *ends, 3)
    b = plan_path(scene, *ends, 3)
    c = plan_path(scene, *ends, 4)
    assert np.array_equal(a, b)
    assert a.shape != c.shape or not np.array_equal(a, c)


def test_a_goal_inside_the_support_fails(
    scene: PlanningScene, ends: tuple[np.ndarray, np.ndarray]
) -> None:
    # the hand inside the mug tree's trunk (x = y = 0, 0.1 m up)
    q_in = solve_ik(scene.model, np.array([0.0, 0.0, 0.1]), DOWN, ends[0], np.random.default_rng(0))
    assert not scene.is_valid(q_in)
    with pytest.raises(PlanFailed):
        plan_path(scene, ends[0], q_in, 1)


def test_time_parameterisation_respects_the_limits(
    scene: PlanningScene, ends: tuple[np.ndarray, np.ndarray]
) -> None:
    limits = scene.model.limits
    path = plan_path(scene, *ends, 7)
    traj = time_parameterize(path, limits, velocity_scale=1.0, acceleration_scale=1.0)
    assert np.all(np.diff(traj.time) > 0)
    assert np.allclose(traj.position[0], path[0]) and np.allclose(traj.position[-1], path[-1])
    assert np.all(np.abs(traj.velocity) <= limits.velocity * (1 + 1e-6))
    assert np.all(np.abs(traj.acceleration) <= limits.acceleration * (1 + 1e-6))
    # the samples stay on the checked straight pieces: every sample is valid
    assert all(scene.is_valid(q) for q in traj.position[::5])
    # and a slower scale takes longer
    slow = time_parameterize(path, limits, velocity_scale=0.5, acceleration_scale=0.5)
    assert slow.duration > traj.duration
