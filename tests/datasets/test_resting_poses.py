"""Distinct resting poses on analytic scenes: a cube, a sphere, a box, a torus on a table.

The poses are built exactly (each face down, at random places and yaws on the table
top), so the answers are known: a cube rests on 6 faces but, with its symmetry, in 1
way; a sphere in 1; a box with three different sides in 3 (6 faces, opposite faces
alike); a torus lying flat in 1 (2 sides, alike).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh
from pydantic import ValidationError
from scipy.spatial.transform import Rotation

from placeit.datasets.analysis import (
    PlacementSet,
    RestingTolerances,
    SceneGeometry,
    SymmetryGroup,
    detect_symmetry,
    resting_poses,
    symmetry_of,
)
from placeit.engine import procedural
from placeit.schemas.scenario import ObjectSymmetry, ScenarioSpec

FACES = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
NONE = SymmetryGroup(np.eye(3)[None], None, False, "declared")


def on_table(
    mesh: trimesh.Trimesh,
    downs: np.ndarray,
    rng: np.random.Generator,
    *,
    per_face: int = 12,
    spread: float = 0.2,
) -> PlacementSet:
    """Each object-frame direction in ``downs`` pointing down, resting on z = 0."""
    quats, positions = [], []
    for down in downs:
        base = Rotation.align_vectors([[0.0, 0.0, -1.0]], [down])[0]
        for _ in range(per_face):
            r = Rotation.from_rotvec([0.0, 0.0, rng.uniform(-math.pi, math.pi)]) * base
            lowest = float(r.apply(mesh.vertices)[:, 2].min())
            xy = rng.uniform(-spread, spread, 2)
            positions.append([xy[0], xy[1], -lowest])
            quats.append(r.as_quat())
    return PlacementSet.from_poses(np.array(positions), np.array(quats), np.zeros(len(quats)))


@pytest.fixture(scope="module")
def table() -> trimesh.Trimesh:
    return procedural.table().mesh


def scene_of(mesh: trimesh.Trimesh, table: trimesh.Trimesh) -> SceneGeometry:
    return SceneGeometry.from_meshes(mesh, table)


def test_a_cube_rests_on_six_faces_that_its_symmetry_makes_one(table: trimesh.Trimesh) -> None:
    cube = trimesh.creation.box([0.05, 0.05, 0.05])
    scene = scene_of(cube, table)
    assert scene.flat_top
    placements = on_table(cube, FACES, np.random.default_rng(0))
    symmetry = detect_symmetry(cube, cube.center_mass)
    assert len(symmetry.rotations) == 24 and symmetry.axis is None  # the cube's rotations
    assert resting_poses(placements, scene, symmetry).count == 1
    plain = resting_poses(placements, scene, NONE)
    assert plain.count == 6 and plain.counts.tolist() == [12] * 6
    # Each class is one face: the 12 placements of a face share one class.
    assert all(len(set(plain.labels[k * 12 : (k + 1) * 12])) == 1 for k in range(6))


def test_a_sphere_rests_one_way(table: trimesh.Trimesh) -> None:
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.03)
    scene = scene_of(sphere, table)
    rng = np.random.default_rng(1)
    downs = Rotation.random(8, random_state=2).apply([0.0, 0.0, 1.0])
    symmetry = detect_symmetry(sphere, sphere.center_mass)
    assert symmetry.spherical
    assert resting_poses(on_table(sphere, downs, rng), scene, symmetry).count == 1


def test_a_box_with_three_different_sides_rests_three_ways(table: trimesh.Trimesh) -> None:
    box = trimesh.creation.box([0.04, 0.06, 0.1])
    scene = scene_of(box, table)
    placements = on_table(box, FACES, np.random.default_rng(3))
    detected = detect_symmetry(box, box.center_mass)
    assert len(detected.rotations) == 4  # the three half-turns and the identity
    result = resting_poses(placements, scene, detected)
    assert result.count == 3 and result.counts.tolist() == [24, 24, 24]
    # Opposite faces are one class; the three pairs are three.
    pairs = [set(result.labels[k * 24 : (k + 1) * 24]) for k in range(3)]
    assert all(len(p) == 1 for p in pairs) and len(set.union(*pairs)) == 3
    declared = ObjectSymmetry(axis=(0, 0, 1), order=2, flip=(1, 0, 0))
    assert resting_poses(placements, scene, symmetry_of(scene, declared)).count == 3
    assert resting_poses(placements, scene, NONE).count == 6


def test_a_flat_torus_is_one_resting_pose_wherever_and_however_turned(
    table: trimesh.Trimesh,
) -> None:
    torus = trimesh.creation.torus(0.05, 0.015, major_sections=48, minor_sections=24)
    scene = scene_of(torus, table)
    placements = on_table(torus, FACES[4:], np.random.default_rng(4), per_face=40)
    detected = detect_symmetry(torus, torus.center_mass)
    assert detected.axis is not None and abs(detected.axis[2]) == pytest.approx(1.0)
    assert len(detected.rotations) == 2  # the flip: the same upside down
    assert resting_poses(placements, scene, detected).count == 1
    # Declared without the flip, its two sides are two ways; with it, one.
    turn = symmetry_of(scene, ObjectSymmetry(axis=(0, 0, 1), order=0))
    assert resting_poses(placements, scene, turn).count == 2
    both = symmetry_of(scene, ObjectSymmetry(axis=(0, 0, 1), order=0, flip=(0, 1, 0)))
    assert resting_poses(placements, scene, both).count == 1
    # Off a flat top the position counts: the 80 places are many full poses.
    full = resting_poses(placements, scene, detected, invariant=False)
    assert not full.invariant and full.count > 10


def test_an_asymmetric_object_has_no_symmetry() -> None:
    body = trimesh.creation.box([0.04, 0.06, 0.1])
    bump = trimesh.creation.box([0.01, 0.01, 0.02])
    bump.apply_translation([0.015, 0.02, 0.05])
    mesh = trimesh.util.concatenate([body, bump])
    symmetry = detect_symmetry(mesh, body.center_mass)
    assert len(symmetry.rotations) == 1 and symmetry.axis is None and not symmetry.spherical


def test_resting_poses_are_deterministic_and_the_tolerance_matters(
    table: trimesh.Trimesh,
) -> None:
    cube = trimesh.creation.box([0.05, 0.05, 0.05])
    scene = scene_of(cube, table)
    # Tilted 0°, 6° and 40° about x on one face: 6° is within 10° of upright, 40° is not.
    quats = Rotation.from_rotvec([[0, 0, 0], [0.1047, 0, 0], [0.698, 0, 0]]).as_quat()
    heights = np.full(3, 0.025)  # the height is kept equal: only the angle differs
    placements = PlacementSet.from_poses(np.column_stack([[0, 0, 0], [0, 0, 0], heights]), quats,
                                         np.zeros(3))  # fmt: skip
    first = resting_poses(placements, scene, NONE)
    assert first.count == 2 and first.labels[0] == first.labels[1] != first.labels[2]
    again = resting_poses(placements, scene, NONE)
    assert np.array_equal(first.labels, again.labels)
    narrow = RestingTolerances(angle_deg=3.0)
    assert resting_poses(placements, scene, NONE, tolerances=narrow).count == 3
    with pytest.raises(ValueError, match="angle_tolerance_deg"):
        RestingTolerances(angle_deg=0.0)
    with pytest.raises(ValueError, match="position_tolerance"):
        RestingTolerances(position=0.0)
    assert resting_poses(placements.subset(np.zeros(3, bool)), scene, NONE).count == 0


def test_a_declared_symmetry_is_validated() -> None:
    base = {"name": "s", "support": {"builtin": "table"}}
    obj = {"builtin": "mug", "symmetry": {"axis": [0, 0, 2], "order": 4}}
    spec = ScenarioSpec.model_validate({**base, "object": obj})
    assert spec.object.symmetry is not None and spec.object.symmetry.axis == (0.0, 0.0, 1.0)
    for bad in (
        {"axis": [0, 0, 0], "order": 0},
        {"axis": [0, 0, 1], "order": -1},
        {"axis": [0, 0, 1], "order": 0, "flip": [0, 1, 1]},
    ):
        with pytest.raises(ValidationError):
            ScenarioSpec.model_validate({**base, "object": {"builtin": "mug", "symmetry": bad}})
    # Undeclared, it is left out of the dump: job identities stay as they were.
    plain = ScenarioSpec.model_validate({**base, "object": {"builtin": "mug"}})
    assert "symmetry" not in plain.model_dump(mode="json")["object"]
    assert ScenarioSpec.model_validate(spec.model_dump(mode="json")) == spec
