"""The Bullet world: the arm holds under gravity; a mug-on-table episode carries the mug."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from placeit.engine.deploy.arm import HOME
from placeit.engine.deploy.bullet_world import BulletWorld, draw_world_physics
from placeit.engine.deploy.cell import cell_layout
from placeit.engine.deploy.contracts import (
    EpisodeScript,
    JointTrajectory,
    PickPlace,
    Segment,
    WorldPhysics,
)
from placeit.engine.deploy.ik import IkFailed, pose_error
from placeit.engine.deploy.planning import PlanningScene
from placeit.engine.deploy.script import plan_episode
from placeit.engine.scenarios import builtin_scenario
from placeit.engine.scene import ResolvedScenario, resolve_scenario

DOWN = Rotation.from_euler("x", 180.0, degrees=True)
UPRIGHT = np.array([0.0, 0.0, 0.0, 1.0])
#: A rim grasp of the YCB mug from above: the TCP on the wall at y = −0.043 m, 7 cm up
#: (the mug's frame is its base centre), the fingers closing across the wall.
GRASP_TCP = np.array([0.0, -0.043, 0.07])
GRASP_P = GRASP_TCP - 0.105 * DOWN.apply([0.0, 0.0, 1.0])
GRASP_Q = DOWN.as_quat()


@pytest.fixture(scope="module")
def scenario() -> ResolvedScenario:
    return resolve_scenario(builtin_scenario("mug-on-table"))


@pytest.fixture(scope="module")
def scene(scenario: ResolvedScenario) -> PlanningScene:
    with PlanningScene(scenario, cell_layout(scenario)) as s:
        yield s


@pytest.fixture(scope="module")
def world(scenario: ResolvedScenario) -> BulletWorld:
    w = BulletWorld(scenario, cell_layout(scenario))
    yield w
    w.close()


def _plan(scene: PlanningScene, target: np.ndarray, seed: int = 0) -> EpisodeScript:
    pick = scene.layout.pick_table_position + np.array([0.05, 0.05, 0.0])
    return plan_episode(
        scene,
        scene.model,
        PickPlace(
            pick_position=pick,
            pick_quat=UPRIGHT,
            target_position=target,
            target_quat=UPRIGHT,
            grasp_position=GRASP_P,
            grasp_quat=GRASP_Q,
            open_width=0.03,
        ),
        q_start=HOME,
        rng=np.random.default_rng(seed),
        seed=seed,
    )


@pytest.fixture(scope="module")
def script(scene: PlanningScene) -> EpisodeScript:
    return _plan(scene, np.array([0.05, 0.0, 0.0]))


def test_the_arm_holds_a_configuration_under_gravity(world: BulletWorld) -> None:
    still = JointTrajectory(np.zeros(1), HOME[None].copy(), np.zeros((1, 7)), np.zeros((1, 7)))
    script = EpisodeScript(
        q_start=HOME,
        segments=(Segment("hold", still, "open", 2.0, False),),
        open_width=0.04,
        object_position=np.array([-0.45, -0.62, 0.0]),
        object_quat=UPRIGHT,
        target_position=np.zeros(3),
        target_quat=UPRIGHT,
    )
    trace = world.execute(script, WorldPhysics(), np.random.default_rng(0))
    assert np.max(np.abs(trace.frames[-1] - HOME)) < 1e-3
    assert not trace.collision


def test_a_mug_episode_carries_the_mug_in_nominal_bullet(
    world: BulletWorld, script: EpisodeScript
) -> None:
    names = [s.name for s in script.segments]
    assert names == ["approach", "grasp", "lift", "move", "place", "release", "retreat"]
    trace = world.execute(script, WorldPhysics(), np.random.default_rng(0))
    assert trace.held[1] and trace.held[4] and not trace.held[-1]
    assert not trace.collision
    # a frame at the start and at each segment's end, as the MuJoCo world reports them
    assert trace.frames.shape == trace.frame_objects.shape == (len(names) + 1, 7)
    # it was really carried: the frame after the lift is 10 cm above the pick pose
    assert trace.frame_objects[names.index("lift") + 1, 2] - script.object_position[2] > 0.08
    # the hand-made rim grasp pinches the convex parts of a curved wall, and closing
    # the fingers moves the mug by up to ~1.5 cm: it lands near the target (the 1 cm /
    # 10° success is checked on the cube, test_bullet_box.py, and on QDGP pairs by the
    # deploy stage's tests)
    dp, dr = pose_error(trace.object_position, trace.object_quat, script.target_position, UPRIGHT)
    assert dp < 0.025 and dr < np.deg2rad(15.0)


def test_a_mug_episode_carries_the_mug_in_bullet_dr_reproducibly(
    world: BulletWorld, script: EpisodeScript
) -> None:
    physics = draw_world_physics(np.random.default_rng(11))
    assert physics.friction_scale != 1.0 and np.linalg.norm(physics.pick_position_noise) <= 0.005
    a = world.execute(script, physics, np.random.default_rng(5))
    b = world.execute(script, physics, np.random.default_rng(5))
    assert a.held[1:5] == (True, True, True, True) and not a.collision
    # the 5 mm pick noise and the rim grasp's centring move the mug in the hand: the
    # placement lands near the target (the 1 cm test is the deploy stage's, on QDGP pairs)
    assert np.linalg.norm(a.object_position - script.target_position) < 0.025
    assert np.array_equal(a.object_position, b.object_position)
    assert np.array_equal(a.frames, b.frames)


def test_the_same_seed_plans_the_same_episode(scene: PlanningScene, script: EpisodeScript) -> None:
    again = _plan(scene, np.array([0.05, 0.0, 0.0]))
    for s, t in zip(script.segments, again.segments, strict=True):
        assert np.array_equal(s.trajectory.position, t.trajectory.position)


def test_a_place_pose_out_of_reach_is_an_ik_failure(scene: PlanningScene) -> None:
    with pytest.raises(IkFailed):
        _plan(scene, np.array([0.6, 0.3, 0.0]))
