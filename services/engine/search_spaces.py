"""Search spaces: genome θ ∈ [-1, 1]^d → initial pose of the object (paper §IV).

A space maps a batch of genomes (n, d) to initial poses of the *object frame* in the
*support frame* (docs/design.md §3): positions (n, 3), m, and quaternions (n, 4)
``x, y, z, w`` with ``w ≥ 0``. Every map is a deterministic pure function of the
genome — QD methods mutate genomes, so all randomness comes from the genes — and every
discrete choice (a triangle, a correspondence) is made from one gene by a fixed rule.

- :class:`NaiveSpace` (``naive``): position and orientation directly controlled.
- :class:`ContactSpace` (``contact``): in a cone around a support triangle's normal.
- :class:`FaceAlignmentSpace` (``face_alignment``): an object face laid on a support face.
- :class:`PcaAlignmentSpace` (``pca_alignment``): principal axes aligned, then perturbed.

Build them from a :class:`SpaceGeometry` (:func:`space_geometry` reads one from an
:class:`~placeit.engine.evaluator.Evaluator`) with :func:`make_search_space`.

Example:
    >>> with Evaluator.from_spec(builtin_scenario("peg-in-hole")) as ev:
    ...     space = make_search_space("pca_alignment", space_geometry(ev))
    ...     results = ev.evaluate(genomes, space)   # (n, space.genome_dim) in [-1, 1]
"""

from __future__ import annotations

import itertools
import logging
import math
from dataclasses import dataclass, field
from enum import StrEnum
from typing import TYPE_CHECKING, Literal, Protocol, TypeVar

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from placeit.engine.body import canonical_quat, rotate
from placeit.schemas.search import SearchParams, SearchSpaceName

if TYPE_CHECKING:
    from placeit.engine.evaluator import Evaluator

__all__ = [
    "PCA_OFFSET_SHARE",
    "ContactSpace",
    "FaceAlignmentSpace",
    "NaiveSpace",
    "PcaAlignmentSpace",
    "SearchSpace",
    "SpaceGeometry",
    "check_genomes",
    "make_search_space",
    "space_geometry",
    "surface_principal_axes",
]

logger = logging.getLogger(__name__)


class SearchSpace(Protocol):
    """Maps genomes to initial poses (object frame in the support frame)."""

    name: str
    genome_dim: int

    def initial_poses(self, genomes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(n, genome_dim) genomes in [-1, 1] → positions (n, 3), m, and quats (n, 4)."""
        ...


_E = TypeVar("_E", bound=StrEnum)


def named(kind: type[_E], name: _E | str, what: str) -> _E:
    """The member of the string enum ``kind`` called ``name``.

    Raises:
        ValueError: unknown name (the message names ``what`` and lists the valid ones).
    """
    try:
        return kind(name)
    except ValueError:
        valid = ", ".join(s.value for s in kind)
        raise ValueError(f"unknown {what} {name!r}; valid names are: {valid}") from None


def check_genomes(genomes: np.ndarray, genome_dim: int) -> np.ndarray:
    """Validate a genome batch: (n, genome_dim), finite, within [-1, 1] (tolerance 1e-9)."""
    g = np.atleast_2d(np.asarray(genomes, dtype=np.float64))
    if g.ndim != 2 or g.shape[1] != genome_dim:
        raise ValueError(f"genomes must have shape (n, {genome_dim}); got {g.shape}")
    if not np.all(np.isfinite(g)) or np.any(np.abs(g) > 1.0 + 1e-9):
        raise ValueError("genomes must be finite and within [-1, 1]")
    return np.clip(g, -1.0, 1.0)


class NaiveSpace:
    """docs/design.md §4: position and orientation directly controlled by the genome.

    θ[0:3] places the object's centre of mass uniformly in ``box`` (the support's box
    grown by the object's radius); θ[3:6] · π is the object's orientation as a
    rotation vector.

    Args:
        box: (2, 3) lower/upper corners in the support frame, m.
        com: (3,) the object's centre of mass in its own frame, m.
    """

    name = "naive"
    genome_dim = 6

    def __init__(self, box: np.ndarray, com: np.ndarray) -> None:
        self.box = np.asarray(box, dtype=np.float64)
        self.com = np.asarray(com, dtype=np.float64)

    def initial_poses(self, genomes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """See :class:`SearchSpace`."""
        g = check_genomes(genomes, self.genome_dim)
        lo, hi = self.box
        com_pos = lo + (g[:, :3] + 1.0) * 0.5 * (hi - lo)
        rotation = Rotation.from_rotvec(g[:, 3:6] * np.pi)
        position = com_pos - rotate(rotation, self.com)
        return position, canonical_quat(rotation.as_quat())


# -- the prior-based spaces (paper §IV "Compared methods") --------------------------

_UP_TOLERANCE = 1e-6  # a support face "faces up" when n · up exceeds this

#: ``SearchParams.pca_offset`` → the share of the support's smaller horizontal
#: half-extent that the PCA prior's COM offset may reach, per horizontal axis.
PCA_OFFSET_SHARE: dict[str, float] = {"capped": 0.1, "paper": 1.0}
_DEGENERATE_EIGEN = 1e-6  # relative gap under which principal moments are equal


@dataclass(frozen=True, eq=False)
class SpaceGeometry:
    """What a search space needs to know about the scene, in the frames of docs/design.md §3.

    Attributes:
        object_mesh: the object's surface in the object frame, m.
        object_com: (3,) the object's centre of mass in the object frame, m.
        object_radius: largest distance from the COM to the collision geometry, m.
        support_mesh: the support's surface in the support frame, m.
        box: (2, 3) the support's AABB grown by ``object_radius`` (support frame, m).
        naive_box: (2, 3) where the naive space releases the COM (support frame, m);
            ``None`` is ``box`` with its top raised by one ``object_radius`` (the
            evaluator's ``release_box`` with the default ``release_height`` of 1).
        up: (3,) the world's up direction (against gravity) in the support frame,
            normalised on construction; +z when the support pose is identity.
    """

    object_mesh: trimesh.Trimesh
    object_com: np.ndarray
    object_radius: float
    support_mesh: trimesh.Trimesh
    box: np.ndarray
    naive_box: np.ndarray | None = None
    up: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))

    def __post_init__(self) -> None:
        com = np.asarray(self.object_com, dtype=np.float64)
        if com.shape != (3,) or not np.all(np.isfinite(com)):
            raise ValueError(f"object_com must be a finite (3,) vector; got shape {com.shape}")
        radius = float(self.object_radius)
        if not np.isfinite(radius) or radius <= 0.0:
            raise ValueError(
                f"object_radius must be a positive distance in m; got {self.object_radius} "
                "(use Simulation.frames.radius)"
            )
        box = _check_box("box", self.box)
        naive_box = None if self.naive_box is None else _check_box("naive_box", self.naive_box)
        up = np.asarray(self.up, dtype=np.float64)
        norm = float(np.linalg.norm(up)) if up.shape == (3,) else 0.0
        if not np.isfinite(norm) or norm < 1e-12:
            raise ValueError(
                f"up must be a non-zero (3,) vector (world +z in the support frame); got {up}"
            )
        for name, mesh in (("object_mesh", self.object_mesh), ("support_mesh", self.support_mesh)):
            if len(mesh.faces) == 0 or float(mesh.area) <= 0.0:
                raise ValueError(f"{name} has no triangle of positive area; check the mesh")
        object.__setattr__(self, "object_com", com)
        object.__setattr__(self, "object_radius", radius)
        object.__setattr__(self, "box", box)
        object.__setattr__(self, "naive_box", naive_box)
        object.__setattr__(self, "up", up / norm)


def _check_box(name: str, box: np.ndarray) -> np.ndarray:
    b = np.asarray(box, dtype=np.float64)
    if b.shape != (2, 3) or not np.all(np.isfinite(b)) or np.any(b[1] < b[0]):
        raise ValueError(
            f"{name} must be finite (2, 3) lower/upper corners with lower ≤ upper; "
            f"got {b.tolist() if b.size <= 12 else b.shape}"
        )
    return b


def space_geometry(evaluator: Evaluator) -> SpaceGeometry:
    """The :class:`SpaceGeometry` of an evaluator's scene (``naive_box`` = its release box)."""
    simulation = evaluator.simulation
    return SpaceGeometry(
        object_mesh=evaluator.scenario.object.mesh,
        object_com=simulation.frames.com,
        object_radius=simulation.frames.radius,
        support_mesh=evaluator.scenario.support.mesh,
        box=evaluator.box,
        naive_box=evaluator.release_box,
        up=rotate(simulation.support_rotation.inv(), [0.0, 0.0, 1.0])[0],
    )


def make_search_space(
    name: SearchSpaceName | str, geometry: SpaceGeometry, *, params: SearchParams | None = None
) -> SearchSpace:
    """The search space ``name`` of a scene.

    Args:
        name: ``naive``, ``contact``, ``face_alignment`` or ``pca_alignment``.
        geometry: the scene (see :func:`space_geometry`).
        params: the search-space options it reads (``contact_orientation`` and
            ``contact_axis`` for ``contact``, ``face_support`` for ``face_alignment``,
            ``pca_offset`` for ``pca_alignment``); default ``SearchParams()``.

    Raises:
        ValueError: unknown name (the message lists the valid ones).
    """
    space = named(SearchSpaceName, name, "search space")
    params = SearchParams() if params is None else params
    if space is SearchSpaceName.NAIVE:
        box = geometry.naive_box
        if box is None:
            box = geometry.box.copy()
            box[1, 2] += geometry.object_radius
        return NaiveSpace(box, geometry.object_com)
    if space is SearchSpaceName.CONTACT:
        return ContactSpace(
            geometry, orientation=params.contact_orientation, axis=params.contact_axis
        )
    if space is SearchSpaceName.FACE_ALIGNMENT:
        return FaceAlignmentSpace(geometry, support_faces=params.face_support)
    return PcaAlignmentSpace(geometry, offset_share=PCA_OFFSET_SHARE[params.pca_offset])


# -- shared geometric helpers --------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _Faces:
    """Triangles with intrinsic frames and an area-weighted CDF (positive-area ones only).

    Attributes:
        index: (k,) indices of the triangles in the source mesh.
        vertices: (k, 3, 3) corners a, b, c.
        normal: (k, 3) unit normals (trimesh's, from the winding: outward when closed).
        tangent: (k, 3) unit vectors along the edge a → b (orthogonal to ``normal``).
        centroid: (k, 3) triangle centroids.
        cdf: (k,) cumulative area share, ending at 1.
    """

    index: np.ndarray
    vertices: np.ndarray
    normal: np.ndarray
    tangent: np.ndarray
    centroid: np.ndarray
    cdf: np.ndarray

    @staticmethod
    def of(mesh: trimesh.Trimesh, mask: np.ndarray | None = None) -> _Faces:
        area = np.asarray(mesh.area_faces, dtype=np.float64)
        keep = area > 0.0 if mask is None else (area > 0.0) & mask
        index = np.flatnonzero(keep)
        if len(index) == 0:
            raise ValueError("no triangle of positive area to sample from; check the mesh")
        vertices = np.asarray(mesh.triangles, dtype=np.float64)[index]
        normal = np.asarray(mesh.face_normals, dtype=np.float64)[index]
        edge = vertices[:, 1] - vertices[:, 0]
        tangent = edge - np.einsum("ij,ij->i", edge, normal)[:, None] * normal
        tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
        cdf = np.cumsum(area[index])
        return _Faces(
            index=index,
            vertices=vertices,
            normal=normal,
            tangent=tangent,
            centroid=vertices.mean(axis=1),
            cdf=cdf / cdf[-1],
        )

    def pick(self, gene: np.ndarray) -> np.ndarray:
        """(n,) positions in this table of the triangles an (n,) gene in [-1, 1] selects.

        The rule is an area-weighted CDF lookup of u = (g + 1) / 2: triangle i owns the
        interval [cdf[i-1], cdf[i]), so evenly spread genes pick each triangle in
        proportion to its area.
        """
        u = 0.5 * (np.asarray(gene, dtype=np.float64) + 1.0)
        return np.clip(np.searchsorted(self.cdf, u, side="right"), 0, len(self.cdf) - 1)

    def point(self, k: np.ndarray, g_u: np.ndarray, g_v: np.ndarray) -> np.ndarray:
        """(n, 3) points on triangles ``k`` from two genes, uniform over each triangle.

        u, v = (g + 1) / 2 ∈ [0, 1]²; the half of the square with u + v > 1 is folded
        back onto the triangle (u, v → 1 − u, 1 − v), then p = a + u (b − a) + v (c − a).
        """
        u = 0.5 * (np.asarray(g_u, dtype=np.float64) + 1.0)
        v = 0.5 * (np.asarray(g_v, dtype=np.float64) + 1.0)
        fold = u + v > 1.0
        u = np.where(fold, 1.0 - u, u)
        v = np.where(fold, 1.0 - v, v)
        tri = self.vertices[k]
        return (
            tri[:, 0] + u[:, None] * (tri[:, 1] - tri[:, 0]) + v[:, None] * (tri[:, 2] - tri[:, 0])
        )

    def frame(self, k: np.ndarray, *, flip: bool = False) -> Rotation:
        """Rotations whose columns are (tangent, normal × tangent, normal) of triangles ``k``.

        With ``flip`` the columns are (tangent, −normal × tangent, −normal): the frame an
        object face takes when it is laid against this face.
        """
        t, n = self.tangent[k], self.normal[k]
        s = -1.0 if flip else 1.0
        return Rotation.from_matrix(np.stack([t, s * np.cross(n, t), s * n], axis=2))


def _rotation_onto_z(axis: np.ndarray) -> Rotation:
    """A rotation taking the unit vector ``axis`` onto +z (identity for +z, π about x for −z)."""
    z = np.array([0.0, 0.0, 1.0])
    cross = np.cross(axis, z)
    sin = float(np.linalg.norm(cross))
    cos = float(np.dot(axis, z))
    if sin < 1e-12:
        return Rotation.identity() if cos > 0.0 else Rotation.from_rotvec([math.pi, 0.0, 0.0])
    return Rotation.from_rotvec(cross / sin * math.atan2(sin, cos))


def _horizontal_basis(up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors spanning the plane orthogonal to ``up``: x, y when up is +z."""
    seed = np.array([1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u1 = seed - np.dot(seed, up) * up
    u1 /= np.linalg.norm(u1)
    return u1, np.cross(up, u1)


def surface_principal_axes(mesh: trimesh.Trimesh) -> tuple[np.ndarray, Rotation, np.ndarray]:
    """PCA of a surface: its area-weighted centroid, principal axes and moments.

    The second moments are those of the continuous surface (every triangle integrated
    exactly, ∫ x xᵀ dA = A/12 (Σᵢ vᵢvᵢᵀ + s sᵀ), s = Σᵢ vᵢ), so they do not depend on
    how the surface is tessellated. Axes are sorted by decreasing moment. Conventions
    that make them unique: within a group of equal moments (relative gap below 1e-6,
    e.g. the two radial axes of a cylinder, all three of a cube) the axes are the
    frame's own axes projected onto the group's eigenspace and orthonormalised in order
    of their projection length; the first two axes have their largest component
    positive; the third is their cross product, so the axes are a proper rotation.

    Args:
        mesh: a surface, m.

    Returns:
        centroid (3,), m; the rotation whose columns are the axes (largest moment
        first); the moments (3,), m², in decreasing order.
    """
    tri = np.asarray(mesh.triangles, dtype=np.float64)
    area = np.asarray(mesh.area_faces, dtype=np.float64)
    total = float(area.sum())
    centroid = np.einsum("k,kj->j", area, tri.mean(axis=1)) / total
    rel = tri - centroid
    s = rel.sum(axis=1)
    second = np.einsum("k,kij,kil->jl", area, rel, rel) + np.einsum("k,ki,kl->il", area, s, s)
    moments, vectors = np.linalg.eigh(second / (12.0 * total))
    moments, vectors = moments[::-1], vectors[:, ::-1]
    axes = vectors.copy()
    tol = _DEGENERATE_EIGEN * max(float(moments[0]), 1e-300)
    start = 0
    for i in range(1, 4):
        if i < 3 and moments[i - 1] - moments[i] <= tol:
            continue
        if i - start > 1:
            axes[:, start:i] = _snap_eigenspace(vectors[:, start:i])
        start = i
    for j in range(2):
        column = axes[:, j]
        if column[np.argmax(np.abs(column))] < 0.0:
            axes[:, j] = -column
    axes[:, 2] = np.cross(axes[:, 0], axes[:, 1])
    return centroid, Rotation.from_matrix(axes), moments


def _snap_eigenspace(basis: np.ndarray) -> np.ndarray:
    """An orthonormal basis (3, k) of span(basis) built from the projected frame axes."""
    k = basis.shape[1]
    projected = basis @ basis.T  # projector; its columns are the projected frame axes
    order = np.argsort(-np.round(np.linalg.norm(projected, axis=0), 12), kind="stable")
    chosen: list[np.ndarray] = []
    for j in order:
        v = projected[:, j].copy()
        for c in chosen:
            v -= np.dot(v, c) * c
        norm = np.linalg.norm(v)
        if norm > 1e-6:
            chosen.append(v / norm)
        if len(chosen) == k:
            break
    return np.stack(chosen, axis=1)


def _signed_permutations() -> Rotation:
    """The 24 proper signed permutation matrices (the rotation group of the cube).

    Ordered by permutation (lexicographic, identity first) then by signs
    (+ before −, first axis slowest); index 0 is the identity.
    """
    matrices = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            m = np.zeros((3, 3))
            m[list(perm), [0, 1, 2]] = signs
            if np.linalg.det(m) > 0.0:
                matrices.append(m)
    return Rotation.from_matrix(np.stack(matrices))


def _index(gene: np.ndarray, count: int) -> np.ndarray:
    """(n,) index floor((g + 1) / 2 · count), clipped to [0, count − 1]."""
    k = np.floor(0.5 * (np.asarray(gene, dtype=np.float64) + 1.0) * count).astype(np.int64)
    return np.clip(k, 0, count - 1)


def _unit(g: np.ndarray) -> np.ndarray:
    """A gene in [-1, 1] mapped to [0, 1]."""
    return 0.5 * (g + 1.0)


class ContactSpace:
    """Contact-based space (paper §IV, *contact_*): start close to a support triangle.

    "A triangle mesh on the support object is selected, and the object to be placed is
    positioned and oriented within a cone around the triangle's normal" (after Eppner
    et al.). Genes, each in [-1, 1]:

    - θ[0]: the support triangle, by an area-weighted CDF over its triangles;
    - θ[1:3]: a point on it, two barycentric genes folded into the triangle;
    - θ[3]: polar angle α from the triangle's normal, uniform in solid angle over the
      cone: cos α = 1 − u (1 − cos ``cone_angle``), u = (θ[3] + 1) / 2 (−1 is the
      normal itself, +1 the cone's edge);
    - θ[4]: azimuth θ[4] · π about the normal, from the triangle's first edge a → b;
    - θ[5]: the distance from the point to the COM along that direction,
      ``d_min`` + u (``d_max`` − ``d_min``);
    - θ[6:9]: the object's orientation in the support frame, by ``orientation``:

      - ``"free"`` (default): θ[6:9] · π as a rotation vector (as in the naive space);
      - ``"cone"``: the object is *oriented within the cone* as well — its ``axis``
        (object frame; default +z, the "up" of a mesh authored standing on z = 0, as
        every built-in object is) points within ``cone_angle`` of the triangle's
        normal: θ[6] is its polar angle from the normal (uniform in solid angle, as
        θ[3]), θ[7] · π its azimuth about the normal (from the first edge), and
        θ[8] · π the roll of the object about that axis. The orientation is then
        R = F · R_z(φ) · R_y(α) · R_z(ψ) · A, where F is the triangle's frame
        (tangent, normal × tangent, normal) and A turns ``axis`` onto +z. This is
        the placement reading of Eppner et al.'s grasp prior the paper cites (the
        gripper's approach axis within a cone around the surface normal): the object
        comes to the triangle the way it stands, tilted by at most ``cone_angle``.
        Nine genes either way, so the optimisers do not change.

    The normal is the triangle's outward normal when the support mesh is closed (trimesh
    orients it by the winding). Downward-facing triangles are kept, as in the paper.

    Args:
        geometry: the scene.
        cone_angle: half-angle of the cone, rad (our choice: 30°).
        distance: (d_min, d_max) in object radii (our choice: 0.5–1.5). At d_max the
            object, whatever its orientation, clears a flat support and falls at most
            1.5 radii; at d_min a compact object (a cube's faces are at 0.58 radii from
            its COM) overlaps a flat support when the direction is near the normal,
            and is discarded, while an elongated one (banana, spoon) can start in
            near-contact. Raise d_min to 1 for fewer overlaps on compact objects.
        orientation: ``"free"`` or ``"cone"`` (above).
        axis: (3,) the object-frame axis ``"cone"`` points along the normal (any
            non-zero length; normalised).

    Raises:
        ValueError: a parameter out of range (the message says which).
    """

    name = "contact"
    genome_dim = 9

    def __init__(
        self,
        geometry: SpaceGeometry,
        *,
        cone_angle: float = math.radians(30.0),
        distance: tuple[float, float] = (0.5, 1.5),
        orientation: Literal["free", "cone"] = "free",
        axis: tuple[float, float, float] = (0.0, 0.0, 1.0),
    ) -> None:
        if not 0.0 <= cone_angle <= math.pi:
            raise ValueError(f"cone_angle must be in [0, π] rad; got {cone_angle}")
        if orientation not in ("free", "cone"):
            raise ValueError(f"orientation must be 'free' or 'cone'; got {orientation!r}")
        axis_vector = np.asarray(axis, dtype=np.float64)
        axis_norm = float(np.linalg.norm(axis_vector)) if axis_vector.shape == (3,) else 0.0
        if not math.isfinite(axis_norm) or axis_norm < 1e-12:
            raise ValueError(f"axis must be a non-zero (3,) vector in the object frame; got {axis}")
        d_min, d_max = (float(d) for d in distance)
        if not 0.0 <= d_min <= d_max or not math.isfinite(d_max):
            raise ValueError(
                f"distance must be (d_min, d_max) object radii with 0 ≤ d_min ≤ d_max; "
                f"got {distance}"
            )
        self.geometry = geometry
        self.cone_angle = float(cone_angle)
        #: (2,) the COM's distance range from the surface point, m.
        self.distance = np.array([d_min, d_max]) * geometry.object_radius
        self.orientation = orientation
        #: (3,) unit object-frame axis that "cone" points within the cone.
        self.axis = axis_vector / axis_norm
        #: turns ``axis`` onto the object frame's +z (identity for +z).
        self._axis_to_z = _rotation_onto_z(self.axis)
        self._faces = _Faces.of(geometry.support_mesh)

    def anchors(self, genomes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Where each genome starts from on the support.

        Args:
            genomes: (n, 9) in [-1, 1].

        Returns:
            the selected triangles' indices in ``support_mesh.faces`` (n,), the surface
            points (n, 3), m, and the triangles' unit normals (n, 3), support frame.
        """
        g = check_genomes(genomes, self.genome_dim)
        k = self._faces.pick(g[:, 0])
        point = self._faces.point(k, g[:, 1], g[:, 2])
        return self._faces.index[k], point, self._faces.normal[k]

    def initial_poses(self, genomes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """See :class:`SearchSpace`; genomes are (n, 9)."""
        g = check_genomes(genomes, self.genome_dim)
        faces = self._faces
        k = faces.pick(g[:, 0])
        point = faces.point(k, g[:, 1], g[:, 2])
        cos_alpha = 1.0 - _unit(g[:, 3]) * (1.0 - math.cos(self.cone_angle))
        sin_alpha = np.sqrt(np.clip(1.0 - cos_alpha**2, 0.0, None))
        phi = g[:, 4] * np.pi
        local = np.stack([sin_alpha * np.cos(phi), sin_alpha * np.sin(phi), cos_alpha], axis=1)
        direction = rotate(faces.frame(k), local)
        d_min, d_max = self.distance
        com_pos = point + (d_min + _unit(g[:, 5]) * (d_max - d_min))[:, None] * direction
        if self.orientation == "free":
            rotation = Rotation.from_rotvec(g[:, 6:9] * np.pi)
        else:
            rotation = self._cone_orientations(k, g[:, 6:9])
        position = com_pos - rotate(rotation, self.geometry.object_com)
        return position, canonical_quat(rotation.as_quat())

    def _cone_orientations(self, k: np.ndarray, genes: np.ndarray) -> Rotation:
        """Orientations with ``axis`` within the cone of triangles ``k``; genes (n, 3)."""
        cos_tilt = 1.0 - _unit(genes[:, 0]) * (1.0 - math.cos(self.cone_angle))
        tilt = np.arccos(np.clip(cos_tilt, -1.0, 1.0))
        local = Rotation.from_euler(
            "ZYZ", np.stack([genes[:, 1] * np.pi, tilt, genes[:, 2] * np.pi], axis=1)
        )
        return self._faces.frame(k) * local * self._axis_to_z


class FaceAlignmentSpace:
    """Face alignment (paper §IV, *face_alignment*; Harada et al., Street et al.).

    "Randomly sampling and aligning a triangle mesh from both the object to be placed
    and the support object … a random orientation is applied". Genes, each in [-1, 1]:

    - θ[0]: an object triangle, by an area-weighted CDF over the object's triangles;
    - θ[1]: a support triangle, by an area-weighted CDF over the support triangles one
      can put something on (normal · up > 1e-6; all triangles if there is none) —
      or, with ``support_faces="any"`` (the paper's), over every support triangle;
    - θ[2:4]: a point on the support triangle, two barycentric genes (folded);
    - θ[4]: the spin θ[4] · π about the support triangle's normal.

    The object is rotated so that its triangle's normal is exactly opposite the support
    triangle's normal and its first edge (a → b) runs along the support triangle's
    first edge — built from the two triangles' own frames, so there is no antiparallel
    special case and the map is equivariant: rotating the object mesh (or the support
    mesh and ``up``) rotates the placed object with it —, then spun about the support
    normal, then translated so that the object triangle's centroid lies at the support
    point plus ``gap`` along the support normal. The spin covers the full circle, so the
    reachable poses are those of any other alignment rule.

    Five genes, not six: the paper's method has no sixth degree of freedom (the contact
    point on the object is its triangle's centroid).

    Triangles in a concavity of the object (the inside of a mug, the inner side of a
    banana) put the rest of the object through a flat support: those starts are
    discarded as overlaps, as in the paper's baseline. ``object_faces="hull"`` samples
    the triangles of the object's convex hull instead, which never overlap a flat
    support (a variant, not the paper's method).

    Args:
        geometry: the scene.
        gap: distance between the two aligned faces at release, m (our choice: 2 mm,
            above the overlap tolerance of the drop test, short enough not to bounce).
        object_faces: ``"mesh"`` (the paper: the object mesh's triangles) or
            ``"hull"`` (its convex hull's).
        support_faces: ``"upward"`` (our default: the support triangles facing up) or
            ``"any"`` (the paper: every positive-area support triangle, whatever its
            normal; ``SearchParams.face_support``).

    Raises:
        ValueError: a negative gap, an unknown ``object_faces`` or ``support_faces``.
    """

    name = "face_alignment"
    genome_dim = 5

    def __init__(
        self,
        geometry: SpaceGeometry,
        *,
        gap: float = 0.002,
        object_faces: Literal["mesh", "hull"] = "mesh",
        support_faces: Literal["upward", "any"] = "upward",
    ) -> None:
        if not gap >= 0.0 or not math.isfinite(gap):
            raise ValueError(f"gap must be a finite distance ≥ 0 m; got {gap}")
        if object_faces not in ("mesh", "hull"):
            raise ValueError(f"object_faces must be 'mesh' or 'hull'; got {object_faces!r}")
        if support_faces not in ("upward", "any"):
            raise ValueError(f"support_faces must be 'upward' or 'any'; got {support_faces!r}")
        self.geometry = geometry
        self.gap = float(gap)
        self.object_faces = object_faces
        self.support_faces = support_faces
        #: the object surface whose triangles are sampled (object frame, m).
        self.object_surface = (
            geometry.object_mesh if object_faces == "mesh" else geometry.object_mesh.convex_hull
        )
        self._object_faces = _Faces.of(self.object_surface)
        up_facing = np.asarray(geometry.support_mesh.face_normals) @ geometry.up > _UP_TOLERANCE
        area = np.asarray(geometry.support_mesh.area_faces)
        if support_faces == "any":
            up_facing = None
        elif not np.any(up_facing & (area > 0.0)):
            logger.warning(
                "face_alignment: no support triangle faces up; sampling all %d triangles",
                len(area),
            )
            up_facing = None
        self._support_faces = _Faces.of(geometry.support_mesh, up_facing)

    def faces(self, genomes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The faces and point each genome aligns.

        Args:
            genomes: (n, 5) in [-1, 1].

        Returns:
            indices (n,) in ``object_surface.faces``, indices (n,) in
            ``support_mesh.faces``, and the support points (n, 3), m, support frame.
        """
        g = check_genomes(genomes, self.genome_dim)
        ko = self._object_faces.pick(g[:, 0])
        ks = self._support_faces.pick(g[:, 1])
        point = self._support_faces.point(ks, g[:, 2], g[:, 3])
        return self._object_faces.index[ko], self._support_faces.index[ks], point

    def initial_poses(self, genomes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """See :class:`SearchSpace`; genomes are (n, 5)."""
        g = check_genomes(genomes, self.genome_dim)
        obj, sup = self._object_faces, self._support_faces
        ko, ks = obj.pick(g[:, 0]), sup.pick(g[:, 1])
        point = sup.point(ks, g[:, 2], g[:, 3])
        normal = sup.normal[ks]
        align = sup.frame(ks, flip=True) * obj.frame(ko).inv()
        rotation = Rotation.from_rotvec((g[:, 4] * np.pi)[:, None] * normal) * align
        position = point + self.gap * normal - rotate(rotation, obj.centroid[ko])
        return position, canonical_quat(rotation.as_quat())


class PcaAlignmentSpace:
    """PCA alignment (paper §IV, *pca_alignment*; Zhao et al., AnyPlace).

    "Uses PCA to align the two objects based on their symmetrical axes. A random
    perturbation is then applied, and the object is dropped". The principal axes of
    both meshes are those of their *surfaces* (:func:`surface_principal_axes`; the
    support may be open, so it has no inertia), computed once. Genes, each in [-1, 1]:

    - θ[0]: one of the 24 proper signed axis correspondences P (3! permutations × the
      sign flips of determinant +1), index floor((θ[0] + 1) / 2 · 24);
    - θ[1:4]: the perturbation, θ[1:4] · ``max_perturbation`` as a rotation vector in
      the support frame (so at most √3 · ``max_perturbation`` in angle);
    - θ[4:6]: the COM's horizontal offset from the support's centroid axis (the line
      through its surface centroid along ``up``), θ[4:6] · ``max_offset`` along the
      support frame's x, y (for up = +z);
    - θ[6]: the release height h = (θ[6] + 1) / 2 ∈ [0, 1].

    Orientation (object frame → support frame): R = R_pert · R_s · P · R_o⁻¹, where the
    columns of R_s and R_o are the support's and the object's principal axes: with no
    perturbation the object's axis i lands on the support's axis j wherever
    P[j, i] = ±1. The perturbation turns the object about its COM, in the support frame.
    Position: the COM starts above the support's top (the highest support vertex along
    ``up``) by ``gap`` + h · object_radius + the COM's height above the object's lowest
    point in that orientation, so the object starts above the support, never in it.

    Args:
        geometry: the scene.
        max_perturbation: rad per rotation-vector component (our choice: 3°; at 10°
            the peg of peg-in-hole almost never enters its hole, which defeats the
            prior's purpose — AnyPlace-style alignment relies on small perturbations).
        max_offset: m per horizontal axis; ``None`` is ``offset_share`` of the
            support's smaller horizontal half-extent.
        offset_share: the share of the support's smaller horizontal half-extent that
            ``max_offset=None`` allows (``PCA_OFFSET_SHARE``): 0.1 (our default,
            ``pca_offset="capped"``: the drop stays over the support's centre, where
            symmetric features such as holes are; 5 mm for the hole block, about 3 cm
            on the table) or 1.0 (``"paper"``: anywhere over the support's footprint
            box; the paper states no bound).
        gap: extra clearance above the support's top at h = 0, m (our choice: 2 mm).

    Raises:
        ValueError: a negative parameter.
    """

    name = "pca_alignment"
    genome_dim = 7

    def __init__(
        self,
        geometry: SpaceGeometry,
        *,
        max_perturbation: float = math.radians(3.0),
        max_offset: float | None = None,
        offset_share: float = 0.1,
        gap: float = 0.002,
    ) -> None:
        if not offset_share >= 0.0 or not math.isfinite(offset_share):
            raise ValueError(f"offset_share must be finite and ≥ 0; got {offset_share}")
        up = geometry.up
        self.geometry = geometry
        self.object_centroid, self.object_axes, _ = surface_principal_axes(geometry.object_mesh)
        self.support_centroid, self.support_axes, _ = surface_principal_axes(geometry.support_mesh)
        #: the 24 signed permutations P, index 0 the identity.
        self.correspondences = _signed_permutations()
        self._horizontal = np.stack(_horizontal_basis(up))  # (2, 3)
        support_vertices = np.asarray(geometry.support_mesh.vertices, dtype=np.float64)
        if max_offset is None:
            spans = support_vertices @ self._horizontal.T
            max_offset = offset_share * 0.5 * float(np.min(spans.max(axis=0) - spans.min(axis=0)))
        for label, value in (
            ("max_perturbation", max_perturbation),
            ("max_offset", max_offset),
            ("gap", gap),
        ):
            if not value >= 0.0 or not math.isfinite(value):
                raise ValueError(f"{label} must be finite and ≥ 0; got {value}")
        self.max_perturbation = float(max_perturbation)
        self.max_offset = float(max_offset)
        self.gap = float(gap)
        #: height of the support's top along up, m.
        self.top = float(np.max(support_vertices @ up))
        hull = geometry.object_mesh.convex_hull
        self._hull_from_com = np.asarray(hull.vertices, dtype=np.float64) - geometry.object_com

    def aligned_orientations(self, genomes: np.ndarray) -> Rotation:
        """The orientations before the perturbation, R_s · P · R_o⁻¹, for (n, 7) genomes."""
        g = check_genomes(genomes, self.genome_dim)
        p = self.correspondences[_index(g[:, 0], len(self.correspondences))]
        return self.support_axes * p * self.object_axes.inv()

    def initial_poses(self, genomes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """See :class:`SearchSpace`; genomes are (n, 7)."""
        g = check_genomes(genomes, self.genome_dim)
        geo, up = self.geometry, self.geometry.up
        perturbation = Rotation.from_rotvec(g[:, 1:4] * self.max_perturbation)
        rotation = perturbation * self.aligned_orientations(g)
        # COM height above the object's lowest point: max over hull vertices of −(R v)·up.
        # Elementwise sums in a fixed order, not BLAS matmuls (whose summation order
        # depends on the batch's shape): a genome alone gives the bits it gives in a batch.
        up_in_object = rotate(rotation.inv(), up)  # (n, 3)
        hull = self._hull_from_com  # (k, 3)
        along_up = (
            hull[:, None, 0] * up_in_object[None, :, 0]
            + hull[:, None, 1] * up_in_object[None, :, 1]
            + hull[:, None, 2] * up_in_object[None, :, 2]
        )  # (k, n)
        depth = np.max(-along_up, axis=0)
        axis_point = self.support_centroid - np.dot(self.support_centroid, up) * up
        height = self.top + self.gap + _unit(g[:, 6]) * geo.object_radius + depth
        offset = g[:, 4:6] * self.max_offset  # (n, 2), m
        horizontal = offset[:, 0:1] * self._horizontal[0] + offset[:, 1:2] * self._horizontal[1]
        com_pos = axis_point + height[:, None] * up + horizontal
        position = com_pos - rotate(rotation, geo.object_com)
        return position, canonical_quat(rotation.as_quat())


def genome_dim(name: SearchSpaceName | str) -> int:
    """Genome length of the search space ``name`` (no scene needed).

    Raises:
        ValueError: unknown name.
    """
    dims: dict[SearchSpaceName, int] = {
        SearchSpaceName.NAIVE: NaiveSpace.genome_dim,
        SearchSpaceName.CONTACT: ContactSpace.genome_dim,
        SearchSpaceName.FACE_ALIGNMENT: FaceAlignmentSpace.genome_dim,
        SearchSpaceName.PCA_ALIGNMENT: PcaAlignmentSpace.genome_dim,
    }
    return dims[named(SearchSpaceName, name, "search space")]
