"""The ``labels`` stage: edge, mode and com_height land in placements.parquet, once.

A small real job (the mug on the table) runs with and without the stage: the other
columns are the same, the labels are the report's own rule recomputed on the written
dataset, and the report counts the edge poses and the modes from the columns.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from placeit.datasets.analysis import (
    LABEL_COLUMNS,
    analyse_dataset,
    load_placements,
    placement_labels,
    placement_modes,
    scene_geometry,
)
from placeit.datasets.card import build_info, render_card
from placeit.schemas.datasets import LABEL_FIELDS, PLACEMENTS_SCHEMA
from placeit.schemas.jobs import JobSpec
from placeit.workers.executors import LocalExecutor
from placeit.workers.jobs import resolve_job_spec
from placeit.workers.pipeline import JobContext, JobSummary, StageRegistry, run_job
from placeit.workers.pipeline.registry import discover
from tests.workers.jobs_testing import job_spec


@pytest.fixture(scope="module")
def spec() -> JobSpec:
    return resolve_job_spec(
        JobSpec.model_validate(job_spec(budget=300, dr={"trials": 1}, crosscheck=False))
    )


@pytest.fixture(scope="module")
def labelled(spec: JobSpec, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, JobSummary]:
    out = tmp_path_factory.mktemp("labelled")
    return out, LocalExecutor().run(JobContext(spec, out))


def test_the_stage_has_a_new_seed_key_and_runs_before_the_dataset() -> None:
    registry = discover()
    stage = registry.get("labels")
    assert stage.seed_key == 5 and registry.seed_keys()["labels"] == 5
    assert stage.adds_columns == ("edge", "mode", "com_height") == LABEL_COLUMNS
    names = registry.names()
    assert names.index("crosscheck") < names.index("labels") < names.index("dataset")


def test_the_columns_land_in_placements_parquet_with_their_docs(
    labelled: tuple[Path, JobSummary],
) -> None:
    out, summary = labelled
    table = pq.read_table(out / "placements.parquet")
    assert table.num_rows == summary.placements > 20
    assert table.schema.names == [*PLACEMENTS_SCHEMA.names, *LABEL_COLUMNS]
    for f in LABEL_FIELDS:
        got = table.schema.field(f.name)
        assert got.type == f.type and got.metadata[b"doc"] == f.metadata[b"doc"]
        assert table.column(f.name).null_count == 0
    assert table.schema.field("mode").type == pa.int32()
    # The labels are the report's rule, recomputed from the written dataset.
    placements = load_placements(out)
    again = placement_labels(placements, scene_geometry(out))
    assert np.array_equal(table["edge"].to_numpy(), again.edge)
    assert np.array_equal(table["mode"].to_numpy(), again.mode)
    np.testing.assert_allclose(table["com_height"].to_numpy(), again.com_height, atol=1e-12)
    # A mug at rest on a table top: the COM is above the top, within the mug's size.
    resting = ~table["edge"].to_numpy()
    heights = table["com_height"].to_numpy()[resting]
    assert resting.any() and np.all((heights > 0.02) & (heights < 0.15))


def test_the_other_columns_are_as_without_the_stage(
    spec: JobSpec, labelled: tuple[Path, JobSummary], tmp_path: Path
) -> None:
    without = StageRegistry(tuple(s for s in discover().stages if s.name != "labels"))
    summary = run_job(LocalExecutor(), JobContext(spec, tmp_path), registry=without)
    assert summary.resting_poses is None
    plain = pq.read_table(tmp_path / "placements.parquet")
    labelled_table = pq.read_table(labelled[0] / "placements.parquet")
    assert labelled_table.select(plain.schema.names).equals(plain)
    evaluations = pq.read_table(tmp_path / "evaluations.parquet")
    assert pq.read_table(labelled[0] / "evaluations.parquet").equals(evaluations)


def test_the_report_counts_what_the_columns_hold(labelled: tuple[Path, JobSummary]) -> None:
    out, summary = labelled
    table = pq.read_table(out / "placements.parquet")
    edge, mode = table["edge"].to_numpy(), table["mode"].to_numpy()
    analysis = analyse_dataset(out)
    numbers = analysis.to_dict()
    assert numbers["statistics"]["edge_poses"] == int(edge.sum())
    counts = [m["count"] for m in numbers["pose_modes"]["modes"]]
    assert counts == np.bincount(mode[mode >= 0]).tolist()
    assert np.array_equal(analysis.pose_modes.labels, mode)
    # The same counts as the report found before the columns existed.
    placements = load_placements(out)
    before = placement_modes(placements, analysis.scene, rng=np.random.default_rng(0))
    assert [m.count for m in before.modes] == counts
    assert int(before.edge.sum()) == int(edge.sum())
    # resting_poses: in the summary, the metadata, the report and the card.
    meta = json.loads(table.schema.metadata[b"placeit"])
    assert meta["stage_seed_keys"]["labels"] == 5
    rest = meta["resting_poses"]
    assert summary.resting_poses == rest["count"] == len(rest["class_sizes"])
    assert 1 <= rest["count"] <= summary.placements and sum(rest["class_sizes"]) == len(table)
    assert rest["invariant"] is True  # a table top
    assert summary.stages["labels"]["edge_poses"] == int(edge.sum())
    assert numbers["statistics"]["resting_poses"] == rest["count"]
    card = render_card(build_info(out))
    assert f"| resting_poses | {rest['count']} |" in card


def test_stored_labels_must_be_the_modes_numbering(labelled: tuple[Path, JobSummary]) -> None:
    out, _ = labelled
    placements, scene = load_placements(out), scene_geometry(out)
    mode = pq.read_table(out / "placements.parquet")["mode"].to_numpy()
    edge = pq.read_table(out / "placements.parquet")["edge"].to_numpy()
    with pytest.raises(ValueError, match="both"):
        placement_modes(placements, scene, labels=mode)
    with pytest.raises(ValueError, match="each used"):
        placement_modes(placements, scene, labels=mode + 1, edge=edge)
    with pytest.raises(ValueError, match="shape"):
        placement_modes(placements, scene, labels=mode[:-1], edge=edge[:-1])
