"""The scene geometry the analysis needs, and which placements are edge poses.

Frames (docs/design.md §3): a stored pose is the object mesh frame in the support mesh frame;
gravity is world −z and the support frame's pose in the world is
``scenario.support.pose``, so the support's *up* in its own frame is ``R_sᵀ·ẑ``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from placeit.datasets.analysis.placements import PlacementSet
from placeit.datasets.analysis.reading import read_metadata, scenario_of
from placeit.engine.meshes import BodyGeometry, is_convex_solid, mass_properties, union_of_hulls
from placeit.engine.scene import ResolvedScenario, resolve_scenario
from placeit.schemas.scenario import ScenarioSpec

POINTS_PER_CHUNK = 2_000_000


@dataclass(frozen=True)
class SceneGeometry:
    """What the analysis needs of a scenario, in the support frame (m).

    Attributes:
        name: scenario name.
        object_mesh: the object's visual mesh in its frame (after scale).
        support_mesh: the support's mesh in its frame (after scale).
        object_com: (3,) the object's centre of mass in its frame.
        up: (3,) unit vector opposite to gravity, in the support frame.
        support_convex: whether the support is a convex solid (table-top).
        hull_normals: (k, 3) outward unit normals of the support's convex hull faces.
        hull_offsets: (k,) their offsets: the hull is ``{x : normals·x ≤ offsets}``.
    """

    name: str
    object_mesh: trimesh.Trimesh
    support_mesh: trimesh.Trimesh
    object_com: np.ndarray
    up: np.ndarray
    support_convex: bool
    hull_normals: np.ndarray
    hull_offsets: np.ndarray

    @classmethod
    def from_resolved(
        cls, resolved: ResolvedScenario, object_com: Sequence[float] | None = None
    ) -> SceneGeometry:
        """From a resolved scenario; ``object_com`` (m) as recorded, else from the hulls."""
        com = (
            np.asarray(object_com, dtype=np.float64)
            if object_com is not None
            else _centre_of_mass(resolved.object, resolved.mass)
        )
        support_rotation = Rotation.from_quat(resolved.spec.support.pose.quaternion)
        up = support_rotation.inv().apply([0.0, 0.0, 1.0])
        normals, offsets = _hull_planes(resolved.support.mesh)
        return cls(
            name=resolved.spec.name,
            object_mesh=resolved.object.mesh,
            support_mesh=resolved.support.mesh,
            object_com=com,
            up=up / np.linalg.norm(up),
            support_convex=resolved.support.is_convex,
            hull_normals=normals,
            hull_offsets=offsets,
        )

    @classmethod
    def from_meshes(
        cls,
        object_mesh: trimesh.Trimesh,
        support_mesh: trimesh.Trimesh,
        *,
        object_com: Sequence[float] | None = None,
        up: Sequence[float] = (0.0, 0.0, 1.0),
        name: str = "scene",
    ) -> SceneGeometry:
        """From two meshes (m); the COM defaults to the object's (closed) mesh's."""
        com = (
            np.asarray(object_com, dtype=np.float64)
            if object_com is not None
            else np.asarray(object_mesh.center_mass, dtype=np.float64)
        )
        normals, offsets = _hull_planes(support_mesh)
        u = np.asarray(up, dtype=np.float64)
        return cls(
            name=name,
            object_mesh=object_mesh,
            support_mesh=support_mesh,
            object_com=com,
            up=u / np.linalg.norm(u),
            support_convex=is_convex_solid(support_mesh),
            hull_normals=normals,
            hull_offsets=offsets,
        )

    @property
    def flat_top(self) -> bool:
        """Whether the support is a convex solid with a horizontal top face (a table-top).

        A resting pose on such a top is unchanged by a shift over the top and by a turn
        about the vertical: the support is invariant to them.
        """
        if not self.support_convex or len(self.hull_normals) == 0:
            return False
        return bool(np.max(self.hull_normals @ self.up) > 1.0 - 1e-6)

    @property
    def object_diagonal(self) -> float:
        """The object's bounding-box diagonal, m."""
        return float(np.linalg.norm(np.ptp(np.asarray(self.object_mesh.vertices), axis=0)))

    def heights(self, points: np.ndarray) -> np.ndarray:
        """Coordinate along ``up`` of points (..., 3) in the support frame, m."""
        return points @ self.up

    def support_top(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Where the vertical line through each point leaves the support's convex hull.

        Args:
            points: (m, 3) points in the support frame, m.

        Returns:
            ``top`` (m,), the height (along ``up``) of the hull's upper surface on the
            point's vertical line, m (NaN off the footprint), and ``over`` (m,), whether
            the line meets the hull at all (the point is over the support's footprint).
        """
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        h = pts @ self.up
        flat = pts - h[:, None] * self.up  # the point's vertical line: flat + t·up
        nu = self.hull_normals @ self.up  # (k,)
        rhs = self.hull_offsets[None, :] - flat @ self.hull_normals.T  # (m, k): t·nu ≤ rhs
        upper = nu > 1e-9
        lower = nu < -1e-9
        side = ~(upper | lower)
        with np.errstate(divide="ignore", invalid="ignore"):
            t_hi = np.min(np.where(upper, rhs / np.where(upper, nu, 1.0), np.inf), axis=1)
            t_lo = np.max(np.where(lower, rhs / np.where(lower, nu, 1.0), -np.inf), axis=1)
        inside_sides = np.all(np.where(side, rhs >= -1e-9, True), axis=1)
        over = inside_sides & (t_lo <= t_hi + 1e-12) & np.isfinite(t_hi)
        return np.where(over, t_hi, np.nan), over


def _hull_planes(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """Face planes of the mesh's convex hull, near-duplicates merged: (k, 3), (k,)."""
    hull = mesh.convex_hull
    normals = np.asarray(hull.face_normals, dtype=np.float64)
    offsets = np.einsum("ij,ij->i", normals, np.asarray(hull.triangles_center))
    key = np.round(np.column_stack([normals, offsets]), 9)
    _, first = np.unique(key, axis=0, return_index=True)
    first = np.sort(first)
    return normals[first], offsets[first]


def _centre_of_mass(obj: BodyGeometry, mass: float) -> np.ndarray:
    """The object's COM as the simulation computes it (closed mesh, else its hulls)."""
    solid = (
        obj.mesh
        if obj.mesh.is_watertight and obj.mesh.is_volume
        else union_of_hulls(list(obj.hulls))
    )
    return mass_properties(solid, mass).com


def scene_geometry(
    dataset_dir: str | Path,
    *,
    mesh_dir: Path | None = None,
    cache_dir: Path | None = None,
    scenario: ScenarioSpec | None = None,
) -> SceneGeometry:
    """The scene of a dataset: :func:`scenario_of` (or ``scenario``), resolved.

    Raises:
        AnalysisError: the scenario cannot be found (see :func:`scenario_of`).
        MeshError: a mesh cannot be loaded.
    """
    spec = scenario if scenario is not None else scenario_of(dataset_dir, mesh_dir)
    resolved = resolve_scenario(spec, mesh_dir=mesh_dir, cache_dir=cache_dir)
    com = read_metadata(dataset_dir).get("object_com")
    return SceneGeometry.from_resolved(resolved, com)


def com_in_support(placements: PlacementSet, scene: SceneGeometry) -> np.ndarray:
    """(n, 3) the object's centre of mass in the support frame, m."""
    if len(placements) == 0:
        return np.zeros((0, 3))
    return placements.rotation.apply(scene.object_com) + placements.position


def com_heights(placements: PlacementSet, scene: SceneGeometry) -> np.ndarray:
    """The height of the object's centre of mass above the support surface, m.

    The support surface under a centre of mass is the upper face of the support's
    convex hull on the vertical line (along ``scene.up``) through it: a table's top, the
    top of the object stacked on, the rim plane of a block with a hole (an inserted
    peg's height is negative, minus its insertion depth), the top of a mug tree's
    hull for a mug hanging inside it (negative). Where that line misses the hull (the
    object hangs beside the support, or is held over its edge), the surface is the
    support frame's origin (height 0 along ``up``).

    Returns:
        (n,) heights along ``up``, m.
    """
    com = com_in_support(placements, scene)
    top, over = scene.support_top(com)
    return scene.heights(com) - np.where(over, top, 0.0)


def edge_mask(
    placements: PlacementSet,
    scene: SceneGeometry,
    *,
    detect: bool | None = None,
    tolerance: float | None = None,
) -> np.ndarray:
    """Which placements are edge poses: held by the support's edge, not resting on its top.

    A placement is an edge pose when

    * the vertical line through the object's centre of mass misses the support's
      convex hull, or the COM is below the hull's top on that line (the object
      overhangs the edge and is held there: a mug hooked over a table edge by its
      handle), or
    * part of the object is beside the support's footprint and lower than the
      support's top under the COM by more than ``tolerance`` (the object leans over
      the edge: a mug tilted with its base rim on the edge and its body below the top).

    An object that only overhangs the edge above the top (an upright mug whose handle
    sticks out) rests on the top and is not an edge pose.

    Args:
        placements: the placements.
        scene: their scene.
        detect: apply the rule; None (default) applies it to convex supports only
            (table-tops): on a concave support (a mug tree, a rack) hanging beside or
            below the support's top is what the scenario is about.
        tolerance: m; default 1 % of the object's bounding-box diagonal.

    Returns:
        (n,) bool.
    """
    n = len(placements)
    if n == 0 or not (scene.support_convex if detect is None else detect):
        return np.zeros(n, dtype=bool)
    tol = 0.01 * scene.object_diagonal if tolerance is None else float(tolerance)
    com = com_in_support(placements, scene)
    top, over = scene.support_top(com)
    edge = ~over
    edge[over] |= scene.heights(com[over]) < top[over]
    vertices = np.asarray(scene.object_mesh.convex_hull.vertices, dtype=np.float64)
    rotation = placements.rotation
    per_chunk = max(1, POINTS_PER_CHUNK // max(1, len(vertices)))
    for start in range(0, n, per_chunk):
        stop = min(start + per_chunk, n)
        rows = np.arange(start, stop)[over[start:stop]]
        if len(rows) == 0:
            continue
        pts = transform_vertices(vertices, rotation[rows], placements.position[rows])
        _, pts_over = scene.support_top(pts.reshape(-1, 3))
        low = scene.heights(pts) < (top[rows] - tol)[:, None]
        edge[rows] |= np.any(low & ~pts_over.reshape(low.shape), axis=1)
    return edge


def exclude_edge_poses(
    placements: PlacementSet, scene: SceneGeometry, *, detect: bool | None = None
) -> PlacementSet:
    """The placements without their edge poses (:func:`edge_mask`)."""
    return placements.subset(~edge_mask(placements, scene, detect=detect))


def transform_vertices(
    vertices: np.ndarray, rotation: Rotation, position: np.ndarray
) -> np.ndarray:
    """(c, V, 3) object-frame vertices (V, 3) placed at c poses (support frame, m)."""
    return (
        np.matmul(vertices[None], np.transpose(rotation.as_matrix(), (0, 2, 1))) + position[:, None]
    )
