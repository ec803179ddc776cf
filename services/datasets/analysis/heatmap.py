"""The contact heatmap (paper Fig. 6, appendix A): its computation, colours and files.

What a placement credits to the points of its contact chunk is the heatmap's *weight*
(:data:`HeatmapWeight`):

* ``"robustness"`` (the default): −log₁₀ σ_DR, the placement's mean DR variance,
  normalised over the placements to [0, 1] (the least robust placement 0, the most
  robust 1; all 1 when they are equal). It needs the DR filter's labels.
* ``"paper"``: appendix A's shifted fitness, fitness − f_min. With the paper's
  f_min = −10⁴ and fitnesses −σ ≥ −10⁻², every weight is 10⁴ to within 10⁻⁶ relative:
  the map is then a contact frequency, and the placements' quality has no effect.
* ``"frequency"``: 1 per placement, the contact frequency itself.

The default is the one of the three that shows quality, as the paper's caption says
the heatmap does ("the relative quality of placement contacts"): a region touched
only by placements that barely survive the perturbations scores low under it, however
often it is touched.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pyarrow as pa
import trimesh
from scipy.spatial import cKDTree

from placeit.datasets.analysis.placements import PlacementSet
from placeit.datasets.analysis.scene import POINTS_PER_CHUNK, SceneGeometry, transform_vertices
from placeit.datasets.files import write_parquet_atomic
from placeit.engine.atomic_files import write_atomic

logger = logging.getLogger(__name__)

#: Appendix A: the contact chunk is the lowest 10 % of the object's height.
DEFAULT_HEIGHT_FRACTION = 0.1
#: The QD-score offset (paper appendix A, f_min) when a dataset does not record one.
DEFAULT_FITNESS_OFFSET = -10_000.0
#: Heatmap surface resolution: edges longer than this share of the object's bounding-box
#: diagonal are subdivided (4.3 mm on the YCB mug, whose mean edge is 2.9 mm).
DEFAULT_EDGE_FRACTION = 0.025

HeatmapWeight = Literal["robustness", "paper", "frequency"]
"""What a placement credits to its contact chunk (see the module docstring)."""
HEATMAP_WEIGHTS: tuple[str, ...] = ("robustness", "paper", "frequency")
#: The default weight: the one that shows quality (module docstring).
DEFAULT_HEATMAP_WEIGHT: HeatmapWeight = "robustness"
#: Floor of σ_DR before its logarithm, m² + rad²: (1 µm)², below what the simulator
#: resolves, so a placement that did not move at all gets a finite weight.
ROBUSTNESS_VARIANCE_FLOOR = 1e-12

_MAX_HEATMAP_VERTICES = 200_000
_MAX_SUPPORT_SAMPLES = 400_000


@dataclass(frozen=True)
class Heatmap:
    """Relative contact quality per vertex of the object's (densified) visual mesh.

    Attributes:
        vertices: (V, 3) in the object frame, m; the first ``original_vertices`` are
            the visual mesh's own vertices in their order, the rest were added by
            subdividing edges longer than ``max_edge``.
        faces: (F, 3) triangles.
        score: (V,) in [0, 1]: Σ weights of the placements in which the vertex is in
            the contact chunk, divided by the largest such sum (the weight is
            ``params["weight"]``: robustness, paper or frequency).
        weight: (V,) the sums, before normalisation.
        contacts: (V,) number of placements in which the vertex is in the chunk.
        original_vertices: vertices of the visual mesh before subdivision.
        placements: placements summed.
        params: how it was computed (``weight``, ``height_fraction``,
            ``fitness_offset``, ``max_edge``, ``criterion`` "height" or "distance",
            ``support_spacing``).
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


def placement_weights(
    placements: PlacementSet, weight: HeatmapWeight, fitness_offset: float
) -> np.ndarray:
    """What each placement credits to its contact chunk.

    Args:
        placements: n placements.
        weight: ``"robustness"``, ``"paper"`` or ``"frequency"`` (module docstring).
        fitness_offset: f_min, for ``"paper"``; must be below every fitness.

    Returns:
        (n,) weights ≥ 0: for ``"robustness"`` in [0, 1], −log₁₀ max(σ_DR, 10⁻¹²)
        mapped linearly from the placements' least robust (0) to their most robust (1);
        for ``"paper"`` fitness − fitness_offset; for ``"frequency"`` ones.

    Raises:
        ValueError: an unknown weight, a fitness not above ``fitness_offset``
            (``"paper"``), or placements without a DR label (``"robustness"``).
    """
    if weight not in HEATMAP_WEIGHTS:
        raise ValueError(f"weight must be one of {', '.join(HEATMAP_WEIGHTS)}; got {weight!r}")
    n = len(placements)
    if weight == "frequency":
        return np.ones(n)
    if weight == "paper":
        fitness = placements.fitness
        if n and not np.all(fitness > fitness_offset):
            raise ValueError(
                f"every fitness must be above fitness_offset={fitness_offset} (lowest: "
                f"{np.nanmin(fitness):.6g}); give a lower offset"
            )
        return fitness - fitness_offset
    sigma = placements.dr_variance_mean
    if n and not (np.all(placements.dr_ran) and np.all(np.isfinite(sigma))):
        missing = int(np.sum(~placements.dr_ran | ~np.isfinite(sigma)))
        raise ValueError(
            f"the robustness weight needs the DR variance of every placement; {missing} of "
            f"{n} have none (run the DR filter, or use weight='frequency' or 'paper')"
        )
    if n == 0:
        return np.ones(0)
    quality = -np.log10(np.maximum(sigma, ROBUSTNESS_VARIANCE_FLOOR))
    lo, hi = float(quality.min()), float(quality.max())
    if hi - lo <= 0.0:
        return np.ones(n)
    return (quality - lo) / (hi - lo)


def contact_heatmap(
    placements: PlacementSet,
    scene: SceneGeometry,
    *,
    weight: HeatmapWeight = DEFAULT_HEATMAP_WEIGHT,
    height_fraction: float = DEFAULT_HEIGHT_FRACTION,
    fitness_offset: float = DEFAULT_FITNESS_OFFSET,
    max_edge: float | None = None,
    criterion: str | None = None,
) -> Heatmap:
    """Contact heatmap as the paper's appendix A defines it, with a choice of weight.

    For each placement, the object's surface points within ``height_fraction`` of the
    object's height (its extent along gravity in that pose) from the support surface
    form the contact chunk; each point of the chunk is credited the placement's weight
    (:func:`placement_weights`). Appendix A's weight is the fitness shifted positive
    (``weight="paper"``: ``fitness − fitness_offset``, the offset being the QD-score
    offset f_min; with the paper's f_min = −10⁴ and σ ≤ 10⁻⁶ the weights are equal to
    within 10⁻¹⁰ and the map is a contact frequency, ``weight="frequency"``). The
    default, ``"robustness"``, weights by −log σ_DR instead, so that the map shows the
    quality of the contacts, as the paper's caption says it does. The credits are
    summed over the placements and divided by their maximum.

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
        weight: ``"robustness"`` (default; needs the DR labels), ``"paper"`` or
            ``"frequency"``.
        height_fraction: size of the chunk as a share of the object's height.
        fitness_offset: subtracted from the fitness (``weight="paper"``); must be
            below every fitness.
        max_edge: subdivide the visual mesh's edges longer than this (m); default
            ``DEFAULT_EDGE_FRACTION`` × the object's bounding-box diagonal.
        criterion: ``"height"`` or ``"distance"``; default by the support's convexity.

    Raises:
        ValueError: invalid parameters, a fitness not above ``fitness_offset``
            (``"paper"``), or a placement without DR variance (``"robustness"``).
    """
    if not 0.0 < height_fraction <= 1.0:
        raise ValueError(f"height_fraction must be in (0, 1], got {height_fraction}")
    criterion = criterion or ("height" if scene.support_convex else "distance")
    if criterion not in {"height", "distance"}:
        raise ValueError(f"criterion must be 'height' or 'distance', got {criterion!r}")
    credit = placement_weights(placements, weight, fitness_offset)
    diag = scene.object_diagonal
    edge = float(max_edge) if max_edge is not None else DEFAULT_EDGE_FRACTION * diag
    if edge <= 0:
        raise ValueError(f"max_edge must be positive, got {edge}")
    vertices, faces = densified_mesh(scene.object_mesh, edge)
    while len(vertices) > _MAX_HEATMAP_VERTICES:
        edge *= 1.5
        vertices, faces = densified_mesh(scene.object_mesh, edge)
    n_orig = len(scene.object_mesh.vertices)
    sums = np.zeros(len(vertices))
    contacts = np.zeros(len(vertices), dtype=np.int64)
    params: dict[str, Any] = {
        "weight": weight,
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
    per_chunk = max(1, POINTS_PER_CHUNK // max(1, len(vertices)))
    support_ceiling = float(np.max(scene.heights(np.asarray(scene.support_mesh.vertices))))
    for start in range(0, len(placements), per_chunk):
        stop = min(start + per_chunk, len(placements))
        pts = transform_vertices(vertices, rotation[start:stop], placements.position[start:stop])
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
        sums += credit[start:stop] @ chunk
        contacts += chunk.sum(axis=0)
    top_weight = float(sums.max()) if len(sums) else 0.0
    score = sums / top_weight if top_weight > 0 else np.zeros_like(sums)
    logger.info(
        "contact heatmap",
        extra={
            "action": "heatmap",
            "scenario": scene.name,
            "placements": len(placements),
            "vertices": len(vertices),
            "criterion": criterion,
            "weight": params["weight"],
        },
    )
    return Heatmap(
        vertices=vertices,
        faces=faces,
        score=score,
        weight=sums,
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
