"""The one body both engines simulate (placeit.engine.body), on analytic shapes."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from placeit.engine.body import (
    SceneGeometry,
    check_poses,
    object_body,
    object_mass_properties,
    support_geometry,
)
from placeit.engine.meshes import BodyGeometry, MeshReport
from placeit.engine.mujoco_scene import MujocoScene
from placeit.engine.scene import resolve_scenario
from placeit.engine.simulation import Simulation
from placeit.schemas.scenario import Pose
from tests.conftest import CUBE_SIDE, analytic_spec


def _geometry(mesh: trimesh.Trimesh, hulls: list[trimesh.Trimesh]) -> BodyGeometry:
    report = MeshReport(
        sha256="0" * 64,
        vertices=len(mesh.vertices),
        faces=len(mesh.faces),
        watertight=bool(mesh.is_watertight),
        volume=None,
        bounds=((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
        extents=(0.0, 0.0, 0.0),
    )
    return BodyGeometry("test", "0" * 64, mesh, tuple(hulls), report, "test:mesh")


def test_the_mass_rule_on_a_cube_of_known_mass() -> None:
    # A 0.1 m cube of 2.7 kg (aluminium, 2 700 kg/m³), centred at (0.2, 0, 0.05):
    # COM at its centre, every principal moment m a² / 6.
    side, mass = 0.1, 2.7
    cube = trimesh.creation.box((side,) * 3)
    cube.apply_translation((0.2, 0.0, 0.05))
    mp = object_mass_properties(_geometry(cube, [cube]), mass)
    assert mp.mass == mass
    np.testing.assert_allclose(mp.com, [0.2, 0.0, 0.05], atol=1e-12)
    np.testing.assert_allclose(mp.principal_inertia, mass * side**2 / 6, rtol=1e-9)
    assert mass / float(cube.volume) == pytest.approx(2700.0)


def test_an_open_mesh_takes_its_mass_from_its_hulls() -> None:
    # A 0.1 × 0.2 × 0.4 box without its top face: not a volume, so the hull (the whole
    # box) carries the mass: moments m (b² + c²) / 12 …
    extents, mass = np.array([0.1, 0.2, 0.4]), 1.5
    box = trimesh.creation.box(extents)
    top = np.flatnonzero(box.face_normals[:, 2] > 0.5)
    open_box = trimesh.Trimesh(box.vertices, np.delete(box.faces, top, axis=0), process=False)
    assert not open_box.is_watertight
    body = object_body(_geometry(open_box, [box]), mass)
    a, b, c = extents
    expected = mass / 12 * np.array([b * b + c * c, a * a + c * c, a * a + b * b])
    np.testing.assert_allclose(np.sort(body.mass_properties.principal_inertia), np.sort(expected))
    # … and the radius is the half-diagonal, the parts' vertices at that distance.
    half_diagonal = float(np.linalg.norm(extents / 2))
    assert body.frames.radius == pytest.approx(half_diagonal)
    np.testing.assert_allclose(np.linalg.norm(body.parts[0], axis=1), half_diagonal)


def test_support_geometry_of_a_tilted_plate() -> None:
    plate = trimesh.creation.box((1.0, 1.0, 0.02))
    plate.apply_translation((0.0, 0.0, -0.01))
    pose = Pose(position=(0.0, 0.0, 0.5), quaternion=(0.0, 0.0, 0.0, 1.0))
    support = support_geometry(_geometry(plate, [plate]), pose, object_radius=0.05)
    np.testing.assert_allclose(support.bounds, [[-0.5, -0.5, -0.02], [0.5, 0.5, 0.0]])
    assert support.fall_height == pytest.approx(0.5 - 0.02 - 0.05)
    np.testing.assert_allclose(support.reach_box[:, :2], [[-0.55, -0.55], [0.55, 0.55]])
    # A convex support is never "inside" (its collision shape sees the body).
    assert not support.inside_solid(np.zeros((1, 3))).any()


def test_inside_a_concave_support_by_its_hulls() -> None:
    # An open-topped box (5 slabs, not watertight): inside the wall, not in the cavity.
    slabs = [trimesh.creation.box((0.2, 0.2, 0.02))]
    slabs[0].apply_translation((0.0, 0.0, 0.01))
    for x in (-0.09, 0.09):
        wall = trimesh.creation.box((0.02, 0.2, 0.1))
        wall.apply_translation((x, 0.0, 0.05))
        slabs.append(wall)
    shell = trimesh.util.concatenate(slabs)
    shell.faces = shell.faces[1:]  # open: the test goes through the hull planes
    pose = Pose(position=(0.0, 0.0, 0.0), quaternion=(0.0, 0.0, 0.0, 1.0))
    support = support_geometry(_geometry(shell, slabs), pose, object_radius=0.01)
    assert support.mesh is None and not support.convex
    points = np.array([[0.09, 0.0, 0.05], [0.0, 0.0, 0.05], [0.0, 0.0, 0.01], [0.5, 0.0, 0.0]])
    assert support.inside_solid(points).tolist() == [True, False, True, False]


class _Scene(SceneGeometry):
    def __init__(self, obj: BodyGeometry, support: BodyGeometry, pose: Pose) -> None:
        self._set_geometry(obj, 0.4, support, pose)


def test_frame_conversions_round_trip_and_put_the_com_where_the_body_is() -> None:
    obj = trimesh.creation.box((0.02, 0.04, 0.08))
    obj.apply_translation((0.01, -0.02, 0.03))  # the COM away from the mesh origin
    plate = trimesh.creation.box((1.0, 1.0, 0.02))
    pose = Pose(position=(0.1, 0.2, 0.3), quaternion=tuple(Rotation.from_euler("x", 0.3).as_quat()))
    scene = _Scene(_geometry(obj, [obj]), _geometry(plate, [plate]), pose)
    rng = np.random.default_rng(0)
    position, quat = check_poses(rng.normal(size=(5, 3)), rng.normal(size=(5, 4)))
    body = scene.body_transform_from_object(position, quat)
    back = scene.object_transform_from_body(body.position, body.quat())
    np.testing.assert_allclose(back.position, position, atol=1e-12)
    np.testing.assert_allclose(back.quat(), quat, atol=1e-12)
    # The body origin is the COM: in the support frame it is com_in_support.
    com = scene.support_rotation.inv().apply(body.position - scene.support_position)
    np.testing.assert_allclose(com, scene.com_in_support(position, quat), atol=1e-12)


def test_check_poses_refuses_mismatched_arrays() -> None:
    with pytest.raises(ValueError, match="expected positions"):
        check_poses(np.zeros((2, 3)), np.tile([0.0, 0.0, 0.0, 1.0], (3, 1)))
    _, quat = check_poses([0.0, 0.0, 0.0], [0.0, 0.0, 0.0, -2.0])
    assert quat.tolist() == [[0.0, 0.0, 0.0, 1.0]]


def test_both_engines_simulate_the_same_body(primitive_dir: Path) -> None:
    scenario = resolve_scenario(analytic_spec(primitive_dir, "cube.stl", slope_deg=10.0))
    mj = MujocoScene(scenario)
    with Simulation.from_scenario(scenario) as bullet:
        for name in ("support_bounds", "reach_box", "support_position"):
            assert np.array_equal(getattr(mj, name), getattr(bullet, name)), name
        assert mj.fall_height == bullet.fall_height
        assert np.array_equal(mj.frames.com, bullet.frames.com)
        assert np.array_equal(mj.frames.principal.as_quat(), bullet.frames.principal.as_quat())
        mp, bp = mj.mass_properties, bullet.mass_properties
        assert np.array_equal(mp.principal_inertia, bp.principal_inertia)
        # The cube: m a² / 6 about every axis.
        np.testing.assert_allclose(bp.principal_inertia, scenario.mass * CUBE_SIDE**2 / 6)
        assert all(
            np.array_equal(a, b) for a, b in zip(mj.body.parts, bullet.body.parts, strict=True)
        )
    assert math.isclose(mj.frames.radius, math.sqrt(3) * CUBE_SIDE / 2, rel_tol=1e-6)  # STL float32
