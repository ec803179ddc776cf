"""Shared fixtures: analytic scenes built from primitive meshes written to a temp folder."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import trimesh

from placeit.schemas.scenario import ScenarioSpec

CUBE_SIDE = 0.05
SPHERE_RADIUS = 0.03


@pytest.fixture(scope="session")
def primitive_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Cube (centred), sphere (centred) and a 1 m × 1 m plate whose top face is z = 0."""
    folder = tmp_path_factory.mktemp("primitives")
    trimesh.creation.box((CUBE_SIDE,) * 3).export(folder / "cube.stl")
    trimesh.creation.box((0.01,) * 3).export(folder / "small_cube.stl")
    trimesh.creation.icosphere(subdivisions=3, radius=SPHERE_RADIUS).export(folder / "sphere.stl")
    plane = trimesh.creation.box((1.0, 1.0, 0.02))
    plane.apply_translation((0.0, 0.0, -0.01))
    plane.export(folder / "plane.stl")
    return folder


def analytic_spec(
    folder: Path,
    obj: str,
    *,
    support: str = "plane.stl",
    slope_deg: float = 0.0,
    friction: tuple[float, float, float] = (0.8, 0.001, 0.0001),
    name: str = "analytic",
) -> ScenarioSpec:
    """A scenario of a primitive on the plane (optionally tilted about x by ``slope_deg``)."""
    half = math.radians(slope_deg) / 2.0
    return ScenarioSpec.model_validate(
        {
            "name": name,
            "object": {"mesh": str(folder / obj), "mass": 0.2, "friction": list(friction)},
            "support": {
                "mesh": str(folder / support),
                "friction": list(friction),
                "pose": {"quaternion": [math.sin(half), 0.0, 0.0, math.cos(half)]},
            },
        }
    )
