"""The Panda's URDF limits, forward kinematics and IK (1 mm / 1°) in the cell."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from placeit.engine.bullet import connect_direct, pybullet
from placeit.engine.deploy.arm import HOME, PandaModel, panda_limits
from placeit.engine.deploy.cell import cell_layout_for_pose
from placeit.engine.deploy.ik import IkFailed, pose_error, solve_ik
from placeit.schemas.scenario import Pose

DOWN = Rotation.from_euler("x", 180.0, degrees=True)


@pytest.fixture(scope="module")
def model() -> PandaModel:
    client = connect_direct()
    layout = cell_layout_for_pose(Pose())
    yield PandaModel(client, layout.base_position, layout.base_quat)
    pybullet.disconnect(client)


def test_limits_come_from_the_urdf() -> None:
    limits = panda_limits()
    assert limits.position.shape == (7, 2) and limits.velocity.shape == (7,)
    assert limits.position[3].tolist() == [-3.1416, 0.0]  # panda_joint4 in panda.urdf
    assert limits.velocity[0] == pytest.approx(2.175) and limits.velocity[6] == pytest.approx(2.61)
    assert limits.acceleration.shape == (7,) and np.all(limits.acceleration > 0)
    assert limits.within(HOME)


def test_home_points_the_hand_down(model: PandaModel) -> None:
    _, quat = model.hand_pose(HOME)
    approach = Rotation.from_quat(quat).apply([0.0, 0.0, 1.0])
    assert approach[2] == pytest.approx(-1.0, abs=1e-6)


@pytest.mark.parametrize("yaw", [0.0, 90.0])
def test_ik_reaches_a_hand_pose_within_1_mm_1_degree(model: PandaModel, yaw: float) -> None:
    # a pose above the pick table's centre area and one above the support
    for target in (np.array([-0.45, -0.55, 0.2]), np.array([0.05, 0.1, 0.2])):
        quat = (Rotation.from_euler("z", yaw, degrees=True) * DOWN).as_quat()
        q = solve_ik(model, target, quat, HOME, np.random.default_rng(0))
        assert model.limits.within(q)
        p, r = model.hand_pose(q)
        dp, dr = pose_error(p, r, target, quat)
        assert dp <= 1e-3 and dr <= np.deg2rad(1.0)


def test_ik_keeps_the_solution_closest_to_the_current_configuration(model: PandaModel) -> None:
    target_p, target_q = model.hand_pose(HOME)
    q = solve_ik(model, target_p, target_q, HOME, np.random.default_rng(1))
    assert np.max(np.abs(q - HOME)) < 0.05


def test_ik_fails_for_an_unreachable_pose(model: PandaModel) -> None:
    with pytest.raises(IkFailed) as info:
        solve_ik(model, np.array([1.2, 0.0, 0.2]), DOWN.as_quat(), HOME, np.random.default_rng(0))
    assert info.value.position_error > 0.1
