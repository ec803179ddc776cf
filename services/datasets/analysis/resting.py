"""Distinct resting poses: the placements as classes of how the object rests.

Coverage (docs/design.md §5) counts cells of the 6-D measurement archive: position and
orientation. On a flat table-top that rewards the same flat pose at many positions and
yaws — a torus's 500 "diverse" placements can be one way of lying flat. A *resting
pose* is a class of placements that rest the same way (docs/design.md §6e):

* on a support with a flat top (:attr:`SceneGeometry.flat_top`, a convex support whose
  top is horizontal: a table) a placement's class is its orientation modulo a turn
  about the vertical — the support's up as seen from the object, ``Rᵀ·up`` — and the
  height of its centre of mass above the top (:func:`com_heights`); the position on the
  top and the yaw are not part of it;
* on any other support (insertion, hanging, stacking: a hole, a rack, a bowl), it is
  the full pose: the centre of mass's position in the support frame and the
  orientation;

both modulo the object's own symmetry (:class:`SymmetryGroup`: declared in the
scenario, ``object.symmetry``, else detected from the mesh): a cube on any of its six
faces is one resting pose, a box with three different sides has three.

Classes are complete-linkage clusters (:func:`scipy.cluster.hierarchy.linkage`): every
two placements of a class differ by at most the angular tolerance (default 10°) and
the height tolerance (2 % of the object's bounding-box diagonal) or, off a flat top,
the position tolerance (10 % of the diagonal). The tolerances make one Euclidean
distance (the height or position scaled so that its tolerance is the angle's chord),
so two placements each at the limit of two tolerances at once are apart.
"""

from __future__ import annotations

import contextlib
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import trimesh
from scipy.cluster.hierarchy import fcluster, linkage
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist, squareform
from scipy.spatial.transform import Rotation

from placeit.datasets.analysis.placements import PlacementSet
from placeit.datasets.analysis.scene import SceneGeometry, com_heights, com_in_support
from placeit.schemas.scenario import ObjectSymmetry

__all__ = [
    "DEFAULT_ANGLE_TOLERANCE_DEG",
    "DEFAULT_HEIGHT_TOLERANCE",
    "DEFAULT_POSITION_TOLERANCE",
    "DEFAULT_RESTING_TOLERANCES",
    "RESTING_POSES_DEFINITION",
    "RestingPoses",
    "RestingTolerances",
    "SymmetryGroup",
    "declared_symmetry",
    "detect_symmetry",
    "resting_poses",
    "symmetry_of",
]

logger = logging.getLogger(__name__)

#: Two placements of one resting pose differ by at most this angle, degrees.
DEFAULT_ANGLE_TOLERANCE_DEG = 10.0
#: ... and on a flat top by at most this COM height, share of the object's diagonal.
DEFAULT_HEIGHT_TOLERANCE = 0.02
#: ... and off a flat top by at most this COM displacement, share of the diagonal.
DEFAULT_POSITION_TOLERANCE = 0.1
#: A detected symmetry maps the object's surface onto itself within this share of its
#: diagonal.
DEFAULT_SYMMETRY_TOLERANCE = 0.01

RESTING_POSES_DEFINITION = (
    "distinct resting poses: placements clustered by how the object rests — on a flat "
    "top its orientation modulo yaw plus its COM height, elsewhere its full pose — "
    "modulo the object's symmetry, within 10° (and 2 % / 10 % of its size)"
)
"""The one-line definition the summary, the card and the report give (default tolerances)."""

_MAX_REPRESENTATIVES = 3000
_CONTINUOUS_ANGLES = (0.7, 1.9, 2.8, 4.4)  # rad: turns that test a continuous symmetry
_ORDERS = (2, 3, 4, 5, 6, 8)


@dataclass(frozen=True)
class SymmetryGroup:
    """Rotations of the object frame, about the centre of mass, that leave it unchanged.

    Attributes:
        rotations: (m, 3, 3) a finite group of rotation matrices, the identity first.
        axis: (3,) unit axis of a continuous symmetry (every turn about it through the
            COM leaves the object unchanged; ``rotations`` then holds the flips), or None.
        spherical: every rotation leaves it unchanged (a sphere).
        source: "declared" (the scenario's ``object.symmetry``) or "detected".
    """

    rotations: np.ndarray
    axis: np.ndarray | None
    spherical: bool
    source: str

    @property
    def order(self) -> int:
        """Elements of the group: 0 when continuous (an axis, or spherical)."""
        return 0 if self.spherical or self.axis is not None else len(self.rotations)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {
            "source": self.source,
            "spherical": self.spherical,
            "axis": None if self.axis is None else [float(v) for v in self.axis],
            "rotations": len(self.rotations),
            "order": self.order,
        }


@dataclass(frozen=True)
class RestingPoses:
    """The placements' resting-pose classes.

    Attributes:
        labels: (n,) class of each placement, 0 = the most populated.
        counts: (k,) placements per class.
        invariant: whether the classes are modulo the support's translation and yaw
            (a flat top) rather than full poses.
        symmetry: the object's symmetry used.
        params: the tolerances (``angle_tolerance_deg``, ``height_tolerance`` or
            ``position_tolerance`` as shares of the object's diagonal, and in m).
    """

    labels: np.ndarray
    counts: np.ndarray
    invariant: bool
    symmetry: SymmetryGroup
    params: dict[str, Any]

    @property
    def count(self) -> int:
        """Distinct resting poses."""
        return len(self.counts)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (the dataset metadata's ``resting_poses``)."""
        return {
            "count": self.count,
            "definition": RESTING_POSES_DEFINITION,
            "invariant": self.invariant,
            "class_sizes": [int(c) for c in self.counts],
            "symmetry": self.symmetry.to_dict(),
            **self.params,
        }


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    return Rotation.from_rotvec(np.asarray(axis, dtype=np.float64) * angle).as_matrix()


def _perpendicular(axis: np.ndarray) -> np.ndarray:
    helper = np.eye(3)[int(np.argmin(np.abs(axis)))]
    e1 = np.cross(axis, helper)
    return e1 / np.linalg.norm(e1)


def _closure(generators: Sequence[np.ndarray], limit: int = 120) -> np.ndarray:
    """The finite group the rotation matrices generate, the identity first."""
    group = [np.eye(3)]
    keys = {tuple(np.round(np.eye(3), 6).ravel())}
    frontier = list(group)
    while frontier:
        new = []
        for g in frontier:
            for h in generators:
                m = g @ h
                key = tuple(np.round(m, 6).ravel())
                if key not in keys:
                    keys.add(key)
                    group.append(m)
                    new.append(m)
        if len(group) > limit:
            raise ValueError(f"the symmetry generates more than {limit} rotations")
        frontier = new
    return np.stack(group)


def declared_symmetry(declared: ObjectSymmetry) -> SymmetryGroup:
    """The group of a scenario's ``object.symmetry``."""
    axis = np.asarray(declared.axis, dtype=np.float64)
    generators = []
    if declared.order >= 2:
        generators.append(_axis_angle(axis, 2.0 * math.pi / declared.order))
    if declared.flip is not None:
        generators.append(_axis_angle(np.asarray(declared.flip, dtype=np.float64), math.pi))
    return SymmetryGroup(
        rotations=_closure(generators),
        axis=axis if declared.order == 0 else None,
        spherical=False,
        source="declared",
    )


class _SurfaceMatch:
    """Whether a rotation about the COM maps the object's surface onto itself."""

    def __init__(self, mesh: trimesh.Trimesh, com: np.ndarray, tolerance: float):
        diagonal = float(np.linalg.norm(np.ptp(np.asarray(mesh.vertices), axis=0)))
        self.tol = tolerance * diagonal
        vertices = np.asarray(mesh.vertices, dtype=np.float64)
        faces = np.asarray(mesh.faces, dtype=np.int64)
        edge = max(self.tol, math.sqrt(float(mesh.area) / 200_000.0))
        dense, _ = trimesh.remesh.subdivide_to_size(vertices, faces, max_edge=edge, max_iter=12)
        self.com = np.asarray(com, dtype=np.float64)
        self.tree = cKDTree(dense)
        stride = max(1, len(dense) // 3000)
        self.probe = np.asarray(dense[::stride], dtype=np.float64) - self.com
        self.limit = 1.5 * max(self.tol, edge)

    def __call__(self, rotation: np.ndarray) -> bool:
        moved = self.probe @ rotation.T + self.com
        distance, _ = self.tree.query(moved, distance_upper_bound=self.limit)
        return bool(np.all(np.isfinite(distance)))


def _candidate_axes(mesh: trimesh.Trimesh) -> list[np.ndarray]:
    """The object frame's axes, the principal axes of inertia and the oriented box's."""
    axes = [*np.eye(3)]
    with contextlib.suppress(ValueError, np.linalg.LinAlgError):  # a degenerate mesh
        axes += list(np.asarray(mesh.principal_inertia_vectors, dtype=np.float64))
    box = np.asarray(mesh.bounding_box_oriented.primitive.transform, dtype=np.float64)
    axes += list(box[:3, :3].T)
    unique: list[np.ndarray] = []
    for raw in axes:
        norm = float(np.linalg.norm(raw))
        if not math.isfinite(norm) or norm < 1e-9:
            continue
        a = raw / norm
        if all(abs(float(a @ b)) < 0.9999 for b in unique):
            unique.append(a)
    return unique


def detect_symmetry(
    mesh: trimesh.Trimesh,
    com: Sequence[float],
    *,
    tolerance: float = DEFAULT_SYMMETRY_TOLERANCE,
) -> SymmetryGroup:
    """The object's rotational symmetry, found geometrically.

    Candidate axes through the centre of mass are the object frame's axes, the
    principal axes of inertia (those trimesh's ``Trimesh.symmetry`` compares) and the
    oriented bounding box's. About each, a rotation counts when it maps the surface
    onto itself — every point of the surface (densified) lands within ``tolerance`` ×
    the bounding-box diagonal of the surface: four unrelated angles mean a continuous
    axis, else turns of 360°/n (n = 2, 3, 4, 5, 6, 8) generate a finite group. Two
    continuous axes mean a sphere; a continuous axis keeps the half-turns about an axis
    perpendicular to it (a torus is the same upside down).

    Args:
        mesh: the object's mesh in its frame, m.
        com: (3,) its centre of mass, m.
        tolerance: share of the diagonal.
    """
    match = _SurfaceMatch(mesh, np.asarray(com, dtype=np.float64), tolerance)
    continuous: list[np.ndarray] = []
    generators: list[np.ndarray] = []
    for axis in _candidate_axes(mesh):
        if all(match(_axis_angle(axis, a)) for a in _CONTINUOUS_ANGLES):
            continuous.append(axis)
            continue
        for n in _ORDERS:
            turn = _axis_angle(axis, 2.0 * math.pi / n)
            if match(turn):
                generators.append(turn)
    if len(continuous) >= 2:
        return SymmetryGroup(np.eye(3)[None], None, True, "detected")
    if continuous:
        axis = continuous[0]
        flips = [
            _axis_angle(p, math.pi)
            for p in (*_perpendicular_candidates(axis, generators), _perpendicular(axis))
        ]
        flip = next((f for f in flips if match(f)), None)
        rotations = _closure([] if flip is None else [flip])
        return SymmetryGroup(rotations, axis, False, "detected")
    return SymmetryGroup(_closure(generators), None, False, "detected")


def _perpendicular_candidates(
    axis: np.ndarray, generators: Sequence[np.ndarray]
) -> list[np.ndarray]:
    """Axes of the half-turns found that are perpendicular to ``axis``."""
    out = []
    for g in generators:
        rotvec = Rotation.from_matrix(g).as_rotvec()
        angle = float(np.linalg.norm(rotvec))
        if abs(angle - math.pi) < 1e-6 and abs(float(rotvec @ axis)) < 1e-3 * angle:
            out.append(rotvec / angle)
    return out


def symmetry_of(scene: SceneGeometry, declared: ObjectSymmetry | None) -> SymmetryGroup:
    """The scenario's declared symmetry, else the one detected on the object's mesh."""
    if declared is not None:
        return declared_symmetry(declared)
    return detect_symmetry(scene.object_mesh, scene.object_com)


def _chord(angle_rad: float) -> float:
    """The distance between two unit vectors ``angle_rad`` apart."""
    return 2.0 * math.sin(angle_rad / 2.0)


def _com_place(
    placements: PlacementSet, scene: SceneGeometry, invariant: bool, radius: float, tol: float
) -> np.ndarray:
    """The COM part of the features: (n, 1) its height (``invariant``), else (n, 3) its place.

    In the support frame, m, scaled by ``radius / tol`` (``tol`` in m). The symmetry
    turns about the COM: the COM's place is the same in every image.
    """
    if invariant:
        return (com_heights(placements, scene) * radius / tol)[:, None]
    return com_in_support(placements, scene) * radius / tol


def _features(
    rotation: np.ndarray,
    where: np.ndarray,
    up_support: np.ndarray,
    symmetry: SymmetryGroup,
    invariant: bool,
    radius: float,
) -> np.ndarray:
    """(images, n, d) one feature vector per placement and symmetry image.

    ``rotation`` is (n, 3, 3), object → support; ``where`` the COM part
    (:func:`_com_place`); ``up_support`` (3,) the support's up. The distance between two
    placements is the least distance between the first's image 0 and any image of the
    second: within ``radius`` when they rest the same way.
    """
    images: list[np.ndarray] = []
    for s in symmetry.rotations:
        r = rotation @ s  # the same placement with the object turned by s
        parts: list[np.ndarray] = []
        if invariant:
            up = np.einsum("nji,j->ni", r, up_support)  # the support's up in the object frame
            if symmetry.axis is not None:
                along = up @ symmetry.axis
                across = np.linalg.norm(up - along[:, None] * symmetry.axis, axis=1)
                up = np.column_stack([along, across])
            if not symmetry.spherical:
                parts.append(up)
        elif not symmetry.spherical:
            if symmetry.axis is not None:
                parts.append(r @ symmetry.axis)  # the axis in the support frame
            else:
                # |q1 − q2| is 2 sin(θ/4) for a relative turn θ: scaled to the chord's 2 sin(θ/2).
                q = Rotation.from_matrix(r).as_quat()
                parts.append(q * (radius / (2.0 * math.sin(_tolerance_angle(radius) / 4.0))))
        parts.append(where)
        images.append(np.column_stack(parts))
        if not invariant and not symmetry.spherical and symmetry.axis is None:
            flipped = images[-1].copy()
            flipped[:, :4] *= -1.0  # q and −q are one rotation
            images.append(flipped)
    return np.stack(images)


def _tolerance_angle(radius: float) -> float:
    return 2.0 * math.asin(radius / 2.0)


@dataclass(frozen=True)
class RestingTolerances:
    """How far apart two placements of one resting-pose class may be (module docstring).

    Attributes:
        angle_deg: the largest turn between two placements of a class, degrees, in
            (0, 180).
        height: on a flat top, the largest COM height difference, share of the object's
            bounding-box diagonal (> 0).
        position: off a flat top, the largest COM displacement, share of the diagonal
            (> 0).

    Raises:
        ValueError: a tolerance is not positive (or the angle not below 180°).
    """

    angle_deg: float = DEFAULT_ANGLE_TOLERANCE_DEG
    height: float = DEFAULT_HEIGHT_TOLERANCE
    position: float = DEFAULT_POSITION_TOLERANCE

    def __post_init__(self) -> None:
        if not 0.0 < self.angle_deg < 180.0:
            raise ValueError(f"angle_tolerance_deg must be in (0, 180), got {self.angle_deg}")
        if self.height <= 0.0 or self.position <= 0.0:
            raise ValueError("height_tolerance and position_tolerance must be > 0")


DEFAULT_RESTING_TOLERANCES = RestingTolerances()


def resting_poses(
    placements: PlacementSet,
    scene: SceneGeometry,
    symmetry: SymmetryGroup,
    *,
    tolerances: RestingTolerances = DEFAULT_RESTING_TOLERANCES,
    invariant: bool | None = None,
) -> RestingPoses:
    """Cluster the placements into resting-pose classes (see the module docstring).

    Deterministic: the same placements give the same classes.

    Args:
        placements: the placements.
        scene: their scene.
        symmetry: the object's symmetry (:func:`symmetry_of`).
        tolerances: the class's angle and height or position tolerances.
        invariant: classify modulo the support's translation and yaw; default
            :attr:`SceneGeometry.flat_top`.
    """
    angle_tolerance_deg = tolerances.angle_deg
    height_tolerance, position_tolerance = tolerances.height, tolerances.position
    flat = scene.flat_top if invariant is None else bool(invariant)
    diagonal = scene.object_diagonal
    params = {
        "angle_tolerance_deg": float(angle_tolerance_deg),
        **(
            {
                "height_tolerance": height_tolerance,
                "height_tolerance_m": height_tolerance * diagonal,
            }
            if flat
            else {
                "position_tolerance": position_tolerance,
                "position_tolerance_m": position_tolerance * diagonal,
            }
        ),
    }
    n = len(placements)
    if n == 0:
        empty = np.zeros(0, dtype=np.int64)
        return RestingPoses(empty, empty, flat, symmetry, params)
    radius = _chord(math.radians(angle_tolerance_deg))
    place_tolerance = (height_tolerance if flat else position_tolerance) * diagonal
    where = _com_place(placements, scene, flat, radius, place_tolerance)
    rotation = placements.rotation.as_matrix()
    feats = _features(rotation, where, scene.up, symmetry, flat, radius)
    labels = _complete_linkage(feats, radius)
    counts = np.bincount(labels)
    first = np.array([np.flatnonzero(labels == k)[0] for k in range(len(counts))])
    order = np.lexsort((first, -counts))  # largest first, ties by first placement
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    labels = rank[labels]
    logger.debug("resting poses: %d classes of %d placements", len(counts), n)
    return RestingPoses(labels, counts[order], flat, symmetry, params)


def _complete_linkage(feats: np.ndarray, radius: float) -> np.ndarray:
    """(n,) cluster of each placement: complete linkage cut at ``radius``.

    Placements are first merged into representatives on a grid of ``radius / 8``
    (raised until at most ``_MAX_REPRESENTATIVES`` remain), so a class's diameter
    can exceed ``radius`` by a cell's diagonal.
    """
    base = feats[0]
    n, d = base.shape
    if d == 0:
        return np.zeros(n, dtype=np.int64)
    cell = radius / 8.0
    while True:
        _, reps, inverse = np.unique(
            np.floor(base / cell).astype(np.int64), axis=0, return_index=True, return_inverse=True
        )
        if len(reps) <= _MAX_REPRESENTATIVES:
            break
        cell *= 2.0
    inverse = np.asarray(inverse).reshape(-1)
    if len(reps) == 1:
        return np.zeros(n, dtype=np.int64)
    distance = np.full((len(reps), len(reps)), np.inf)
    for image in feats:
        np.minimum(distance, cdist(base[reps], image[reps]), out=distance)
    distance = np.minimum(distance, distance.T)
    np.fill_diagonal(distance, 0.0)
    tree = linkage(squareform(distance, checks=False), method="complete")
    clusters = fcluster(tree, t=radius, criterion="distance") - 1
    return np.asarray(clusters, dtype=np.int64)[inverse]
