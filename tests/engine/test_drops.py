"""Drop evaluation on analytic scenes: real physics, real outcomes."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from placeit.engine.bullet import pybullet
from placeit.engine.drops import _rotation_angle, _too_spread_to_rest, pose_variance
from placeit.engine.evaluator import Evaluator
from placeit.engine.scenarios import builtin_scenario
from placeit.engine.simulation import _boxes_overlap
from placeit.schemas.enums import Status, status_code
from placeit.schemas.scenario import MeshRef, ScenarioSpec
from tests.conftest import CUBE_SIDE, analytic_spec

FACE_NORMALS = np.array(
    [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=float
)


@pytest.fixture(scope="module")
def cube_on_plane(primitive_dir: Path) -> Evaluator:
    with Evaluator.from_spec(analytic_spec(primitive_dir, "cube.stl")) as ev:
        yield ev


def _face_down(normal: np.ndarray) -> Rotation:
    """A rotation taking the body-frame face normal to world -z."""
    rot, _ = Rotation.align_vectors([[0.0, 0.0, -1.0]], [normal])
    return rot


@pytest.mark.parametrize("face", range(6))
def test_cube_dropped_flat_lands_on_that_face(cube_on_plane: Evaluator, face: int) -> None:
    normal = FACE_NORMALS[face]
    spin = Rotation.from_rotvec([0.0, 0.0, 0.3 * face])
    rot = spin * _face_down(normal)
    position = np.array([[0.05, -0.02, CUBE_SIDE / 2 + 0.01]])  # 1 cm above the plane
    res = cube_on_plane.evaluate_poses(position, rot.as_quat()[None, :])
    assert res.status[0] == status_code(Status.SUCCESS)
    assert res.variance[0] < 1e-8
    final = Rotation.from_quat(res.final_quat[0])
    # The chosen face points down; the cube rests on the plane (top z = 0).
    assert np.dot(final.apply(normal), [0.0, 0.0, -1.0]) > math.cos(math.radians(1.0))
    assert res.final_pos[0, 2] == pytest.approx(CUBE_SIDE / 2, abs=5e-4)
    assert np.allclose(res.final_pos[0, :2], position[0, :2], atol=2e-3)


def test_sphere_on_a_slope_is_not_a_success(primitive_dir: Path) -> None:
    spec = analytic_spec(primitive_dir, "sphere.stl", slope_deg=20.0)
    with Evaluator.from_spec(spec) as ev:
        # Just above the slope's centre (the plane is tilted about x through the origin).
        res = ev.evaluate_poses(np.array([[0.0, 0.0, 0.035]]), np.array([[0.0, 0, 0, 1]]))
    assert res.status[0] != status_code(Status.SUCCESS)
    assert res.status[0] in {status_code(Status.FELL), status_code(Status.UNSTABLE)}


def test_cube_on_a_gentle_slope_with_friction_stays(primitive_dir: Path) -> None:
    # tan(10°) = 0.18 < μ = 0.8: static friction holds the cube (control for the sphere).
    spec = analytic_spec(primitive_dir, "cube.stl", slope_deg=10.0)
    with Evaluator.from_spec(spec) as ev:
        # Poses are in the support frame: identity is the cube square on the slope.
        pos = np.array([[0.0, 0.0, CUBE_SIDE / 2 + 0.002]])
        res = ev.evaluate_poses(pos, np.array([[0.0, 0, 0, 1]]))
    assert res.status[0] == status_code(Status.SUCCESS)
    assert res.final_pos[0, 2] == pytest.approx(CUBE_SIDE / 2, abs=5e-4)


def test_object_dropped_beside_the_table_falls(cube_on_plane: Evaluator) -> None:
    res = cube_on_plane.evaluate_poses(np.array([[0.8, 0.0, 0.1]]), np.array([[0.0, 0, 0, 1]]))
    assert res.status[0] == status_code(Status.FELL)
    # The fixed-length loop agrees: it ends far below the table.
    full = cube_on_plane.evaluate_poses(
        np.array([[0.8, 0.0, 0.1]]), np.array([[0.0, 0, 0, 1]]), early_exit=False
    )
    assert full.status[0] == status_code(Status.FELL)
    assert full.final_pos[0, 2] < -1.0


def test_initial_pose_inside_the_support_is_overlap(cube_on_plane: Evaluator) -> None:
    res = cube_on_plane.evaluate_poses(np.array([[0.0, 0.0, 0.0]]), np.array([[0.0, 0, 0, 1]]))
    assert res.status[0] == status_code(Status.OVERLAP)
    assert res.steps[0] == 0
    assert math.isnan(res.variance[0])


def _penetrates_by_closest_points(ev: Evaluator) -> bool:
    """The overlap test without the bounding-box pre-check: every support body queried."""
    sim = ev.simulation
    return any(
        p[8] < -sim.sim.overlap_tolerance
        for support in sim.support_ids
        for p in pybullet.getClosestPoints(
            sim.object_id, support, distance=0.0, physicsClientId=sim.client
        )
    )


@pytest.mark.parametrize("gap_mm", [-5.0, -0.5, -0.05, 0.0, 0.05, 1.0, 50.0])
def test_the_bounding_box_pre_check_changes_no_overlap_decision(
    cube_on_plane: Evaluator, gap_mm: float
) -> None:
    # The cube's bottom face `gap_mm` above the plane (negative: sunk into it), turned
    # about z so that its bounding box is wider than the cube.
    sim = cube_on_plane.simulation
    quat = Rotation.from_rotvec([0.0, 0.0, 0.4]).as_quat()[None, :]
    position = np.array([[0.01, 0.02, CUBE_SIDE / 2 + gap_mm * 1e-3]])
    start = sim.body_world_from_object(position, quat)
    sim.place_body(start.position[0], start.quat()[0])
    assert sim.penetrates_support() == _penetrates_by_closest_points(cube_on_plane)
    # Deeper than the overlap tolerance (0.1 mm) is an overlap; touching is not.
    assert sim.penetrates_support() == (gap_mm * 1e-3 < -sim.sim.overlap_tolerance)


def test_boxes_overlap_counts_touching_boxes() -> None:
    unit = ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0))
    assert _boxes_overlap(*unit, (1.0, 0.5, 0.5), (2.0, 2.0, 2.0))  # faces touch
    assert _boxes_overlap(*unit, (0.2, 0.2, 0.2), (0.3, 0.3, 0.3))  # one inside the other
    assert not _boxes_overlap(*unit, (1.0 + 1e-9, 0.0, 0.0), (2.0, 1.0, 1.0))
    assert not _boxes_overlap(*unit, (0.0, 0.0, -2.0), (1.0, 1.0, -1e-9))


def test_body_entirely_inside_a_concave_support_is_overlap(primitive_dir: Path) -> None:
    # A 1 cm cube inside the solid wall of the hole block touches none of its triangles.
    spec = analytic_spec(primitive_dir, "small_cube.stl", name="inside")
    spec = spec.model_copy(
        update={"support": spec.support.model_copy(update={"mesh": builtin_mesh("hole_block")})}
    )
    with Evaluator.from_spec(spec) as ev:
        assert not ev.scenario.support.is_convex
        res = ev.evaluate_poses(np.array([[0.04, 0.04, 0.025]]), np.array([[0.0, 0, 0, 1]]))
    assert res.status[0] == status_code(Status.OVERLAP)


def builtin_mesh(name: str) -> MeshRef:
    return MeshRef(builtin=name)


def test_outcome_does_not_depend_on_batch_or_order() -> None:
    genomes = np.random.default_rng(3).uniform(-1.0, 1.0, size=(24, 6))
    with Evaluator.from_spec(builtin_scenario("mug-on-table")) as ev:
        batch = ev.evaluate(genomes)
        reverse = ev.evaluate(genomes[::-1])
        alone = [ev.evaluate(genomes[i : i + 1]) for i in range(len(genomes))]
    assert batch.success.any(), "the sample should contain successes"
    for field in ("status", "final_pos", "final_quat", "variance", "steps"):
        a, b = getattr(batch, field), getattr(reverse, field)[::-1]
        np.testing.assert_array_equal(a, b, err_msg=field)
    for i, res in enumerate(alone):
        # Bit for bit: frame conversions do not depend on the batch size either.
        np.testing.assert_array_equal(res.final_pos[0], batch.final_pos[i])
        np.testing.assert_array_equal(res.final_quat[0], batch.final_quat[i])
        assert res.status[0] == batch.status[i]
        assert res.steps[0] == batch.steps[i]


def test_same_seed_same_results_in_a_fresh_evaluator() -> None:
    outs = []
    for _ in range(2):
        genomes = np.random.default_rng(42).uniform(-1.0, 1.0, size=(16, 6))
        with Evaluator.from_spec(builtin_scenario("banana-on-table")) as ev:
            outs.append(ev.evaluate(genomes))
    np.testing.assert_array_equal(outs[0].final_pos, outs[1].final_pos)
    np.testing.assert_array_equal(outs[0].status, outs[1].status)


def test_early_exit_agrees_with_the_fixed_length_loop(cube_on_plane: Evaluator) -> None:
    genomes = np.random.default_rng(0).uniform(-1.0, 1.0, size=(40, 6))
    fast = cube_on_plane.evaluate(genomes)
    full = cube_on_plane.evaluate(genomes, early_exit=False)
    assert fast.steps.sum() < full.steps.sum()
    np.testing.assert_array_equal(fast.success, full.success)


def test_pose_variance_is_zero_at_rest_and_adds_position_and_rotation() -> None:
    still = np.zeros((10, 3)), np.tile([0.0, 0, 0, 1], (10, 1))
    assert pose_variance(*still) == pytest.approx(0.0, abs=1e-15)
    x = np.linspace(0, 0.1, 10)
    moving = np.stack([x, np.zeros(10), np.zeros(10)], axis=1)
    angles = np.linspace(-0.05, 0.05, 10)
    quats = Rotation.from_euler("z", angles[:, None]).as_quat()
    expected = np.var(x) + np.mean(angles**2)
    assert pose_variance(moving, quats) == pytest.approx(expected, rel=1e-3)


def test_the_rest_check_skip_bound_never_exceeds_the_pose_variance() -> None:
    # The drop loop skips σ when (|Δp|² + 4 min|q₀ ∓ q₋₁|²) / 2k exceeds twice the
    # threshold; that is only sound if the bound is a lower bound of σ. Windows that
    # settle (the case the bound decides), jitter, and flip quaternion signs.
    rng = np.random.default_rng(3)
    for trial in range(300):
        k = int(rng.integers(2, 80))
        scale = 10.0 ** rng.uniform(-6, -1)
        pos = np.cumsum(rng.normal(0, scale, (k, 3)), axis=0) * np.exp(-np.arange(k) / k)[:, None]
        rot = Rotation.from_rotvec(np.cumsum(rng.normal(0, scale, (k, 3)), axis=0))
        quats = rot.as_quat() * rng.choice([-1.0, 1.0], size=(k, 1))
        sigma = pose_variance(pos, quats)
        first = (tuple(pos[0]), tuple(quats[0]))
        last = (tuple(pos[-1]), tuple(quats[-1]))
        # At a threshold just under σ / 2 the bound may say "skip" only if σ is above it.
        for threshold in (sigma / 2.0 * 0.999, sigma, sigma * 10.0):
            if _too_spread_to_rest(first, last, k, threshold):
                assert sigma > threshold, (trial, sigma, threshold)


def test_the_replacement_angle_is_scipys() -> None:
    rng = np.random.default_rng(4)
    a = Rotation.random(200, random_state=5)
    small = Rotation.from_rotvec(rng.normal(0, 0.01, (200, 3)))
    b = small * a
    for qa, qb in zip(b.as_quat() * 1.7, a.as_quat(), strict=True):  # un-normalised too
        expected = (Rotation.from_quat(qa) * Rotation.from_quat(qb).inv()).magnitude()
        assert _rotation_angle(tuple(qa), qb) == pytest.approx(expected, rel=1e-12, abs=1e-15)


def test_measures_are_in_range_and_status_codes_are_known(cube_on_plane: Evaluator) -> None:
    res = cube_on_plane.evaluate(np.random.default_rng(1).uniform(-1, 1, size=(30, 6)))
    assert res.measures.shape == (30, 6)
    assert np.all(np.abs(res.measures) <= 1.0)
    assert set(res.status_names()) <= {s.value for s in Status}
    np.testing.assert_allclose(np.linalg.norm(res.final_quat, axis=1), 1.0, atol=1e-12)
    assert np.all(res.final_quat[:, 3] >= 0)


@pytest.mark.parametrize("collision", ["hulls", "trimesh"])
def test_a_concave_support_keeps_its_holes_in_both_collision_modes(
    tmp_path: Path, primitive_dir: Path, collision: str
) -> None:
    # The screwdriver rack: 0.12 m high, through-holes of inscribed radius 4.5 mm at
    # x = 0 and x = ±0.0533 m. A 4 mm cube falls through a hole; beside one it rests
    # on the top face.
    trimesh.creation.box((0.004,) * 3).export(tmp_path / "tiny_cube.stl")
    spec = analytic_spec(tmp_path, "tiny_cube.stl", support=str(primitive_dir / "plane.stl"))
    spec = spec.model_copy(
        update={
            "support": spec.support.model_copy(
                update={"mesh": builtin_mesh("screwdriver_support")}
            ),
            "sim": spec.sim.model_copy(update={"support_collision": collision}),
        }
    )
    with Evaluator.from_spec(spec) as ev:
        assert not ev.scenario.support.is_convex
        res = ev.evaluate_poses(
            np.array([[0.0, 0.0, 0.13], [-0.027, 0.0, 0.13]]), np.array([[0.0, 0, 0, 1]] * 2)
        )
    assert res.status[0] == status_code(Status.FELL)
    assert res.status[1] == status_code(Status.SUCCESS)
    np.testing.assert_allclose(res.final_pos[1], [-0.027, 0.0, 0.122], atol=5e-4)


def _contact_window_spec(primitive_dir: Path, window: str, **sim: object) -> ScenarioSpec:
    spec = analytic_spec(primitive_dir, "cube.stl")
    return spec.model_copy(
        update={"sim": spec.sim.model_copy(update={"contact_window": window, **sim})}
    )


@pytest.mark.parametrize("early_exit", [True, False])
def test_contact_window_all_rejects_a_landing_inside_the_window(
    primitive_dir: Path, early_exit: bool
) -> None:
    # T = 70 steps, window = the last 60. Released 15 mm above the plane, the cube
    # falls for ~13 steps (√(2 h / g) = 55 ms): it touches down inside the window, then
    # rests. The window's σ stays below σ_st (3e-7: the drop is two samples of 60), so
    # "last" (contact at the last step) accepts it; eq. 2 as written ("all": contact
    # at every step of the window) does not.
    pos = np.array([[0.0, 0.0, CUBE_SIDE / 2 + 0.015]])
    quat = np.array([[0.0, 0, 0, 1]])
    statuses = {}
    for window in ("last", "all"):
        spec = _contact_window_spec(primitive_dir, window, max_steps=70, early_exit=early_exit)
        with Evaluator.from_spec(spec) as ev:
            res = ev.evaluate_poses(pos, quat)
        assert res.variance[0] < spec.sim.sigma_stable
        statuses[window] = res.status[0]
    assert statuses == {
        "last": status_code(Status.SUCCESS),
        "all": status_code(Status.NO_CONTACT),
    }


def test_contact_window_all_accepts_what_rests_the_whole_window(cube_on_plane: Evaluator) -> None:
    genomes = np.random.default_rng(0).uniform(-1.0, 1.0, size=(40, 6))
    last = cube_on_plane.evaluate(genomes)
    spec = cube_on_plane.scenario.spec
    all_spec = spec.model_copy(
        update={"sim": spec.sim.model_copy(update={"contact_window": "all"})}
    )
    with Evaluator.from_spec(all_spec) as ev:
        every = ev.evaluate(genomes)
        full = ev.evaluate(genomes, early_exit=False)
    assert last.success.sum() >= 5
    # A cube that came to rest touches the plane through the whole window (early exit
    # waits for such a window, so it decides as the full-length loop).
    np.testing.assert_array_equal(every.status, last.status)
    np.testing.assert_array_equal(full.success, every.success)
