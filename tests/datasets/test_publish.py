"""A job's dataset is written with its card, by the one writer of a job's dataset files."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow.parquet as pq

from placeit.datasets.card import CARD_FILE, INFO_FILE
from placeit.schemas.jobs import JobSpec
from placeit.workers.executors import LocalExecutor
from placeit.workers.jobs import resolve_job_spec
from placeit.workers.pipeline import JobContext
from tests.workers.jobs_testing import job_spec


def test_a_jobs_dataset_carries_its_card(tmp_path: Path) -> None:
    spec = resolve_job_spec(JobSpec.model_validate(job_spec(budget=100, dr={"trials": 1})))
    out = tmp_path / "out"
    summary = LocalExecutor().run(JobContext(spec, out))
    info = json.loads((out / INFO_FILE).read_text(encoding="utf-8"))
    card = (out / CARD_FILE).read_text(encoding="utf-8")
    placements = pq.read_table(out / "placements.parquet")
    assert info["dataset"]["summary"]["placements"] == placements.num_rows == summary.placements
    # The card describes the files as written: same names and digests as the summary's.
    assert {f["name"]: f["sha256"] for f in info["dataset"]["files"]} == {
        f.name: f.sha256 for f in summary.files
    }
    assert info["dataset"]["id"] is None  # outside a catalogue: no id
    assert card.startswith("---\n") and "placements.parquet" in card
    # The catalogue records the data files; the card is not among them.
    assert sorted(f.name for f in summary.files) == ["evaluations.parquet", "placements.parquet"]
