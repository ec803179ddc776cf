"""What a placement dataset shows: contact heatmap, DR-variance modes, pose modes, coverage.

Pure functions over a dataset's Parquet files and its scenario's meshes (paper Fig. 5–7,
appendix A); no Ray, HTTP or SQL. Every result is a frozen dataclass of named numpy
arrays with a ``to_dict()`` for JSON.

Frames (DESIGN.md §3): a stored pose is the object mesh frame in the support mesh frame;
gravity is world −z and the support frame's pose in the world is
``scenario.support.pose``, so the support's *up* in its own frame is ``R_sᵀ·ẑ``.

Example:
    >>> from placeit.datasets import analysis
    >>> result = analysis.analyse_dataset("out/mug-cma")
    >>> paths = analysis.write_analysis(result, "out/mug-cma/analysis")
    >>> [m.name for m in result.pose_modes.modes]
    ['on its side', 'upright', ...]
"""

from __future__ import annotations

import json
import logging
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import trimesh
from scipy.ndimage import gaussian_filter1d
from scipy.signal import find_peaks
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from placeit.datasets.files import write_parquet_atomic
from placeit.engine.atomic_files import write_atomic
from placeit.engine.meshes import BodyGeometry, is_convex_solid, mass_properties, union_of_hulls
from placeit.engine.scene import ResolvedScenario, resolve_scenario
from placeit.schemas.datasets import (
    EVALUATIONS_FILE,
    METADATA_KEY,
    PLACEMENTS_FILE,
)
from placeit.schemas.scenario import ScenarioSpec

logger = logging.getLogger(__name__)

#: Appendix A: the contact chunk is the lowest 10 % of the object's height.
DEFAULT_HEIGHT_FRACTION = 0.1
#: The QD-score offset (paper appendix A, f_min) when a dataset does not record one.
DEFAULT_FITNESS_OFFSET = -10_000.0
#: Heatmap surface resolution: edges longer than this share of the object's bounding-box
#: diagonal are subdivided (4.3 mm on the YCB mug, whose mean edge is 2.9 mm).
DEFAULT_EDGE_FRACTION = 0.025
#: Bandwidth of the DR-variance density, in decades of σ_DR.
DEFAULT_SIGMA_BANDWIDTH = 0.25
#: Columns the cross-check and grasp stages add to placements (DESIGN.md §9).
OPTIONAL_COLUMNS = ("valid_grasps", "mj_stays", "mj_robust", "engines_agree")

_MAX_HEATMAP_VERTICES = 200_000
_MAX_SUPPORT_SAMPLES = 400_000
_POINTS_PER_CHUNK = 2_000_000
_EPS = 1e-9


class AnalysisError(ValueError):
    """A dataset that cannot be analysed, with a message that says how to fix it."""


# --------------------------------------------------------------------------------------
# Reading datasets
# --------------------------------------------------------------------------------------


BUNDLE_SCENARIO = "scenario.yaml"
"""A bundle's scenario file, its mesh paths relative to the bundle
(:mod:`placeit.datasets.bundle`)."""


def data_file(dataset_dir: str | Path, name: str) -> Path:
    """A data file of a dataset folder (``<folder>/<name>``) or bundle (``data/<name>``)."""
    folder = Path(dataset_dir)
    bundled = folder / "data" / name
    return bundled if not (folder / name).is_file() and bundled.is_file() else folder / name


def read_metadata(dataset_dir: str | Path) -> dict[str, Any]:
    """The JSON metadata (schema key ``placeit``) of a dataset's placements file.

    Raises:
        AnalysisError: no ``placements.parquet`` or no ``placeit`` metadata in it.
    """
    path = data_file(dataset_dir, PLACEMENTS_FILE)
    if not path.is_file():
        raise AnalysisError(
            f"{dataset_dir}: no {PLACEMENTS_FILE}; give a dataset folder (what `placeit run` "
            "or `placeit export` writes)"
        )
    raw = (pq.read_schema(path).metadata or {}).get(METADATA_KEY)
    if raw is None:
        raise AnalysisError(f"{path}: no '{METADATA_KEY.decode()}' schema metadata")
    return json.loads(raw)


_BUILTIN_SOURCE = re.compile(r"^builtin:([A-Za-z0-9_\-]+)")


def scenario_of(dataset_dir: str | Path, mesh_dir: Path | None = None) -> ScenarioSpec:
    """The scenario a dataset was made with.

    A bundle's own ``scenario.yaml`` first (its meshes travel with it, under relative
    paths); then the full ``scenario_spec`` the job pipeline records in the metadata;
    for older datasets it rebuilds the spec from ``scenario`` (mesh sources, scale,
    mass, friction, support pose, measure resolution, and the ``sim`` / ``dr``
    parameters) when both meshes are built-ins.

    Args:
        dataset_dir: the dataset folder.
        mesh_dir: uploaded-mesh store; only checked to give a better error (resolve
            the returned spec with the same ``mesh_dir``).

    Raises:
        AnalysisError: the metadata holds neither a ``scenario_spec`` nor built-in mesh
            sources (the message says what to pass instead).
    """
    bundled = Path(dataset_dir) / BUNDLE_SCENARIO
    if bundled.is_file():
        try:
            return ScenarioSpec.from_yaml(bundled)
        except (ValueError, OSError) as exc:
            raise AnalysisError(f"{bundled}: {exc}") from exc
    meta = read_metadata(dataset_dir)
    if "scenario_spec" in meta:
        return ScenarioSpec.model_validate(meta["scenario_spec"])
    scenario = meta.get("scenario")
    if not isinstance(scenario, dict):
        raise AnalysisError(f"{dataset_dir}: the metadata has no 'scenario' record")
    parts: dict[str, dict[str, Any]] = {}
    for role in ("object", "support"):
        info = scenario.get(role, {})
        match = _BUILTIN_SOURCE.match(str(info.get("source", "")))
        if match is None:
            hint = " (or pass mesh_dir)" if mesh_dir is None else ""
            raise AnalysisError(
                f"{dataset_dir}: the {role} mesh is {info.get('source')!r}, not a built-in, "
                "and this dataset predates the 'scenario_spec' metadata: re-run the job, or "
                f"give the scenario (YAML or ScenarioSpec) explicitly{hint}"
            )
        part: dict[str, Any] = {"builtin": match.group(1), "scale": info.get("scale", 1.0)}
        if "friction" in info:
            part["friction"] = info["friction"]
        if role == "object" and "mass_kg" in info:
            part["mass"] = info["mass_kg"]
        if role == "support" and "pose" in info:
            part["pose"] = info["pose"]
        parts[role] = part
    fields: dict[str, Any] = {"name": scenario.get("name", "scenario"), **parts}
    if "measure_resolution" in scenario:
        fields["measure_resolution"] = tuple(scenario["measure_resolution"])
    for key in ("sim", "dr"):
        if isinstance(meta.get(key), dict):
            fields[key] = meta[key]
    return ScenarioSpec.model_validate(fields)


@dataclass(frozen=True)
class PlacementSet:
    """Placements of one or more datasets of one scenario, as named arrays.

    Attributes:
        position: (n, 3) object frame in the support frame, m.
        quat: (n, 4) its orientation, x, y, z, w.
        fitness: (n,) −σ.
        variance: (n,) σ, m² + rad².
        robust: (n,) DR label (False where DR did not run; see ``dr_ran``).
        dr_ran: (n,) whether the DR label exists.
        dr_variance_mean: (n,) mean σ_DR (NaN where DR did not run), m² + rad².
        eval_index: (n,) index of the evaluation in its job.
        seed: (n,) job seed.
        dataset: (n,) index into ``sources``.
        sources: the dataset folders.
        extra: optional columns present in every file (``OPTIONAL_COLUMNS``), (n,) each.
    """

    position: np.ndarray
    quat: np.ndarray
    fitness: np.ndarray
    variance: np.ndarray
    robust: np.ndarray
    dr_ran: np.ndarray
    dr_variance_mean: np.ndarray
    eval_index: np.ndarray
    seed: np.ndarray
    dataset: np.ndarray
    sources: tuple[str, ...]
    extra: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.fitness)

    @classmethod
    def from_poses(
        cls,
        position: np.ndarray,
        quat: np.ndarray,
        fitness: np.ndarray,
        *,
        robust: np.ndarray | None = None,
        dr_variance_mean: np.ndarray | None = None,
    ) -> PlacementSet:
        """Placements from arrays (n, 3), (n, 4), (n,): e.g. poses made in code."""
        position = np.asarray(position, dtype=np.float64).reshape(-1, 3)
        n = len(position)
        dr = robust is not None
        return cls(
            position=position,
            quat=np.asarray(quat, dtype=np.float64).reshape(n, 4),
            fitness=np.asarray(fitness, dtype=np.float64).reshape(n),
            variance=-np.asarray(fitness, dtype=np.float64).reshape(n),
            robust=np.asarray(robust, dtype=bool) if dr else np.zeros(n, dtype=bool),
            dr_ran=np.full(n, dr),
            dr_variance_mean=(
                np.asarray(dr_variance_mean, dtype=np.float64)
                if dr_variance_mean is not None
                else np.full(n, math.nan)
            ),
            eval_index=np.arange(n, dtype=np.int64),
            seed=np.zeros(n, dtype=np.int64),
            dataset=np.zeros(n, dtype=np.int64),
            sources=("<memory>",),
        )

    @property
    def rotation(self) -> Rotation:
        """The n orientations."""
        return Rotation.from_quat(self.quat) if len(self) else Rotation.identity(0)

    def subset(self, rows: np.ndarray) -> PlacementSet:
        """The placements selected by a boolean mask or an index array."""
        take = {
            k: getattr(self, k)[rows]
            for k in (
                "position",
                "quat",
                "fitness",
                "variance",
                "robust",
                "dr_ran",
                "dr_variance_mean",
                "eval_index",
                "seed",
                "dataset",
            )
        }
        return PlacementSet(
            **take, sources=self.sources, extra={k: v[rows] for k, v in self.extra.items()}
        )

    def pose_dicts(self, rows: Sequence[int] | np.ndarray) -> list[dict[str, Any]]:
        """JSON-ready poses of some rows (dataset, seed, eval_index, position, quat, σ_DR)."""
        out = []
        for i in np.asarray(rows, dtype=np.int64):
            out.append(
                {
                    "row": int(i),
                    "dataset": self.sources[int(self.dataset[i])],
                    "seed": int(self.seed[i]),
                    "eval_index": int(self.eval_index[i]),
                    "position": _floats(self.position[i]),
                    "quat": _floats(self.quat[i]),
                    "fitness": float(self.fitness[i]),
                    "robust": bool(self.robust[i]) if self.dr_ran[i] else None,
                    "dr_variance_mean": _float_or_none(self.dr_variance_mean[i]),
                }
            )
        return out


def _column(table: pa.Table, name: str, dtype: type, fill: float | bool) -> np.ndarray:
    col = table.column(name)
    return np.asarray(col.fill_null(fill).to_numpy(zero_copy_only=False), dtype=dtype)


def load_placements(dataset_dirs: str | Path | Sequence[str | Path]) -> PlacementSet:
    """Read (and pool) the placements of datasets of one scenario.

    Args:
        dataset_dirs: one dataset folder or several (e.g. several seeds).

    Raises:
        AnalysisError: a folder is not a dataset, or the datasets' meshes differ.
    """
    dirs = [dataset_dirs] if isinstance(dataset_dirs, str | Path) else list(dataset_dirs)
    if not dirs:
        raise AnalysisError("give at least one dataset folder")
    parts: list[dict[str, np.ndarray]] = []
    identity: tuple[str, str] | None = None
    tables = []
    for k, folder in enumerate(dirs):
        meta = read_metadata(folder)
        scen = meta.get("scenario", {})
        ident = (
            str(scen.get("object", {}).get("sha256")),
            str(scen.get("support", {}).get("sha256")),
        )
        if identity is None:
            identity = ident
        elif ident != identity:
            raise AnalysisError(
                f"{folder}: its meshes differ from {dirs[0]}'s; pool only datasets of one scenario"
            )
        table = pq.read_table(data_file(folder, PLACEMENTS_FILE))
        tables.append(table)
        n = table.num_rows
        parts.append(
            {
                "position": np.stack(
                    [_column(table, f"pos_{a}", np.float64, math.nan) for a in "xyz"], axis=1
                ).reshape(n, 3),
                "quat": np.stack(
                    [_column(table, f"quat_{a}", np.float64, math.nan) for a in "xyzw"], axis=1
                ).reshape(n, 4),
                "fitness": _column(table, "fitness", np.float64, math.nan),
                "variance": _column(table, "variance", np.float64, math.nan),
                "robust": _column(table, "robust", bool, False),
                "dr_ran": np.asarray(table.column("robust").is_valid().to_numpy(), dtype=bool),
                "dr_variance_mean": _column(table, "dr_variance_mean", np.float64, math.nan),
                "eval_index": _column(table, "eval_index", np.int64, -1),
                "seed": _column(table, "seed", np.int64, -1),
                "dataset": np.full(n, k, dtype=np.int64),
            }
        )
    names = [c for c in OPTIONAL_COLUMNS if all(c in t.column_names for t in tables)]
    extra: dict[str, np.ndarray] = {}
    for c in names:
        values = [t.column(c).to_numpy(zero_copy_only=False) for t in tables]
        extra[c] = np.concatenate(values) if values else np.zeros(0)
    merged = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    return PlacementSet(**merged, sources=tuple(str(d) for d in dirs), extra=extra)


# --------------------------------------------------------------------------------------
# Scene geometry
# --------------------------------------------------------------------------------------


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


# --------------------------------------------------------------------------------------
# Edge poses
# --------------------------------------------------------------------------------------


def com_in_support(placements: PlacementSet, scene: SceneGeometry) -> np.ndarray:
    """(n, 3) the object's centre of mass in the support frame, m."""
    if len(placements) == 0:
        return np.zeros((0, 3))
    return placements.rotation.apply(scene.object_com) + placements.position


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
    per_chunk = max(1, _POINTS_PER_CHUNK // max(1, len(vertices)))
    for start in range(0, n, per_chunk):
        stop = min(start + per_chunk, n)
        rows = np.arange(start, stop)[over[start:stop]]
        if len(rows) == 0:
            continue
        pts = _transform(vertices, rotation[rows], placements.position[rows])
        _, pts_over = scene.support_top(pts.reshape(-1, 3))
        low = scene.heights(pts) < (top[rows] - tol)[:, None]
        edge[rows] |= np.any(low & ~pts_over.reshape(low.shape), axis=1)
    return edge


def exclude_edge_poses(
    placements: PlacementSet, scene: SceneGeometry, *, detect: bool | None = None
) -> PlacementSet:
    """The placements without their edge poses (:func:`edge_mask`)."""
    return placements.subset(~edge_mask(placements, scene, detect=detect))


# --------------------------------------------------------------------------------------
# Contact heatmap (paper Fig. 5, appendix A)
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Heatmap:
    """Relative contact quality per vertex of the object's (densified) visual mesh.

    Attributes:
        vertices: (V, 3) in the object frame, m; the first ``original_vertices`` are
            the visual mesh's own vertices in their order, the rest were added by
            subdividing edges longer than ``max_edge``.
        faces: (F, 3) triangles.
        score: (V,) in [0, 1]: Σ weights of the placements in which the vertex is in
            the contact chunk, divided by the largest such sum.
        weight: (V,) the sums, before normalisation.
        contacts: (V,) number of placements in which the vertex is in the chunk.
        original_vertices: vertices of the visual mesh before subdivision.
        placements: placements summed.
        params: how it was computed (``height_fraction``, ``fitness_offset``,
            ``max_edge``, ``criterion`` "height" or "distance", ``support_spacing``).
    """

    vertices: np.ndarray
    faces: np.ndarray
    score: np.ndarray
    weight: np.ndarray
    contacts: np.ndarray
    original_vertices: int
    placements: int
    params: dict[str, Any]

    def mesh(self) -> trimesh.Trimesh:
        """The mesh with the score as vertex colours (:func:`colormap`)."""
        colours = np.column_stack([colormap(self.score), np.full(len(self.score), 255)])
        return trimesh.Trimesh(
            self.vertices, self.faces, vertex_colors=colours.astype(np.uint8), process=False
        )

    def to_dict(self, *, scores: bool = True) -> dict[str, Any]:
        """JSON-ready summary (and the per-vertex scores, rounded to 1e-4)."""
        out: dict[str, Any] = {
            "vertices": len(self.vertices),
            "original_vertices": self.original_vertices,
            "faces": len(self.faces),
            "placements": self.placements,
            "params": self.params,
            "score_quantiles": {
                str(q): float(np.quantile(self.score, q)) if len(self.score) else 0.0
                for q in (0.1, 0.25, 0.5, 0.75, 0.9, 0.99)
            },
            "share_touched": float(np.mean(self.contacts > 0)) if len(self.contacts) else 0.0,
        }
        if scores:
            out["score"] = np.round(self.score, 4).tolist()
        return out


def densified_mesh(mesh: trimesh.Trimesh, max_edge: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and faces of ``mesh`` with edges longer than ``max_edge`` (m) subdivided.

    The original vertices keep their indices; new ones are appended.
    """
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    if len(faces) == 0 or float(mesh.edges_unique_length.max()) <= max_edge:
        return vertices, faces
    v, f = trimesh.remesh.subdivide_to_size(vertices, faces, max_edge=max_edge, max_iter=12)
    return np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64)


def _transform(vertices: np.ndarray, rotation: Rotation, position: np.ndarray) -> np.ndarray:
    """(c, V, 3) object-frame vertices (V, 3) placed at c poses (support frame, m)."""
    return (
        np.matmul(vertices[None], np.transpose(rotation.as_matrix(), (0, 2, 1))) + position[:, None]
    )


class _SampleVoxels:
    """Which voxels of side ``size`` (m) hold a sample, and their neighbours: a filter.

    A point within ``size`` of a sample lies in the sample's voxel or in one of its 26
    neighbours, so a point whose voxel is in none of those is farther than ``size``
    from every sample: the exact nearest-sample query is needed for the others only.
    """

    def __init__(self, samples: np.ndarray, size: float) -> None:
        self.size = float(size)
        cells = np.floor(samples / self.size).astype(np.int64)
        self.origin = cells.min(axis=0) - 1
        self.shape = cells.max(axis=0) - self.origin + 2
        offsets = np.stack(np.meshgrid(*[np.arange(-1, 2)] * 3, indexing="ij"), -1).reshape(-1, 3)
        grown = np.unique(self._key(cells[:, None, :] + offsets[None, :, :]).ravel())
        self.keys = grown

    def _key(self, cells: np.ndarray) -> np.ndarray:
        c = cells - self.origin
        return (c[..., 0] * self.shape[1] + c[..., 1]) * self.shape[2] + c[..., 2]

    def may_hold(self, points: np.ndarray, distance: float) -> np.ndarray:
        """(n,) bool: the points that may lie within ``distance`` (≤ size) of a sample."""
        if distance > self.size:
            return np.ones(len(points), dtype=bool)
        cells = np.floor(points / self.size).astype(np.int64)
        inside = np.all((cells >= self.origin) & (cells < self.origin + self.shape), axis=1)
        out = np.zeros(len(points), dtype=bool)
        out[inside] = np.isin(self._key(cells[inside]), self.keys)
        return out


def _support_samples(mesh: trimesh.Trimesh, spacing: float) -> tuple[np.ndarray, float]:
    """Deterministic dense points on a support's surface: vertices of its subdivision."""
    area = float(mesh.area)
    spacing = max(spacing, math.sqrt(2.0 * area / _MAX_SUPPORT_SAMPLES))
    v, _ = densified_mesh(mesh, spacing)
    return v, spacing


def contact_heatmap(
    placements: PlacementSet,
    scene: SceneGeometry,
    *,
    height_fraction: float = DEFAULT_HEIGHT_FRACTION,
    fitness_offset: float = DEFAULT_FITNESS_OFFSET,
    max_edge: float | None = None,
    criterion: str | None = None,
) -> Heatmap:
    """Contact heatmap as the paper's appendix A defines it.

    For each placement, the object's surface points within ``height_fraction`` of the
    object's height (its extent along gravity in that pose) from the support surface
    form the contact chunk; each point of the chunk is credited the placement's fitness
    shifted positive (``fitness − fitness_offset``; the offset is the QD-score offset
    f_min, so the weights are positive and, with the paper's f_min = −10⁴ and
    σ ≤ 10⁻⁶, equal to within 10⁻¹⁰ — the map is then a contact frequency). The
    credits are summed over the placements and divided by their maximum.

    The distance to the support surface is measured two ways:

    * ``"height"`` (convex supports, table-tops): the height along gravity above the
      support's top surface on the point's vertical line; points not over the
      support's footprint (beside the table) are never in the chunk.
    * ``"distance"`` (concave supports: bowls, holes, racks): the distance to the
      support's surface, to a dense deterministic sample of it (vertices of its
      subdivision to a spacing of a third of the smallest chunk, so the distance is
      over-estimated by at most ~0.2 chunk).

    Args:
        placements: the placements (e.g. :func:`exclude_edge_poses` first).
        scene: their scene.
        height_fraction: size of the chunk as a share of the object's height.
        fitness_offset: subtracted from the fitness; must be below every fitness.
        max_edge: subdivide the visual mesh's edges longer than this (m); default
            ``DEFAULT_EDGE_FRACTION`` × the object's bounding-box diagonal.
        criterion: ``"height"`` or ``"distance"``; default by the support's convexity.

    Raises:
        ValueError: invalid parameters, or a fitness not above ``fitness_offset``.
    """
    if not 0.0 < height_fraction <= 1.0:
        raise ValueError(f"height_fraction must be in (0, 1], got {height_fraction}")
    criterion = criterion or ("height" if scene.support_convex else "distance")
    if criterion not in {"height", "distance"}:
        raise ValueError(f"criterion must be 'height' or 'distance', got {criterion!r}")
    fitness = placements.fitness
    if len(fitness) and not np.all(fitness > fitness_offset):
        raise ValueError(
            f"every fitness must be above fitness_offset={fitness_offset} (lowest: "
            f"{np.nanmin(fitness):.6g}); give a lower offset"
        )
    diag = scene.object_diagonal
    edge = float(max_edge) if max_edge is not None else DEFAULT_EDGE_FRACTION * diag
    if edge <= 0:
        raise ValueError(f"max_edge must be positive, got {edge}")
    vertices, faces = densified_mesh(scene.object_mesh, edge)
    while len(vertices) > _MAX_HEATMAP_VERTICES:
        edge *= 1.5
        vertices, faces = densified_mesh(scene.object_mesh, edge)
    n_orig = len(scene.object_mesh.vertices)
    weight = np.zeros(len(vertices))
    contacts = np.zeros(len(vertices), dtype=np.int64)
    params: dict[str, Any] = {
        "height_fraction": height_fraction,
        "fitness_offset": fitness_offset,
        "max_edge": edge,
        "criterion": criterion,
        "support_spacing": None,
    }
    tree: cKDTree | None = None
    voxels: _SampleVoxels | None = None
    if criterion == "distance":
        smallest_band = height_fraction * float(np.min(np.ptp(vertices, axis=0)))
        samples, spacing = _support_samples(scene.support_mesh, smallest_band / 3.0)
        tree = cKDTree(samples)
        params["support_spacing"] = spacing
        voxels = _SampleVoxels(
            samples, height_fraction * float(np.linalg.norm(np.ptp(vertices, axis=0)))
        )
        lo, hi = samples.min(axis=0), samples.max(axis=0)
    rotation = placements.rotation
    per_chunk = max(1, _POINTS_PER_CHUNK // max(1, len(vertices)))
    support_ceiling = float(np.max(scene.heights(np.asarray(scene.support_mesh.vertices))))
    for start in range(0, len(placements), per_chunk):
        stop = min(start + per_chunk, len(placements))
        pts = _transform(vertices, rotation[start:stop], placements.position[start:stop])
        h = pts @ scene.up  # (c, V)
        band = height_fraction * np.ptp(h, axis=1)  # (c,)
        hits = np.zeros(h.size, dtype=bool)  # flat (placement, vertex) index
        if criterion == "height":
            # Only points at most a band above the support's highest point can be in it.
            cand = np.flatnonzero((h <= support_ceiling + band[:, None]).ravel())
            top, over = scene.support_top(pts.reshape(-1, 3)[cand])
            gap = np.abs(h.ravel()[cand] - top)
            hit = over & (gap <= np.repeat(band, h.shape[1])[cand])
            hits[cand[hit]] = True
        else:
            flat = pts.reshape(-1, 3)
            grown = float(np.max(band))
            near = np.flatnonzero(np.all((flat >= lo - grown) & (flat <= hi + grown), axis=1))
            if len(near) and voxels is not None:
                # Only points in a voxel next to a sample's can be within a band of it.
                near = near[voxels.may_hold(flat[near], grown)]
            if len(near) and tree is not None:
                dist = tree.query(flat[near], distance_upper_bound=grown, workers=-1)[0]
                hit = dist <= np.repeat(band, h.shape[1])[near]
                hits[near[hit]] = True
        chunk = hits.reshape(h.shape)
        w = fitness[start:stop] - fitness_offset
        weight += w @ chunk
        contacts += chunk.sum(axis=0)
    top_weight = float(weight.max()) if len(weight) else 0.0
    score = weight / top_weight if top_weight > 0 else np.zeros_like(weight)
    logger.info(
        "contact heatmap",
        extra={
            "action": "heatmap",
            "scenario": scene.name,
            "placements": len(placements),
            "vertices": len(vertices),
            "criterion": criterion,
        },
    )
    return Heatmap(
        vertices=vertices,
        faces=faces,
        score=score,
        weight=weight,
        contacts=contacts,
        original_vertices=n_orig,
        placements=len(placements),
        params=params,
    )


_VIRIDIS = np.array(
    [
        [68, 1, 84],
        [72, 40, 120],
        [62, 74, 137],
        [49, 104, 142],
        [38, 130, 142],
        [31, 158, 137],
        [53, 183, 121],
        [109, 205, 89],
        [180, 222, 44],
        [253, 231, 37],
    ],
    dtype=np.float64,
)


def colormap(values: np.ndarray) -> np.ndarray:
    """Viridis colours (…, 3) uint8 of values in [0, 1] (clipped; NaN → grey)."""
    v = np.asarray(values, dtype=np.float64)
    t = np.clip(np.nan_to_num(v, nan=0.0), 0.0, 1.0) * (len(_VIRIDIS) - 1)
    i = np.minimum(np.floor(t).astype(int), len(_VIRIDIS) - 2)
    frac = (t - i)[..., None]
    rgb = _VIRIDIS[i] * (1 - frac) + _VIRIDIS[i + 1] * frac
    rgb = np.where(np.isnan(v)[..., None], 128.0, rgb)
    return np.round(rgb).astype(np.uint8)


def heatmap_table(heatmap: Heatmap) -> pa.Table:
    """``heatmap.parquet``: vertex, x, y, z (object frame, m), score, weight, contacts."""
    v = heatmap.vertices
    return pa.table(
        {
            "vertex": pa.array(np.arange(len(v), dtype=np.int64)),
            "x": pa.array(v[:, 0]),
            "y": pa.array(v[:, 1]),
            "z": pa.array(v[:, 2]),
            "score": pa.array(heatmap.score),
            "weight": pa.array(heatmap.weight),
            "contacts": pa.array(heatmap.contacts),
            "original": pa.array(np.arange(len(v)) < heatmap.original_vertices),
        }
    )


def write_heatmap(heatmap: Heatmap, out_dir: str | Path) -> dict[str, Path]:
    """Write ``heatmap.parquet``, ``heatmap.ply`` and ``heatmap.glb`` (vertex colours).

    Returns:
        ``{"parquet": …, "ply": …, "glb": …}``: paths under ``out_dir`` as given.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    meta = {b"placeit": json.dumps({"heatmap": heatmap.to_dict(scores=False)}).encode()}
    table = heatmap_table(heatmap).replace_schema_metadata(meta)
    paths = {"parquet": out / "heatmap.parquet"}
    write_parquet_atomic(table, paths["parquet"])
    mesh = heatmap.mesh()
    for ext in ("ply", "glb"):
        paths[ext] = out / f"heatmap.{ext}"
        data = mesh.export(file_type=ext)
        write_atomic(paths[ext], (data if isinstance(data, bytes) else str(data).encode(),))
    return paths


# --------------------------------------------------------------------------------------
# 1-D density segmentation (shared by the histogram and the pose modes)
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Segments:
    labels: np.ndarray  # (n,) segment of each value
    bounds: list[tuple[float, float]]  # per segment, in grid units
    peaks: list[float]
    grid: np.ndarray
    density: np.ndarray


def _segment_1d(
    values: np.ndarray,
    lo: float,
    hi: float,
    bandwidth: float,
    *,
    circular: bool = False,
    prominence: float = 0.05,
    min_share: float = 0.02,
    min_count: int = 5,
) -> _Segments:
    """Split values at the minima between the peaks of their Gaussian kernel density.

    The density is a fine histogram smoothed with a Gaussian of ``bandwidth`` (reflected
    at the ends, or wrapped when ``circular``). Peaks need a prominence of at least
    ``prominence`` × the highest density; a segment with fewer than ``max(min_count,
    min_share · n)`` values is merged into the neighbour across the shallower minimum.
    """
    n_bins = 720
    width = (hi - lo) / n_bins
    grid = lo + width * (np.arange(n_bins) + 0.5)
    counts, _ = np.histogram(np.clip(values, lo, hi), bins=n_bins, range=(lo, hi))
    density = gaussian_filter1d(
        counts.astype(np.float64), bandwidth / width, mode="wrap" if circular else "reflect"
    )
    if len(values) == 0 or density.max() <= 0:
        return _Segments(np.zeros(len(values), dtype=np.int64), [(lo, hi)], [], grid, density)
    if circular:
        # Roll so the lowest density is at the ends: peaks are then never split by the seam.
        shift = int(np.argmin(density))
        d = np.roll(density, -shift)
    else:
        shift = 0
        d = density
    padded = np.concatenate([[0.0], d, [0.0]])
    peaks, _ = find_peaks(padded, prominence=prominence * float(d.max()))
    peaks = sorted(int(p) - 1 for p in peaks)
    if not peaks:
        peaks = [int(np.argmax(d))]
    cuts = [
        peaks[i] + int(np.argmin(d[peaks[i] : peaks[i + 1] + 1])) for i in range(len(peaks) - 1)
    ]
    need = max(min_count, math.ceil(min_share * len(values)))
    idx = (np.floor((np.clip(values, lo, hi) - lo) / width).astype(int)).clip(0, n_bins - 1)
    idx = (idx - shift) % n_bins
    while cuts:
        edges = [0, *cuts, n_bins]
        sizes = [
            int(np.sum((idx >= edges[k]) & (idx < edges[k + 1]))) for k in range(len(edges) - 1)
        ]
        small = int(np.argmin(sizes))
        if sizes[small] >= need:
            break
        # Remove the cut next to the small segment with the higher density (shallower valley).
        options = [c for c in (small - 1, small) if 0 <= c < len(cuts)]
        drop = max(options, key=lambda c: d[cuts[c]])
        cuts.pop(drop)
        # Keep the higher of the two merged peaks.
        lower_peak = min((drop, drop + 1), key=lambda p: d[peaks[p]])
        peaks.pop(lower_peak)
    edges = [0, *cuts, n_bins]
    labels = np.searchsorted(np.asarray(cuts, dtype=int), idx, side="right").astype(np.int64)
    bounds = [
        (
            lo + width * ((edges[k] + shift) % n_bins),
            lo + width * ((edges[k + 1] + shift - 1) % n_bins + 1),
        )
        for k in range(len(edges) - 1)
    ]
    peak_values = [float(grid[(p + shift) % n_bins]) for p in peaks]
    return _Segments(labels, bounds, peak_values, grid, density)


#: A mode holds at least this many placements (fewer are merged into a neighbour).
_MIN_MODE_COUNT = 8
#: Kernel bandwidths are given for this many values and widened for fewer.
_REFERENCE_COUNT = 500


def _small_sample_factor(n: int) -> float:
    """Bandwidth factor for ``n`` values: (500 / n)^(1/5) below 500 (Silverman's rate), else 1."""
    return max(1.0, (_REFERENCE_COUNT / max(n, 1)) ** 0.2)


def _mean_pose(placements: PlacementSet, rows: np.ndarray) -> dict[str, Any]:
    if len(rows) == 0:
        return {"position": None, "quat": None}
    quat = Rotation.from_quat(placements.quat[rows]).mean().as_quat()
    quat = quat if quat[3] >= 0 else -quat
    return {"position": _floats(placements.position[rows].mean(axis=0)), "quat": _floats(quat)}


def _sample_rows(rows: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    if len(rows) <= k:
        return np.sort(rows)
    return np.sort(rng.choice(rows, size=k, replace=False))


# --------------------------------------------------------------------------------------
# Placement modes (pose space)
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PoseMode:
    """One way the object rests on the support.

    Attributes:
        index: position in :attr:`PoseModes.modes` (largest first, edge poses last).
        name: e.g. "upright", "on its side, -y down", "tilted 45°, +x down", "edge".
        count: placements in the mode.
        share: count / all placements.
        mean_fitness: mean −σ.
        robust_share: share robust (NaN when DR did not run).
        tilt_deg: mean angle between the object's reference axis and the support's up.
        down_axis: (3,) mean direction of gravity in the object frame (unit).
        com_height: mean height of the COM above the support's top (or the support
            frame's origin off the footprint), m.
        edge: whether these are edge poses (:func:`edge_mask`).
        mean_pose: {"position", "quat"} mean pose in the support frame.
        samples: rows of some placements of the mode.
    """

    index: int
    name: str
    count: int
    share: float
    mean_fitness: float
    robust_share: float
    tilt_deg: float
    down_axis: np.ndarray
    com_height: float
    edge: bool
    mean_pose: dict[str, Any]
    samples: np.ndarray

    def to_dict(self, placements: PlacementSet | None = None) -> dict[str, Any]:
        """JSON-ready (with the sample poses when ``placements`` is given)."""
        out = {
            "index": self.index,
            "name": self.name,
            "count": self.count,
            "share": self.share,
            "mean_fitness": self.mean_fitness,
            "robust_share": _float_or_none(self.robust_share),
            "tilt_deg": self.tilt_deg,
            "down_axis": _floats(self.down_axis),
            "com_height": self.com_height,
            "edge": self.edge,
            "mean_pose": self.mean_pose,
            "sample_rows": self.samples.tolist(),
        }
        if placements is not None:
            out["samples"] = placements.pose_dicts(self.samples)
        return out


@dataclass(frozen=True)
class PoseModes:
    """Clusters of the placements in pose space.

    Attributes:
        modes: the modes, largest first, the edge mode (if any) last.
        labels: (n,) mode index of each placement.
        tilt_deg: (n,) angle between the object's reference axis and the support's up.
        down: (n, 3) gravity direction in the object frame.
        com_height: (n,) COM height above the support top, m.
        edge: (n,) edge poses.
        reference_axis: (3,) the object-frame axis "upright" refers to.
    """

    modes: tuple[PoseMode, ...]
    labels: np.ndarray
    tilt_deg: np.ndarray
    down: np.ndarray
    com_height: np.ndarray
    edge: np.ndarray
    reference_axis: np.ndarray

    def names(self) -> list[str]:
        """The modes' names, in order."""
        return [m.name for m in self.modes]

    def to_dict(self, placements: PlacementSet | None = None) -> dict[str, Any]:
        """JSON-ready."""
        return {
            "reference_axis": _floats(self.reference_axis),
            "edge_poses": int(self.edge.sum()),
            "modes": [m.to_dict(placements) for m in self.modes],
        }


_AXIS_NAMES = ("+x", "-x", "+y", "-y", "+z", "-z")
_AXES = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)


def _axis_name(direction: np.ndarray) -> str:
    return _AXIS_NAMES[int(np.argmax(_AXES @ direction))]


def tilt_name(tilt_deg: float) -> str:
    """A human-readable name for the tilt of the object's reference axis from vertical.

    0–20° "upright", 70–110° "on its side", 160–180° "upside down", otherwise
    "tilted N°" (N rounded to 5°).
    """
    if tilt_deg < 20.0:
        return "upright"
    if tilt_deg > 160.0:
        return "upside down"
    if 70.0 <= tilt_deg <= 110.0:
        return "on its side"
    return f"tilted {round(tilt_deg / 5.0) * 5:.0f}°"


def _mode_name(is_edge: bool, tilt: np.ndarray, down: np.ndarray, axis: np.ndarray) -> str:
    """Name of a mode from its tilt and which object axis faces down."""
    if is_edge:
        return "edge (held by the support's edge)"
    name = tilt_name(float(np.mean(tilt)))
    if name in {"upright", "upside down"}:
        return name
    # Which side faces down, when the mode has one (the roll is concentrated).
    flat = down - (down @ axis)[:, None] * axis
    norms = np.linalg.norm(flat, axis=1)
    unit = flat[norms > 1e-6] / norms[norms > 1e-6, None]
    resultant = unit.mean(axis=0) if len(unit) else np.zeros(3)
    if np.linalg.norm(resultant) > 0.8:
        name += f", {_axis_name(resultant / np.linalg.norm(resultant))} down"
    return name


def placement_modes(
    placements: PlacementSet,
    scene: SceneGeometry,
    *,
    reference_axis: Sequence[float] = (0.0, 0.0, 1.0),
    tilt_bandwidth_deg: float = 4.0,
    roll_bandwidth_deg: float = 12.0,
    height_bandwidth: float = 0.03,
    detect_edges: bool | None = None,
    samples: int = 6,
    rng: np.random.Generator | None = None,
) -> PoseModes:
    """Cluster the placements by how the object rests.

    Edge poses (:func:`edge_mask`) form one mode of their own. The others are split
    in turn, each time at the minima of a 1-D kernel density (so the number of modes
    is found, not given):

    1. by the tilt of the object's reference axis (``reference_axis``, object frame;
       default +z, the up of a mesh modelled standing — YCB's convention) from the
       support's up: upright, tilted, on its side, upside down;
    2. within a tilt cluster away from vertical (20°–160°), by the roll: the direction
       of gravity around the reference axis (which side is down);
    3. by the height of the centre of mass above the support's top (relative to the
       object's size: ``height_bandwidth`` × its bounding-box diagonal), which separates
       e.g. resting in a bowl from resting on its rim.

    Yaw about the vertical and the position on the support are not split: a flat top
    is invariant to them.

    Args:
        placements: the placements.
        scene: their scene.
        reference_axis: object-frame axis that points up when the object is upright.
        tilt_bandwidth_deg: kernel of the tilt density, degrees.
        roll_bandwidth_deg: kernel of the roll density, degrees.
        height_bandwidth: kernel of the COM-height density, share of the diagonal.
            (The three kernels are for 500 placements or more and are widened by
            (500 / n)^(1/5) for fewer; a mode holds at least 8 placements.)
        detect_edges: see :func:`edge_mask`.
        samples: sample placements per mode.
        rng: draws the samples (default: ``np.random.default_rng(0)``).
    """
    rng = rng if rng is not None else np.random.default_rng(0)
    axis = np.asarray(reference_axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    n = len(placements)
    edge = edge_mask(placements, scene, detect=detect_edges)
    if n == 0:
        return PoseModes(
            (), np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 3)), np.zeros(0), edge, axis
        )
    rotation = placements.rotation
    down = rotation.inv().apply(-scene.up)  # gravity in the object frame
    tilt = np.degrees(np.arccos(np.clip(-(down @ axis), -1.0, 1.0)))
    com = com_in_support(placements, scene)
    top, over = scene.support_top(com)
    base = np.where(over, top, 0.0)
    com_height = scene.heights(com) - base
    # A basis orthogonal to the reference axis for the roll angle.
    helper = _AXES[int(np.argmin(np.abs(_AXES[::2] @ axis))) * 2]
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    roll = np.degrees(np.arctan2(down @ e2, down @ e1))
    groups: list[np.ndarray] = []
    normal = np.flatnonzero(~edge)
    if len(normal):
        widen = _small_sample_factor(len(normal))
        tilt_seg = _segment_1d(
            tilt[normal], 0.0, 180.0, tilt_bandwidth_deg * widen, min_count=_MIN_MODE_COUNT
        )
        for t in range(len(tilt_seg.bounds)):
            rows = normal[tilt_seg.labels == t]
            if len(rows) == 0:
                continue
            mean_tilt = float(np.mean(tilt[rows]))
            parts = [rows]
            if 20.0 <= mean_tilt <= 160.0:
                roll_seg = _segment_1d(
                    roll[rows],
                    -180.0,
                    180.0,
                    roll_bandwidth_deg * _small_sample_factor(len(rows)),
                    circular=True,
                    min_count=_MIN_MODE_COUNT,
                    prominence=0.25,
                    min_share=0.05,
                )
                parts = [rows[roll_seg.labels == r] for r in range(len(roll_seg.bounds))]
            for part in parts:
                if len(part) == 0:
                    continue
                h = com_height[part]
                span = float(np.ptp(h))
                bw = height_bandwidth * scene.object_diagonal * _small_sample_factor(len(part))
                if span <= 2 * bw:
                    groups.append(part)
                    continue
                h_seg = _segment_1d(
                    h,
                    float(h.min()) - bw,
                    float(h.max()) + bw,
                    bw,
                    prominence=0.1,
                    min_count=_MIN_MODE_COUNT,
                )
                groups += [part[h_seg.labels == k] for k in range(len(h_seg.bounds))]
    groups = [g for g in groups if len(g)]
    groups.sort(key=lambda g: -len(g))
    if edge.any():
        groups.append(np.flatnonzero(edge))
    labels = np.full(n, -1, dtype=np.int64)
    names: list[str] = []
    heights: list[float] = []
    for k, rows in enumerate(groups):
        labels[rows] = k
        heights.append(float(np.mean(com_height[rows])))
        names.append(_mode_name(bool(edge[rows[0]]), tilt[rows], down[rows], axis))
    # Disambiguate equal names by the COM height (e.g. in a bowl vs on its rim).
    final = list(names)
    for name in set(names):
        same = sorted((k for k, m in enumerate(names) if m == name), key=lambda k: heights[k])
        if len(same) > 1:
            for k in same:
                final[k] = f"{name} (COM at {100.0 * heights[k]:.1f} cm)"
    for k, name in enumerate(final):  # still equal (same height too): number them
        if final.count(name) > 1:
            final[k] = f"{name} [{k}]"
    modes: list[PoseMode] = []
    for k, rows in enumerate(groups):
        mean_down = down[rows].mean(axis=0)
        dr = placements.dr_ran[rows]
        modes.append(
            PoseMode(
                index=k,
                name=final[k],
                count=len(rows),
                share=len(rows) / n,
                mean_fitness=float(np.mean(placements.fitness[rows])),
                robust_share=float(np.mean(placements.robust[rows][dr])) if dr.any() else math.nan,
                tilt_deg=float(np.mean(tilt[rows])),
                down_axis=mean_down / max(float(np.linalg.norm(mean_down)), _EPS),
                com_height=heights[k],
                edge=bool(edge[rows[0]]),
                mean_pose=_mean_pose(placements, rows),
                samples=_sample_rows(rows, samples, rng),
            )
        )
    return PoseModes(tuple(modes), labels, tilt, down, com_height, edge, axis)


# --------------------------------------------------------------------------------------
# Perturbation-variance histogram (paper Fig. 6)
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class VarianceMode:
    """A peak of the log σ_DR density.

    Attributes:
        index: 0 = lowest σ_DR.
        lo, hi: log10 σ_DR bounds of the mode (cut at the density minima).
        peak: log10 σ_DR of the density peak.
        count: placements in the mode.
        robust_share: share of them labelled robust.
        mean_log_sigma: mean log10 σ_DR.
        mean_pose: {"position", "quat"} mean pose in the support frame.
        pose_modes: pose-mode name → placements of this variance mode in it.
        samples: rows of some placements of the mode.
    """

    index: int
    lo: float
    hi: float
    peak: float
    count: int
    robust_share: float
    mean_log_sigma: float
    mean_pose: dict[str, Any]
    pose_modes: dict[str, int]
    samples: np.ndarray

    def to_dict(self, placements: PlacementSet | None = None) -> dict[str, Any]:
        """JSON-ready (with the sample poses when ``placements`` is given)."""
        out = {
            "index": self.index,
            "log10_sigma_range": [self.lo, self.hi],
            "peak_log10_sigma": self.peak,
            "count": self.count,
            "robust_share": self.robust_share,
            "mean_log10_sigma": self.mean_log_sigma,
            "mean_pose": self.mean_pose,
            "pose_modes": self.pose_modes,
            "sample_rows": self.samples.tolist(),
        }
        if placements is not None:
            out["samples"] = placements.pose_dicts(self.samples)
        return out


@dataclass(frozen=True)
class VarianceHistogram:
    """Distribution of the mean DR variance σ_DR over placements, with its modes.

    Attributes:
        edges: (B + 1,) log10 σ_DR bin edges.
        counts: (B,) placements per bin.
        robust_counts: (B,) robust placements per bin.
        grid: (G,) log10 σ_DR where the density is given.
        density: (G,) kernel density, scaled to placements per bin width.
        bandwidth: kernel standard deviation, decades.
        sigma_robust: σ^DR threshold of the robust label (m² + rad²), or NaN.
        modes: the modes, by increasing σ_DR.
        labels: (n,) variance mode of each placement (-1: no DR).
        placements: placements with a DR result.
        method: how the modes were found.
    """

    edges: np.ndarray
    counts: np.ndarray
    robust_counts: np.ndarray
    grid: np.ndarray
    density: np.ndarray
    bandwidth: float
    sigma_robust: float
    modes: tuple[VarianceMode, ...]
    labels: np.ndarray
    placements: int
    method: str = "kde-peaks"

    def to_dict(self, placements: PlacementSet | None = None) -> dict[str, Any]:
        """JSON-ready."""
        return {
            "method": self.method,
            "bandwidth_decades": self.bandwidth,
            "placements": self.placements,
            "sigma_robust": _float_or_none(self.sigma_robust),
            "log10_sigma_edges": _floats(self.edges),
            "counts": self.counts.tolist(),
            "robust_counts": self.robust_counts.tolist(),
            "density_grid": _floats(self.grid),
            "density": _floats(self.density),
            "modes": [m.to_dict(placements) for m in self.modes],
        }


def variance_histogram(
    placements: PlacementSet,
    *,
    pose_modes: PoseModes | None = None,
    bins: int = 60,
    bandwidth: float = DEFAULT_SIGMA_BANDWIDTH,
    prominence: float = 0.05,
    min_share: float = 0.02,
    sigma_robust: float = math.nan,
    samples: int = 6,
    rng: np.random.Generator | None = None,
) -> VarianceHistogram:
    """Histogram of log10 σ_DR and its modes: the peaks of a kernel density.

    Modes are the peaks of a Gaussian kernel density of log10 σ_DR (``bandwidth``
    decades) with a prominence of at least ``prominence`` × the highest peak, cut at
    the density minima between them; a mode holding less than ``min_share`` of the
    placements is merged into its neighbour. Kernel-density peaks rather than a
    Gaussian mixture chosen by BIC: the modes of σ_DR are skewed (a long tail of
    placements that DR barely moves), which a mixture fits with extra components, so
    BIC over-counts them; peaks of a density are what a reader sees on the histogram,
    and they need no assumption about the modes' shape.

    Args:
        placements: the placements (pooled over seeds with :func:`load_placements`).
        pose_modes: to report which pose modes each variance mode holds.
        bins: histogram bins over the data's range (whole decades).
        bandwidth: kernel standard deviation, decades, for 500 placements or more
            (widened by (500 / n)^(1/5) for fewer).
        prominence: smallest peak prominence, share of the highest density.
        min_share: smallest mode, share of the placements (and at least 8).
        sigma_robust: the σ^DR threshold to report.
        samples: sample placements per mode.
        rng: draws the samples (default: ``np.random.default_rng(0)``).
    """
    rng = rng if rng is not None else np.random.default_rng(0)
    sigma = placements.dr_variance_mean
    ok = placements.dr_ran & np.isfinite(sigma) & (sigma > 0)
    rows_ok = np.flatnonzero(ok)
    labels = np.full(len(placements), -1, dtype=np.int64)
    if len(rows_ok) == 0:
        empty = np.zeros(0)
        return VarianceHistogram(
            np.zeros(1),
            empty.astype(int),
            empty.astype(int),
            empty,
            empty,
            bandwidth,
            sigma_robust,
            (),
            labels,
            0,
        )
    logs = np.log10(sigma[rows_ok])
    lo, hi = math.floor(logs.min()), math.ceil(logs.max())
    hi = max(hi, lo + 1)
    edges = np.linspace(lo, hi, bins + 1)
    counts, _ = np.histogram(logs, bins=edges)
    robust_counts, _ = np.histogram(logs[placements.robust[rows_ok]], bins=edges)
    bandwidth = bandwidth * _small_sample_factor(len(logs))
    pad = 3 * bandwidth
    seg = _segment_1d(
        logs,
        lo - pad,
        hi + pad,
        bandwidth,
        prominence=prominence,
        min_share=min_share,
        min_count=_MIN_MODE_COUNT,
    )
    labels[rows_ok] = seg.labels
    scale = (edges[1] - edges[0]) / (seg.grid[1] - seg.grid[0])
    modes: list[VarianceMode] = []
    for k, (a, b) in enumerate(seg.bounds):
        rows = rows_ok[seg.labels == k]
        if len(rows) == 0:
            continue
        names: dict[str, int] = {}
        if pose_modes is not None:
            for lab in pose_modes.labels[rows]:
                key = pose_modes.modes[lab].name if lab >= 0 else "unassigned"
                names[key] = names.get(key, 0) + 1
        modes.append(
            VarianceMode(
                index=len(modes),
                lo=float(a) if k > 0 else float(lo),
                hi=float(b) if k < len(seg.bounds) - 1 else float(hi),
                peak=seg.peaks[k]
                if k < len(seg.peaks)
                else float(np.median(np.log10(sigma[rows]))),
                count=len(rows),
                robust_share=float(np.mean(placements.robust[rows])),
                mean_log_sigma=float(np.mean(np.log10(sigma[rows]))),
                mean_pose=_mean_pose(placements, rows),
                pose_modes=dict(sorted(names.items(), key=lambda kv: -kv[1])),
                samples=_sample_rows(rows, samples, rng),
            )
        )
    return VarianceHistogram(
        edges=edges,
        counts=counts,
        robust_counts=robust_counts,
        grid=seg.grid,
        density=seg.density * scale,
        bandwidth=bandwidth,
        sigma_robust=sigma_robust,
        modes=tuple(modes),
        labels=labels,
        placements=len(rows_ok),
    )


# --------------------------------------------------------------------------------------
# Coverage curve (paper Fig. 7)
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CoverageCurve:
    """Coverage of the fixed measurement archive against evaluations.

    Attributes:
        label: method and seed, for a legend.
        method: the search method.
        evaluations: (k,) evaluation counts (1-based, increasing, the last is all).
        coverage: (k,) share of the archive's cells holding a success after that many.
        cells: cells of the measurement archive.
        filled: cells filled at the end.
        total_evaluations: evaluations of the job.
    """

    label: str
    method: str
    evaluations: np.ndarray
    coverage: np.ndarray
    cells: int
    filled: int
    total_evaluations: int

    @property
    def final(self) -> float:
        """Coverage after the last evaluation."""
        return self.filled / self.cells if self.cells else 0.0

    def at(self, evaluations: int) -> float:
        """Coverage after ``evaluations`` evaluations (step interpolation)."""
        i = int(np.searchsorted(self.evaluations, evaluations, side="right")) - 1
        return float(self.coverage[i]) if i >= 0 else 0.0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {
            "label": self.label,
            "method": self.method,
            "cells": self.cells,
            "filled": self.filled,
            "final": self.final,
            "total_evaluations": self.total_evaluations,
            "evaluations": self.evaluations.tolist(),
            "coverage": _floats(self.coverage),
        }


def coverage_curve(dataset_dir: str | Path, *, points: int = 500) -> CoverageCurve:
    """Coverage against evaluations from ``evaluations.parquet``.

    A cell of the scenario's fixed measurement archive is covered from the first
    successful evaluation whose final pose falls in it (DESIGN.md §5); every
    evaluation counts, whatever its status.

    Args:
        dataset_dir: the dataset folder.
        points: at most this many points (evenly spaced in evaluations, the last one
            always included).

    Raises:
        AnalysisError: no ``evaluations.parquet``, or no measure resolution recorded.
    """
    path = data_file(dataset_dir, EVALUATIONS_FILE)
    if not path.is_file():
        raise AnalysisError(f"{dataset_dir}: no {EVALUATIONS_FILE}")
    meta = read_metadata(dataset_dir)
    resolution = meta.get("scenario", {}).get("measure_resolution")
    if not resolution:
        raise AnalysisError(f"{dataset_dir}: the metadata has no scenario.measure_resolution")
    cells = int(np.prod(resolution))
    table = pq.read_table(path, columns=["eval_index", "cell", "status"])
    order = np.argsort(_column(table, "eval_index", np.int64, -1), kind="stable")
    cell = _column(table, "cell", np.int64, -1)[order]
    success = np.asarray(table.column("status").to_numpy(zero_copy_only=False) == "success")[order]
    n = len(cell)
    new = np.zeros(n, dtype=bool)
    rows = np.flatnonzero(success & (cell >= 0))
    if len(rows):
        _, first = np.unique(cell[rows], return_index=True)
        new[rows[first]] = True
    filled = np.cumsum(new)
    steps = (
        np.unique(np.linspace(1, n, min(points, n)).round().astype(np.int64))
        if n
        else np.zeros(0, np.int64)
    )
    method = str(meta.get("method", "?"))
    return CoverageCurve(
        label=f"{method} seed {meta.get('seed', '?')}",
        method=method,
        evaluations=steps,
        coverage=filled[steps - 1] / cells if n else np.zeros(0),
        cells=cells,
        filled=int(filled[-1]) if n else 0,
        total_evaluations=n,
    )


# --------------------------------------------------------------------------------------
# All of it
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DatasetAnalysis:
    """Every analysis of one dataset (and the datasets pooled with it).

    Attributes:
        dataset_dir: the dataset.
        metadata: its metadata.
        scene: its scene.
        placements: its placements (pooled with ``pooled`` datasets for the histogram).
        pooled: the datasets whose placements were pooled with it.
        edge: (n,) edge poses among ``placements``.
        heatmap: contact heatmap (of the non-edge placements when ``exclude_edges``).
        pose_modes: placement modes.
        histogram: DR-variance histogram and its modes.
        coverage: coverage curve of the dataset.
        references: coverage curves of reference datasets (random sampling).
        params: the options used.
    """

    dataset_dir: Path
    metadata: dict[str, Any]
    scene: SceneGeometry
    placements: PlacementSet
    pooled: tuple[str, ...]
    edge: np.ndarray
    heatmap: Heatmap
    pose_modes: PoseModes
    histogram: VarianceHistogram
    coverage: CoverageCurve
    references: tuple[CoverageCurve, ...]
    params: dict[str, Any]

    def statistics(self) -> dict[str, Any]:
        """Counts of the placements: total, robust, edge, by dataset."""
        p = self.placements
        dr = p.dr_ran
        return {
            "placements": len(p),
            "datasets": len(p.sources),
            "with_dr": int(dr.sum()),
            "robust": int((p.robust & dr).sum()),
            "robust_share": float(p.robust[dr].mean()) if dr.any() else None,
            "edge_poses": int(self.edge.sum()),
            "edge_robust": int((self.edge & p.robust & dr).sum()),
            "frame_off_footprint": int((~self.scene.support_top(p.position)[1]).sum()),
            "fitness_median": float(np.median(p.fitness)) if len(p) else None,
            "dr_variance_median": float(np.nanmedian(p.dr_variance_mean)) if dr.any() else None,
        }

    def to_dict(self) -> dict[str, Any]:
        """Every number of the analysis, JSON-ready."""
        return {
            "dataset": str(self.dataset_dir),
            "scenario": self.scene.name,
            "pooled": list(self.pooled),
            "params": self.params,
            "statistics": self.statistics(),
            "coverage": self.coverage.to_dict(),
            "coverage_references": [c.to_dict() for c in self.references],
            "heatmap": self.heatmap.to_dict(),
            "pose_modes": self.pose_modes.to_dict(self.placements),
            "variance_histogram": self.histogram.to_dict(self.placements),
        }


def analyse_dataset(
    dataset_dir: str | Path,
    *,
    pooled: Sequence[str | Path] = (),
    references: Sequence[str | Path] = (),
    mesh_dir: Path | None = None,
    cache_dir: Path | None = None,
    scenario: ScenarioSpec | None = None,
    exclude_edges: bool = False,
    robust_only_heatmap: bool = False,
    detect_edges: bool | None = None,
    seed: int = 0,
) -> DatasetAnalysis:
    """Run every analysis on a dataset.

    Args:
        dataset_dir: the dataset folder.
        pooled: other datasets of the same scenario (other seeds) whose placements
            join this one's for the DR-variance histogram.
        references: datasets whose coverage curves are drawn for reference (a
            ``rand_sample`` run of the same scenario).
        mesh_dir: uploaded-mesh store (``mesh_id`` scenarios).
        cache_dir: convex-decomposition cache.
        scenario: the scenario, when the dataset does not record it (see :func:`scenario_of`).
        exclude_edges: leave edge poses out of the heatmap and the histogram.
        robust_only_heatmap: the heatmap of the robust placements only.
        detect_edges: see :func:`edge_mask`.
        seed: seeds the choice of sample placements.

    Raises:
        AnalysisError: a folder is not a dataset, or the scenario cannot be found.
        MeshError: a mesh cannot be loaded.
    """
    dataset_dir = Path(dataset_dir)
    meta = read_metadata(dataset_dir)
    scene = scene_geometry(dataset_dir, mesh_dir=mesh_dir, cache_dir=cache_dir, scenario=scenario)
    own = load_placements(dataset_dir)
    everything = load_placements([dataset_dir, *pooled]) if pooled else own
    rng_modes, rng_hist = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
    edge = edge_mask(own, scene, detect=detect_edges)
    modes = placement_modes(own, scene, detect_edges=detect_edges, rng=rng_modes)
    heat_rows = ~edge if exclude_edges else np.ones(len(own), dtype=bool)
    if robust_only_heatmap:
        heat_rows &= own.robust
    offset = float(meta.get("search", {}).get("f_min", DEFAULT_FITNESS_OFFSET))
    heatmap = contact_heatmap(own.subset(heat_rows), scene, fitness_offset=offset)
    hist_set = everything
    hist_modes = (
        modes if not pooled else placement_modes(everything, scene, detect_edges=detect_edges)
    )
    if exclude_edges:
        keep = ~edge_mask(everything, scene, detect=detect_edges)
        hist_set = everything.subset(keep)
        hist_modes = placement_modes(hist_set, scene, detect_edges=detect_edges)
    histogram = variance_histogram(
        hist_set,
        pose_modes=hist_modes,
        sigma_robust=float(meta.get("dr", {}).get("sigma_robust", math.nan)),
        rng=rng_hist,
    )
    return DatasetAnalysis(
        dataset_dir=dataset_dir,
        metadata=meta,
        scene=scene,
        placements=own,
        pooled=tuple(str(p) for p in pooled),
        edge=edge,
        heatmap=heatmap,
        pose_modes=modes,
        histogram=histogram,
        coverage=coverage_curve(dataset_dir),
        references=tuple(coverage_curve(r) for r in references),
        params={
            "exclude_edges": exclude_edges,
            "robust_only_heatmap": robust_only_heatmap,
            "detect_edges": detect_edges,
            "seed": seed,
            "fitness_offset": offset,
        },
    )


def write_analysis(analysis: DatasetAnalysis, out_dir: str | Path) -> dict[str, Path]:
    """Write the analysis: ``analysis.json`` and the heatmap files.

    Returns:
        ``{"json": …, "parquet": …, "ply": …, "glb": …}``.
    """
    out = Path(out_dir)
    paths = write_heatmap(analysis.heatmap, out)
    paths["json"] = out / "analysis.json"
    text = json.dumps(analysis.to_dict(), indent=1, allow_nan=False)
    write_atomic(paths["json"], (text.encode("utf-8"),))
    return paths


def _floats(values: np.ndarray) -> list[float | None]:
    return [_float_or_none(v) for v in np.asarray(values, dtype=np.float64).ravel()]


def _float_or_none(value: float) -> float | None:
    v = float(value)
    return v if math.isfinite(v) else None
