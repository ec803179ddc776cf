"""Procedural meshes of the built-in scenarios.

Every shape is generated from a handful of keyword parameters (lengths in metres) with
trimesh and manifold3d. Non-convex solids are combined with manifold3d booleans in double
precision (``Mesh64``), so each returned surface is watertight and a valid volume. Each
shape also comes with a convex decomposition (``hulls``) suitable for PyBullet collision
shapes of dynamic objects.

The library is pure and deterministic: the same call returns byte-identical vertices and
faces, and nothing is cached or printed. Frames (z up) are part of the contract and are
documented per shape; they are what the scenario definitions rely on.
"""

from __future__ import annotations

import inspect
import itertools
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType

import manifold3d
import numpy as np
import trimesh
from numpy.typing import NDArray

__all__ = [
    "PROCEDURAL_NAMES",
    "ProceduralMesh",
    "generate",
    "hole_block",
    "mug_tree",
    "peg",
    "plate",
    "plate_profile",
    "screwdriver",
    "screwdriver_support",
    "spoon",
    "table",
]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ProceduralMesh:
    """A generated mesh and its convex decomposition.

    The trimesh objects are mutable; copy them (``mesh.copy()``) before modifying.

    Attributes:
        name: Shape name, one of ``PROCEDURAL_NAMES``.
        mesh: The full surface, metres, watertight and a valid volume
            (``mesh.is_volume`` is True).
        hulls: Convex, watertight pieces whose union is approximately the solid, in the same
            frame as ``mesh``; meant for the collision shape of a dynamic object.
        description: One line, for ``placeit scenarios show``.
    """

    name: str
    mesh: trimesh.Trimesh
    hulls: tuple[trimesh.Trimesh, ...]
    description: str


# --------------------------------------------------------------------------------------
# Validation helpers
# --------------------------------------------------------------------------------------


def _require_positive(shape: str, **values: float) -> None:
    """Raise ValueError unless every value is a finite number > 0.

    Args:
        shape: Shape name, used in the error message.
        **values: Parameter name -> value (metres or another positive quantity).

    Raises:
        ValueError: If a value is not finite or not strictly positive.
    """
    for key, value in values.items():
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"{shape}: {key} must be a number, got {value!r}")
        if not math.isfinite(value) or value <= 0.0:
            raise ValueError(
                f"{shape}: {key} must be a finite length > 0 (metres), got {value!r}; "
                f"pass a positive value"
            )


def _require_int(shape: str, key: str, value: float, minimum: int) -> int:
    """Return ``value`` as an int, raising ValueError unless it is an integer >= minimum.

    Args:
        shape: Shape name, used in the error message.
        key: Parameter name, used in the error message.
        value: The value to check; integral floats such as ``3.0`` are accepted.
        minimum: Smallest accepted value.

    Returns:
        The value as a Python int.

    Raises:
        ValueError: If the value is not an integer or is below ``minimum``.
    """
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{shape}: {key} must be an integer, got {value!r}")
    if not math.isfinite(value) or value != int(value) or int(value) < minimum:
        raise ValueError(f"{shape}: {key} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _require(condition: bool, message: str) -> None:
    """Raise ValueError with ``message`` unless ``condition`` holds.

    Args:
        condition: The check that must pass.
        message: Error message; should say how to fix the parameters.

    Raises:
        ValueError: If ``condition`` is False.
    """
    if not condition:
        raise ValueError(message)


# --------------------------------------------------------------------------------------
# Geometry helpers
# --------------------------------------------------------------------------------------


def _circle(radius: float, sections: int, inscribed: bool = False) -> FloatArray:
    """Vertices of a regular polygon approximating a circle, counter-clockwise.

    Args:
        radius: Circle radius, metres.
        sections: Number of polygon vertices.
        inscribed: If True the polygon is scaled so that ``radius`` is its inscribed radius
            (the polygon contains the circle, e.g. for holes that must clear a peg);
            otherwise ``radius`` is the circumradius (vertices on the circle).

    Returns:
        (sections, 2) array of x, y in metres; the first vertex is on the +x axis.
    """
    circumradius = radius / math.cos(math.pi / sections) if inscribed else radius
    angles = 2.0 * math.pi * np.arange(sections, dtype=np.float64) / sections
    return circumradius * np.column_stack((np.cos(angles), np.sin(angles)))


def _hull(points: FloatArray) -> trimesh.Trimesh:
    """Convex hull of points as a watertight, outward-wound trimesh.

    Args:
        points: (n, 3) points, metres, not all coplanar.

    Returns:
        The convex hull; its vertices are a subset of ``points`` (coordinates unchanged).
    """
    return trimesh.convex.convex_hull(np.asarray(points, dtype=np.float64))


def _box(lower: Sequence[float], upper: Sequence[float]) -> trimesh.Trimesh:
    """Axis-aligned box with exact corner coordinates.

    Args:
        lower: (3,) minimum corner, metres.
        upper: (3,) maximum corner, metres.

    Returns:
        The box as a convex trimesh (8 vertices, 12 faces).
    """
    corners = np.array(
        [
            [x, y, z]
            for x in (lower[0], upper[0])
            for y in (lower[1], upper[1])
            for z in (lower[2], upper[2])
        ],
        dtype=np.float64,
    )
    return _hull(corners)


def _prism(polygon: FloatArray, z_low: float, z_high: float) -> trimesh.Trimesh:
    """Vertical prism over a convex polygon.

    Args:
        polygon: (n, 2) convex polygon in the xy plane, metres.
        z_low: Bottom face height, metres.
        z_high: Top face height, metres (> z_low).

    Returns:
        The prism as a convex trimesh with z exactly in [z_low, z_high].
    """
    n = len(polygon)
    bottom = np.column_stack((polygon, np.full(n, z_low)))
    top = np.column_stack((polygon, np.full(n, z_high)))
    return _hull(np.vstack((bottom, top)))


def _cylinder_between(
    start: FloatArray, end: FloatArray, radius: float, sections: int
) -> trimesh.Trimesh:
    """Cylinder (polygonal prism) whose axis runs from ``start`` to ``end``.

    Args:
        start: (3,) centre of the first cap, metres.
        end: (3,) centre of the second cap, metres.
        radius: Circumradius of the cross-section, metres.
        sections: Number of sides.

    Returns:
        The cylinder as a convex trimesh.
    """
    axis = end - start
    axis = axis / np.linalg.norm(axis)
    helper = np.array([0.0, 0.0, 1.0]) if abs(axis[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = np.cross(helper, axis)
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    ring = _circle(radius, sections)
    offsets = ring[:, :1] * u + ring[:, 1:] * v
    return _hull(np.vstack((start + offsets, end + offsets)))


def _to_manifold(mesh: trimesh.Trimesh) -> manifold3d.Manifold:
    """Convert a watertight trimesh to a manifold3d solid in double precision.

    Args:
        mesh: A watertight, consistently wound trimesh.

    Returns:
        The manifold3d solid.

    Raises:
        RuntimeError: If manifold3d rejects the mesh (an internal bug, not a user error).
    """
    solid = manifold3d.Manifold(
        manifold3d.Mesh64(
            vert_properties=np.ascontiguousarray(mesh.vertices, dtype=np.float64),
            tri_verts=np.ascontiguousarray(mesh.faces, dtype=np.uint64),
        )
    )
    if solid.status() != manifold3d.Error.NoError:
        raise RuntimeError(f"manifold3d rejected a primitive mesh: {solid.status()}")
    return solid


def _to_trimesh(solid: manifold3d.Manifold) -> trimesh.Trimesh:
    """Convert a manifold3d solid to a trimesh.

    Args:
        solid: A non-empty manifold3d solid.

    Returns:
        The surface as a trimesh (vertices in metres, float64).

    Raises:
        RuntimeError: If the solid is empty or invalid (an internal bug, not a user error).
    """
    if solid.status() != manifold3d.Error.NoError or solid.is_empty():
        raise RuntimeError(f"boolean produced an invalid or empty solid: {solid.status()}")
    out = solid.to_mesh64()
    # Copies, not views: a view keeps the nanobind Mesh64 alive as long as the trimesh
    # (a cached built-in lives until exit, where nanobind reports it as leaked).
    vertices = np.array(np.asarray(out.vert_properties)[:, :3], dtype=np.float64)
    faces = np.array(out.tri_verts, dtype=np.int64)
    del out
    # manifold3d already returns unique, indexed vertices; process=False keeps them as is.
    return trimesh.Trimesh(vertices=vertices, faces=faces, process=False)


def _union(parts: Iterable[trimesh.Trimesh]) -> trimesh.Trimesh:
    """Boolean union of watertight meshes (manifold3d).

    Args:
        parts: Watertight meshes, metres.

    Returns:
        The union as a watertight trimesh.
    """
    solids = [_to_manifold(part) for part in parts]
    return _to_trimesh(manifold3d.Manifold.batch_boolean(solids, manifold3d.OpType.Add))


def _difference(base: trimesh.Trimesh, tools: Iterable[trimesh.Trimesh]) -> trimesh.Trimesh:
    """Boolean difference ``base - union(tools)`` (manifold3d).

    Args:
        base: Watertight mesh to cut, metres.
        tools: Watertight meshes removed from ``base``.

    Returns:
        The difference as a watertight trimesh.
    """
    solids = [_to_manifold(base)] + [_to_manifold(tool) for tool in tools]
    return _to_trimesh(manifold3d.Manifold.batch_boolean(solids, manifold3d.OpType.Subtract))


def _oriented(vertices: FloatArray, faces: NDArray[np.int64]) -> trimesh.Trimesh:
    """Build a closed trimesh, flipping the winding if it encloses a negative volume.

    Args:
        vertices: (n, 3) vertices, metres.
        faces: (m, 3) consistently wound triangles of a closed surface.

    Returns:
        The mesh with outward-facing normals (vertices unchanged).
    """
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
    if mesh.volume < 0.0:
        mesh = trimesh.Trimesh(vertices=vertices, faces=faces[:, ::-1], process=False)
    return mesh


def _revolve(profile: FloatArray, sections: int) -> trimesh.Trimesh:
    """Revolve a closed (r, z) profile about the z axis, in double precision.

    Profile vertex ``i`` is copied at the angles ``2 pi k / sections`` (``k = 0`` on +x);
    vertices with r = 0 lie on the axis and are not copied.

    Args:
        profile: (n, 2) simple polygon of (radius, height) in metres with r >= 0; edges
            on the axis must join two r = 0 vertices.
        sections: Number of angular segments.

    Returns:
        The solid of revolution as a closed, outward-wound trimesh.
    """
    angles = 2.0 * math.pi * np.arange(sections, dtype=np.float64) / sections
    cos, sin = np.cos(angles), np.sin(angles)
    vertices: list[FloatArray] = []
    rings: list[NDArray[np.int64]] = []
    count = 0
    for r, z in profile:
        if r == 0.0:
            vertices.append(np.array([[0.0, 0.0, z]]))
            rings.append(np.full(sections, count, dtype=np.int64))
            count += 1
        else:
            vertices.append(np.column_stack((r * cos, r * sin, np.full(sections, z))))
            rings.append(np.arange(count, count + sections, dtype=np.int64))
            count += sections
    faces: list[NDArray[np.int64]] = []
    for i in range(len(profile)):
        a, b = rings[i], rings[(i + 1) % len(profile)]
        a1, b1 = np.roll(a, -1), np.roll(b, -1)
        for tri in (np.column_stack((a, b, b1)), np.column_stack((a, b1, a1))):
            distinct = (
                (tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])
            )
            faces.append(tri[distinct])
    return _oriented(np.vstack(vertices), np.vstack(faces))


def _extrude(
    polygon: FloatArray, triangles: Sequence[tuple[int, int, int]], z_low: float, z_high: float
) -> trimesh.Trimesh:
    """Extrude a simple (possibly non-convex) polygon vertically, in double precision.

    Args:
        polygon: (n, 2) simple polygon, counter-clockwise, metres.
        triangles: A triangulation of the polygon, as vertex indices.
        z_low: Bottom face height, metres.
        z_high: Top face height, metres (> z_low).

    Returns:
        The prism as a closed, outward-wound trimesh with z exactly in [z_low, z_high].
    """
    n = len(polygon)
    vertices = np.vstack(
        (
            np.column_stack((polygon, np.full(n, z_low))),
            np.column_stack((polygon, np.full(n, z_high))),
        )
    )
    cap = np.asarray(triangles, dtype=np.int64)
    i = np.arange(n, dtype=np.int64)
    j = np.roll(i, -1)
    sides = np.vstack((np.column_stack((i, j, j + n)), np.column_stack((i, j + n, i + n))))
    faces = np.vstack((cap[:, ::-1], cap + n, sides))
    return _oriented(vertices, faces)


def _hulls_around_polygon_holes(
    *,
    size_x: float,
    size_y: float,
    z_low: float,
    z_high: float,
    hole_xs: Sequence[float],
    polygon: FloatArray,
) -> list[trimesh.Trimesh]:
    """Convex pieces whose union is exactly a block minus polygonal holes along x.

    The block (centred at x = y = 0) is cut at the midpoints between hole centres into
    one rectangle per hole. Around its hole, a rectangle is split by the rays from the
    hole centre through the polygon's vertices: each piece is the part of a ray wedge
    beyond one polygon edge — an intersection of convex sets, so convex — and the
    pieces tile the rectangle minus the hole without gaps or overlaps.

    Args:
        size_x: Block extent along x, metres (centred at x = 0).
        size_y: Block extent along y, metres (centred at y = 0).
        z_low: Bottom of the pieces, metres.
        z_high: Top of the pieces, metres.
        hole_xs: Sorted x of the hole centres (at y = 0), metres.
        polygon: (k, 2) the hole's convex polygon around its centre, counter-clockwise.

    Returns:
        ``len(hole_xs) * k`` convex prisms.
    """
    hx, hy = size_x / 2.0, size_y / 2.0
    cuts = [-hx] + [(a + b) / 2.0 for a, b in itertools.pairwise(hole_xs)]
    cuts.append(hx)
    pieces = []
    for i, xc in enumerate(hole_xs):
        lo = np.array([cuts[i] - xc, -hy])
        hi = np.array([cuts[i + 1] - xc, hy])
        corners = np.array([[hi[0], hi[1]], [lo[0], hi[1]], [lo[0], lo[1]], [hi[0], lo[1]]])
        corner_angles = np.arctan2(corners[:, 1], corners[:, 0]) % (2.0 * math.pi)
        for a, b in zip(polygon, np.roll(polygon, -1, axis=0), strict=True):
            angle_a = math.atan2(a[1], a[0]) % (2.0 * math.pi)
            sweep = (math.atan2(b[1], b[0]) - angle_a) % (2.0 * math.pi)
            inside = ((corner_angles - angle_a) % (2.0 * math.pi)) < sweep
            outline = [a, b, _ray_to_rectangle(b, lo, hi), *corners[inside]]
            outline.append(_ray_to_rectangle(a, lo, hi))
            flat = np.array(outline) + np.array([xc, 0.0])
            points = np.vstack(
                [np.column_stack((flat, np.full(len(flat), z))) for z in (z_low, z_high)]
            )
            pieces.append(_hull(points))
    return pieces


def _ray_to_rectangle(direction: FloatArray, lo: FloatArray, hi: FloatArray) -> FloatArray:
    """Where the ray from the origin along ``direction`` leaves the box [lo, hi] (2-D)."""
    steps = [
        bound / d
        for d, bounds in zip(direction, zip(lo, hi, strict=True), strict=True)
        for bound in bounds
        if d != 0.0 and bound / d > 0.0
    ]
    return direction * min(steps)


# --------------------------------------------------------------------------------------
# Shapes
# --------------------------------------------------------------------------------------


def table(*, size_x: float = 0.6, size_y: float = 0.6, thickness: float = 0.04) -> ProceduralMesh:
    """A finite box table top, so objects can fall off its edges.

    Frame: centred in x, y; the top surface is at z = 0 exactly and the box spans
    z in [-thickness, 0].

    Args:
        size_x: Extent along x, metres.
        size_y: Extent along y, metres.
        thickness: Extent along z, metres.

    Returns:
        The table top; ``hulls`` is ``(box,)``.

    Raises:
        ValueError: If a length is not positive and finite.
    """
    _require_positive("table", size_x=size_x, size_y=size_y, thickness=thickness)
    box = _box((-size_x / 2.0, -size_y / 2.0, -thickness), (size_x / 2.0, size_y / 2.0, 0.0))
    return ProceduralMesh(
        name="table",
        mesh=box.copy(),
        hulls=(box,),
        description=(
            f"table top {size_x:.3g} x {size_y:.3g} x {thickness:.3g} m, finite edges, "
            f"top surface at z=0"
        ),
    )


def plate_profile(
    *,
    diameter: float = 0.26,
    height: float = 0.02,
    base_diameter: float = 0.18,
    thickness: float = 0.003,
) -> FloatArray:
    """The closed (r, z) cross-section of :func:`plate` (no validation).

    Vertices, counter-clockwise: axis bottom, foot of the rim, outer rim bottom edge,
    outer rim top edge, inner rim top edge, inner foot of the rim, axis top of the floor.
    The rim's outer and inner faces are parallel; its flat top lip is ``thickness`` wide.

    Args:
        diameter: Outer diameter, metres.
        height: Total height, metres.
        base_diameter: Diameter of the flat bottom, metres.
        thickness: Floor thickness and rim lip width, metres.

    Returns:
        (7, 2) array of (radius, height) in metres.
    """
    r_out, r_base, t = diameter / 2.0, base_diameter / 2.0, thickness
    return np.array(
        [
            [0.0, 0.0],
            [r_base, 0.0],
            [r_out, height - t],
            [r_out, height],
            [r_out - t, height],
            [r_base - t, t],
            [0.0, t],
        ],
        dtype=np.float64,
    )


def plate(
    *,
    diameter: float = 0.26,
    height: float = 0.02,
    base_diameter: float = 0.18,
    thickness: float = 0.003,
    sections: int = 64,
    rim_segments: int = 24,
) -> ProceduralMesh:
    """A dinner plate: a flat bottom disk with a raised rim sloping outward.

    Frame: axis = z, centred in x, y; the bottom is at z = 0 and the rim top at
    z = ``height``. The surface is a revolved profile (see :func:`plate_profile`).

    Args:
        diameter: Outer diameter at the rim, metres.
        height: Total height, metres.
        base_diameter: Diameter of the flat bottom (where the rim starts), metres.
        thickness: Floor thickness, also the horizontal width of the rim lip, metres.
        sections: Angular segments of the surface mesh.
        rim_segments: Number of convex rim pieces in ``hulls``.

    Returns:
        The plate; ``hulls`` is the floor (a shallow truncated cone) followed by
        ``rim_segments`` convex rim wedges.

    Raises:
        ValueError: If a length is not positive, ``thickness >= height``, the base is not
            smaller than the plate or thinner than ``thickness``, or a count is too small.
    """
    _require_positive(
        "plate",
        diameter=diameter,
        height=height,
        base_diameter=base_diameter,
        thickness=thickness,
    )
    sections = _require_int("plate", "sections", sections, 8)
    rim_segments = _require_int("plate", "rim_segments", rim_segments, 3)
    _require(
        thickness < height,
        f"plate: thickness ({thickness}) must be smaller than height ({height})",
    )
    _require(
        base_diameter < diameter,
        f"plate: base_diameter ({base_diameter}) must be smaller than diameter ({diameter})",
    )
    _require(
        base_diameter / 2.0 > thickness,
        f"plate: base_diameter/2 ({base_diameter / 2.0}) must exceed thickness ({thickness})",
    )
    profile = plate_profile(
        diameter=diameter, height=height, base_diameter=base_diameter, thickness=thickness
    )
    mesh = _revolve(profile, sections)

    def swept(polygon: FloatArray, angles: FloatArray) -> FloatArray:
        r, z = polygon[:, 0], polygon[:, 1]
        return np.vstack([np.column_stack((r * math.cos(a), r * math.sin(a), z)) for a in angles])

    # Floor: the profile left of the rim's foot (a truncated cone), swept like the mesh.
    floor_angles = 2.0 * math.pi * np.arange(sections, dtype=np.float64) / sections
    hulls = [_hull(swept(profile[[1, 5]], floor_angles))]
    rim = profile[1:6]
    for k in range(rim_segments):
        a0 = 2.0 * math.pi * k / rim_segments
        a1 = 2.0 * math.pi * (k + 1) / rim_segments
        hulls.append(_hull(swept(rim, np.array([a0, a1]))))
    return ProceduralMesh(
        name="plate",
        mesh=mesh,
        hulls=tuple(hulls),
        description=(
            f"dinner plate, diameter {diameter:.3g} m, height {height:.3g} m, flat bottom "
            f"{base_diameter:.3g} m, bottom at z=0"
        ),
    )


def peg(*, radius: float = 0.0125, length: float = 0.08, sections: int = 32) -> ProceduralMesh:
    """A cylindrical peg.

    Frame: axis = z, centred in x, y; the bottom face is at z = 0 and the top at
    z = ``length``. The cross-section is a regular polygon with its vertices on the circle
    of ``radius`` (first vertex on +x).

    Args:
        radius: Peg radius (polygon circumradius), metres.
        length: Peg length, metres.
        sections: Number of sides of the cross-section.

    Returns:
        The peg; ``hulls`` is ``(cylinder,)``.

    Raises:
        ValueError: If a length is not positive or ``sections < 8``.
    """
    _require_positive("peg", radius=radius, length=length)
    sections = _require_int("peg", "sections", sections, 8)
    cylinder = _prism(_circle(radius, sections), 0.0, length)
    return ProceduralMesh(
        name="peg",
        mesh=cylinder.copy(),
        hulls=(cylinder,),
        description=f"cylindrical peg, radius {radius:.3g} m, length {length:.3g} m, bottom at z=0",
    )


def hole_block(
    *,
    size_x: float = 0.1,
    size_y: float = 0.1,
    height: float = 0.05,
    peg_radius: float = 0.0125,
    clearance: float = 0.0015,
    hole_depth: float = 0.04,
    sections: int = 64,
) -> ProceduralMesh:
    """A block with a blind cylindrical hole for :func:`peg` insertion.

    Frame: centred in x, y; the bottom face is at z = 0 and the top face at z = ``height``.
    The hole's axis is z, it opens on the top face and its floor is at
    z = ``height - hole_depth``. The hole's cross-section is a regular polygon whose
    *inscribed* radius is ``peg_radius + clearance``, so the radial gap to a faceted peg
    is at least ``clearance`` everywhere. Made with a manifold3d boolean difference.

    The ``hulls`` are an exact convex decomposition (the support is simulated as them by
    default, ``SimParams.support_collision``): the floor slab under the hole and one
    prism per side of the hole's polygon.

    Args:
        size_x: Block extent along x, metres.
        size_y: Block extent along y, metres.
        height: Block extent along z, metres.
        peg_radius: Radius of the peg to insert, metres.
        clearance: Radial clearance between peg and hole, metres (> 0).
        hole_depth: Depth of the blind hole below the top face, metres (< height).
        sections: Number of sides of the hole's cross-section.

    Returns:
        The block.

    Raises:
        ValueError: If a length is not positive, the hole is not strictly inside the block
            footprint, the hole is not blind (``hole_depth >= height``) or
            ``sections < 8``.
    """
    _require_positive(
        "hole_block",
        size_x=size_x,
        size_y=size_y,
        height=height,
        peg_radius=peg_radius,
        clearance=clearance,
        hole_depth=hole_depth,
    )
    sections = _require_int("hole_block", "sections", sections, 8)
    hole_radius = peg_radius + clearance
    hole_polygon = _circle(hole_radius, sections, inscribed=True)
    hole_extent = 2.0 * float(np.max(np.abs(hole_polygon)))
    _require(
        hole_extent < min(size_x, size_y),
        f"hole_block: the hole (diameter {hole_extent:.4g} m incl. facets) must be smaller "
        f"than the block footprint {size_x} x {size_y}; enlarge the block or reduce "
        f"peg_radius/clearance",
    )
    _require(
        hole_depth < height,
        f"hole_block: hole_depth ({hole_depth}) must be smaller than height ({height}) for "
        f"a blind hole",
    )
    floor_z = height - hole_depth
    block = _box((-size_x / 2.0, -size_y / 2.0, 0.0), (size_x / 2.0, size_y / 2.0, height))
    cutter = _prism(hole_polygon, floor_z, height + max(hole_depth, height) * 0.25)
    mesh = _difference(block, [cutter])
    hulls = [_box((-size_x / 2.0, -size_y / 2.0, 0.0), (size_x / 2.0, size_y / 2.0, floor_z))]
    hulls += _hulls_around_polygon_holes(
        size_x=size_x,
        size_y=size_y,
        z_low=floor_z,
        z_high=height,
        hole_xs=[0.0],
        polygon=hole_polygon,
    )
    return ProceduralMesh(
        name="hole_block",
        mesh=mesh,
        hulls=tuple(hulls),
        description=(
            f"block {size_x:.3g} x {size_y:.3g} x {height:.3g} m with a blind hole, radius "
            f"{hole_radius:.4g} m ({clearance * 1000:.3g} mm clearance), depth "
            f"{hole_depth:.3g} m, bottom at z=0"
        ),
    )


def spoon(
    *,
    length: float = 0.16,
    bowl_length: float = 0.05,
    bowl_width: float = 0.036,
    bowl_depth: float = 0.008,
    neck_width: float = 0.008,
    neck_length: float = 0.03,
    handle_width: float = 0.016,
    handle_thickness: float = 0.003,
    sections: int = 48,
) -> ProceduralMesh:
    """A spoon: a shallow bowl joined to a thin flat handle.

    The bowl is a solid half-ellipsoid (semi-axes ``bowl_length/2``, ``bowl_width/2``,
    ``bowl_depth``) with its flat face up; the handle is a flat slab whose top is
    (almost) flush with the bowl's top face: a straight neck of ``neck_width`` followed by
    a grip that widens linearly to ``handle_width`` at the end. The handle top sits
    ``0.05 * handle_thickness`` below the bowl's top face (coplanar faces would leave
    sliver triangles), and the neck starts inside the bowl. Unioned with manifold3d.

    Frame: long axis along x with the bowl at the +x end and the handle towards -x;
    centred in x (bounding box) and y (symmetric about y = 0); the lowest point (the
    bottom of the bowl) is at z = 0 and the top face at z = ``bowl_depth``.

    Args:
        length: Total length along x, metres (bowl + handle).
        bowl_length: Bowl extent along x, metres.
        bowl_width: Bowl extent along y, metres.
        bowl_depth: Bowl extent along z, metres.
        neck_width: Width of the handle next to the bowl, metres.
        neck_length: Length of the constant-width neck, metres.
        handle_width: Width of the handle at its end, metres.
        handle_thickness: Thickness of the handle, metres.
        sections: Angular segments of the bowl.

    Returns:
        The spoon; ``hulls`` is ``(bowl, neck, grip)``, each convex.

    Raises:
        ValueError: If a length is not positive or the parts do not fit together (the
            handle must be longer than the neck and narrower than the bowl, the neck
            narrower than half the bowl, the handle thinner than half the bowl depth).
    """
    _require_positive(
        "spoon",
        length=length,
        bowl_length=bowl_length,
        bowl_width=bowl_width,
        bowl_depth=bowl_depth,
        neck_width=neck_width,
        neck_length=neck_length,
        handle_width=handle_width,
        handle_thickness=handle_thickness,
    )
    sections = _require_int("spoon", "sections", sections, 8)
    handle_length = length - bowl_length
    _require(
        handle_length > neck_length,
        f"spoon: length - bowl_length ({handle_length:.4g}) must exceed neck_length "
        f"({neck_length}); increase length or shorten the bowl/neck",
    )
    _require(
        neck_width < bowl_width / 2.0,
        f"spoon: neck_width ({neck_width}) must be below bowl_width/2 ({bowl_width / 2.0}) so "
        f"the neck joins inside the bowl",
    )
    _require(
        handle_width < bowl_width,
        f"spoon: handle_width ({handle_width}) must be smaller than bowl_width ({bowl_width})",
    )
    _require(
        handle_thickness < bowl_depth / 2.0,
        f"spoon: handle_thickness ({handle_thickness}) must be below bowl_depth/2 "
        f"({bowl_depth / 2.0}) so the handle joins inside the bowl",
    )
    a, b, d = bowl_length / 2.0, bowl_width / 2.0, bowl_depth
    n_profile = max(8, sections // 4)
    phi = 0.5 * math.pi * np.arange(n_profile + 1, dtype=np.float64) / n_profile
    # Quarter ellipse in (r, z) from the bottom pole to the rim, then back along the axis.
    profile = np.vstack((np.column_stack((a * np.sin(phi), d - d * np.cos(phi))), [[0.0, d]]))
    profile[0] = (0.0, 0.0)
    profile[n_profile] = (a, d)
    bowl_hull = _hull(_revolve(profile, sections).vertices * np.array([1.0, b / a, 1.0]))

    # The handle top sits slightly below the bowl's top face: coplanar faces would leave
    # sliver triangles in the union.
    z1 = d - 0.05 * handle_thickness
    z0 = z1 - handle_thickness
    x_start, x_joint, x_end = -0.5 * a, -a - neck_length, -a - handle_length
    hn, hh = neck_width / 2.0, handle_width / 2.0
    outline = np.array(
        [[x_end, -hh], [x_joint, -hn], [x_start, -hn], [x_start, hn], [x_joint, hn], [x_end, hh]],
        dtype=np.float64,
    )
    handle = _extrude(outline, [(0, 1, 4), (0, 4, 5), (1, 2, 3), (1, 3, 4)], z0, z1)
    mesh = _union([bowl_hull, handle])
    neck = _prism(outline[[1, 2, 3, 4]], z0, z1)
    grip = _prism(outline[[0, 1, 4, 5]], z0, z1)
    parts = [bowl_hull, neck, grip]
    shift = np.array([-(a + x_end) / 2.0, 0.0, 0.0])
    mesh.apply_translation(shift)
    for part in parts:
        part.apply_translation(shift)
    return ProceduralMesh(
        name="spoon",
        mesh=mesh,
        hulls=tuple(parts),
        description=(
            f"spoon {length:.3g} m long, bowl {bowl_length:.3g} x {bowl_width:.3g} m at +x, "
            f"lowest point at z=0"
        ),
    )


def screwdriver(
    *,
    handle_radius: float = 0.015,
    handle_length: float = 0.1,
    shaft_radius: float = 0.003,
    shaft_length: float = 0.1,
    tip_length: float = 0.006,
    tip_thickness: float = 0.001,
    handle_sections: int = 32,
    shaft_sections: int = 16,
) -> ProceduralMesh:
    """A flat-blade screwdriver, stored tip-down.

    Frame: axis = z, centred in x, y; the blade edge (tip) is at z = 0 pointing down
    (along -z), the shaft (including the tip) spans z in [0, shaft_length] and the
    handle z in [shaft_length, shaft_length + handle_length]. The blade is a wedge that
    flattens the shaft to ``tip_thickness`` (along y) over ``tip_length``; the blade edge
    is along x. Shaft and blade form one convex piece (the blade edge lies inside the
    shaft's cross-section), which runs 10% of the handle length into the handle so the
    union has no coincident faces.

    Args:
        handle_radius: Handle radius, metres.
        handle_length: Handle length, metres.
        shaft_radius: Shaft radius, metres (< handle_radius).
        shaft_length: Length from the tip to the handle, metres.
        tip_length: Length of the flattened blade, metres (< shaft_length).
        tip_thickness: Thickness of the blade edge, metres (below the shaft diameter).
        handle_sections: Sides of the handle's cross-section.
        shaft_sections: Sides of the shaft's cross-section.

    Returns:
        The screwdriver; ``hulls`` is ``(handle, shaft)``, each convex (the shaft piece
        includes the blade).

    Raises:
        ValueError: If a length is not positive or the parts are inconsistent.
    """
    _require_positive(
        "screwdriver",
        handle_radius=handle_radius,
        handle_length=handle_length,
        shaft_radius=shaft_radius,
        shaft_length=shaft_length,
        tip_length=tip_length,
        tip_thickness=tip_thickness,
    )
    handle_sections = _require_int("screwdriver", "handle_sections", handle_sections, 8)
    shaft_sections = _require_int("screwdriver", "shaft_sections", shaft_sections, 8)
    _require(
        shaft_radius < handle_radius,
        f"screwdriver: shaft_radius ({shaft_radius}) must be smaller than handle_radius "
        f"({handle_radius})",
    )
    _require(
        tip_length < shaft_length,
        f"screwdriver: tip_length ({tip_length}) must be smaller than shaft_length "
        f"({shaft_length})",
    )
    inscribed = shaft_radius * math.cos(math.pi / shaft_sections)
    _require(
        tip_thickness < 2.0 * inscribed,
        f"screwdriver: tip_thickness ({tip_thickness}) must be smaller than the faceted "
        f"shaft diameter ({2.0 * inscribed:.4g}); use a thinner blade",
    )
    top = shaft_length + handle_length
    handle = _prism(_circle(handle_radius, handle_sections), shaft_length, top)
    shaft_circle = _circle(shaft_radius, shaft_sections)
    # Blade edge corners inside the shaft polygon, so hull(blade, shaft) = shaft + wedge.
    half_t = tip_thickness / 2.0
    half_w = math.sqrt(inscribed**2 - half_t**2)
    blade = np.array([[sx * half_w, sy * half_t, 0.0] for sx in (-1.0, 1.0) for sy in (-1.0, 1.0)])
    rings = [
        np.column_stack((shaft_circle, np.full(shaft_sections, z)))
        for z in (tip_length, shaft_length + 0.1 * handle_length)
    ]
    shaft = _hull(np.vstack((blade, *rings)))
    parts = [handle, shaft]
    return ProceduralMesh(
        name="screwdriver",
        mesh=_union(parts),
        hulls=tuple(parts),
        description=(
            f"flat screwdriver, handle r={handle_radius:.3g} m x {handle_length:.3g} m, "
            f"shaft r={shaft_radius:.3g} m x {shaft_length:.3g} m, tip at z=0 pointing down"
        ),
    )


def screwdriver_support(
    *,
    size_x: float = 0.16,
    size_y: float = 0.06,
    height: float = 0.12,
    shaft_radius: float = 0.003,
    clearance: float = 0.0015,
    n_holes: int = 3,
    handle_radius: float = 0.015,
    sections: int = 32,
) -> ProceduralMesh:
    """A rack for screwdrivers: a block with vertical through-holes in a row.

    A screwdriver inserted tip-down drops through a hole until its handle rests on the top
    face, because the hole (radius ``shaft_radius + clearance``) is narrower than the
    handle. The default ``height`` (0.12 m) exceeds the default screwdriver shaft length
    (0.1 m) so the tip hangs 2 cm clear of the surface the rack stands on; use a height
    above the shaft length for other screwdrivers.

    Frame: centred in x, y; the bottom face is at z = 0 and the top face at z = ``height``.
    Hole axes are vertical, at y = 0 and x = -size_x/2 + (i + 1/2) * size_x / n_holes.
    Each hole is a regular polygon whose inscribed radius is ``shaft_radius + clearance``.
    Made with a manifold3d boolean difference. The ``hulls`` are an exact convex decomposition: one
    prism per side of each hole's polygon (see ``_hulls_around_polygon_holes``).

    Args:
        size_x: Block extent along x (the row of holes), metres.
        size_y: Block extent along y, metres.
        height: Block extent along z, metres.
        shaft_radius: Radius of the screwdriver shaft, metres.
        clearance: Radial clearance between shaft and hole, metres (> 0).
        n_holes: Number of holes.
        handle_radius: Radius of the screwdriver handle, metres; used only to check that
            the hole is narrower than the handle and the handles of neighbours fit.
        sections: Number of sides of each hole's cross-section.

    Returns:
        The rack.

    Raises:
        ValueError: If a length is not positive, the hole is not narrower than the handle,
            the holes do not fit in the block, or the handles of neighbouring
            screwdrivers would collide (``size_x / n_holes < 2 * handle_radius``).
    """
    _require_positive(
        "screwdriver_support",
        size_x=size_x,
        size_y=size_y,
        height=height,
        shaft_radius=shaft_radius,
        clearance=clearance,
        handle_radius=handle_radius,
    )
    n_holes = _require_int("screwdriver_support", "n_holes", n_holes, 1)
    sections = _require_int("screwdriver_support", "sections", sections, 8)
    hole_radius = shaft_radius + clearance
    hole_polygon = _circle(hole_radius, sections, inscribed=True)
    hole_extent = 2.0 * float(np.max(np.abs(hole_polygon)))
    pitch = size_x / n_holes
    _require(
        hole_extent / 2.0 < handle_radius,
        f"screwdriver_support: hole radius ({hole_radius:.4g} m incl. facets) must be "
        f"smaller than handle_radius ({handle_radius}) so the handle rests on the rack",
    )
    _require(
        hole_extent < min(pitch, size_y),
        f"screwdriver_support: holes (diameter {hole_extent:.4g} m) must be narrower than "
        f"size_y ({size_y}) and the hole pitch size_x/n_holes ({pitch:.4g})",
    )
    _require(
        pitch >= 2.0 * handle_radius,
        f"screwdriver_support: hole pitch size_x/n_holes ({pitch:.4g}) must be at least "
        f"the handle diameter ({2.0 * handle_radius}); increase size_x or reduce n_holes",
    )
    hole_xs = [-size_x / 2.0 + (i + 0.5) * pitch for i in range(n_holes)]
    block = _box((-size_x / 2.0, -size_y / 2.0, 0.0), (size_x / 2.0, size_y / 2.0, height))
    margin = 0.25 * height
    cutters = [_prism(hole_polygon + np.array([x, 0.0]), -margin, height + margin) for x in hole_xs]
    mesh = _difference(block, cutters)
    hulls = _hulls_around_polygon_holes(
        size_x=size_x,
        size_y=size_y,
        z_low=0.0,
        z_high=height,
        hole_xs=hole_xs,
        polygon=hole_polygon,
    )
    return ProceduralMesh(
        name="screwdriver_support",
        mesh=mesh,
        hulls=tuple(hulls),
        description=(
            f"screwdriver rack {size_x:.3g} x {size_y:.3g} x {height:.3g} m with {n_holes} "
            f"through-holes of radius {hole_radius:.4g} m, bottom at z=0"
        ),
    )


def mug_tree(
    *,
    base_radius: float = 0.08,
    base_thickness: float = 0.015,
    pole_radius: float = 0.008,
    pole_height: float = 0.3,
    n_branches: int = 4,
    branch_radius: float = 0.005,
    branch_length: float = 0.08,
    branch_height: float = 0.2,
    branch_angle_deg: float = 30.0,
    sections: int = 32,
) -> ProceduralMesh:
    """A mug tree: a base disk, a vertical pole and straight branches angled upward.

    Frame: the base bottom is at z = 0, the pole is on the z axis and its top is at
    z = ``pole_height`` (the total height). Branch k starts on the pole axis at
    z = ``branch_height``, points at azimuth ``2 pi k / n_branches`` (branch 0 along +x),
    is tilted ``branch_angle_deg`` above horizontal and is ``branch_length`` long measured
    from the axis. Parts are unioned with manifold3d.

    Args:
        base_radius: Radius of the base disk, metres.
        base_thickness: Thickness of the base disk, metres.
        pole_radius: Radius of the pole, metres.
        pole_height: Height of the top of the pole above z = 0, metres.
        n_branches: Number of branches.
        branch_radius: Radius of each branch, metres (< pole_radius).
        branch_length: Length of each branch from the pole axis, metres.
        branch_height: Height where the branch axes meet the pole axis, metres.
        branch_angle_deg: Elevation of the branches above horizontal, degrees in [0, 90).
        sections: Sides of the base and pole cross-sections (branches use half, >= 8).

    Returns:
        The mug tree; ``hulls`` is ``(base, pole, branch_0, ..., branch_{n-1})``.

    Raises:
        ValueError: If a length is not positive, the angle is outside [0, 90), or the
            parts do not fit (branch thicker than the pole, branches above the pole top or
            inside the base, pole wider than the base).
    """
    _require_positive(
        "mug_tree",
        base_radius=base_radius,
        base_thickness=base_thickness,
        pole_radius=pole_radius,
        pole_height=pole_height,
        branch_radius=branch_radius,
        branch_length=branch_length,
        branch_height=branch_height,
    )
    n_branches = _require_int("mug_tree", "n_branches", n_branches, 1)
    sections = _require_int("mug_tree", "sections", sections, 8)
    _require(
        math.isfinite(branch_angle_deg) and 0.0 <= branch_angle_deg < 90.0,
        f"mug_tree: branch_angle_deg must be in [0, 90) degrees, got {branch_angle_deg!r}",
    )
    _require(
        pole_radius < base_radius,
        f"mug_tree: pole_radius ({pole_radius}) must be smaller than base_radius ({base_radius})",
    )
    _require(
        branch_radius < pole_radius * math.cos(math.pi / sections),
        f"mug_tree: branch_radius ({branch_radius}) must be smaller than pole_radius "
        f"({pole_radius}) (minus faceting) so the branch roots hide inside the pole",
    )
    _require(
        branch_length > pole_radius,
        f"mug_tree: branch_length ({branch_length}) must exceed pole_radius ({pole_radius})",
    )
    _require(
        base_thickness + branch_radius < branch_height < pole_height - branch_radius,
        f"mug_tree: branch_height ({branch_height}) must lie between base_thickness + "
        f"branch_radius ({base_thickness + branch_radius}) and pole_height - branch_radius "
        f"({pole_height - branch_radius})",
    )
    base = _prism(_circle(base_radius, sections), 0.0, base_thickness)
    pole = _prism(_circle(pole_radius, sections), base_thickness / 2.0, pole_height)
    elevation = math.radians(branch_angle_deg)
    root = np.array([0.0, 0.0, branch_height])
    branch_sections = max(8, sections // 2)
    branches = []
    for k in range(n_branches):
        azimuth = 2.0 * math.pi * k / n_branches
        direction = np.array(
            [
                math.cos(elevation) * math.cos(azimuth),
                math.cos(elevation) * math.sin(azimuth),
                math.sin(elevation),
            ]
        )
        branches.append(
            _cylinder_between(
                root, root + branch_length * direction, branch_radius, branch_sections
            )
        )
    parts = [base, pole, *branches]
    return ProceduralMesh(
        name="mug_tree",
        mesh=_union(parts),
        hulls=tuple(parts),
        description=(
            f"mug tree {pole_height:.3g} m tall, base r={base_radius:.3g} m, {n_branches} "
            f"branches at z={branch_height:.3g} m tilted {branch_angle_deg:.3g} deg, "
            f"bottom at z=0"
        ),
    )


# --------------------------------------------------------------------------------------
# Dispatch
# --------------------------------------------------------------------------------------

_BUILDERS: Mapping[str, Callable[..., ProceduralMesh]] = MappingProxyType(
    {
        "table": table,
        "plate": plate,
        "peg": peg,
        "hole_block": hole_block,
        "spoon": spoon,
        "screwdriver": screwdriver,
        "screwdriver_support": screwdriver_support,
        "mug_tree": mug_tree,
    }
)

PROCEDURAL_NAMES: tuple[str, ...] = tuple(_BUILDERS)


def generate(name: str, **params: float) -> ProceduralMesh:
    """Generate a procedural mesh by shape name.

    Args:
        name: One of ``PROCEDURAL_NAMES``.
        **params: Keyword parameters of the shape's function (lengths in metres); omitted
            parameters take the function's defaults.

    Returns:
        The generated mesh.

    Raises:
        ValueError: If the name is unknown (the message lists the valid names), a
            parameter is not accepted by the shape (the message lists the accepted ones) or
            a value is invalid.
    """
    builder = _BUILDERS.get(name)
    if builder is None:
        raise ValueError(
            f"unknown procedural mesh {name!r}; valid names: {', '.join(PROCEDURAL_NAMES)}"
        )
    accepted = tuple(inspect.signature(builder).parameters)
    unknown = sorted(set(params) - set(accepted))
    if unknown:
        raise ValueError(
            f"{name}: unknown parameter(s) {', '.join(unknown)}; accepted parameters: "
            f"{', '.join(accepted)}"
        )
    return builder(**params)
