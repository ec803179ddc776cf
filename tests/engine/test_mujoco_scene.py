"""The MuJoCo scene is the Bullet scene: same parts, masses, frames and friction."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from placeit.engine.bullet import pybullet
from placeit.engine.mujoco_scene import (
    MujocoScene,
    MujocoSettings,
    combined_friction,
    object_mass_properties,
    wxyz_to_xyzw,
)
from placeit.engine.scene import ResolvedScenario, resolve_scenario
from placeit.engine.simulation import Simulation
from placeit.schemas.scenario import Friction, MeshRef, ScenarioSpec
from tests.conftest import CUBE_SIDE, analytic_spec

# The drill's COM is far from its mesh origin and its principal axes are rotated; the
# support is moved and turned: a frame mistake cannot hide.
_SUPPORT_POSE = {
    "position": [0.1, -0.2, 0.3],
    "quaternion": Rotation.from_euler("xyz", [8.0, -5.0, 30.0], degrees=True).as_quat().tolist(),
}


@pytest.fixture(scope="module")
def drill() -> ResolvedScenario:
    spec = ScenarioSpec.model_validate(
        {
            "name": "drill-on-moved-table",
            "object": {"builtin": "power_drill"},
            "support": {"builtin": "table", "pose": _SUPPORT_POSE},
        }
    )
    return resolve_scenario(spec)


def _bullet(resolved: ResolvedScenario) -> Simulation:
    return Simulation.from_scenario(resolved)


def _mujoco_geom_points(scene: MujocoScene, data: mujoco.MjData, prefix: str) -> np.ndarray:
    """World vertices of the geoms named ``prefix*``, in the support frame, (k, 3)."""
    m = scene.model
    points = []
    for g in range(m.ngeom):
        if not m.geom(g).name.startswith(prefix):
            continue
        mesh = m.geom_dataid[g]
        start, count = m.mesh_vertadr[mesh], m.mesh_vertnum[mesh]
        local = m.mesh_vert[start : start + count].astype(np.float64)
        world = data.geom_xpos[g] + local @ data.geom_xmat[g].reshape(3, 3).T
        points.append(world)
    world = np.concatenate(points)
    return scene.support_rotation.inv().apply(world - scene.support_position)


def _same_points(a: np.ndarray, b: np.ndarray, atol: float, what: str) -> None:
    assert len(a) == len(b), what
    for x, y in ((a, b), (b, a)):
        distance, _ = cKDTree(y).query(x)
        assert distance.max() < atol, what


def test_masses_and_body_frames_equal_the_bullet_scenes(drill: ResolvedScenario) -> None:
    scene = MujocoScene(drill)
    with _bullet(drill) as bullet:
        info = pybullet.getDynamicsInfo(bullet.object_id, -1, physicsClientId=bullet.client)
        np.testing.assert_allclose(scene.frames.com, bullet.frames.com, atol=1e-12)
        assert (scene.frames.principal * bullet.frames.principal.inv()).magnitude() < 1e-12
        assert scene.frames.radius == pytest.approx(bullet.frames.radius, abs=1e-12)
    body = scene.object_body
    assert scene.model.body_mass[body] == pytest.approx(drill.mass, rel=1e-12)
    assert info[0] == pytest.approx(drill.mass, rel=1e-12)
    np.testing.assert_allclose(scene.model.body_inertia[body], info[2], rtol=1e-9)
    np.testing.assert_allclose(
        scene.model.body_inertia[body],
        object_mass_properties(drill.object, drill.mass).principal_inertia,
    )
    # The body frame is the inertial frame: no offset between them.
    np.testing.assert_allclose(scene.model.body_ipos[body], 0.0, atol=1e-12)
    np.testing.assert_allclose(np.abs(scene.model.body_iquat[body]), [1.0, 0, 0, 0], atol=1e-12)


def test_parts_are_at_the_same_points_of_the_support_frame_in_both_engines(
    drill: ResolvedScenario,
) -> None:
    """Place a stored pose in both engines: every vertex of every convex part, object and
    support, is at the same point of the support frame, and at the point the stored pose
    puts the mesh file's hull vertex."""
    scene = MujocoScene(drill)
    data = scene.new_data()
    rng = np.random.default_rng(0)
    pos = rng.uniform(-0.2, 0.2, size=(3, 3))
    quat = Rotation.random(3, random_state=2).as_quat()
    hull_points = np.concatenate([np.asarray(h.vertices) for h in drill.object.hulls])
    with _bullet(drill) as bullet:
        c = bullet.client
        mesh_points = np.asarray(pybullet.getMeshData(bullet.object_id, -1, physicsClientId=c)[1])
        for i in range(3):
            qpos = scene.qpos_from_object(pos[i : i + 1], quat[i : i + 1])[0]
            body = bullet.body_world_from_object(pos[i : i + 1], quat[i : i + 1])
            # The same body pose in the world (MuJoCo orders quaternions w, x, y, z).
            np.testing.assert_allclose(qpos[:3], body.position[0], atol=1e-12)
            np.testing.assert_allclose(wxyz_to_xyzw(qpos[3:]), body.quat()[0], atol=1e-12)
            data.qpos[:] = qpos
            mujoco.mj_kinematics(scene.model, data)
            mj_points = _mujoco_geom_points(scene, data, "object_part_")
            bullet.place_body(body.position[0], body.quat()[0])
            p, q = pybullet.getBasePositionAndOrientation(bullet.object_id, physicsClientId=c)
            world = np.asarray(p) + Rotation.from_quat(q).apply(mesh_points)
            bt_points = bullet.support_rotation.inv().apply(world - bullet.support_position)
            stored = pos[i] + Rotation.from_quat(quat[i]).apply(hull_points)
            # MuJoCo stores mesh vertices as float32 (1e-6 m is their resolution); Bullet
            # re-computes each hull when it loads it (optimizeConvexHull), which moves
            # vertices of the drill's hulls by up to 2e-5 m.
            _same_points(mj_points, stored, atol=1e-6, what="mujoco object")
            _same_points(bt_points, stored, atol=5e-5, what="bullet object")
        support_points = np.concatenate(
            [
                np.asarray(pybullet.getMeshData(b, -1, physicsClientId=c)[1])
                for b in bullet.support_ids
            ]
        )
    _same_points(
        _mujoco_geom_points(scene, data, "support_part_"), support_points, atol=5e-5, what="support"
    )
    np.testing.assert_allclose(scene.fall_height, bullet.fall_height, atol=1e-12)
    np.testing.assert_allclose(scene.reach_box, bullet.reach_box, atol=1e-12)


def test_concave_support_is_its_convex_parts(primitive_dir: Path) -> None:
    spec = analytic_spec(primitive_dir, "small_cube.stl")
    spec = spec.model_copy(
        update={"support": spec.support.model_copy(update={"mesh": MeshRef(builtin="mug_tree")})}
    )
    resolved = resolve_scenario(spec)
    scene = MujocoScene(resolved)
    assert len(scene.support_parts) == len(resolved.support.hulls) > 1
    trimesh_spec = spec.model_copy(
        update={"sim": spec.sim.model_copy(update={"support_collision": "trimesh"})}
    )
    with pytest.raises(ValueError, match="support_collision"):
        MujocoScene(resolve_scenario(trimesh_spec))


def test_qpos_round_trip(drill: ResolvedScenario) -> None:
    scene = MujocoScene(drill)
    rng = np.random.default_rng(1)
    pos = rng.uniform(-0.3, 0.3, size=(50, 3))
    quat = Rotation.random(50, random_state=3).as_quat()
    back_pos, back_quat = scene.object_from_qpos(scene.qpos_from_object(pos, quat))
    np.testing.assert_allclose(back_pos, pos, atol=1e-12)
    angle = (Rotation.from_quat(back_quat) * Rotation.from_quat(quat).inv()).magnitude()
    assert np.all(angle < 1e-9)
    assert np.all(back_quat[:, 3] >= 0)


def test_angular_velocity_is_about_the_centre_of_mass_in_world_axes(
    drill: ResolvedScenario,
) -> None:
    scene = MujocoScene(drill)
    model = scene.model
    model.opt.gravity[:] = 0.0
    data = scene.new_data()
    qpos = scene.qpos_from_object(
        np.array([[0.0, 0.0, 2.0]]), Rotation.random(random_state=4).as_quat()
    )
    # About a principal axis (the largest moment), where a free body keeps spinning steadily.
    omega = Rotation.from_quat(wxyz_to_xyzw(qpos[0, 3:])).apply([[0.0, 0.0, 2.0]])
    data.qpos[:] = qpos[0]
    data.qvel[:] = scene.qvel_from_world(qpos, np.zeros((1, 3)), omega)[0]
    steps = 24
    mujoco.mj_step(model, data, steps)
    np.testing.assert_allclose(data.qpos[:3], qpos[0, :3], atol=1e-12)  # the COM stays
    turn = (
        Rotation.from_quat(wxyz_to_xyzw(data.qpos[3:]))
        * Rotation.from_quat(wxyz_to_xyzw(qpos[0, 3:])).inv()
    )
    np.testing.assert_allclose(turn.as_rotvec(), omega[0] * steps * model.opt.timestep, atol=1e-6)


def test_friction_is_bullets_combination(primitive_dir: Path) -> None:
    a, b = Friction(lateral=0.8, spinning=0.01, rolling=0.002), Friction(lateral=0.5)
    np.testing.assert_allclose(
        combined_friction(a, b),
        [0.4, 0.01 * 0.5 + b.spinning * 0.8, 0.002 * 0.5 + b.rolling * 0.8],
    )
    spec = analytic_spec(primitive_dir, "cube.stl", friction=(0.8, 0.01, 0.002))
    scene = MujocoScene(resolve_scenario(spec))
    data = scene.new_data()
    data.qpos[:] = scene.qpos_from_object(
        np.array([[0.0, 0.0, CUBE_SIDE / 2 - 1e-4]]), np.array([[0.0, 0, 0, 1]])
    )[0]
    mujoco.mj_forward(scene.model, data)
    assert data.ncon >= 4  # a face on a face: several contacts (multi-contact CCD)
    want = combined_friction(
        Friction(lateral=0.8, spinning=0.01, rolling=0.002),
        Friction(lateral=0.8, spinning=0.01, rolling=0.002),
    )
    for k in range(data.ncon):
        contact = data.contact[k]
        assert contact.dim == 6
        np.testing.assert_allclose(contact.friction, want[[0, 0, 1, 2, 2]])


def test_settings_are_validated() -> None:
    with pytest.raises(ValueError, match="cone"):
        MujocoSettings(cone="round")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="substeps"):
        MujocoSettings(substeps=0)


def test_the_scene_module_does_not_import_pybullet() -> None:
    code = (
        "import sys, placeit.engine.mujoco_scene; "
        "print('pybullet' in sys.modules or 'placeit.engine.simulation' in sys.modules)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120
    )
    assert out.stdout.strip() == "False"
