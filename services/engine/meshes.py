"""Mesh loading, validation, convex decomposition and mass properties.

Every mesh is identified by the sha256 of its source bytes. A dynamic object becomes
a set of convex hulls (given, or computed once with CoACD and cached by that hash)
plus mass properties from its geometry; a static support keeps its exact triangles.
"""

from __future__ import annotations

import hashlib
import io
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from placeit.engine.atomic_files import write_atomic

logger = logging.getLogger(__name__)

MAX_FACES = 500_000
MAX_VERTICES = 1_000_000
MIN_EXTENT_M = 1e-3
MIN_THICKNESS_M = 1e-4
MAX_EXTENT_M = 5.0
MAX_HULLS = 256
#: Convex parts of a simulated object at most: PyBullet's createCollisionShapeArray
#: keeps only its first 16 shapes (MAX_COMPOUND_COLLISION_SHAPES) without a word.
MAX_OBJECT_HULLS = 16
#: Vertices per simulated convex hull at most (see :func:`simplify_hull`).
MAX_HULL_VERTICES = 64

#: Seconds a convex decomposition (CoACD) may take unless told otherwise; the
#: environment variable ``PLACEIT_DECOMPOSITION_TIMEOUT_S`` changes it
#: (:func:`placeit.engine.library.default_decomposition_timeout_s`).
DEFAULT_DECOMPOSITION_TIMEOUT_S = 600.0

#: File types the loader accepts (trimesh names).
MESH_FILE_TYPES = ("obj", "stl", "ply", "off", "glb", "gltf")


class MeshError(ValueError):
    """A mesh that cannot be used, with a message that says how to fix it."""


class DecompositionTimeoutError(MeshError):
    """A convex decomposition that did not finish within its time limit."""


@dataclass(frozen=True)
class MeshReport:
    """What validation found about a mesh (all lengths in m, volume in m³)."""

    sha256: str
    vertices: int
    faces: int
    watertight: bool
    volume: float | None
    bounds: tuple[tuple[float, float, float], tuple[float, float, float]]
    extents: tuple[float, float, float]
    warnings: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, object]:
        """A JSON-ready dict."""
        return {
            "sha256": self.sha256,
            "vertices": self.vertices,
            "faces": self.faces,
            "watertight": self.watertight,
            "volume": self.volume,
            "bounds": [list(self.bounds[0]), list(self.bounds[1])],
            "extents": list(self.extents),
            "warnings": list(self.warnings),
        }


def sha256_bytes(data: bytes) -> str:
    """Hex sha256 of ``data``."""
    return hashlib.sha256(data).hexdigest()


def load_mesh_bytes(data: bytes, file_type: str) -> trimesh.Trimesh:
    """Parse a mesh from bytes without touching the file system.

    Args:
        data: the file's bytes.
        file_type: one of :data:`MESH_FILE_TYPES`.

    Returns:
        One triangle mesh (a scene's geometries are concatenated).

    Raises:
        MeshError: unknown type, unparsable bytes, or no triangles.
    """
    file_type = file_type.lower().lstrip(".")
    if file_type not in MESH_FILE_TYPES:
        raise MeshError(
            f"unsupported mesh type {file_type!r}; use one of {', '.join(MESH_FILE_TYPES)}"
        )
    if not data:
        raise MeshError("the mesh file is empty")
    try:
        # A resolver-free load: an OBJ's mtllib or a glTF's external uri cannot read disk.
        loaded = trimesh.load(
            io.BytesIO(data),
            file_type=file_type,
            resolver=None,
            force="mesh",
            process=False,
            skip_materials=True,
        )
    except Exception as exc:  # trimesh raises many types for bad bytes
        raise MeshError(f"could not parse the {file_type} data: {exc}") from exc
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise MeshError(f"the {file_type} data holds no triangles")
    if not np.all(np.isfinite(loaded.vertices)):
        raise MeshError("mesh has non-finite (NaN or infinite) vertex coordinates")
    loaded.process()
    if len(loaded.faces) == 0:
        raise MeshError(f"the {file_type} data holds only degenerate triangles")
    return loaded


def load_mesh_file(path: str | Path) -> tuple[trimesh.Trimesh, str]:
    """Load a mesh file; return the mesh and the sha256 of the file's bytes.

    Raises:
        MeshError: missing file, unsupported type or unparsable data.
    """
    path = Path(path)
    if not path.is_file():
        raise MeshError(f"mesh file not found: {path}")
    data = path.read_bytes()
    return load_mesh_bytes(data, path.suffix), sha256_bytes(data)


def validate_mesh(mesh: trimesh.Trimesh, sha256: str, *, scale: float = 1.0) -> MeshReport:
    """Check that a mesh (after ``scale``) is usable in simulation.

    Raises:
        MeshError: non-finite vertices, too many faces, degenerate (flat or tiny) or
            implausibly large geometry (a hint about millimetres is given).
    """
    vertices = np.asarray(mesh.vertices, dtype=np.float64) * scale
    if len(mesh.faces) > MAX_FACES or len(vertices) > MAX_VERTICES:
        raise MeshError(
            f"mesh has {len(mesh.faces)} faces / {len(vertices)} vertices; the limits are "
            f"{MAX_FACES} / {MAX_VERTICES}: simplify it (e.g. quadric decimation) first"
        )
    if not np.all(np.isfinite(vertices)):
        raise MeshError("mesh has non-finite (NaN or infinite) vertex coordinates")
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    extents = hi - lo
    if float(extents.max()) > MAX_EXTENT_M:
        raise MeshError(
            f"mesh is {extents.max():.3g} m across (limit {MAX_EXTENT_M} m). If it is in "
            "millimetres, set scale: 0.001"
        )
    if float(extents.min()) < MIN_THICKNESS_M:
        raise MeshError(
            f"mesh is flat: its extents are {np.round(extents, 6).tolist()} m. Give a solid "
            "(for a ground plane, a thin box)"
        )
    if float(np.sort(extents)[1]) < MIN_EXTENT_M:
        raise MeshError(
            f"mesh is degenerate: its extents are {np.round(extents, 6).tolist()} m; a "
            f"placeable body needs at least {MIN_EXTENT_M * 1000:.0f} mm in two directions"
        )
    warnings: list[str] = []
    watertight = bool(mesh.is_watertight)
    volume: float | None = None
    if watertight:
        volume = float(abs(mesh.volume)) * scale**3
        if volume < MIN_EXTENT_M**3:
            raise MeshError(f"mesh encloses a volume of {volume:.3g} m³: it is flat or empty")
    else:
        warnings.append(
            "mesh is not watertight: mass properties come from its convex decomposition "
            "(slow, and renders show its holes); repair it with `placeit mesh repair FILE` "
            "or `repair: true` on its mesh in the scenario"
        )
    if float(np.sort(extents)[0]) < MIN_EXTENT_M:
        warnings.append("mesh is thinner than 1 mm in one direction; collisions may tunnel")
    return MeshReport(
        sha256=sha256,
        vertices=len(vertices),
        faces=len(mesh.faces),
        watertight=watertight,
        volume=volume,
        bounds=(tuple(lo.tolist()), tuple(hi.tolist())),  # type: ignore[arg-type]
        extents=tuple(extents.tolist()),  # type: ignore[arg-type]
        warnings=tuple(warnings),
    )


def convex_decomposition(
    mesh: trimesh.Trimesh,
    sha256: str,
    cache_dir: Path | None,
    *,
    threshold: float = 0.05,
    max_hulls: int = 32,
    seed: int = 0,
    timeout_s: float = DEFAULT_DECOMPOSITION_TIMEOUT_S,
) -> list[trimesh.Trimesh]:
    """Split a mesh into convex hulls with CoACD, cached by the mesh's sha256.

    CoACD runs in a child process killed after ``timeout_s``
    (:mod:`placeit.engine.coacd_process`); a cached decomposition takes no time.

    Args:
        mesh: the unscaled mesh.
        sha256: the mesh's identity (cache key, with the parameters).
        cache_dir: folder for ``<sha256>-<params>.npz``; ``None`` disables caching.
        threshold: CoACD concavity threshold (smaller: more, tighter hulls).
        max_hulls: upper bound on the number of hulls.
        seed: CoACD's seed (deterministic decomposition).
        timeout_s: wall-clock limit of a decomposition that is not cached, s.

    Returns:
        Convex hull meshes in the mesh's frame.

    Raises:
        DecompositionTimeoutError: CoACD did not finish in ``timeout_s`` (nothing is cached).
        MeshError: CoACD failed.
    """
    key = f"{sha256}-coacd-{threshold:g}-{max_hulls}-{seed}.npz"
    path = cache_dir / key if cache_dir is not None else None
    if path is not None and path.is_file():
        with np.load(path) as data:
            count = int(data["count"])
            return [
                trimesh.Trimesh(data[f"v{i}"], data[f"f{i}"], process=False) for i in range(count)
            ]
    from placeit.engine.coacd_process import run_coacd_limited  # it imports this module

    parts = run_coacd_limited(
        np.asarray(mesh.vertices),
        np.asarray(mesh.faces),
        threshold=threshold,
        max_hulls=max_hulls,
        seed=seed,
        timeout_s=timeout_s,
    )
    hulls = [trimesh.Trimesh(v, f, process=True).convex_hull for v, f in parts]
    logger.info(
        "convex decomposition", extra={"action": "coacd", "sha256": sha256, "hulls": len(hulls)}
    )
    if path is not None:
        _cache_hulls(path, hulls)
    return hulls


def _cache_hulls(path: Path, hulls: list[trimesh.Trimesh]) -> None:
    """Store ``hulls`` at ``path``; a cache that cannot be written is skipped.

    :func:`write_atomic` gives each writer its own temporary file, so processes
    decomposing one mesh at once never write into each other's.
    """
    arrays: dict[str, np.ndarray] = {"count": np.array(len(hulls))}
    for i, h in enumerate(hulls):
        arrays[f"v{i}"] = np.asarray(h.vertices)
        arrays[f"f{i}"] = np.asarray(h.faces)
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    try:
        write_atomic(path, (buffer.getvalue(),))
    except OSError as exc:
        logger.warning(
            "convex decomposition not cached: %s",
            exc,
            extra={"action": "coacd_cache_skipped", "path": str(path)},
        )


@dataclass(frozen=True)
class MassProperties:
    """Rigid-body mass properties in the mesh frame.

    Attributes:
        mass: kg.
        com: (3,) centre of mass, m.
        principal_quat: (4,) x, y, z, w rotation of the principal axes in the mesh frame.
        principal_inertia: (3,) principal moments of inertia about the COM, kg·m².
    """

    mass: float
    com: np.ndarray
    principal_quat: np.ndarray
    principal_inertia: np.ndarray


def mass_properties(solid: trimesh.Trimesh, mass: float) -> MassProperties:
    """Mass properties of a uniform-density solid scaled to ``mass`` (kg).

    Raises:
        MeshError: the solid has no positive volume.
    """
    volume = float(solid.volume)
    if not np.isfinite(volume) or volume <= 0:
        raise MeshError("cannot compute inertia: the collision solid has no positive volume")
    density = mass / volume
    inertia = np.asarray(solid.moment_inertia, dtype=np.float64) * density
    inertia = 0.5 * (inertia + inertia.T)
    moments, axes = np.linalg.eigh(inertia)
    if np.linalg.det(axes) < 0:
        axes[:, 0] *= -1.0
    quat = Rotation.from_matrix(axes).as_quat()
    if quat[3] < 0:
        quat = -quat
    return MassProperties(
        mass=mass,
        com=np.asarray(solid.center_mass, dtype=np.float64),
        principal_quat=quat,
        principal_inertia=np.maximum(moments, 1e-12),
    )


def simplify_hull(hull: trimesh.Trimesh, max_vertices: int) -> trimesh.Trimesh:
    """A convex hull of at most ``max_vertices`` of ``hull``'s vertices.

    Vertices are chosen by farthest-point sampling (deterministic: it starts from
    the vertex farthest from the centroid), which keeps the extremes, so the result
    is inscribed in ``hull`` and deviates from it by the sagitta between samples
    (sub-millimetre for the hulls of hand-sized objects at 64 vertices). Bullet's
    convex collision cost grows with the vertex count; CoACD hulls often have
    hundreds.
    """
    vertices = np.asarray(hull.vertices, dtype=np.float64)
    if len(vertices) <= max_vertices:
        return hull
    chosen = [int(np.argmax(np.linalg.norm(vertices - vertices.mean(axis=0), axis=1)))]
    distance = np.linalg.norm(vertices - vertices[chosen[0]], axis=1)
    for _ in range(max_vertices - 1):
        nxt = int(np.argmax(distance))
        chosen.append(nxt)
        distance = np.minimum(distance, np.linalg.norm(vertices - vertices[nxt], axis=1))
    return trimesh.Trimesh(vertices[chosen], process=True).convex_hull


def union_of_hulls(hulls: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    """The solid union of convex hulls (manifold3d), for mass properties."""
    if len(hulls) == 1:
        return hulls[0]
    return trimesh.boolean.union(hulls, engine="manifold")


@dataclass(frozen=True)
class BodyGeometry:
    """Everything the simulator needs about one mesh, after scale.

    Attributes:
        name: display name.
        sha256: identity of the source mesh bytes (or of the generator and parameters).
        mesh: the full surface in the mesh frame, m.
        hulls: convex pieces in the mesh frame, m (dynamic objects).
        report: validation report.
        source: human-readable source (``builtin:mug``, ``file:…``).
    """

    name: str
    sha256: str
    mesh: trimesh.Trimesh
    hulls: tuple[trimesh.Trimesh, ...]
    report: MeshReport
    source: str
    licence: str = ""
    defaults: dict[str, object] = field(default_factory=dict)

    @property
    def is_convex(self) -> bool:
        """Whether the full mesh is (numerically) its own convex hull."""
        return is_convex_solid(self.mesh)


def is_convex_solid(mesh: trimesh.Trimesh) -> bool:
    """A closed mesh whose volume equals its convex hull's (within 0.1 %)."""
    if not mesh.is_watertight or float(mesh.volume) <= 0:
        return False
    return abs(float(mesh.volume) / float(mesh.convex_hull.volume) - 1.0) < 1e-3


def scaled(mesh: trimesh.Trimesh, scale: float) -> trimesh.Trimesh:
    """A copy of ``mesh`` uniformly scaled about its frame origin."""
    out = mesh.copy()
    if scale != 1.0:
        out.apply_scale(scale)
    return out
