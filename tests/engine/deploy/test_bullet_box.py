"""The Bullet world on an analytic scene: a 5 cm cube (0.2 kg) picked, carried and placed.

The support is a 1 m plate whose top face is z = 0 (tests/conftest.py); the pick table
(top at z = 0 too) stands on it, beside the arm. The cube is grasped from above across
two opposite faces, so the grasp is exact and the placement must be within 1 cm / 10°.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from placeit.engine.deploy.arm import HOME
from placeit.engine.deploy.bullet_world import BulletWorld
from placeit.engine.deploy.cell import cell_layout
from placeit.engine.deploy.contracts import EpisodeScript, PickPlace, Segment, WorldPhysics
from placeit.engine.deploy.ik import pose_error, solve_ik
from placeit.engine.deploy.planning import PlanningScene, time_parameterize
from placeit.engine.deploy.script import plan_episode
from placeit.engine.scene import ResolvedScenario, resolve_scenario
from tests.conftest import CUBE_SIDE, analytic_spec

DOWN = Rotation.from_euler("x", 180.0, degrees=True)
UPRIGHT = np.array([0.0, 0.0, 0.0, 1.0])
#: The hand frame in the cube's (centred) frame: TCP at the centre, approach −z.
GRASP_P = -0.105 * DOWN.apply([0.0, 0.0, 1.0])


@pytest.fixture(scope="module")
def scenario(primitive_dir: Path) -> ResolvedScenario:
    return resolve_scenario(analytic_spec(primitive_dir, "cube.stl", name="cube-on-plate"))


@pytest.fixture(scope="module")
def scene(scenario: ResolvedScenario) -> PlanningScene:
    with PlanningScene(scenario, cell_layout(scenario)) as s:
        yield s


@pytest.fixture(scope="module")
def world(scenario: ResolvedScenario) -> BulletWorld:
    w = BulletWorld(scenario, cell_layout(scenario), name="bullet")
    yield w
    w.close()


def test_the_cube_is_lifted_carried_and_placed(scene: PlanningScene, world: BulletWorld) -> None:
    pick = scene.layout.pick_table_position + np.array([0.0, 0.05, CUBE_SIDE / 2])
    target = np.array([0.05, -0.05, CUBE_SIDE / 2])
    script = plan_episode(
        scene,
        scene.model,
        PickPlace(
            pick_position=pick,
            pick_quat=UPRIGHT,
            target_position=target,
            target_quat=UPRIGHT,
            grasp_position=GRASP_P,
            grasp_quat=DOWN.as_quat(),
            open_width=0.07,
        ),
        q_start=HOME,
        rng=np.random.default_rng(0),
        seed=0,
    )
    trace = world.execute(script, WorldPhysics(), np.random.default_rng(0))
    assert trace.held == (False, True, True, True, True, False, False)
    assert not trace.collision
    # after the lift the cube is 10 cm above its pick pose, still where the grasp put it
    assert trace.frame_objects[3, 2] - pick[2] == pytest.approx(0.10, abs=0.01)
    assert np.linalg.norm(trace.frame_objects[3, :2] - pick[:2]) < 0.005
    dp, dr = pose_error(trace.object_position, trace.object_quat, target, UPRIGHT)
    assert dp < 0.01 and dr < np.deg2rad(10.0)


def test_driving_the_hand_into_the_support_is_a_collision(
    scene: PlanningScene, world: BulletWorld
) -> None:
    rng = np.random.default_rng(0)
    above = solve_ik(scene.model, np.array([0.1, 0.0, 0.25]), DOWN.as_quat(), HOME, rng)
    # the TCP 3 cm below the plate's top
    below = solve_ik(scene.model, np.array([0.1, 0.0, 0.075]), DOWN.as_quat(), above, rng)
    push = time_parameterize(np.stack([HOME, above, below]), scene.model.limits)
    script = EpisodeScript(
        q_start=HOME,
        segments=(Segment("move", push, "hold", 0.5, False),),
        open_width=0.04,
        object_position=scene.layout.pick_table_position + np.array([0.0, 0.05, CUBE_SIDE / 2]),
        object_quat=UPRIGHT,
        target_position=np.zeros(3),
        target_quat=UPRIGHT,
    )
    assert world.execute(script, WorldPhysics(), np.random.default_rng(0)).collision
