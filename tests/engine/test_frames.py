"""The frame convention: stored poses are the object mesh frame in the support frame."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from placeit.engine.bullet import pybullet
from placeit.engine.evaluator import Evaluator
from placeit.engine.scenarios import builtin_scenario
from placeit.engine.validation import resimulate_drift
from tests.conftest import analytic_spec


@pytest.fixture(scope="module")
def drill() -> Evaluator:
    # The drill's COM is far from its mesh origin and its principal axes are rotated:
    # a frame mistake cannot hide.
    with Evaluator.from_spec(builtin_scenario("power-drill-on-table")) as ev:
        yield ev


def test_round_trip_object_to_body_and_back(drill: Evaluator) -> None:
    rng = np.random.default_rng(0)
    pos = rng.uniform(-0.3, 0.3, size=(50, 3))
    quat = Rotation.random(50, random_state=1).as_quat()
    body = drill.simulation.body_world_from_object(pos, quat)
    back = drill.simulation.object_from_body_world(body.position, body.quat())
    np.testing.assert_allclose(back.position, pos, atol=1e-12)
    angle = (back.rotation * Rotation.from_quat(quat).inv()).magnitude()
    assert np.all(angle < 1e-9)


def test_body_frame_is_at_the_centre_of_mass(drill: Evaluator) -> None:
    frames = drill.simulation.frames
    body = drill.simulation.body_world_from_object(np.zeros((1, 3)), np.array([[0.0, 0, 0, 1]]))
    np.testing.assert_allclose(body.position[0], frames.com, atol=1e-12)
    assert np.linalg.norm(frames.com) > 0.01


def test_mesh_placed_with_the_stored_pose_matches_the_simulated_body(drill: Evaluator) -> None:
    """Distances from probe points to the simulated body equal the distances to the hulls
    placed by the stored pose (exact GJK distances; a frame error would show as cm)."""
    sim, c = drill.simulation, drill.simulation.client
    pos = np.array([[0.05, -0.1, 0.3]])
    quat = Rotation.from_euler("xyz", [30, -50, 120], degrees=True).as_quat()[None, :]
    body = sim.body_world_from_object(pos, quat)
    sim.place_body(body.position[0], body.quat()[0])
    placed = [
        h.copy().apply_transform(_matrix(pos[0], quat[0])) for h in drill.scenario.object.hulls
    ]
    rng = np.random.default_rng(0)
    probe_radius = 1e-4
    probe_shape = pybullet.createCollisionShape(
        pybullet.GEOM_SPHERE, radius=probe_radius, physicsClientId=c
    )
    probe = pybullet.createMultiBody(0.0, probe_shape, basePosition=[5, 5, 5], physicsClientId=c)
    compared = 0
    for hull in placed:
        picks = rng.choice(len(hull.vertices), size=min(10, len(hull.vertices)), replace=False)
        points = hull.vertices[picks] + 0.004 * hull.vertex_normals[picks]
        expected = np.min(
            [np.abs(trimesh.proximity.signed_distance(h, points)) for h in placed], axis=0
        )
        outside = np.all([~h.contains(points) for h in placed], axis=0)
        for point, want in zip(points[outside], expected[outside], strict=True):
            pybullet.resetBasePositionAndOrientation(
                probe, point.tolist(), [0, 0, 0, 1], physicsClientId=c
            )
            got = pybullet.getClosestPoints(sim.object_id, probe, 0.05, physicsClientId=c)
            distance = min(p[8] for p in got) + probe_radius
            assert distance == pytest.approx(want, abs=2e-4)
            compared += 1
    assert compared >= 20
    pybullet.removeBody(probe, physicsClientId=c)


def _matrix(position: np.ndarray, quat: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = Rotation.from_quat(quat).as_matrix()
    m[:3, 3] = position
    return m


def test_settled_hulls_rest_on_the_table_top(drill: Evaluator) -> None:
    genomes = np.random.default_rng(4).uniform(-1, 1, size=(80, 6))
    res = drill.evaluate(genomes)
    hulls = np.concatenate([h.vertices for h in drill.scenario.object.hulls])
    checked = 0
    for i in np.flatnonzero(res.success):
        verts = Rotation.from_quat(res.final_quat[i]).apply(hulls) + res.final_pos[i]
        if np.abs(verts[:, :2]).max() > 0.3:
            continue  # hangs over the table's edge: it rests on the edge, not the top
        # The table top is z = 0 in the support frame: the lowest point touches it.
        assert verts[:, 2].min() == pytest.approx(0.0, abs=5e-4)
        checked += 1
    assert checked >= 3


def test_successes_stay_put_when_resimulated_from_the_stored_pose(drill: Evaluator) -> None:
    res = drill.evaluate(np.random.default_rng(8).uniform(-1, 1, size=(120, 6)))
    s = res.success
    drift = resimulate_drift(drill.simulation, res.final_pos[s], res.final_quat[s], steps=240)
    assert drift.within(0.002, math.radians(2.0)).all()


def test_support_pose_is_applied(primitive_dir: Path) -> None:
    spec = analytic_spec(primitive_dir, "cube.stl", slope_deg=30.0)
    with Evaluator.from_spec(spec) as ev:
        body = ev.simulation.body_world_from_object(np.zeros((1, 3)), np.array([[0.0, 0, 0, 1]]))
        # The support frame's z axis is tilted 30° about world x.
        z_axis = body.rotation.apply([0, 0, 1.0])[0]
        assert z_axis[2] == pytest.approx(math.cos(math.radians(30)), abs=1e-9)
