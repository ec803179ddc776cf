"""Placement modes: clusters of the placements in pose space (how the object rests)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from placeit.datasets.analysis.placements import PlacementSet, float_or_none, floats
from placeit.datasets.analysis.scene import SceneGeometry, com_heights, edge_mask
from placeit.datasets.analysis.segments import (
    MIN_MODE_COUNT,
    mean_pose_of,
    sample_rows,
    segment_1d,
    segment_modes,
    small_sample_factor,
    with_samples,
)

_EPS = 1e-9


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
            "robust_share": float_or_none(self.robust_share),
            "tilt_deg": self.tilt_deg,
            "down_axis": floats(self.down_axis),
            "com_height": self.com_height,
            "edge": self.edge,
            "mean_pose": self.mean_pose,
        }
        return with_samples(out, self.samples, placements)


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
            "reference_axis": floats(self.reference_axis),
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
    labels: np.ndarray | None = None,
    edge: np.ndarray | None = None,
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
        labels: (n,) int mode of each placement as this function gave it before (the
            ``mode`` column of ``placements.parquet``): the modes are described, not
            found again. Give ``edge`` (the ``edge`` column) with it.
        edge: (n,) bool edge poses as :func:`edge_mask` gave them (with ``labels``).

    Raises:
        ValueError: ``labels`` without ``edge`` (or the reverse), or of the wrong
            length, or not the modes' numbering (0…k-1, each used, the edge mode last;
            -1 for a placement in no mode).
    """
    rng = rng if rng is not None else np.random.default_rng(0)
    axis = np.asarray(reference_axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    n = len(placements)
    if (labels is None) != (edge is None):
        raise ValueError("give both the stored mode labels and edge flags, or neither")
    if edge is None:
        edge = edge_mask(placements, scene, detect=detect_edges)
    else:
        edge = np.asarray(edge, dtype=bool)
    if n == 0:
        return PoseModes(
            (), np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 3)), np.zeros(0), edge, axis
        )
    rotation = placements.rotation
    down = rotation.inv().apply(-scene.up)  # gravity in the object frame
    tilt = np.degrees(np.arccos(np.clip(-(down @ axis), -1.0, 1.0)))
    com_height = com_heights(placements, scene)
    # A basis orthogonal to the reference axis for the roll angle.
    helper = _AXES[int(np.argmin(np.abs(_AXES[::2] @ axis))) * 2]
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    roll = np.degrees(np.arctan2(down @ e2, down @ e1))
    if labels is not None:
        return _described(
            placements, scene, _stored_groups(labels, edge, n), edge, tilt, down, com_height,
            axis, samples, rng,
        )  # fmt: skip
    groups: list[np.ndarray] = []
    normal = np.flatnonzero(~edge)
    if len(normal):
        tilt_seg = segment_modes(tilt[normal], 0.0, 180.0, tilt_bandwidth_deg)
        for t in range(len(tilt_seg.bounds)):
            rows = normal[tilt_seg.labels == t]
            if len(rows) == 0:
                continue
            mean_tilt = float(np.mean(tilt[rows]))
            parts = [rows]
            if 20.0 <= mean_tilt <= 160.0:
                roll_seg = segment_modes(
                    roll[rows],
                    -180.0,
                    180.0,
                    roll_bandwidth_deg,
                    circular=True,
                    prominence=0.25,
                    min_share=0.05,
                )
                parts = [rows[roll_seg.labels == r] for r in range(len(roll_seg.bounds))]
            for part in parts:
                if len(part) == 0:
                    continue
                h = com_height[part]
                span = float(np.ptp(h))
                bw = height_bandwidth * scene.object_diagonal * small_sample_factor(len(part))
                if span <= 2 * bw:
                    groups.append(part)
                    continue
                h_seg = segment_1d(
                    h,
                    float(h.min()) - bw,
                    float(h.max()) + bw,
                    bw,
                    prominence=0.1,
                    min_count=MIN_MODE_COUNT,
                )
                groups += [part[h_seg.labels == k] for k in range(len(h_seg.bounds))]
    groups = [g for g in groups if len(g)]
    groups.sort(key=lambda g: -len(g))
    if edge.any():
        groups.append(np.flatnonzero(edge))
    return _described(placements, scene, groups, edge, tilt, down, com_height, axis, samples, rng)


def _stored_groups(labels: np.ndarray, edge: np.ndarray, n: int) -> list[np.ndarray]:
    """The rows of each mode from stored labels (checked against the modes' numbering)."""
    labels = np.asarray(labels, dtype=np.int64)
    if labels.shape != (n,) or edge.shape != (n,):
        raise ValueError(f"stored labels and edge flags must have shape ({n},)")
    k = int(labels.max()) + 1 if n else 0
    groups = [np.flatnonzero(labels == m) for m in range(k)]
    if labels.min(initial=0) < -1 or any(len(g) == 0 for g in groups):
        raise ValueError("stored mode labels must number the modes 0…k-1 (-1: none), each used")
    if edge.any() and not np.array_equal(np.flatnonzero(edge), groups[-1]):
        raise ValueError("stored labels: the edge poses must be the last mode")
    return groups


def _described(
    placements: PlacementSet,
    scene: SceneGeometry,
    groups: list[np.ndarray],
    edge: np.ndarray,
    tilt: np.ndarray,
    down: np.ndarray,
    com_height: np.ndarray,
    axis: np.ndarray,
    samples: int,
    rng: np.random.Generator,
) -> PoseModes:
    """The modes of the placements, given the rows of each (largest first, edge last)."""
    n = len(placements)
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
                mean_pose=mean_pose_of(placements, rows),
                samples=sample_rows(rows, samples, rng),
            )
        )
    return PoseModes(tuple(modes), labels, tilt, down, com_height, edge, axis)
