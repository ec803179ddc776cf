"""The hand: its description, frame convention, body, drive and fingers (real physics)."""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError
from scipy.spatial.transform import Rotation

from placeit.engine.bullet import connect_direct, pybullet
from placeit.engine.grasping.hand import (
    Hand,
    HandGeometry,
    builtin_hand,
    hand_frame_convention,
    hand_geometry,
    resolve_hand,
    resolve_mesh_path,
)
from placeit.schemas.grasping import HandSpec, QdgpOptions

DT = 1.0 / 240.0


@pytest.fixture
def world(panda: HandGeometry) -> Iterator[tuple[int, Hand]]:
    client = connect_direct()
    pybullet.setPhysicsEngineParameter(
        fixedTimeStep=DT, numSolverIterations=50, physicsClientId=client
    )
    pybullet.setGravity(0.0, 0.0, -9.81, physicsClientId=client)
    try:
        yield client, Hand(client, panda)
    finally:
        pybullet.disconnect(client)


def test_panda_spec_follows_the_urdf_and_datasheet() -> None:
    spec = builtin_hand("panda")
    assert spec.joint_origin == (0.0, 0.0, 0.0584)
    assert spec.grasp_centre == (0.0, 0.0, 0.105)
    assert spec.finger_travel == 0.04 and spec.max_opening == pytest.approx(0.08)
    assert spec.palm_mass == 0.81 and spec.finger_force == 70.0
    assert resolve_hand("panda") is spec and resolve_hand(spec) is spec
    with pytest.raises(KeyError, match="built-in hands: panda"):
        builtin_hand("robotiq")


def test_frame_convention_is_json_metadata() -> None:
    meta = hand_frame_convention()
    assert json.loads(json.dumps(meta)) == meta
    assert "+z is the approach axis" in meta["frame"]
    assert meta["spec"]["grasp_centre"] == [0.0, 0.0, 0.105]
    assert len(meta["mesh_sha256"]["palm"]) == 64


def test_geometry_matches_the_panda_meshes(panda: HandGeometry) -> None:
    # Pads at ±q from the centre plane: finger hull y spans [q, q + 0.0264] (left).
    palm, left, right = panda.meshes_at(0.06)
    assert left.bounds[0, 1] == pytest.approx(0.03, abs=2e-4)
    assert right.bounds[1, 1] == pytest.approx(-0.03, abs=2e-4)
    assert left.bounds[0, 2] == pytest.approx(0.0584, abs=2e-4)
    assert left.bounds[1, 2] == pytest.approx(0.0584 + 0.0538, abs=2e-4)  # fingertip
    assert palm.bounds[1, 2] == pytest.approx(0.066, abs=1e-3)


def test_reset_puts_the_hand_frame_at_the_pose(world: tuple[int, Hand]) -> None:
    client, hand = world
    quat = Rotation.from_euler("xyz", [0.3, -0.5, 1.0]).as_quat()
    hand.reset(np.array([0.1, 0.2, 0.3]), quat, 0.05)
    pos, q = hand.pose()
    assert np.allclose(pos, [0.1, 0.2, 0.3], atol=1e-9)
    assert (Rotation.from_quat(q) * Rotation.from_quat(quat).inv()).magnitude() < 1e-9
    assert hand.opening() == pytest.approx(0.05)
    # The left finger's link frame is at joint_origin + q · y in the hand frame.
    link = np.asarray(pybullet.getLinkState(hand.body, 0, physicsClientId=client)[4])
    expected = np.array([0.1, 0.2, 0.3]) + Rotation.from_quat(quat).apply([0.0, 0.025, 0.0584])
    assert np.allclose(link, expected, atol=1e-9)


def test_hand_is_driven_by_a_force_limited_constraint(world: tuple[int, Hand]) -> None:
    client, hand = world
    start = np.array([0.0, 0.0, 1.0])
    hand.reset(start, np.array([0.0, 0.0, 0.0, 1.0]), 0.08)
    for _ in range(120):  # holds its pose under gravity
        hand.step()
    assert np.linalg.norm(hand.pose()[0] - start) < 2e-3
    target = start + np.array([0.5, 0.0, 0.0])
    hand.drive(target, np.array([0.0, 0.0, 0.0, 1.0]))
    hand.step()
    # Not teleported: after one step it has moved far less than the 0.5 m asked...
    assert np.linalg.norm(hand.pose()[0] - start) < 0.01
    for _ in range(480):
        hand.step()
    # ... but it gets there.
    assert np.linalg.norm(hand.pose()[0] - target) < 2e-3
    # A load beyond the force limit is not held: 50 kg at the palm pulls the hand down.
    pybullet.changeDynamics(hand.body, -1, mass=50.0, physicsClientId=client)
    for _ in range(60):
        hand.step()
    assert hand.pose()[0][2] < target[2] - 0.05


def test_fingers_close_at_the_finger_speed_and_symmetrically(world: tuple[int, Hand]) -> None:
    client, hand = world
    hand.reset(np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 0.0, 1.0]), 0.08)
    hand.command_opening(0.0)
    for _ in range(48):  # 0.2 s at 0.05 m/s per finger: 2 cm less opening
        hand.step()
    assert hand.opening() == pytest.approx(0.06, abs=1.5e-3)
    q = [s[0] for s in pybullet.getJointStates(hand.body, [0, 1], physicsClientId=client)]
    assert abs(q[0] - q[1]) < 5e-4
    for _ in range(240):
        hand.step()
    assert hand.opening() < 1e-3  # closed on nothing
    hand.command_opening(1.0)  # beyond the limit: stops at the largest opening
    for _ in range(480):
        hand.step()
    assert hand.opening() == pytest.approx(0.08, abs=1e-3)


def test_another_parallel_jaw_hand_is_added_by_description(panda: HandGeometry) -> None:
    small = HandSpec(
        name="small-jaw", finger_travel=0.02, finger_force=20.0, grasp_centre=(0, 0, 0.1)
    )
    geometry = hand_geometry(small)
    assert geometry.spec.max_opening == pytest.approx(0.04)
    assert QdgpOptions(hand=small).hand_spec() is small
    client = connect_direct()
    try:
        hand = Hand(client, geometry)
        hand.reset(np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]), 1.0)
        assert hand.opening() == pytest.approx(0.04)
    finally:
        pybullet.disconnect(client)


def test_options_validate_the_hand_and_accept_true() -> None:
    assert QdgpOptions.model_validate(True) == QdgpOptions()
    assert QdgpOptions().grasp_method == "me_scs" and QdgpOptions().pairs_per_placement == 20
    with pytest.raises(ValidationError, match="unknown hand 'robotiq'"):
        QdgpOptions(hand="robotiq")
    with pytest.raises(ValidationError):
        QdgpOptions.model_validate({"grasp_eval": {"trials": 3}})  # K ≥ 5
    with pytest.raises(ValidationError, match="unit vector"):
        HandSpec(joint_axis=(0.0, 2.0, 0.0))


def test_a_hand_mesh_is_read_by_upload_id_from_the_mesh_store(
    panda: HandGeometry, tmp_path: Path
) -> None:
    store = tmp_path / "meshes"
    store.mkdir()
    builtin = builtin_hand("panda")
    ids = {}
    for role, ref in (("palm", builtin.palm_mesh), ("finger", builtin.finger_mesh)):
        ids[role] = f"{len(ids) + 1:064x}"  # an upload id: nothing to do with the bytes
        shutil.copyfile(resolve_mesh_path(ref), store / f"{ids[role]}.obj")
    spec = builtin.model_copy(
        update={"palm_mesh": f"mesh_id:{ids['palm']}", "finger_mesh": f"mesh_id:{ids['finger']}"}
    )
    geometry = hand_geometry(spec, mesh_dir=store)
    assert np.array_equal(geometry.palm.vertices, panda.palm.vertices)
    assert np.array_equal(geometry.finger.vertices, panda.finger.vertices)
    assert (geometry.palm_sha256, geometry.finger_sha256) == (
        panda.palm_sha256,
        panda.finger_sha256,
    )
    # An id the store does not hold: the message names the reference, not the folder.
    missing = spec.model_copy(update={"palm_mesh": f"mesh_id:{'f' * 64}"})
    with pytest.raises(FileNotFoundError) as err:
        hand_geometry(missing, mesh_dir=store)
    assert str(store) not in str(err.value) and "f" * 64 in str(err.value)
    with pytest.raises(FileNotFoundError):  # no store: no upload can be read
        hand_geometry(spec)
