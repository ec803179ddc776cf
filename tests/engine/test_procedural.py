"""Tests of the procedural scenario meshes (placeit.engine.procedural)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from placeit.engine import procedural
from placeit.engine.procedural import PROCEDURAL_NAMES, ProceduralMesh, generate

EXPECTED_NAMES = {
    "table",
    "plate",
    "peg",
    "hole_block",
    "spoon",
    "screwdriver",
    "screwdriver_support",
    "mug_tree",
}


@pytest.fixture(scope="module")
def defaults() -> dict[str, ProceduralMesh]:
    return {name: generate(name) for name in PROCEDURAL_NAMES}


def polygon_area(radius: float, sections: int, inscribed: bool = False) -> float:
    """Area of a regular polygon given its circumradius (or inscribed radius)."""
    if inscribed:
        return sections * radius**2 * math.tan(math.pi / sections)
    return 0.5 * sections * radius**2 * math.sin(2.0 * math.pi / sections)


def first_hit_distances(
    mesh: trimesh.Trimesh, origin: np.ndarray, directions: np.ndarray
) -> np.ndarray:
    """Distance from origin to the nearest surface hit along each direction (inf if none)."""
    origins = np.tile(origin, (len(directions), 1))
    locations, index_ray, _ = mesh.ray.intersects_location(origins, directions)
    distances = np.full(len(directions), np.inf)
    for loc, ray in zip(locations, index_ray, strict=True):
        distances[ray] = min(distances[ray], float(np.linalg.norm(loc - origin)))
    return distances


def horizontal_directions(count: int) -> np.ndarray:
    angles = 2.0 * math.pi * (np.arange(count) + 0.37) / count
    return np.column_stack((np.cos(angles), np.sin(angles), np.zeros(count)))


# --------------------------------------------------------------------------------------
# Properties shared by every shape
# --------------------------------------------------------------------------------------


def test_names() -> None:
    assert set(PROCEDURAL_NAMES) == EXPECTED_NAMES
    assert len(PROCEDURAL_NAMES) == len(EXPECTED_NAMES)


@pytest.mark.parametrize("name", sorted(EXPECTED_NAMES))
def test_mesh_is_valid_volume(defaults: dict[str, ProceduralMesh], name: str) -> None:
    result = defaults[name]
    mesh = result.mesh
    assert result.name == name
    assert isinstance(mesh, trimesh.Trimesh)
    assert mesh.is_watertight
    assert mesh.is_winding_consistent
    assert mesh.is_volume
    assert np.all(np.isfinite(mesh.vertices))
    assert mesh.volume > 0.0
    assert len(mesh.faces) < 20_000
    assert mesh.body_count == 1
    # No sliver edges: a consumer that merges close vertices must still get a volume.
    assert mesh.edges_unique_length.min() > 1e-5
    reprocessed = trimesh.Trimesh(mesh.vertices.copy(), mesh.faces.copy(), process=True)
    assert reprocessed.is_volume
    assert result.description
    assert "\n" not in result.description


@pytest.mark.parametrize("name", sorted(EXPECTED_NAMES))
def test_hulls_are_convex_and_cover_the_solid(
    defaults: dict[str, ProceduralMesh], name: str
) -> None:
    result = defaults[name]
    assert isinstance(result.hulls, tuple)
    assert len(result.hulls) >= 1
    for hull in result.hulls:
        assert hull.is_watertight
        assert hull.is_volume
        assert hull.is_convex
        assert np.isclose(hull.volume, hull.convex_hull.volume, rtol=1e-9)
    # The hulls approximate the solid: total volume within 5 %, centroids inside it.
    hull_volume = sum(hull.volume for hull in result.hulls)
    assert abs(hull_volume - result.mesh.volume) < 0.05 * result.mesh.volume
    centroids = np.array([hull.center_mass for hull in result.hulls])
    assert result.mesh.contains(centroids).all()


@pytest.mark.parametrize("name", sorted(EXPECTED_NAMES))
def test_deterministic(name: str) -> None:
    first, second = generate(name), generate(name)
    assert first.mesh.vertices.tobytes() == second.mesh.vertices.tobytes()
    assert first.mesh.faces.tobytes() == second.mesh.faces.tobytes()
    assert len(first.hulls) == len(second.hulls)
    for a, b in zip(first.hulls, second.hulls, strict=True):
        assert a.vertices.tobytes() == b.vertices.tobytes()
        assert a.faces.tobytes() == b.faces.tobytes()
    assert first.description == second.description


def test_generate_passes_parameters() -> None:
    via_generate = generate("peg", radius=0.01, length=0.05)
    direct = procedural.peg(radius=0.01, length=0.05)
    assert via_generate.mesh.vertices.tobytes() == direct.mesh.vertices.tobytes()
    # Integral floats are accepted for counts (generate's params are floats).
    assert len(generate("screwdriver_support", n_holes=2.0, sections=16).hulls) == 2 * 16


def test_unknown_name_lists_valid_names() -> None:
    with pytest.raises(ValueError, match="unknown procedural mesh") as info:
        generate("teapot")
    for name in PROCEDURAL_NAMES:
        assert name in str(info.value)


def test_unknown_parameter_lists_accepted_parameters() -> None:
    with pytest.raises(ValueError, match="size_z") as info:
        generate("table", size_z=0.1)
    assert "thickness" in str(info.value)


# --------------------------------------------------------------------------------------
# Frames and analytic values, per shape
# --------------------------------------------------------------------------------------


def test_table_frame_and_volume() -> None:
    result = procedural.table(size_x=0.8, size_y=0.5, thickness=0.03)
    bounds = result.mesh.bounds
    assert abs(bounds[1, 2]) < 1e-9
    np.testing.assert_allclose(bounds, [[-0.4, -0.25, -0.03], [0.4, 0.25, 0.0]], atol=1e-12)
    assert result.mesh.volume == pytest.approx(0.8 * 0.5 * 0.03, rel=1e-9)
    assert len(result.hulls) == 1
    assert result.hulls[0].volume == pytest.approx(result.mesh.volume, rel=1e-9)


def test_table_defaults(defaults: dict[str, ProceduralMesh]) -> None:
    bounds = defaults["table"].mesh.bounds
    np.testing.assert_allclose(bounds, [[-0.3, -0.3, -0.04], [0.3, 0.3, 0.0]], atol=1e-12)


def test_plate_frame_and_volume(defaults: dict[str, ProceduralMesh]) -> None:
    mesh = defaults["plate"].mesh
    bounds = mesh.bounds
    assert abs(bounds[0, 2]) < 1e-9
    assert bounds[1, 2] == pytest.approx(0.02, abs=1e-9)
    np.testing.assert_allclose(bounds[:, :2], [[-0.13, -0.13], [0.13, 0.13]], atol=1e-3)
    np.testing.assert_allclose(mesh.centroid[:2], [0.0, 0.0], atol=1e-9)
    # Pappus: V = 2 pi * first moment of the profile about the axis.
    profile = procedural.plate_profile()
    r, z = profile[:, 0], profile[:, 1]
    r1, z1 = np.roll(r, -1), np.roll(z, -1)
    moment = np.sum((r + r1) * (r * z1 - r1 * z)) / 6.0
    assert mesh.volume == pytest.approx(2.0 * math.pi * moment, rel=0.01)
    # Flat bottom: the lowest face is a disk at z = 0 as wide as the base.
    bottom = mesh.vertices[np.abs(mesh.vertices[:, 2]) < 1e-12]
    assert np.linalg.norm(bottom[:, :2], axis=1).max() == pytest.approx(0.09, rel=1e-6)
    # A point above the floor in the middle of the plate is empty; the floor is solid.
    assert not mesh.contains([[0.0, 0.02, 0.01]])[0]
    assert mesh.contains([[0.0, 0.02, 0.0015]])[0]
    assert len(defaults["plate"].hulls) == 25


def test_peg_frame_and_volume(defaults: dict[str, ProceduralMesh]) -> None:
    result = defaults["peg"]
    bounds = result.mesh.bounds
    assert abs(bounds[0, 2]) < 1e-9
    assert bounds[1, 2] == pytest.approx(0.08, abs=1e-12)
    np.testing.assert_allclose(result.mesh.centroid[:2], [0.0, 0.0], atol=1e-12)
    radii = np.linalg.norm(result.mesh.vertices[:, :2], axis=1)
    np.testing.assert_allclose(radii, 0.0125, rtol=1e-12)
    assert result.mesh.volume == pytest.approx(polygon_area(0.0125, 32) * 0.08, rel=1e-9)
    assert result.mesh.volume == pytest.approx(math.pi * 0.0125**2 * 0.08, rel=0.01)
    assert len(result.hulls) == 1


@pytest.mark.parametrize("clearance", [0.0015, 0.003])
def test_hole_block_hole(clearance: float) -> None:
    peg_radius, depth, height = 0.0125, 0.04, 0.05
    mesh = procedural.hole_block(clearance=clearance).mesh
    hole_radius = peg_radius + clearance
    bounds = mesh.bounds
    assert abs(bounds[0, 2]) < 1e-9
    np.testing.assert_allclose(bounds, [[-0.05, -0.05, 0.0], [0.05, 0.05, height]], atol=1e-12)

    mid = np.array([0.0, 0.0, height - depth / 2.0])
    directions = horizontal_directions(16)
    assert not mesh.contains([mid])[0]
    assert not mesh.contains(mid + (hole_radius - 1e-4) * directions).any()
    assert mesh.contains(mid + (hole_radius + 1e-4) * directions).all()
    # Ray casting from the axis: the wall is at the hole radius (polygon facets).
    measured = first_hit_distances(mesh, mid, directions)
    assert np.all(np.abs(measured - peg_radius - clearance) < 1e-4)
    assert abs(measured.min() - peg_radius - clearance) < 1e-4
    # Blind hole: solid floor under the hole, solid between hole and block side.
    assert mesh.contains([[0.0, 0.0, (height - depth) / 2.0]])[0]
    assert mesh.contains([[0.03, 0.0, height - depth / 2.0]])[0]
    assert not mesh.contains([[0.0, 0.0, height - depth + 1e-4]])[0]
    assert mesh.contains([[0.0, 0.0, height - depth - 1e-4]])[0]


def test_hole_block_volume(defaults: dict[str, ProceduralMesh]) -> None:
    mesh = defaults["hole_block"].mesh
    hole_radius, depth = 0.014, 0.04
    exact = 0.1 * 0.1 * 0.05 - polygon_area(hole_radius, 64, inscribed=True) * depth
    assert mesh.volume == pytest.approx(exact, rel=1e-9)
    assert mesh.volume == pytest.approx(
        0.1 * 0.1 * 0.05 - math.pi * hole_radius**2 * depth, rel=0.01
    )
    assert len(defaults["hole_block"].hulls) == 1 + 64  # floor slab + a prism per side


def test_peg_fits_hole_block(defaults: dict[str, ProceduralMesh]) -> None:
    peg = defaults["peg"].mesh.copy()
    block = defaults["hole_block"].mesh
    peg.apply_translation([0.0, 0.0, 0.05 - 0.04 + 1e-4])  # resting just above the floor
    inside = peg.vertices[peg.vertices[:, 2] < 0.05 - 1e-6]
    assert len(inside) > 0
    assert not block.contains(inside).any()


def test_spoon_frame(defaults: dict[str, ProceduralMesh]) -> None:
    result = defaults["spoon"]
    mesh = result.mesh
    bounds = mesh.bounds
    assert abs(bounds[0, 2]) < 1e-9
    assert bounds[1, 0] - bounds[0, 0] == pytest.approx(0.16, abs=1e-9)
    assert bounds[1, 0] + bounds[0, 0] == pytest.approx(0.0, abs=1e-9)
    assert bounds[1, 1] + bounds[0, 1] == pytest.approx(0.0, abs=1e-9)
    assert bounds[1, 1] - bounds[0, 1] == pytest.approx(0.036, rel=1e-3)
    assert bounds[1, 2] == pytest.approx(0.008, abs=1e-9)
    # The bowl is at +x: the lowest point is there, the handle end is thin.
    lowest = mesh.vertices[np.argmin(mesh.vertices[:, 2])]
    assert lowest[0] > 0.0
    handle_end = mesh.vertices[mesh.vertices[:, 0] < bounds[0, 0] + 1e-9]
    assert np.ptp(handle_end[:, 2]) == pytest.approx(0.003, rel=1e-6)
    assert np.ptp(handle_end[:, 1]) == pytest.approx(0.016, rel=1e-6)
    assert len(result.hulls) == 3


def test_screwdriver_frame_and_volume(defaults: dict[str, ProceduralMesh]) -> None:
    mesh = defaults["screwdriver"].mesh
    bounds = mesh.bounds
    assert abs(bounds[0, 2]) < 1e-9
    assert bounds[1, 2] == pytest.approx(0.2, abs=1e-9)
    np.testing.assert_allclose(bounds[:, :2], [[-0.015, -0.015], [0.015, 0.015]], atol=1e-9)
    # Flat tip: the lowest vertices form a blade 1 mm thick along y.
    tip = mesh.vertices[np.abs(mesh.vertices[:, 2]) < 1e-12]
    assert len(tip) == 4
    assert np.ptp(tip[:, 1]) == pytest.approx(0.001, rel=1e-9)
    handle = polygon_area(0.015, 32) * 0.1
    shaft_area = polygon_area(0.003, 16)
    assert handle + shaft_area * (0.1 - 0.006) < mesh.volume < handle + shaft_area * 0.1
    round_volume = math.pi * (0.015**2 + 0.003**2) * 0.1
    assert mesh.volume == pytest.approx(round_volume, rel=0.01)
    assert mesh.contains([[0.0145, 0.0, 0.15], [0.0, 0.0, 0.05]]).all()
    assert not mesh.contains([[0.005, 0.0, 0.05]])[0]
    assert len(defaults["screwdriver"].hulls) == 2


def test_screwdriver_support_holes(defaults: dict[str, ProceduralMesh]) -> None:
    mesh = defaults["screwdriver_support"].mesh
    height, hole_radius = 0.12, 0.003 + 0.0015
    bounds = mesh.bounds
    assert abs(bounds[0, 2]) < 1e-9
    np.testing.assert_allclose(bounds, [[-0.08, -0.03, 0.0], [0.08, 0.03, height]], atol=1e-12)
    pitch = 0.16 / 3
    hole_xs = [-0.08 + (i + 0.5) * pitch for i in range(3)]
    directions = horizontal_directions(12)
    for x in hole_xs:
        axis = np.array([[x, 0.0, z] for z in np.linspace(1e-4, height - 1e-4, 7)])
        assert not mesh.contains(axis).any()
        centre = np.array([x, 0.0, height / 2.0])
        assert not mesh.contains(centre + (hole_radius - 1e-4) * directions).any()
        assert mesh.contains(centre + (hole_radius + 1e-4) * directions).all()
        # Through-hole: a vertical ray along the axis hits nothing.
        assert not mesh.ray.intersects_any([[x, 0.0, height + 0.1]], [[0.0, 0.0, -1.0]])[0]
        measured = first_hit_distances(mesh, centre, directions)
        assert np.all(np.abs(measured - 0.003 - 0.0015) < 1e-4)
    exact = 0.16 * 0.06 * height - 3 * polygon_area(hole_radius, 32, inscribed=True) * height
    assert mesh.volume == pytest.approx(exact, rel=1e-9)


def test_screwdriver_rests_on_its_handle_in_the_support(
    defaults: dict[str, ProceduralMesh],
) -> None:
    support = defaults["screwdriver_support"].mesh
    screwdriver = defaults["screwdriver"].mesh.copy()
    height = support.bounds[1, 2]
    # Handle bottom (z = shaft_length = 0.1) on the top face, above the middle hole.
    screwdriver.apply_translation([0.0, 0.0, height - 0.1 + 1e-6])
    assert screwdriver.bounds[0, 2] > 0.0  # the tip hangs clear of the floor
    shaft = screwdriver.vertices[screwdriver.vertices[:, 2] < height]
    assert len(shaft) > 0
    assert not support.contains(shaft).any()
    assert np.linalg.norm(shaft[:, :2], axis=1).max() < 0.003 + 0.0015
    handle_bottom = screwdriver.vertices[np.abs(screwdriver.vertices[:, 2] - height) < 1e-5]
    assert np.linalg.norm(handle_bottom[:, :2], axis=1).max() > 0.003 + 0.0015


def test_mug_tree_frame(defaults: dict[str, ProceduralMesh]) -> None:
    result = defaults["mug_tree"]
    mesh = result.mesh
    bounds = mesh.bounds
    assert abs(bounds[0, 2]) < 1e-9
    assert bounds[1, 2] == pytest.approx(0.3, abs=1e-9)
    np.testing.assert_allclose(bounds[:, :2], [[-0.08, -0.08], [0.08, 0.08]], atol=1e-9)
    assert mesh.contains([[0.0, 0.0, 0.25], [0.0, 0.0, 0.1], [0.05, 0.0, 0.005]]).all()
    elevation = math.radians(30.0)
    for k in range(4):
        azimuth = 2.0 * math.pi * k / 4
        direction = np.array(
            [
                math.cos(elevation) * math.cos(azimuth),
                math.cos(elevation) * math.sin(azimuth),
                math.sin(elevation),
            ]
        )
        points = np.array([0.0, 0.0, 0.2]) + np.outer([0.03, 0.05, 0.075], direction)
        assert mesh.contains(points).all()
    # Between two branches, at the branch height, there is nothing.
    assert not mesh.contains([[0.03, 0.03, 0.2 + 0.04 * math.tan(elevation)]])[0]
    assert len(result.hulls) == 2 + 4
    assert mesh.volume <= sum(hull.volume for hull in result.hulls)


def test_mug_tree_branch_count() -> None:
    result = procedural.mug_tree(n_branches=3, branch_angle_deg=20.0)
    assert len(result.hulls) == 2 + 3
    assert result.mesh.is_volume


# --------------------------------------------------------------------------------------
# Parameter validation
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "params", "match"),
    [
        ("table", {"size_x": 0.0}, "size_x"),
        ("table", {"thickness": -0.01}, "thickness"),
        ("table", {"size_y": math.nan}, "size_y"),
        ("table", {"size_y": math.inf}, "size_y"),
        ("plate", {"base_diameter": 0.3}, "base_diameter"),
        ("plate", {"thickness": 0.02}, "thickness"),
        ("plate", {"sections": 4}, "sections"),
        ("peg", {"radius": 0.0}, "radius"),
        ("peg", {"sections": 10.5}, "sections"),
        ("hole_block", {"clearance": 0.0}, "clearance"),
        ("hole_block", {"clearance": -0.001}, "clearance"),
        ("hole_block", {"hole_depth": 0.05}, "hole_depth"),
        ("hole_block", {"hole_depth": 0.06}, "hole_depth"),
        ("hole_block", {"peg_radius": 0.05}, "hole"),
        ("spoon", {"bowl_length": 0.16}, "length"),
        ("spoon", {"handle_width": 0.04}, "handle_width"),
        ("spoon", {"neck_width": 0.02}, "neck_width"),
        ("spoon", {"handle_thickness": 0.006}, "handle_thickness"),
        ("screwdriver", {"shaft_radius": 0.02}, "shaft_radius"),
        ("screwdriver", {"tip_length": 0.1}, "tip_length"),
        ("screwdriver", {"tip_thickness": 0.006}, "tip_thickness"),
        ("screwdriver_support", {"clearance": 0.0}, "clearance"),
        ("screwdriver_support", {"n_holes": 0}, "n_holes"),
        ("screwdriver_support", {"n_holes": 6}, "pitch"),
        ("screwdriver_support", {"shaft_radius": 0.014}, "handle_radius"),
        ("mug_tree", {"branch_angle_deg": 90.0}, "branch_angle_deg"),
        ("mug_tree", {"branch_radius": 0.009}, "branch_radius"),
        ("mug_tree", {"branch_height": 0.31}, "branch_height"),
        ("mug_tree", {"n_branches": 0}, "n_branches"),
        ("mug_tree", {"pole_radius": 0.1}, "pole_radius"),
    ],
)
def test_bad_parameters_raise(name: str, params: dict[str, float], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        generate(name, **params)
    with pytest.raises(ValueError, match=match):
        getattr(procedural, name)(**params)


def test_non_numeric_parameter_raises() -> None:
    with pytest.raises(ValueError, match="size_x"):
        procedural.table(size_x="0.6")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="radius"):
        procedural.peg(radius=True)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "kwargs",
    [
        {"name": "hole_block"},
        {"name": "hole_block", "sections": 8, "clearance": 0.004},
        {"name": "screwdriver_support"},
        {"name": "screwdriver_support", "n_holes": 2, "sections": 12},
    ],
)
def test_hulls_of_holed_blocks_are_an_exact_decomposition(kwargs: dict) -> None:
    # Simulated as their hulls by default: the hulls must be the solid, holes included.
    shape = getattr(procedural, kwargs.pop("name"))(**kwargs)
    assert all(h.is_watertight and h.is_convex for h in shape.hulls)
    # Inside the solid (nothing fills a hole) ...
    for hull in shape.hulls:
        points = np.vstack([hull.sample(200, seed=0), hull.centroid])
        assert trimesh.proximity.signed_distance(shape.mesh, points).min() > -1e-9
    # ... and as much volume as the solid (no gap), so their union is the solid.
    assert sum(h.volume for h in shape.hulls) == pytest.approx(shape.mesh.volume, rel=1e-9)
