"""Every analysis of one dataset in one result (:func:`analyse_dataset`) and its files."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from placeit.datasets.analysis.coverage import CoverageCurve, coverage_curve
from placeit.datasets.analysis.heatmap import (
    DEFAULT_FITNESS_OFFSET,
    DEFAULT_HEATMAP_WEIGHT,
    Heatmap,
    HeatmapWeight,
    contact_heatmap,
    write_heatmap,
)
from placeit.datasets.analysis.histogram import VarianceHistogram, variance_histogram
from placeit.datasets.analysis.labels import dataset_labels
from placeit.datasets.analysis.modes import PoseModes, placement_modes
from placeit.datasets.analysis.placements import PlacementSet, load_placements
from placeit.datasets.analysis.reading import read_metadata, scenario_of
from placeit.datasets.analysis.resting import resting_poses, symmetry_of
from placeit.datasets.analysis.scene import SceneGeometry, edge_mask, scene_geometry
from placeit.datasets.files import published_folder
from placeit.engine.atomic_files import write_atomic
from placeit.schemas.scenario import ScenarioSpec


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
        histogram_placements: the placements the histogram counts, which its modes'
            sample rows index: ``placements`` pooled with the ``pooled`` datasets', less
            the edge poses when ``exclude_edges``.
        coverage: coverage curve of the dataset.
        references: coverage curves of reference datasets (random sampling).
        params: the options used.
        resting_poses: the distinct resting poses (the metadata's ``resting_poses``, or
            computed for a dataset written before it; :func:`resting_poses`).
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
    histogram_placements: PlacementSet
    coverage: CoverageCurve
    references: tuple[CoverageCurve, ...]
    params: dict[str, Any]
    resting_poses: dict[str, Any]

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
            "resting_poses": int(self.resting_poses["count"]),
            "frame_off_footprint": int((~self.scene.support_top(p.position)[1]).sum()),
            "fitness_median": float(np.median(p.fitness)) if len(p) else None,
            "dr_variance_median": float(np.nanmedian(p.dr_variance_mean)) if dr.any() else None,
        }

    def to_dict(self) -> dict[str, Any]:
        """Every number of the analysis, JSON-ready."""
        return {
            "dataset": str(published_folder(self.dataset_dir)),
            "scenario": self.scene.name,
            "pooled": list(self.pooled),
            "params": self.params,
            "statistics": self.statistics(),
            "coverage": self.coverage.to_dict(),
            "resting_poses": self.resting_poses,
            "coverage_references": [c.to_dict() for c in self.references],
            "heatmap": self.heatmap.to_dict(),
            "pose_modes": self.pose_modes.to_dict(self.placements),
            "variance_histogram": self.histogram.to_dict(self.histogram_placements),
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
    heatmap_weight: HeatmapWeight | None = None,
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
        heatmap_weight: the heatmap's weight (``placeit.datasets.analysis.heatmap``:
            ``"robustness"``, ``"paper"`` or ``"frequency"``); ``None`` is
            ``"robustness"`` (it shows quality) when every placement has a DR label,
            else ``"frequency"`` (a dataset made without the DR filter).
        detect_edges: see :func:`edge_mask`.
        seed: seeds the choice of sample placements.

    Raises:
        AnalysisError: a folder is not a dataset, or the scenario cannot be found.
        MeshError: a mesh cannot be loaded.
    """
    dataset_dir = Path(dataset_dir)
    meta = read_metadata(dataset_dir)
    spec = scenario if scenario is not None else scenario_of(dataset_dir, mesh_dir)
    scene = scene_geometry(dataset_dir, mesh_dir=mesh_dir, cache_dir=cache_dir, scenario=spec)
    own = load_placements(dataset_dir)
    everything = load_placements([dataset_dir, *pooled]) if pooled else own
    rng_modes, rng_hist = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
    if detect_edges is None:  # the default rule: the labels the dataset stores
        labels = dataset_labels(dataset_dir, own, scene)
        edge = labels.edge
        modes = labels.modes(own, scene, rng=rng_modes)
    else:
        edge = edge_mask(own, scene, detect=detect_edges)
        modes = placement_modes(own, scene, detect_edges=detect_edges, rng=rng_modes)
    resting = meta.get("resting_poses")
    if not isinstance(resting, dict):  # a dataset written before the measure
        resting = resting_poses(own, scene, symmetry_of(scene, spec.object.symmetry)).to_dict()
    heat_rows = ~edge if exclude_edges else np.ones(len(own), dtype=bool)
    if robust_only_heatmap:
        heat_rows &= own.robust
    offset = float(meta.get("search", {}).get("f_min", DEFAULT_FITNESS_OFFSET))
    heat_set = own.subset(heat_rows)
    if heatmap_weight is None:
        heatmap_weight = DEFAULT_HEATMAP_WEIGHT if heat_set.dr_ran.all() else "frequency"
    heatmap = contact_heatmap(heat_set, scene, weight=heatmap_weight, fitness_offset=offset)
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
        histogram_placements=hist_set,
        coverage=coverage_curve(dataset_dir),
        references=tuple(coverage_curve(r) for r in references),
        params={
            "exclude_edges": exclude_edges,
            "robust_only_heatmap": robust_only_heatmap,
            "heatmap_weight": heatmap_weight,
            "detect_edges": detect_edges,
            "seed": seed,
            "fitness_offset": offset,
        },
        resting_poses=resting,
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
