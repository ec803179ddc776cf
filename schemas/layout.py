"""The dataset folder's layout and the stage-seed rule: contracts every layer shares.

A dataset folder holds its Parquet files (names below) and, when the report stage ran,
``report/`` (:data:`REPORT_FOLDER`). A job's random draws come from one seed per stage:
child ``key`` of the job seed, where ``key`` is the stage's fixed seed key (recorded in
every dataset's metadata as ``stage_seed_keys``), so adding a stage never changes
another stage's draws and a dataset's draws can be recomputed from its metadata
(``placeit verify --physics``).
"""

from __future__ import annotations

import numpy as np

from placeit.schemas.datasets import (
    EVALUATIONS_FILE,
    GRASP_PLACE_PAIRS_FILE,
    GRASPS_FILE,
    PLACEMENTS_FILE,
)

__all__ = [
    "DATASET_FILES",
    "EVALUATIONS_FILE",
    "GRASPS_FILE",
    "GRASP_PLACE_PAIRS_FILE",
    "PLACEMENTS_FILE",
    "REPORT_FOLDER",
    "REPORT_HTML",
    "REPORT_JSON",
    "stage_seed",
]

REPORT_FOLDER = "report"
"""Where the report stage writes the report inside the dataset folder."""

REPORT_HTML = "report.html"
"""The report page, in :data:`REPORT_FOLDER`."""

REPORT_JSON = "report.json"
"""The report's figures and facts, in :data:`REPORT_FOLDER`."""

DATASET_FILES = (EVALUATIONS_FILE, PLACEMENTS_FILE, GRASPS_FILE, GRASP_PLACE_PAIRS_FILE)
"""The Parquet files the engine's stages write (the last two only with QDGP)."""


def stage_seed(job_seed: int, seed_key: int) -> np.random.SeedSequence:
    """The seed of one stage of a job: child ``seed_key`` of the job seed.

    Args:
        job_seed: the job's seed (≥ 0).
        seed_key: the stage's seed key (≥ 0; the dataset metadata's ``stage_seed_keys``).

    Raises:
        ValueError: a negative seed or key.
    """
    if job_seed < 0 or seed_key < 0:
        raise ValueError(f"seed and seed key must be >= 0, got {job_seed} and {seed_key}")
    return np.random.SeedSequence(job_seed, spawn_key=(seed_key,))
