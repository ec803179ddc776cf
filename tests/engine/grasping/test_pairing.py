"""Grasp–place pairs: frame composition, ranking, geometric rejection, release (real physics)."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from placeit.engine.bullet import pybullet
from placeit.engine.grasping.evaluation import GraspEvaluator
from placeit.engine.grasping.hand import HandGeometry
from placeit.engine.grasping.pairing import (
    PairResults,
    PairValidator,
    compose_poses,
    grasp_in_object,
    hand_in_support,
    invert_poses,
    preplace_poses,
    rank_pairs,
    replay_pairs,
    validate_ranked,
)
from placeit.engine.scene import ResolvedScenario
from placeit.schemas.grasping import PAIR_STATUS_CODES, PairParams
from tests.engine.grasping.conftest import CUBE_REST, DOWN, TCP, hand_pose

SIDE_X = Rotation.from_euler("y", np.pi / 2)  # approach along +x (the hand comes from -x)
UP = Rotation.identity()  # approach along +z: from under the plate


def _matrix(pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
    m = np.tile(np.eye(4), (len(pos), 1, 1))
    m[:, :3, :3] = Rotation.from_quat(quat).as_matrix()
    m[:, :3, 3] = pos
    return m


def test_frame_composition_round_trips() -> None:
    rng = np.random.default_rng(0)
    n = 50
    place_pos, grasp_pos = rng.normal(size=(n, 3)), rng.normal(size=(n, 3)) * 0.1
    place_quat = Rotation.random(n, random_state=1).as_quat()
    grasp_quat = Rotation.random(n, random_state=2).as_quat()
    hand_pos, hand_quat = hand_in_support(place_pos, place_quat, grasp_pos, grasp_quat)
    # Against 4 × 4 matrices: T_support_hand = T_support_object · T_object_hand.
    expected = _matrix(place_pos, place_quat) @ _matrix(grasp_pos, grasp_quat)
    assert np.allclose(_matrix(hand_pos, hand_quat), expected, atol=1e-12)
    back_pos, back_quat = grasp_in_object(place_pos, place_quat, hand_pos, hand_quat)
    assert np.allclose(back_pos, grasp_pos, atol=1e-12)
    assert np.allclose(np.abs(np.einsum("ij,ij->i", back_quat, grasp_quat)), 1.0, atol=1e-12)
    assert np.all(hand_quat[:, 3] >= 0.0)
    inv_pos, inv_quat = invert_poses(place_pos, place_quat)
    ident_pos, ident_quat = compose_poses(place_pos, place_quat, inv_pos, inv_quat)
    assert np.allclose(ident_pos, 0.0, atol=1e-12) and np.allclose(ident_quat[:, 3], 1.0)


def test_preplace_is_the_hand_retracted_along_its_minus_z() -> None:
    pos, quat = hand_pose([0.0, 0.0, 0.1], SIDE_X)
    pre_pos, pre_quat = preplace_poses(pos, quat, 0.1)
    assert np.allclose(pre_pos - pos, [[-0.1, 0.0, 0.0]], atol=1e-12)
    assert np.allclose(pre_quat, quat)


def test_ranking_prefers_robust_grasps_from_above() -> None:
    robustness = np.array([1.0, 1.0, 0.4, 1.0])
    quats = np.stack([r.as_quat() for r in (UP, SIDE_X, DOWN, DOWN)])
    place = np.stack([Rotation.identity().as_quat(), Rotation.from_euler("x", np.pi).as_quat()])
    p_idx, g_idx = rank_pairs(robustness, quats, place, np.array([0.0, 0.0, 1.0]), 3)
    assert p_idx.tolist() == [0, 0, 0, 1, 1, 1]
    # Upright object: down grasps first (the robust one, then the ties by index).
    assert g_idx[:3].tolist() == [3, 2, 1]
    # Upside down, the object's "up" grasp comes from above.
    assert g_idx[3] == 0
    with pytest.raises(ValueError, match="limit"):
        rank_pairs(robustness, quats, place, np.array([0.0, 0.0, 1.0]), 0)


@pytest.fixture(scope="module")
def held(cube_evaluator: GraspEvaluator) -> dict[str, tuple[np.ndarray, np.ndarray, float]]:
    """Held grasps of the cube (hand in object frame, finger width) from the evaluator."""
    poses = {
        "down": hand_pose([0.0, 0.0, 0.005], DOWN),
        "up": hand_pose([0.0, 0.0, 0.0], UP),
        "side_low": hand_pose([0.0, 0.0, 0.0], SIDE_X),
        "side_high": hand_pose([0.0, 0.0, 0.012], SIDE_X),
    }
    pos = np.vstack([p for p, _ in poses.values()])
    quat = np.vstack([q for _, q in poses.values()])
    res = cube_evaluator.evaluate_poses(pos, quat)
    assert res.success.all(), res.status_names()
    return {
        name: (res.hand_pos[i], res.hand_quat[i], float(res.finger_width[i]))
        for i, name in enumerate(poses)
    }


@pytest.fixture(scope="module")
def validator(cube_scenario: ResolvedScenario, panda: HandGeometry) -> Iterator[PairValidator]:
    with PairValidator(cube_scenario, panda, PairParams()) as v:
        yield v


def _pairs(
    held: dict[str, tuple[np.ndarray, np.ndarray, float]], names: list[str], place: np.ndarray
) -> tuple[np.ndarray, ...]:
    n = len(names)
    place_pos = np.tile(place, (n, 1))
    place_quat = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    g_pos = np.stack([held[k][0] for k in names])
    g_quat = np.stack([held[k][1] for k in names])
    width = np.array([held[k][2] for k in names])
    hand_pos, hand_quat = hand_in_support(place_pos, place_quat, g_pos, g_quat)
    return place_pos, place_quat, hand_pos, hand_quat, width


def test_a_hand_through_the_table_is_rejected(validator: PairValidator, held: dict) -> None:
    # From under the plate, and from the side so low that the palm cuts the plate.
    res = validator.validate(*_pairs(held, ["up", "side_low"], CUBE_REST))
    assert res.status_names() == ["hand_collision", "hand_collision"]
    assert not res.collision_free.any() and not res.valid.any()
    assert np.isnan(res.release_pos_error).all() and (res.steps == 0).all()


def test_a_valid_pair_leaves_the_object_at_the_placement(
    validator: PairValidator, held: dict
) -> None:
    args = _pairs(held, ["down", "side_high"], CUBE_REST)
    res = validator.validate(*args)
    assert res.status_names() == ["valid", "valid"]
    assert res.valid.all() and res.collision_free.all() and res.approach_free.all()
    assert (res.release_pos_error < 3e-3).all()
    assert (res.release_rot_error < np.radians(3.0)).all()
    # The hand pose is the placement × grasp; the pre-place pose 10 cm back along -z.
    down_centre = res.hand_pos[0] + Rotation.from_quat(res.hand_quat[0]).apply(TCP)
    assert np.allclose(down_centre, CUBE_REST + np.array([0.0, 0.0, 0.005]), atol=4e-3)
    back = res.preplace_pos[0] - res.hand_pos[0]
    axis = Rotation.from_quat(res.hand_quat[0]).apply([0.0, 0.0, 1.0])
    assert np.allclose(back, -0.1 * axis, atol=1e-12) and back[2] > 0.0999


def test_a_release_in_the_air_is_not_valid(validator: PairValidator, held: dict) -> None:
    # A "placement" 5 cm above the plate: the released cube falls 5 cm.
    place = CUBE_REST + np.array([0.0, 0.0, 0.05])
    res = validator.validate(*_pairs(held, ["down"], place))
    assert res.status_names() == ["release_moved"]
    assert res.collision_free[0] and res.approach_free[0] and not res.release_ok[0]
    assert res.release_pos_error[0] == pytest.approx(0.05, abs=3e-3)


def test_a_blocked_retract_path_is_rejected(
    walled_plate_scenario: ResolvedScenario, panda: HandGeometry, held: dict
) -> None:
    # The side grasp is free at the placement, but 10 cm back along -x stands a wall.
    with PairValidator(walled_plate_scenario, panda, PairParams()) as v:
        res = v.validate(*_pairs(held, ["side_high", "down"], CUBE_REST))
        short = PairValidator(walled_plate_scenario, panda, PairParams(retract_distance=0.03))
        with short:
            free = short.validate(*_pairs(held, ["side_high"], CUBE_REST))
    assert res.status_names() == ["approach_blocked", "valid"]
    assert res.collision_free[0] and not res.approach_free[0]
    assert free.status_names() == ["valid"]


def test_validation_is_batch_invariant_and_replays_from_plain_arrays(
    validator: PairValidator, cube_scenario: ResolvedScenario, held: dict
) -> None:
    args = _pairs(held, ["down", "up", "side_high"], CUBE_REST)
    res = validator.validate(*args)
    rev = validator.validate(*(a[::-1] for a in args))
    for name in PairResults.__dataclass_fields__:
        assert np.array_equal(getattr(res, name), getattr(rev, name)[::-1], equal_nan=True), name
    # As stored in Parquet: float64 columns, then a fresh scene from the meshes.
    stored = [np.array(a.tolist(), dtype=np.float64) for a in args]
    replay = replay_pairs(cube_scenario, validator.hand_spec, PairParams(), *stored)
    assert np.array_equal(replay.valid, res.valid)
    assert np.allclose(replay.release_pos_error, res.release_pos_error, equal_nan=True)


def test_bad_pair_arrays_are_refused(validator: PairValidator) -> None:
    with pytest.raises(ValueError, match="one of each per pair"):
        validator.validate(
            np.zeros((2, 3)),
            np.tile([0, 0, 0, 1.0], (2, 1)),
            np.zeros((1, 3)),
            np.tile([0, 0, 0, 1.0], (1, 1)),
            np.zeros(2),
        )
    with pytest.raises(ValueError, match="finger_width"):
        validator.validate(
            np.zeros((1, 3)),
            np.array([[0, 0, 0, 1.0]]),
            np.zeros((1, 3)),
            np.array([[0, 0, 0, 1.0]]),
            np.array([np.nan]),
        )


def test_ranked_validation_checks_geometry_first(validator: PairValidator, held: dict) -> None:
    names = ["up", "side_low", "down", "side_high"]
    g_pos = np.stack([held[k][0] for k in names])
    g_quat = np.stack([held[k][1] for k in names])
    width = np.array([held[k][2] for k in names])
    place_pos, place_quat = CUBE_REST[None, :], np.array([[0.0, 0.0, 0.0, 1.0]])
    # Rank: down (1 + 1), side_low and side_high (1 + 0, by index), up (1 - 1).
    p_idx, g_idx, res = validate_ranked(
        validator, place_pos, place_quat, g_pos, g_quat, width, np.ones(4), 2
    )
    assert p_idx.tolist() == [0, 0, 0] and g_idx.tolist() == [2, 1, 3]
    assert res.status_names() == ["valid", "hand_collision", "valid"]
    assert (res.steps[[0, 2]] > 0).all() and res.steps[1] == 0
    # Geometry-only: the pairs that pass are "not_tried", never valid.
    geo = validator.validate(*_pairs(held, ["down", "up"], CUBE_REST), run_release=False)
    assert geo.status_names() == ["not_tried", "hand_collision"] and not geo.valid.any()
    # At most max_checks geometric checks per placement.
    _, g_few, few = validate_ranked(
        validator, place_pos, place_quat, g_pos, g_quat, width, np.ones(4), 1, max_checks=1
    )
    assert g_few.tolist() == [2] and few.status_names() == ["valid"]


def test_geometry_stops_after_the_asked_passes(validator: PairValidator, held: dict) -> None:
    # validate_ranked checks one placement's candidates in one call, up to `limit` passes.
    args = _pairs(held, ["up", "down", "side_low", "side_high", "down"], CUBE_REST)
    every = validator.validate(*args, run_release=False)
    assert every.status_names() == [
        "hand_collision", "not_tried", "hand_collision", "not_tried", "not_tried"
    ]  # fmt: skip
    two = validator.validate(*args, run_release=False, stop_after_passes=2)
    assert len(two.status) == 4  # stopped at the second pass, the 4th pair
    for name in PairResults.__dataclass_fields__:
        assert np.array_equal(getattr(two, name), getattr(every, name)[:4], equal_nan=True), name
    many = validator.validate(*args, run_release=False, stop_after_passes=9)
    assert len(many.status) == 5  # fewer passes than asked: every pair checked
    with pytest.raises(ValueError, match="stop_after_passes"):
        validator.validate(*args, stop_after_passes=2)  # the release would run
    with pytest.raises(ValueError, match="stop_after_passes"):
        validator.validate(*args, run_release=False, stop_after_passes=0)


def test_carrying_in_vertically(
    cube_scenario: ResolvedScenario, panda: HandGeometry, held: dict
) -> None:
    with PairValidator(cube_scenario, panda, PairParams(carry_axis="up")) as v:
        res = v.validate(*_pairs(held, ["side_high"], CUBE_REST))
    assert res.status_names() == ["valid"]
    # The pre-place pose is the hand 10 cm above, not 10 cm back along its -z (-x here).
    assert np.allclose(res.preplace_pos[0] - res.hand_pos[0], [0.0, 0.0, 0.1], atol=1e-12)


def _dense_path_free(
    v: PairValidator, place: np.ndarray, hand_pos: np.ndarray, hand_quat: np.ndarray, width: float
) -> bool:
    """The path check by brute force: every path pose queried for penetration."""
    prm, scene, hand, sim = v.params, v.scene, v.scene.hand, v.scene.simulation
    tol, support = prm.collision_tolerance, sim.support_ids
    axis = Rotation.from_quat(hand_quat).apply([0.0, 0.0, 1.0])
    path = np.append(np.arange(0.0, prm.retract_distance, prm.path_step), prm.retract_distance)
    quat_w = scene.world_from_support(hand_pos[None, :], hand_quat[None, :]).quat()[0]
    for t in path:
        body = sim.body_world_from_object(place[None, :] - t * axis, np.array([[0.0, 0, 0, 1]]))
        sim.place_body(body.position[0], body.quat()[0])
        if t > 0.0 and any(
            p[8] < -tol
            for s in support
            for p in pybullet.getClosestPoints(sim.object_id, s, 0.0, physicsClientId=sim.client)
        ):
            return False
        for w in (width, v.release_width(width)):
            world = scene.world_from_support(hand_pos[None, :] - t * axis, hand_quat[None, :])
            hand.reset(world.position[0], quat_w, w)
            if hand.penetrates(support, tol):
                return False
    return True


def test_the_path_check_equals_checking_every_path_pose(
    walled_plate_scenario: ResolvedScenario, panda: HandGeometry, held: dict
) -> None:
    # The side grasp at placements 1 mm apart: its 10 cm retract along -x reaches the
    # wall from the nearer ones and not from the farther, the boundary between path poses.
    xs = np.linspace(0.06, 0.11, 51)
    places = np.column_stack([xs, np.full_like(xs, 0.02), np.full_like(xs, CUBE_REST[2])])
    with PairValidator(walled_plate_scenario, panda, PairParams()) as v:
        geometry = np.concatenate(
            [
                v.validate(*_pairs(held, ["side_high"], place), run_release=False).status
                for place in places
            ]
        )
        dense = [
            _dense_path_free(
                v,
                place,
                *(a[0] for a in _pairs(held, ["side_high"], place)[2:4]),
                held["side_high"][2],
            )
            for place in places
        ]
    names = [PAIR_STATUS_CODES[int(s)].value for s in geometry]
    assert "approach_blocked" in names and "not_tried" in names
    assert [n == "not_tried" for n in names] == dense


def test_the_hand_leaves_once_clear_of_the_released_object(
    cube_scenario: ResolvedScenario, panda: HandGeometry, held: dict
) -> None:
    args = _pairs(held, ["down", "side_high"], CUBE_REST)
    with PairValidator(cube_scenario, panda, PairParams(release_clearance=0.0)) as v:
        full = v.validate(*args)
    with PairValidator(cube_scenario, panda, PairParams()) as v:
        early = v.validate(*args)
    assert full.status_names() == early.status_names() == ["valid", "valid"]
    assert np.allclose(early.release_pos_error, full.release_pos_error, atol=5e-4)
    assert (early.steps < full.steps).all()
