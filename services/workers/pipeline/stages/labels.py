"""The ``labels`` stage: the placements' edge flags, pose modes, COM heights; resting poses.

The labels are the report's (its edge rule and pose modes,
:mod:`placeit.datasets.analysis`), computed once here from the placements' poses and
the scene and written as the ``placements.parquet`` columns ``edge``, ``mode`` and
``com_height``; the report reads them back. The resting poses
(:func:`~placeit.datasets.analysis.resting_poses`) go to the dataset metadata
(``resting_poses``), the job summary and the card, beside the coverage. Both depend on
the poses only (not on DR's σ), so the stage runs after the cross-check and before the
dataset, on every job, and is deterministic: it draws nothing (its seed key, 5, is
reserved for it all the same, so a later stochastic label never shifts another stage's
draws; docs/design.md §9).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from placeit.datasets.analysis import (
    LABEL_COLUMNS,
    RESTING_POSES_DEFINITION,
    PlacementLabels,
    PlacementSet,
    RestingPoses,
    SceneGeometry,
    placement_labels,
    resting_poses,
    symmetry_of,
)
from placeit.workers.pipeline.stage import DatasetPart, Stage, StageContext

__all__ = ["STAGE", "LabelsResult"]


@dataclass(frozen=True)
class LabelsResult:
    """The ``labels`` stage's result.

    Attributes:
        labels: the placements' edge flags, pose modes and COM heights.
        resting: their resting-pose classes.
    """

    labels: PlacementLabels
    resting: RestingPoses


def _run(ctx: StageContext, options: None) -> LabelsResult:
    pos, quat = ctx.search.poses()
    n = len(pos)
    ctx.clock.enter("labels", total=n)
    placements = PlacementSet.from_poses(pos, quat, np.zeros(n))
    scene = SceneGeometry.from_resolved(ctx.resolved)
    labels = placement_labels(placements, scene)
    symmetry = symmetry_of(scene, ctx.resolved.spec.object.symmetry)
    resting = resting_poses(placements, scene, symmetry)
    ctx.clock.report(done=n, total=n)
    return LabelsResult(labels, resting)


def _dataset(result: LabelsResult, ctx: StageContext) -> DatasetPart:
    return DatasetPart(
        columns=result.labels.columns(), metadata={"resting_poses": result.resting.to_dict()}
    )


def _summary(result: LabelsResult, ctx: StageContext) -> dict[str, Any]:
    modes = result.labels.mode
    return {
        "resting_poses": result.resting.count,
        "resting_poses_definition": RESTING_POSES_DEFINITION,
        "edge_poses": int(result.labels.edge.sum()),
        "pose_modes": int(modes.max()) + 1 if len(modes) else 0,
    }


STAGE = Stage(
    name="labels", label="placement labels", run=_run, order=5, seed_key=5,
    dataset=_dataset, summary=_summary, adds_columns=LABEL_COLUMNS,
)  # fmt: skip
