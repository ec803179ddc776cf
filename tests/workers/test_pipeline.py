"""The job pipeline on the local executors: one dataset, however it is run or resumed.

The reference is one uninterrupted run in this process without checkpoints; a pool of
processes, a checkpointed run, and runs cancelled during the search or during DR and
resumed must all give its dataset bit for bit.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from placeit.schemas.datasets import CROSSCHECK_SUFFIXES
from placeit.schemas.jobs import JobSpec
from placeit.schemas.layout import stage_seed
from placeit.workers.checkpoints import StageCheckpoint, job_identity
from placeit.workers.executors import LocalExecutor, make_executor
from placeit.workers.jobs import resolve_job_spec
from placeit.workers.pipeline import (
    JobCancelled,
    JobContext,
    JobProgress,
    default_registry,
)
from tests.workers.jobs_testing import job_spec, run_mujoco_job, visible_files


@pytest.fixture(scope="module")
def spec() -> JobSpec:
    """200 evaluations of MAP-Elites in batches of 50, DR with 2 trials."""
    return resolve_job_spec(JobSpec.model_validate(job_spec(dr={"trials": 2})))


@pytest.fixture(scope="module")
def reference(spec: JobSpec, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The dataset of one uninterrupted in-process run without checkpoints."""
    out = tmp_path_factory.mktemp("reference")
    LocalExecutor().run(JobContext(spec, out))
    return out


def tables_equal(a: Path, b: Path) -> None:
    for name in ("placements.parquet", "evaluations.parquet"):
        ta, tb = pq.read_table(a / name), pq.read_table(b / name)
        assert ta.equals(tb, check_metadata=True), name


def test_stage_seeds_are_fixed_children_of_the_job_seed() -> None:
    keys = default_registry().seed_keys()
    # search and dr are SeedSequence(seed).spawn(2): datasets of earlier versions hold.
    assert keys == {
        "search": 0,
        "dr": 1,
        "grasps": 2,
        "pairs": 3,
        "crosscheck": 4,
        "labels": 5,
        "deploy": 6,
    }
    for stage, child in zip(("search", "dr"), np.random.SeedSequence(7).spawn(2), strict=True):
        state = stage_seed(7, keys[stage]).generate_state(4).tolist()
        assert state == child.generate_state(4).tolist()
    # Every stage has its own stream; adding one never renumbers the others.
    states = {s: tuple(stage_seed(7, k).generate_state(2)) for s, k in keys.items()}
    assert len(set(states.values())) == len(keys)
    with pytest.raises(ValueError, match=">= 0"):
        stage_seed(7, -1)


def test_a_pool_and_a_checkpointed_run_give_the_reference_dataset(
    spec: JobSpec, reference: Path, tmp_path: Path
) -> None:
    progress: list[JobProgress] = []
    summary = LocalExecutor(processes=2, checkpoint_every=50).run(
        JobContext(spec, tmp_path / "out", work_dir=tmp_path / "job", on_progress=progress.append)
    )
    assert summary.evaluations == 200 and summary.resumed_from == 0
    assert summary.executor["processes"] == 2
    assert [f.name for f in summary.files] == ["evaluations.parquet", "placements.parquet"]
    tables_equal(reference, tmp_path / "out")
    stages = [p.stage for p in progress]
    assert stages[0] == "prepare" and stages[-2:] == ["dataset", "done"]
    assert [p.evaluations for p in progress if p.stage == "search"][-1] == 200
    last_dr = [p for p in progress if p.stage == "dr"][-1]
    assert last_dr.stage_done == last_dr.stage_total == summary.placements
    assert set(summary.stage_seconds) == {
        "prepare", "search", "dr", "crosscheck", "labels", "dataset",
    }  # fmt: skip
    # Every stage left its checkpoint in the working folder, for the caller to delete.
    assert sorted(p.name for p in (tmp_path / "job").iterdir()) == [
        "crosscheck.ckpt",
        "dr.ckpt",
        "search.ckpt",
        "search.ckpt.log",
    ]


def test_cancelled_during_the_search_then_resumed_gives_the_reference(
    spec: JobSpec, reference: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    work = tmp_path / "job"
    seen: list[int] = []

    def on_progress(p: JobProgress) -> None:
        if p.stage == "search" and p.evaluations:
            seen.append(p.evaluations)

    with pytest.raises(JobCancelled, match="after 100 evaluations"):
        LocalExecutor(checkpoint_every=1000).run(
            JobContext(
                spec,
                tmp_path / "out",
                work_dir=work,
                on_progress=on_progress,
                should_cancel=lambda: len(seen) >= 2,
            ),
        )
    assert seen == [50, 100]
    assert not (tmp_path / "out").exists()  # nothing written on cancel
    with caplog.at_level(logging.INFO, logger="placeit.workers.pipeline"):
        summary = LocalExecutor(processes=2).run(JobContext(spec, tmp_path / "out", work_dir=work))
    resumed = [r for r in caplog.records if getattr(r, "action", None) == "resume"]
    assert [r.evaluations for r in resumed] == [100]
    assert summary.resumed_from == 100 and summary.evaluations == 200
    tables_equal(reference, tmp_path / "out")
    assert visible_files(tmp_path / "out") == [
        "README.md", "evaluations.parquet", "meta", "meta/info.json", "placements.parquet",
    ]  # fmt: skip


def test_cancelled_during_dr_then_resumed_redoes_no_test(
    spec: JobSpec, reference: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    work = tmp_path / "job"
    dr_seen: list[int] = []

    def on_progress(p: JobProgress) -> None:
        if p.stage == "dr" and p.stage_done:
            dr_seen.append(p.stage_done)

    executor = LocalExecutor(dr_chunk=4)
    with pytest.raises(JobCancelled, match="during dr"):
        executor.run(
            JobContext(
                spec,
                tmp_path / "out",
                work_dir=work,
                on_progress=on_progress,
                should_cancel=lambda: len(dr_seen) >= 2,
            ),
        )
    assert dr_seen == [4, 8]
    saved = StageCheckpoint(work / "dr.ckpt", "dr", job_identity(spec)).load()
    assert len(saved["results"].robust) == 8  # the two chunks done are kept

    tested: list[int] = []
    with caplog.at_level(logging.INFO, logger="placeit.workers.pipeline"):
        summary = executor.run(
            JobContext(
                spec,
                tmp_path / "out",
                work_dir=work,
                on_progress=lambda p: tested.append(p.stage_done) if p.stage == "dr" else None,
            ),
        )
    assert tested[0] == 8  # DR picked up where it stopped
    assert summary.resumed_from == 200  # the search was already done
    assert any(getattr(r, "placements", None) == 8 for r in caplog.records)
    tables_equal(reference, tmp_path / "out")


def test_a_checkpoint_of_another_job_is_discarded(
    spec: JobSpec, reference: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    work = tmp_path / "job"
    other = JobSpec.model_validate({**spec.model_dump(mode="json"), "seed": spec.seed + 1})
    with pytest.raises(JobCancelled):
        LocalExecutor().run(
            JobContext(other, tmp_path / "a", work_dir=work, should_cancel=lambda: True)
        )
    assert (work / "search.ckpt").is_file()
    with caplog.at_level(logging.WARNING, logger="placeit.workers.pipeline"):
        summary = LocalExecutor().run(JobContext(spec, tmp_path / "out", work_dir=work))
    assert summary.resumed_from == 0
    assert any(getattr(r, "action", "") == "checkpoint_discarded" for r in caplog.records)
    tables_equal(reference, tmp_path / "out")


def test_cancel_without_a_working_folder_writes_nothing(spec: JobSpec, tmp_path: Path) -> None:
    polls: list[int] = []

    def should_cancel() -> bool:
        polls.append(1)
        return len(polls) > 3

    with pytest.raises(JobCancelled, match="after 150 evaluations"):
        LocalExecutor().run(JobContext(spec, tmp_path / "out", should_cancel=should_cancel))
    assert list(tmp_path.iterdir()) == []


def test_placements_are_the_elites_or_every_success(spec: JobSpec, tmp_path: Path) -> None:
    every = JobSpec.model_validate(
        {**spec.model_dump(mode="json"), **{"placements": "successes", "dr": {"trials": 0}}}
    )
    summary = LocalExecutor().run(JobContext(every, tmp_path / "all"))
    assert summary.placements == summary.statuses["success"] and summary.robust is None
    table = pq.read_table(tmp_path / "all" / "placements.parquet")
    evals = pq.read_table(tmp_path / "all" / "evaluations.parquet").to_pandas()
    success = evals.index[evals["status"] == "success"].to_numpy()
    np.testing.assert_array_equal(table.column("eval_index").to_numpy(), success)
    assert table.column("robust").null_count == table.num_rows
    # Without DR the second engine still says whether each pose stays, but gives no label.
    assert table.column("mj_stays").null_count == 0
    assert table.column("mj_robust").null_count == table.num_rows
    assert table.column("engines_agree").null_count == table.num_rows


def test_every_placement_is_checked_in_the_second_engine(reference: Path) -> None:
    table = pq.read_table(reference / "placements.parquet").to_pandas()
    assert table["mj_stays"].notna().all() and table["mj_robust"].notna().all()
    own, other = table["robust_search_engine"].to_numpy(bool), table["mj_robust"].to_numpy(bool)
    np.testing.assert_array_equal(table["engines_agree"].to_numpy(bool), own & other)
    # robust_in both_engines (the default with the cross-check): robust in both engines.
    np.testing.assert_array_equal(table["robust"].to_numpy(bool), own & other)
    # Bullet's resting mugs rest in MuJoCo too (RESULTS: 98.8 % on the nine scenarios).
    assert table["mj_stays"].mean() > 0.9
    assert (table["mj_pos_drift"] >= 0).all() and (table["dr_trials_run"] >= 1).all()
    meta = json.loads(pq.read_table(reference / "placements.parquet").schema.metadata[b"placeit"])
    assert meta["crosscheck"]["engine"] == "mujoco" and "settings" in meta["crosscheck"]
    assert meta["crosscheck"]["searched_in"] == "bullet"
    assert meta["robust_in"] == "both_engines"
    assert table[[f"bt_{s}" for s in CROSSCHECK_SUFFIXES]].isna().all().all()


def test_robust_in_the_search_engine_alone_is_one_switch_away(
    spec: JobSpec, reference: Path, tmp_path: Path
) -> None:
    one = spec.model_copy(update={"robust_in": "search_engine"})
    summary = LocalExecutor().run(JobContext(one, tmp_path / "one"))
    table = pq.read_table(tmp_path / "one" / "placements.parquet").to_pandas()
    both = pq.read_table(reference / "placements.parquet").to_pandas()
    # The same search, DR and cross-check; only what robust asks differs.
    for name in ("eval_index", "robust_search_engine", "mj_robust", "engines_agree"):
        np.testing.assert_array_equal(table[name].to_numpy(), both[name].to_numpy(), name)
    np.testing.assert_array_equal(table["robust"], table["robust_search_engine"])
    assert summary.robust == int(table["robust"].sum())
    assert summary.stages["crosscheck"]["robust_in"] == "search_engine"
    assert summary.stages["crosscheck"]["robust_both_engines"] == int(both["robust"].sum())
    meta = json.loads(
        pq.read_table(tmp_path / "one" / "placements.parquet").schema.metadata[b"placeit"]
    )
    assert meta["robust_in"] == "search_engine"
    # Both engines asked for without the other engine's check: refused, saying what to do.
    with pytest.raises(ValueError, match="crosscheck: true, or robust_in: search_engine"):
        JobSpec.model_validate(
            {**spec.model_dump(mode="json"), "crosscheck": False, "robust_in": "both_engines"}
        )
    assert (
        JobSpec.model_validate({**spec.model_dump(mode="json"), "crosscheck": False}).robust_rule
        == "search_engine"
    )


@pytest.fixture(scope="module")
def mujoco_job(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The reference job searched and DR-tested in MuJoCo: its cross-check is in Bullet."""
    return run_mujoco_job(tmp_path_factory.mktemp("mujoco-job"), dr={"trials": 2})


def test_a_mujoco_job_is_checked_in_bullet(mujoco_job: Path) -> None:
    placements = pq.read_table(mujoco_job / "placements.parquet")
    table = placements.to_pandas()
    assert len(table) > 0
    # Filled: the Bullet columns; null: the MuJoCo cross-check of a Bullet search.
    for suffix in CROSSCHECK_SUFFIXES:
        assert placements.column(f"bt_{suffix}").null_count == 0, suffix
        assert placements.column(f"mj_{suffix}").null_count == len(table), suffix
    np.testing.assert_array_equal(
        table["engines_agree"].to_numpy(bool),
        table["robust_search_engine"].to_numpy(bool) & table["bt_robust"].to_numpy(bool),
    )
    np.testing.assert_array_equal(table["robust"], table["engines_agree"])
    # MuJoCo's resting mugs rest in Bullet too; the drifts are real measurements.
    assert table["bt_stays"].mean() > 0.9
    stays = (table["bt_pos_drift"] <= 0.005) & (table["bt_rot_drift"] <= np.radians(5.0))
    np.testing.assert_array_equal(stays.to_numpy(), table["bt_stays"].to_numpy(bool))
    meta = json.loads(placements.schema.metadata[b"placeit"])
    check = meta["crosscheck"]
    assert (check["engine"], check["searched_in"]) == ("bullet", "mujoco")
    assert check["columns"][0] == "bt_stays" and "settings" not in check


def test_unknown_executor_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown executor"):
        make_executor("gpu")
