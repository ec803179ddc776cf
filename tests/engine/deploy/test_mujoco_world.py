"""The ``mujoco`` deployment world: the Panda compiled by MuJoCo, its control and grasps.

Analytic scenes: a 4 × 4 × 5 cm box on the built-in table in front of the arm, the
hand pointing down; the hand poses come from a damped least-squares IK on MuJoCo's
own Jacobian (this module's helper), so these tests need nothing but the world. The
last test plans a whole mug-on-table episode with the deployment's planner
(:func:`~placeit.engine.deploy.script.plan_episode`) and executes it.
"""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator

import mujoco
import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from placeit.engine.bullet import connect_direct, pybullet
from placeit.engine.deploy.arm import HOME, panda_limits
from placeit.engine.deploy.cell import cell_layout
from placeit.engine.deploy.contracts import (
    EpisodeScript,
    ExecutionTrace,
    JointTrajectory,
    PickPlace,
    Segment,
    WorldPhysics,
)
from placeit.engine.deploy.mujoco_arm import HAND_BODY, panda_spec
from placeit.engine.deploy.mujoco_world import ARM_PREFIX, MujocoWorld
from placeit.engine.deploy.panda import ARM_JOINTS, panda_urdf_path
from placeit.engine.deploy.planning import PlanningScene
from placeit.engine.deploy.script import plan_episode
from placeit.engine.scenarios import builtin_scenario
from placeit.engine.scene import ResolvedScenario, resolve_scenario
from placeit.schemas.grasping import HandSpec
from placeit.schemas.scenario import ScenarioSpec

_IDENTITY = np.array([0.0, 0.0, 0.0, 1.0])
_BOX = (0.04, 0.04, 0.05)  # m; the fingers close along the world y
#: The box's centre (its mesh frame) on the built-in table, whose top is at z = 0.
_BOX_AT = np.array([-0.1, 0.0, 0.5 * _BOX[2]])
#: The hand pointing down (+z of the hand along world −z).
#: The lift, m.
_LIFT = np.array([0.0, 0.0, 0.1])
_DOWN = Rotation.from_euler("x", np.pi)
_TCP = np.array([0.0, 0.0, 0.105])
_READY = HOME


@pytest.fixture(scope="module")
def box_scenario(tmp_path_factory: pytest.TempPathFactory) -> ResolvedScenario:
    folder = tmp_path_factory.mktemp("mujoco_world")
    trimesh.creation.box(_BOX).export(folder / "box.stl")
    spec = ScenarioSpec.model_validate(
        {
            "name": "box-on-table",
            "object": {"mesh": str(folder / "box.stl"), "mass": 0.2},
            "support": {"builtin": "table"},
        }
    )
    return resolve_scenario(spec)


@pytest.fixture(scope="module")
def world(box_scenario: ResolvedScenario) -> MujocoWorld:
    return MujocoWorld(box_scenario, cell_layout(box_scenario))


def _ik(world: MujocoWorld, tcp: np.ndarray, rotation: Rotation, seed: np.ndarray) -> np.ndarray:
    """(7,) rad putting the TCP at ``tcp`` (world, m) with the hand at ``rotation``."""
    m = world.model
    d = mujoco.MjData(m)
    arm_q, arm_v = world._arm_q, world._arm_v
    hand = m.body(ARM_PREFIX + HAND_BODY).id
    lo, hi = m.jnt_range[[m.joint(ARM_PREFIX + j).id for j in ARM_JOINTS]].T
    q = seed.copy()
    jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    for _ in range(300):
        d.qpos[arm_q] = q
        mujoco.mj_forward(m, d)
        r_hand = d.xmat[hand].reshape(3, 3)
        point = d.xpos[hand] + r_hand @ _TCP
        error = np.concatenate(
            [tcp - point, (rotation * Rotation.from_matrix(r_hand).inv()).as_rotvec()]
        )
        if np.linalg.norm(error) < 1e-10:
            return q
        mujoco.mj_jac(m, d, jp, jr, point, hand)
        jac = np.vstack([jp, jr])[:, arm_v]
        q = np.clip(q + jac.T @ np.linalg.solve(jac @ jac.T + 1e-4 * np.eye(6), error), lo, hi)
    raise RuntimeError(f"the test's IK did not reach {tcp}")


def _quintic(q0: np.ndarray, q1: np.ndarray, duration: float, n: int = 200) -> JointTrajectory:
    """A rest-to-rest joint trajectory with a quintic (minimum-jerk) profile."""
    t = np.linspace(0.0, duration, n)
    s = t / duration
    p = 10 * s**3 - 15 * s**4 + 6 * s**5
    dp = (30 * s**2 - 60 * s**3 + 30 * s**4) / duration
    ddp = (60 * s - 180 * s**2 + 120 * s**3) / duration**2
    dq = q1 - q0
    return JointTrajectory(t, q0 + np.outer(p, dq), np.outer(dp, dq), np.outer(ddp, dq))


def _still(q: np.ndarray) -> JointTrajectory:
    zero = np.zeros((1, 7))
    return JointTrajectory(np.zeros(1), q[None, :], zero, zero)


def _script(q_start: np.ndarray, segments: tuple[Segment, ...]) -> EpisodeScript:
    return EpisodeScript(
        q_start=q_start,
        segments=segments,
        open_width=0.08,
        object_position=_BOX_AT.copy(),
        object_quat=_IDENTITY,
        target_position=_BOX_AT + _LIFT,
        target_quat=_IDENTITY,
    )


@pytest.fixture(scope="module")
def grasp_configurations(world: MujocoWorld) -> tuple[np.ndarray, np.ndarray]:
    """The arm around the box (TCP at its centre) and 10 cm above."""
    q_grasp = _ik(world, _BOX_AT, _DOWN, _READY)
    q_lift = _ik(world, _BOX_AT + _LIFT, _DOWN, q_grasp)
    return q_grasp, q_lift


def _lift_script(q_grasp: np.ndarray, q_lift: np.ndarray) -> EpisodeScript:
    return _script(
        q_grasp,
        (
            Segment("grasp", _still(q_grasp), "close", 1.0, attached=False),
            Segment("lift", _quintic(q_grasp, q_lift, 1.5), "hold", 0.5, attached=True),
        ),
    )


def test_panda_hand_pose_equals_bullets_forward_kinematics() -> None:
    base_p = np.array([0.3, -0.2, 0.1])
    base_r = Rotation.from_euler("xyz", [0.1, -0.2, 0.7])
    parent = mujoco.MjSpec()
    frame = parent.worldbody.add_frame(pos=base_p.tolist(), quat=np.roll(base_r.as_quat(), 1))
    parent.attach(panda_spec(HandSpec()), frame=frame, prefix="arm/")
    model = parent.compile()
    data = mujoco.MjData(model)
    qadr = [model.jnt_qposadr[model.joint("arm/" + j).id] for j in ARM_JOINTS]
    hand = model.body("arm/" + HAND_BODY).id

    client = connect_direct()
    try:
        robot = pybullet.loadURDF(
            str(panda_urdf_path()),
            base_p.tolist(),
            base_r.as_quat().tolist(),
            useFixedBase=True,
            physicsClientId=client,
        )
        infos = [
            pybullet.getJointInfo(robot, i, physicsClientId=client)
            for i in range(pybullet.getNumJoints(robot, physicsClientId=client))
        ]
        joint_index = {info[1].decode(): info[0] for info in infos}
        hand_link = next(info[0] for info in infos if info[12].decode() == HAND_BODY)
        # MuJoCo read the URDF's limits as the Bullet side did (arm.panda_limits).
        limits = panda_limits()
        joints = [model.joint("arm/" + j).id for j in ARM_JOINTS]
        np.testing.assert_array_equal(model.jnt_range[joints], limits.position)
        np.testing.assert_array_equal(model.jnt_actfrcrange[joints, 1], limits.effort)
        rng = np.random.default_rng(7)
        for _ in range(25):
            q = rng.uniform(limits.position[:, 0], limits.position[:, 1])
            for name, value in zip(ARM_JOINTS, q, strict=True):
                pybullet.resetJointState(robot, joint_index[name], value, physicsClientId=client)
            state = pybullet.getLinkState(
                robot, hand_link, computeForwardKinematics=True, physicsClientId=client
            )
            data.qpos[qadr] = q
            mujoco.mj_kinematics(model, data)
            np.testing.assert_allclose(data.xpos[hand], state[4], atol=1e-6)
            r_mj = Rotation.from_matrix(data.xmat[hand].reshape(3, 3))
            assert (r_mj * Rotation.from_quat(state[5]).inv()).magnitude() < 1e-6
    finally:
        pybullet.disconnect(physicsClientId=client)


def test_the_mujoco_world_does_not_import_pybullet() -> None:
    code = (
        "import sys, placeit.engine.deploy.mujoco_world; "
        "print('pybullet' in sys.modules or 'placeit.engine.simulation' in sys.modules)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120
    )
    assert out.stdout.strip() == "False"


def test_arm_holds_a_configuration_under_gravity(world: MujocoWorld) -> None:
    q = np.array([0.3, 0.4, -0.2, -1.6, 0.1, 2.0, 0.6])  # outstretched: a large gravity load
    # It starts 0.05 rad away on every joint: the step must settle on q.
    script = _script(q - 0.05, (Segment("approach", _still(q), "open", 1.5, attached=False),))
    trace = world.execute(script, WorldPhysics(), np.random.default_rng(0))
    assert np.abs(trace.frames[-1] - q).max() < 1e-3
    assert not trace.collision


def test_arm_tracks_a_joint_trajectory(world: MujocoWorld) -> None:
    q0 = _READY
    q1 = np.array([0.6, 0.1, -0.3, -1.9, 0.4, 2.2, 0.2])
    whole = _quintic(q0, q1, 2.0, n=401)
    # Four pieces, no settling: the frames are the arm mid-motion at the pieces' ends.
    pieces = []
    for k in range(4):
        rows = slice(100 * k, 100 * (k + 1) + 1)
        t = whole.time[rows] - whole.time[rows][0]
        piece = JointTrajectory(
            t, whole.position[rows], whole.velocity[rows], whole.acceleration[rows]
        )
        pieces.append(Segment("move", piece, "hold", 0.0, attached=False))
    trace = world.execute(_script(q0, tuple(pieces)), WorldPhysics(), np.random.default_rng(0))
    planned = whole.position[[100, 200, 300, 400]]
    assert np.abs(trace.frames[1:] - planned).max() < 2e-3
    assert trace.executed_length == pytest.approx(whole.length, rel=0.01)


def test_gripper_lifts_the_box_and_it_stays(
    world: MujocoWorld, grasp_configurations: tuple[np.ndarray, np.ndarray]
) -> None:
    trace = world.execute(
        _lift_script(*grasp_configurations), WorldPhysics(), np.random.default_rng(0)
    )
    assert trace.held == (True, True)
    np.testing.assert_allclose(trace.object_position, _BOX_AT + _LIFT, atol=2e-3)
    assert not trace.collision


def test_frictionless_box_slips_out_of_the_gripper(
    world: MujocoWorld, grasp_configurations: tuple[np.ndarray, np.ndarray]
) -> None:
    trace = world.execute(
        _lift_script(*grasp_configurations),
        WorldPhysics(friction_scale=1e-3),
        np.random.default_rng(0),
    )
    assert trace.held[-1] is False
    assert trace.object_position[2] < _BOX_AT[2] + 0.01  # it never rose with the hand


def test_the_object_starts_at_the_pick_pose_with_its_noise(world: MujocoWorld) -> None:
    q = _READY
    script = _script(q, (Segment("approach", _still(q), "open", 0.0, attached=False),))
    nominal = world.execute(script, WorldPhysics(), np.random.default_rng(0))
    np.testing.assert_allclose(nominal.frame_objects[0, :3], _BOX_AT, atol=1e-3)
    np.testing.assert_allclose(nominal.frame_objects[0, 3:], _IDENTITY, atol=1e-3)
    noise = np.array([0.004, -0.003, 0.0])
    moved = world.execute(
        script,
        WorldPhysics(pick_position_noise=noise, pick_rotation_noise=np.array([0.0, 0.0, 0.05])),
        np.random.default_rng(0),
    )
    np.testing.assert_allclose(moved.object_position, _BOX_AT + noise, atol=1e-3)
    yaw = Rotation.from_quat(moved.object_quat).as_rotvec()
    np.testing.assert_allclose(yaw, [0.0, 0.0, 0.05], atol=2e-3)


def test_the_hand_pushed_into_the_table_is_a_collision(
    world: MujocoWorld, grasp_configurations: tuple[np.ndarray, np.ndarray]
) -> None:
    q_above = grasp_configurations[1]
    beside = _BOX_AT + np.array([0.0, 0.15, -0.08])  # the fingertips 5 cm into the table top
    q_low = _ik(world, beside, _DOWN, q_above)
    script = _script(
        q_above, (Segment("move", _quintic(q_above, q_low, 1.0), "open", 0.2, attached=False),)
    )
    trace = world.execute(script, WorldPhysics(), np.random.default_rng(0))
    assert trace.collision


def _noisy_trace(world: MujocoWorld, q: tuple[np.ndarray, np.ndarray], seed: int) -> ExecutionTrace:
    physics = WorldPhysics(tracking_noise=0.01, friction_scale=0.8, mass_scale=1.2)
    return world.execute(_lift_script(*q), physics, np.random.default_rng(seed))


def test_the_same_seed_gives_the_same_trace(
    world: MujocoWorld, grasp_configurations: tuple[np.ndarray, np.ndarray]
) -> None:
    a = _noisy_trace(world, grasp_configurations, 11)
    b = _noisy_trace(world, grasp_configurations, 11)
    c = _noisy_trace(world, grasp_configurations, 12)
    np.testing.assert_array_equal(a.frames, b.frames)
    np.testing.assert_array_equal(a.object_position, b.object_position)
    assert a.held == b.held
    assert np.abs(a.frames - c.frames).max() > 1e-3  # the seed draws the tracking error


#: Two known-good mug pairs: (TCP in the mug frame, hand orientation, pick offset on
#: the pick table, target position, target yaw in degrees, opening). The first is the
#: Bullet world's test pair (tests/engine/deploy/test_bullet_world.py): fingers across
#: the wall at y = −4.3 cm, placed upright; the second grasps the wall at x = −4.6 cm,
#: opposite the handle, and turns the mug by 30° on the way.
_MUG_PAIRS = {
    "bullet-pair": (np.array([0.0, -0.043, 0.07]), _DOWN, (0.05, 0.05), (0.05, 0.0), 0.0, 0.03),
    "turned": (
        np.array([-0.046, 0.0, 0.069]),
        Rotation.from_matrix(np.column_stack([[0, 1, 0], [1, 0, 0], [0, 0, -1]])),
        (0.0, 0.12),
        (-0.05, 0.1),
        30.0,
        0.04,
    ),
}


@pytest.fixture(scope="module")
def mug() -> Iterator[tuple[PlanningScene, MujocoWorld]]:
    scenario = resolve_scenario(builtin_scenario("mug-on-table"))
    layout = cell_layout(scenario)
    world = MujocoWorld(scenario, layout)
    with PlanningScene(scenario, layout) as planning:
        yield planning, world
    world.close()


@pytest.mark.parametrize("pair", sorted(_MUG_PAIRS))
def test_a_mug_pick_and_place_episode_succeeds(
    mug: tuple[PlanningScene, MujocoWorld], pair: str
) -> None:
    planning, world = mug
    tcp, hand, pick_offset, target_xy, yaw, opening = _MUG_PAIRS[pair]
    target = np.array([*target_xy, 0.0])
    target_quat = Rotation.from_euler("z", yaw, degrees=True).as_quat()
    script = plan_episode(
        planning,
        planning.model,
        PickPlace(
            pick_position=planning.layout.pick_table_position + np.array([*pick_offset, 0.0]),
            pick_quat=_IDENTITY,  # upright, at rest
            target_position=target,
            target_quat=target_quat,
            grasp_position=tcp - hand.apply(_TCP),
            grasp_quat=hand.as_quat(),
            open_width=opening,
        ),
        q_start=HOME,
        rng=np.random.default_rng(0),
        seed=0,
    )
    trace = world.execute(script, WorldPhysics(), np.random.default_rng(0))
    names = [segment.name for segment in script.segments]
    held = dict(zip(names, trace.held, strict=True))
    assert [held[n] for n in ("grasp", "lift", "move", "place")] == [True] * 4
    assert not held["approach"] and not held["retreat"]
    assert trace.frame_objects[names.index("lift") + 1, 2] - script.object_position[2] > 0.08
    assert not trace.collision
    assert np.linalg.norm(trace.object_position - target) < 0.01
    turn = Rotation.from_quat(trace.object_quat) * Rotation.from_quat(target_quat).inv()
    assert np.degrees(turn.magnitude()) < 10.0
    assert trace.executed_length == pytest.approx(script.length, rel=0.05)


def test_a_box_heavier_than_the_grip_slips(
    world: MujocoWorld, grasp_configurations: tuple[np.ndarray, np.ndarray]
) -> None:
    # 80 × 0.2 kg weighs 157 N, more than the 2 × 70 N × μ 1.0 the fingers hold.
    trace = world.execute(
        _lift_script(*grasp_configurations), WorldPhysics(mass_scale=80.0), np.random.default_rng(0)
    )
    assert trace.held[-1] is False
    assert trace.object_position[2] < _BOX_AT[2] + 0.05
    light = world.execute(
        _lift_script(*grasp_configurations), WorldPhysics(mass_scale=5.0), np.random.default_rng(0)
    )
    assert light.held[-1] is True  # 1 kg: held


def test_the_physics_of_one_episode_does_not_leak_into_the_next(
    world: MujocoWorld, grasp_configurations: tuple[np.ndarray, np.ndarray]
) -> None:
    script = _lift_script(*grasp_configurations)
    slipped = world.execute(script, WorldPhysics(friction_scale=1e-3), np.random.default_rng(0))
    nominal = world.execute(script, WorldPhysics(), np.random.default_rng(0))
    assert slipped.held[-1] is False and nominal.held[-1] is True


def test_the_carried_object_pushed_into_the_table_is_a_collision(
    world: MujocoWorld, grasp_configurations: tuple[np.ndarray, np.ndarray]
) -> None:
    q_grasp, q_lift = grasp_configurations
    q_down = _ik(world, _BOX_AT + np.array([0.08, 0.0, -0.015]), _DOWN, q_grasp)  # 1.5 cm in
    segments = (
        Segment("grasp", _still(q_grasp), "close", 1.0, attached=True),
        Segment("lift", _quintic(q_grasp, q_lift, 1.0), "hold", 0.2, attached=True),
        Segment("move", _quintic(q_lift, q_down, 1.5), "hold", 0.2, attached=True),
    )
    trace = world.execute(_script(q_grasp, segments), WorldPhysics(), np.random.default_rng(0))
    assert trace.held[1] is True
    assert trace.collision
    # The same descent as a "place" (contact expected) is no collision.
    placing = (*segments[:2], Segment("place", segments[2].trajectory, "hold", 0.2, True))
    trace = world.execute(_script(q_grasp, placing), WorldPhysics(), np.random.default_rng(0))
    assert not trace.collision
