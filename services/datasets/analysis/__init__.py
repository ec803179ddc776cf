"""What a placement dataset shows: contact heatmap, DR-variance modes, pose modes, coverage.

Pure functions over a dataset's Parquet files and its scenario's meshes (paper Fig. 5–7,
appendix A); no Ray, HTTP or SQL. Every result is a frozen dataclass of named numpy
arrays with a ``to_dict()`` for JSON. One module per role:

* :mod:`~placeit.datasets.analysis.reading`: a dataset's files, metadata and scenario;
* :mod:`~placeit.datasets.analysis.placements`: its placements as named arrays;
* :mod:`~placeit.datasets.analysis.scene`: the scene geometry and the edge poses;
* :mod:`~placeit.datasets.analysis.heatmap`: the contact heatmap (Fig. 6);
* :mod:`~placeit.datasets.analysis.segments`: the 1-D density segmentation the pose
  modes and the histogram share;
* :mod:`~placeit.datasets.analysis.modes`: the placement (pose) modes;
* :mod:`~placeit.datasets.analysis.histogram`: the σ_DR histogram and its modes (Fig. 7);
* :mod:`~placeit.datasets.analysis.coverage`: the coverage curve (Fig. 5);
* :mod:`~placeit.datasets.analysis.combined`: all of it for one dataset.

This package re-exports every public name of those modules.

Example:
    >>> from placeit.datasets import analysis
    >>> result = analysis.analyse_dataset("out/mug-cma")
    >>> paths = analysis.write_analysis(result, "out/mug-cma/analysis")
    >>> [m.name for m in result.pose_modes.modes]
    ['on its side', 'upright', ...]
"""

from __future__ import annotations

from placeit.datasets.analysis.combined import DatasetAnalysis, analyse_dataset, write_analysis
from placeit.datasets.analysis.coverage import CoverageCurve, coverage_curve
from placeit.datasets.analysis.heatmap import (
    DEFAULT_EDGE_FRACTION,
    DEFAULT_FITNESS_OFFSET,
    DEFAULT_HEIGHT_FRACTION,
    Heatmap,
    colormap,
    contact_heatmap,
    densified_mesh,
    heatmap_table,
    write_heatmap,
)
from placeit.datasets.analysis.histogram import (
    DEFAULT_SIGMA_BANDWIDTH,
    VarianceHistogram,
    VarianceMode,
    variance_histogram,
)
from placeit.datasets.analysis.labels import (
    LABEL_COLUMNS,
    PlacementLabels,
    dataset_labels,
    placement_labels,
    stored_labels,
)
from placeit.datasets.analysis.modes import PoseMode, PoseModes, placement_modes, tilt_name
from placeit.datasets.analysis.placements import OPTIONAL_COLUMNS, PlacementSet, load_placements
from placeit.datasets.analysis.reading import (
    BUNDLE_SCENARIO,
    AnalysisError,
    data_file,
    read_metadata,
    scenario_of,
)
from placeit.datasets.analysis.resting import (
    RESTING_POSES_DEFINITION,
    RestingPoses,
    RestingTolerances,
    SymmetryGroup,
    detect_symmetry,
    resting_poses,
    symmetry_of,
)
from placeit.datasets.analysis.scene import (
    SceneGeometry,
    com_heights,
    com_in_support,
    edge_mask,
    exclude_edge_poses,
    scene_geometry,
)

__all__ = [
    "BUNDLE_SCENARIO",
    "DEFAULT_EDGE_FRACTION",
    "DEFAULT_FITNESS_OFFSET",
    "DEFAULT_HEIGHT_FRACTION",
    "DEFAULT_SIGMA_BANDWIDTH",
    "LABEL_COLUMNS",
    "OPTIONAL_COLUMNS",
    "RESTING_POSES_DEFINITION",
    "AnalysisError",
    "CoverageCurve",
    "DatasetAnalysis",
    "Heatmap",
    "PlacementLabels",
    "PlacementSet",
    "PoseMode",
    "PoseModes",
    "RestingPoses",
    "RestingTolerances",
    "SceneGeometry",
    "SymmetryGroup",
    "VarianceHistogram",
    "VarianceMode",
    "analyse_dataset",
    "colormap",
    "com_heights",
    "com_in_support",
    "contact_heatmap",
    "coverage_curve",
    "data_file",
    "dataset_labels",
    "densified_mesh",
    "detect_symmetry",
    "edge_mask",
    "exclude_edge_poses",
    "heatmap_table",
    "load_placements",
    "placement_labels",
    "placement_modes",
    "read_metadata",
    "resting_poses",
    "scenario_of",
    "scene_geometry",
    "stored_labels",
    "symmetry_of",
    "tilt_name",
    "variance_histogram",
    "write_analysis",
    "write_heatmap",
]
