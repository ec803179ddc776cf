"""Grasp spaces: genome θ ∈ [-1, 1]^d → hand pose in the object frame (QDG-6DoF).

A grasp space maps a batch of genomes (n, d) to hand poses — the hand frame
(:mod:`placeit.engine.grasping.hand`) in the object mesh frame: positions (n, 3), m,
and quaternions (n, 4) ``x, y, z, w`` with ``w ≥ 0``. Like the placement spaces
(:mod:`placeit.engine.search_spaces`) every map is a deterministic pure function of
the genome, and every discrete choice is made from one gene by a fixed rule.

The two spaces of QDG-6DoF (Huber et al. 2024):

- :class:`NaiveGraspSpace` (``naive``): the grasp centre anywhere in the object's box
  grown by the hand's reach, any orientation.
- :class:`ApproachGraspSpace` (``approach``): a point on the object's surface, an
  approach direction in a cone around the inward normal there, a spin of the hand
  about the approach axis, and a stand-off along it.

Measures (:func:`grasp_measures`, 5-D, each in [-1, 1]): the grasp centre's position
normalised to the object's axis-aligned box (x, y, z), and the approach direction (the
hand's +z) in the object frame as azimuth atan2(a_y, a_x) / π and its z component a_z.
Those two are an equal-area (Lambert cylindrical) map of the sphere: a uniform grid
over them gives cells of equal solid angle.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from placeit.engine.body import canonical_quat, rotate
from placeit.engine.grasping.hand import HandGeometry
from placeit.engine.search_spaces import _Faces, check_genomes, named
from placeit.schemas.grasping import GraspSpaceName

__all__ = [
    "ApproachGraspSpace",
    "GraspSpace",
    "NaiveGraspSpace",
    "approach_directions",
    "grasp_centres",
    "grasp_measures",
    "hand_pose_from_centre",
    "make_grasp_space",
]


class GraspSpace(Protocol):
    """Maps genomes to hand poses (hand frame in the object frame)."""

    name: str
    genome_dim: int

    def hand_poses(self, genomes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(n, genome_dim) genomes in [-1, 1] → positions (n, 3), m, and quats (n, 4)."""
        ...


def hand_pose_from_centre(
    centre: np.ndarray, rotation: Rotation, grasp_centre: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Hand frame poses whose grasp centres are at ``centre``.

    Args:
        centre: (n, 3) grasp centres in the object frame, m.
        rotation: n hand orientations in the object frame.
        grasp_centre: (3,) the grasp centre in the hand frame, m.

    Returns:
        positions (n, 3), m, and quaternions (n, 4) of the hand frame.
    """
    position = np.asarray(centre, dtype=np.float64) - rotate(rotation, grasp_centre)
    return position, canonical_quat(rotation.as_quat())


def grasp_centres(position: np.ndarray, quat: np.ndarray, grasp_centre: np.ndarray) -> np.ndarray:
    """(n, 3) grasp centres of hand poses (n, 3), (n, 4), in the frame of the poses, m."""
    rot = Rotation.from_quat(np.atleast_2d(quat))
    return np.atleast_2d(position) + rotate(rot, grasp_centre)


def approach_directions(quat: np.ndarray) -> np.ndarray:
    """(n, 3) approach axes (the hand's +z) of hand orientations (n, 4)."""
    return rotate(Rotation.from_quat(np.atleast_2d(quat)), [0.0, 0.0, 1.0])


def grasp_measures(
    position: np.ndarray, quat: np.ndarray, box: np.ndarray, grasp_centre: np.ndarray
) -> np.ndarray:
    """The 5-D measures of hand poses in the object frame (see the module docstring).

    Args:
        position: (n, 3) hand frame positions in the object frame, m.
        quat: (n, 4) hand orientations in the object frame.
        box: (2, 3) the object's axis-aligned box (lower, upper corner), m.
        grasp_centre: (3,) the grasp centre in the hand frame, m.

    Returns:
        (n, 5) measures, each clipped to [-1, 1].
    """
    lo, hi = np.asarray(box, dtype=np.float64)
    centre = grasp_centres(position, quat, grasp_centre)
    pos = 2.0 * (centre - lo) / np.maximum(hi - lo, 1e-9) - 1.0
    a = approach_directions(quat)
    azimuth = np.arctan2(a[:, 1], a[:, 0]) / np.pi
    return np.clip(np.concatenate([pos, azimuth[:, None], a[:, 2:3]], axis=1), -1.0, 1.0)


class NaiveGraspSpace:
    """Grasp centre and orientation directly controlled by the genome (6 genes).

    θ[0:3] places the grasp centre uniformly in ``box`` grown by the hand's reach (the
    half opening: where closing fingers can still touch the object); θ[3:6] · π is the
    hand's orientation as a rotation vector, as in the naive placement space.

    Args:
        box: (2, 3) the object's axis-aligned box in its frame, m.
        hand: the hand.
    """

    name = GraspSpaceName.NAIVE.value
    genome_dim = 6

    def __init__(self, box: np.ndarray, hand: HandGeometry) -> None:
        reach = hand.spec.reach
        b = np.asarray(box, dtype=np.float64)
        self.box = np.stack([b[0] - reach, b[1] + reach])
        self.grasp_centre = np.asarray(hand.spec.grasp_centre, dtype=np.float64)

    def hand_poses(self, genomes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """See :class:`GraspSpace`."""
        g = check_genomes(genomes, self.genome_dim)
        lo, hi = self.box
        centre = lo + (g[:, :3] + 1.0) * 0.5 * (hi - lo)
        return hand_pose_from_centre(
            centre, Rotation.from_rotvec(g[:, 3:6] * np.pi), self.grasp_centre
        )


class ApproachGraspSpace:
    """Approach prior (QDG-6DoF): from a surface point, along a cone around the inward normal.

    Genes, each in [-1, 1]:

    - θ[0]: the object triangle, by an area-weighted CDF over its triangles;
    - θ[1:3]: a point p on it, two barycentric genes folded into the triangle;
    - θ[3]: the approach direction's angle α from the inward normal, uniform in solid
      angle over the cone: cos α = 1 − u (1 − cos ``cone_angle``), u = (θ[3] + 1) / 2;
    - θ[4]: its azimuth θ[4] · π about the normal, from the triangle's first edge;
    - θ[5]: the spin of the hand about the approach axis, θ[5] · π (the fingers'
      closing axis turns with it);
    - θ[6]: the stand-off d, ``d_min`` + u (``d_max`` − ``d_min``): the grasp centre is at
      p − d a (a the approach direction), so d < 0 puts it inside the object, behind
      the surface point, where the fingers straddle a rim, a handle or a thin part.

    The normal is trimesh's face normal, outward on a closed mesh; the approach points
    into the object. Default stand-off range (our choice, from the hand): ``d_min`` puts
    the palm's front on the surface point (−0.039 m for the Panda: a grasp as deep as
    the fingers allow), ``d_max`` = half the reach (0.02 m: the fingertips just short of
    the surface point).

    Args:
        mesh: the object's surface in its frame, m.
        hand: the hand.
        cone_angle: half-angle of the cone, rad (our choice: 30°, as the placement
            contact space).
        standoff: (d_min, d_max) in m; ``None`` for the default above.

    Raises:
        ValueError: a parameter out of range.
    """

    name = GraspSpaceName.APPROACH.value
    genome_dim = 7

    def __init__(
        self,
        mesh: trimesh.Trimesh,
        hand: HandGeometry,
        *,
        cone_angle: float = math.radians(30.0),
        standoff: tuple[float, float] | None = None,
    ) -> None:
        if not 0.0 <= cone_angle <= math.pi:
            raise ValueError(f"cone_angle must be in [0, π] rad; got {cone_angle}")
        spec = hand.spec
        self.grasp_centre = np.asarray(spec.grasp_centre, dtype=np.float64)
        if standoff is None:
            standoff = (-(self.grasp_centre[2] - hand.palm_front), 0.5 * spec.reach)
        d_min, d_max = (float(d) for d in standoff)
        if not (math.isfinite(d_min) and math.isfinite(d_max)) or d_min > d_max:
            raise ValueError(
                f"standoff must be finite (d_min, d_max), d_min ≤ d_max; got {standoff}"
            )
        self.cone_angle = float(cone_angle)
        self.standoff = np.array([d_min, d_max])
        self._faces = _Faces.of(mesh)

    def surface(self, genomes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Surface points (n, 3), m, and outward normals (n, 3) that the genomes pick."""
        g = check_genomes(genomes, self.genome_dim)
        k = self._faces.pick(g[:, 0])
        return self._faces.point(k, g[:, 1], g[:, 2]), self._faces.normal[k]

    def hand_poses(self, genomes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """See :class:`GraspSpace`."""
        g = check_genomes(genomes, self.genome_dim)
        faces = self._faces
        k = faces.pick(g[:, 0])
        point = faces.point(k, g[:, 1], g[:, 2])
        u = 0.5 * (g[:, 3] + 1.0)
        alpha = np.arccos(np.clip(1.0 - u * (1.0 - math.cos(self.cone_angle)), -1.0, 1.0))
        phi = g[:, 4] * np.pi
        # Tilt z by α towards azimuth φ: rotate about (−sin φ, cos φ, 0).
        tilt = Rotation.from_rotvec(
            alpha[:, None] * np.stack([-np.sin(phi), np.cos(phi), np.zeros_like(phi)], axis=1)
        )
        spin = Rotation.from_rotvec(np.outer(g[:, 5] * np.pi, [0.0, 0.0, 1.0]))
        rotation = faces.frame(k, flip=True) * tilt * spin  # z: into the object
        approach = rotate(rotation, [0.0, 0.0, 1.0])
        d = self.standoff[0] + 0.5 * (g[:, 6] + 1.0) * (self.standoff[1] - self.standoff[0])
        centre = point - d[:, None] * approach
        return hand_pose_from_centre(centre, rotation, self.grasp_centre)


def make_grasp_space(
    name: GraspSpaceName | str, mesh: trimesh.Trimesh, hand: HandGeometry
) -> NaiveGraspSpace | ApproachGraspSpace:
    """The grasp space ``name`` of an object, with its default parameters.

    Args:
        name: ``naive`` or ``approach``.
        mesh: the object's surface in its frame, m.
        hand: the hand.

    Raises:
        ValueError: unknown name (the message lists the valid ones).
    """
    space = named(GraspSpaceName, name, "grasp space")
    if space is GraspSpaceName.NAIVE:
        vertices = np.asarray(mesh.vertices, dtype=np.float64)
        return NaiveGraspSpace(np.stack([vertices.min(axis=0), vertices.max(axis=0)]), hand)
    return ApproachGraspSpace(mesh, hand)
