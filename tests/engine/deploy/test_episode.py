"""One pick-and-place episode: planned, executed in each world, classified.

The known-good pair is an analytic one: a rim grasp of the YCB mug from above (the
hand pointing down, the grasp centre on the wall at y = −4.3 cm, 7 cm up from the
mug's base, the fingers closing across the wall), picked upright from the pick table
and put upright on the table. The same pair with its target 1.5 m beyond the table is out of
reach, and so is the grasp with the hand 1.5 m above the mug (an alternative tried first).
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from placeit.engine.deploy.cell import PICK_TABLE_IN_SUPPORT
from placeit.engine.deploy.contracts import (
    KEYFRAMES,
    EpisodeTolerances,
    ExecutionTrace,
    PickPlace,
    World,
    WorldPhysics,
)
from placeit.engine.deploy.episode import (
    N_KEYFRAMES,
    EpisodePlanner,
    EpisodeResults,
    classify,
    keyframes,
    run_episode,
)
from placeit.engine.scenarios import builtin_scenario
from placeit.engine.scene import ResolvedScenario, resolve_scenario

_DOWN = Rotation.from_euler("x", 180.0, degrees=True)
GRASP_POSITION = np.array([0.0, -0.043, 0.07]) - 0.105 * _DOWN.apply([0.0, 0.0, 1.0])
GRASP_QUAT = _DOWN.as_quat()
PICK = np.array([0.05, 0.05, 0.0])  # in the pick table's frame, upright
TARGET = np.array([0.05, 0.0, 0.0])  # in the support frame, upright
TARGET_QUAT = np.array([0.0, 0.0, 0.0, 1.0])


@pytest.fixture(scope="module")
def mug() -> ResolvedScenario:
    return resolve_scenario(builtin_scenario("mug-on-table"))


@pytest.fixture(scope="module")
def planner(mug: ResolvedScenario) -> Iterator[EpisodePlanner]:
    planner = EpisodePlanner(mug)
    yield planner
    planner.close()


def _world(name: str, mug: ResolvedScenario, planner: EpisodePlanner) -> World:
    if name == "mujoco":
        from placeit.engine.deploy.mujoco_world import MujocoWorld

        return MujocoWorld(mug, planner.layout)
    from placeit.engine.deploy.bullet_world import BulletWorld

    return BulletWorld(mug, planner.layout)


FAR_GRASP = GRASP_POSITION + np.array([0.0, 0.0, 1.5])  # the hand 1.5 m above: out of reach


def _episode(
    planner: EpisodePlanner,
    world: World,
    physics: WorldPhysics,
    seed: int,
    target: np.ndarray = TARGET,
    world_seed: int = 0,
    grasps: tuple[np.ndarray, ...] = (GRASP_POSITION,),
) -> EpisodeResults:
    """One episode whose alternatives are ``grasps`` (hand positions, all pointing down)."""
    layout = planner.layout
    pick = layout.pick_table_position + PICK

    def alternative(grasp: np.ndarray) -> object:
        def plan() -> object:
            pair = PickPlace(
                pick_position=pick, pick_quat=np.array([0.0, 0.0, 0.0, 1.0]),
                target_position=layout.support_position + target, target_quat=TARGET_QUAT,
                grasp_position=grasp, grasp_quat=GRASP_QUAT, open_width=0.03,
            )  # fmt: skip
            return planner.plan(
                pair,
                rng=np.random.default_rng(seed), seed=seed, timeout=1.5,
            )  # fmt: skip

        return plan

    return run_episode(
        [alternative(g) for g in grasps],
        world,
        physics,
        np.random.default_rng(world_seed),
        support_position=layout.support_position,
        support_quat=layout.support_quat,
        tolerances=EpisodeTolerances(),
        planning_failures=planner.failures,
    )


@pytest.mark.parametrize("world_name", ["bullet-dr", "mujoco"])
def test_a_known_good_mug_pair_succeeds(
    world_name: str, mug: ResolvedScenario, planner: EpisodePlanner
) -> None:
    world = _world(world_name, mug, planner)
    try:
        physics = WorldPhysics()
        if world_name == "bullet-dr":  # a draw of the randomised world (friction, mass, …)
            from placeit.engine.deploy.bullet_world import draw_world_physics

            physics = draw_world_physics(np.random.default_rng(11))
            assert physics.friction_scale != 1.0 and physics.mass_scale != 1.0
        result = _episode(planner, world, physics, seed=0, world_seed=5)
    finally:
        world.close()
    assert result.outcome.tolist() == ["success"], result.counts()
    assert result.position_error[0] < 0.01
    assert result.rotation_error[0] < math.radians(10.0)
    assert result.ik_seconds[0] > 0 and result.planning_seconds[0] > 0
    assert result.execution_seconds[0] > 0 and result.trajectory_length[0] > 0
    # the keyframes: the start and each of the 7 segments' ends, the same in each world
    q, obj = result.keyframes_q[0], result.keyframes_object[0]
    assert q.shape == obj.shape == (N_KEYFRAMES, 7) and np.isfinite(q).all()
    assert np.linalg.norm(obj[0, :3] - (PICK_TABLE_IN_SUPPORT + PICK)) < 0.01  # at the pick
    assert obj[KEYFRAMES.index("lift"), 2] > obj[0, 2] + 0.08  # lifted 10 cm
    np.testing.assert_allclose(obj[-1, :3], result.final_position[0], atol=0.01)


def test_the_same_seed_gives_the_same_episode(
    mug: ResolvedScenario, planner: EpisodePlanner
) -> None:
    world = _world("bullet-dr", mug, planner)
    try:
        physics = WorldPhysics(tracking_noise=0.003)
        grasps = (FAR_GRASP, GRASP_POSITION)  # the first is out of reach: the second is run
        a, b = (_episode(planner, world, physics, seed=5, grasps=grasps) for _ in range(2))
    finally:
        world.close()
    assert a.grasps_tried.tolist() == b.grasps_tried.tolist() == [2]
    assert a.outcome.tolist() == b.outcome.tolist()
    assert a.outcome[0] not in ("ik_failed", "plan_failed") and a.execution_seconds[0] > 0
    for name in ("position_error", "rotation_error", "planned_length", "trajectory_length"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    np.testing.assert_array_equal(a.final_position, b.final_position)


def test_a_place_pose_out_of_reach_is_ik_failed(
    mug: ResolvedScenario, planner: EpisodePlanner
) -> None:
    world = _world("bullet-dr", mug, planner)
    try:  # 1.5 m beyond the table: the Panda reaches 0.855 m
        result = _episode(
            planner, world, WorldPhysics(), 0, target=np.array([1.5, 0.0, 0.0]),
            grasps=(GRASP_POSITION, FAR_GRASP),
        )  # fmt: skip
    finally:
        world.close()
    assert result.outcome.tolist() == ["ik_failed"]
    assert result.grasps_tried.tolist() == [2]  # every alternative tried before giving up
    assert np.isnan(result.position_error[0]) and result.execution_seconds[0] == 0.0
    assert result.ik_seconds[0] > 0.0
    assert result.keyframes_q.shape == result.keyframes_object.shape == (1, N_KEYFRAMES, 7)
    assert np.isnan(result.keyframes_q).all() and np.isnan(result.keyframes_object).all()


def test_an_episode_needs_an_alternative(planner: EpisodePlanner) -> None:
    with pytest.raises(ValueError, match="at least one"):
        run_episode(
            [], None, WorldPhysics(), np.random.default_rng(0),  # type: ignore[arg-type]
            support_position=np.zeros(3), support_quat=np.array([0, 0, 0, 1.0]),
            tolerances=EpisodeTolerances(), planning_failures=planner.failures,
        )  # fmt: skip


def _trace(position: np.ndarray, held: tuple[bool, ...], collision: bool) -> ExecutionTrace:
    return ExecutionTrace(
        object_position=position, object_quat=np.array([0.0, 0.0, 0.0, 1.0]), held=held,
        collision=collision, executed_length=1.0, frames=np.zeros((0, 7)),
        frame_objects=np.zeros((0, 7)),
    )  # fmt: skip


def test_keyframes_are_padded_and_in_the_support_frame() -> None:
    turn = Rotation.from_euler("z", 90.0, degrees=True)
    support_p, support_q = np.array([1.0, 0.0, 0.5]), turn.as_quat()
    frames = np.arange(3 * 7, dtype=float).reshape(3, 7)
    # the object 1 m along world +y from the support origin, turned like the support
    at = support_p + np.array([0.0, 1.0, 0.0])
    objects = np.tile(np.concatenate([at, turn.as_quat()]), (3, 1))
    trace = _trace(np.zeros(3), (), False)
    trace = ExecutionTrace(**{**trace.__dict__, "frames": frames, "frame_objects": objects})
    q, obj = keyframes(trace, support_p, support_q)
    assert q.shape == obj.shape == (N_KEYFRAMES, 7)
    np.testing.assert_array_equal(q[:3], frames)
    assert np.isnan(q[3:]).all() and np.isnan(obj[3:]).all()  # not reported: NaN rows
    np.testing.assert_allclose(obj[:3, :3], [[1.0, 0.0, 0.0]] * 3, atol=1e-12)  # +x of it
    np.testing.assert_allclose(obj[:3, 3:], [[0.0, 0.0, 0.0, 1.0]] * 3, atol=1e-12)
    too_many = np.zeros((N_KEYFRAMES + 1, 7))
    with pytest.raises(ValueError, match="at most"):
        keyframes(
            ExecutionTrace(**{**trace.__dict__, "frames": too_many, "frame_objects": too_many}),
            support_p,
            support_q,
        )


def test_classification_order_slip_then_collision_then_the_pose() -> None:
    from placeit.engine.deploy.contracts import EpisodeScript, JointTrajectory, Segment

    still = JointTrajectory(np.zeros(1), np.zeros((1, 7)), np.zeros((1, 7)), np.zeros((1, 7)))
    script = EpisodeScript(
        q_start=np.zeros(7),
        segments=(
            Segment("grasp", still, "close", 0.1, True),
            Segment("release", still, "open", 0.1, False),
        ),
        open_width=0.04, object_position=np.zeros(3), object_quat=np.array([0, 0, 0, 1.0]),
        target_position=np.array([0.1, 0.0, 0.0]), target_quat=np.array([0, 0, 0, 1.0]),
    )  # fmt: skip
    frame = {"support_position": np.zeros(3), "support_quat": np.array([0, 0, 0, 1.0])}
    tol = EpisodeTolerances()
    at, off = np.array([0.105, 0.0, 0.0]), np.array([0.2, 0.0, 0.0])
    assert classify(script, _trace(at, (True, False), False), **frame, tolerances=tol)[0] == (
        "success"
    )
    assert classify(script, _trace(at, (False, False), True), **frame, tolerances=tol)[0] == (
        "grasp_slipped"
    )
    assert classify(script, _trace(at, (True, True), True), **frame, tolerances=tol)[0] == (
        "collision"
    )
    outcome, err, *_ = classify(script, _trace(off, (True, False), False), **frame, tolerances=tol)
    assert outcome == "placement_failed" and err == pytest.approx(0.1)
