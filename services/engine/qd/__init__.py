"""Quality-diversity search: optimisers (ask/tell) and the measurement archive."""

from __future__ import annotations

from placeit.engine.qd.measurement import (
    CurvePoint,
    MeasureGrid,
    MeasurementArchive,
    MeasurementCurve,
)
from placeit.engine.qd.optimizers import (
    CmaMae,
    Elites,
    MapElites,
    Optimizer,
    RandomSampler,
    make_optimizer,
    optimizer_from_state,
)

__all__ = [
    "CmaMae",
    "CurvePoint",
    "Elites",
    "MapElites",
    "MeasureGrid",
    "MeasurementArchive",
    "MeasurementCurve",
    "Optimizer",
    "RandomSampler",
    "make_optimizer",
    "optimizer_from_state",
]
