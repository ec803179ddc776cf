"""The checkpointing local executor: same dataset as run_job_locally, resumable, cancellable."""

from __future__ import annotations

import logging
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from placeit.schemas.jobs import JobSpec
from placeit.workers.checkpoints import LocalCheckpoint, request_fingerprint
from placeit.workers.executors import JobCancelled, LocalExecutor, make_executor
from placeit.workers.jobs import DataLayout, job_request, resolve_job_spec
from placeit.workers.local import JobRequest, run_job_locally
from tests.workers.jobs_testing import job_spec, visible_files


@pytest.fixture(scope="module")
def request_200() -> JobRequest:
    spec = resolve_job_spec(JobSpec.model_validate(job_spec()))
    return job_request(spec, DataLayout(Path("/nonexistent")))


@pytest.fixture(scope="module")
def reference(request_200: JobRequest, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The dataset of run_job_locally (the pipeline without checkpoints)."""
    out = tmp_path_factory.mktemp("reference")
    run_job_locally(request_200, out)
    return out


def _tables_equal(a: Path, b: Path) -> None:
    for name in ("placements.parquet", "evaluations.parquet"):
        ta, tb = pq.read_table(a / name), pq.read_table(b / name)
        assert ta.equals(tb, check_metadata=True), name


def test_same_dataset_as_run_job_locally(
    request_200: JobRequest, reference: Path, tmp_path: Path
) -> None:
    summary = LocalExecutor(checkpoint_every=50)(
        request_200, tmp_path / "out", checkpoint_path=tmp_path / "ckpt" / "checkpoint.pkl"
    )
    assert summary.evaluations == 200
    assert [f.name for f in summary.files] == ["evaluations.parquet", "placements.parquet"]
    _tables_equal(reference, tmp_path / "out")


def test_cancel_then_resume_gives_the_undisturbed_dataset(
    request_200: JobRequest,
    reference: Path,
    tmp_path: Path,
    caplog: pytest.LogCaptureFixture,
) -> None:
    checkpoint = tmp_path / "job" / "checkpoint.pkl"
    seen: list[int] = []

    def on_progress(p: object) -> None:
        if hasattr(p, "evaluations"):
            seen.append(p.evaluations)

    with pytest.raises(JobCancelled):
        LocalExecutor(checkpoint_every=1000)(
            request_200,
            tmp_path / "out",
            checkpoint_path=checkpoint,
            on_progress=on_progress,
            should_cancel=lambda: len(seen) >= 2,
        )
    assert seen == [50, 100]
    assert not (tmp_path / "out").exists()  # nothing written on cancel
    restored = LocalCheckpoint(checkpoint, request_fingerprint(request_200)).load()
    assert restored is not None and restored.evaluations == 100

    with caplog.at_level(logging.INFO, logger="placeit.workers.local"):
        summary = LocalExecutor(checkpoint_every=1000)(
            request_200, tmp_path / "out", checkpoint_path=checkpoint
        )
    resumed = [r for r in caplog.records if getattr(r, "action", None) == "resume"]
    assert len(resumed) == 1 and resumed[0].evaluations == 100
    assert summary.evaluations == 200
    _tables_equal(reference, tmp_path / "out")
    assert visible_files(tmp_path / "out") == ["evaluations.parquet", "placements.parquet"]


def test_a_checkpoint_of_another_request_is_ignored(
    request_200: JobRequest, tmp_path: Path
) -> None:
    checkpoint = tmp_path / "checkpoint.pkl"
    with pytest.raises(JobCancelled):
        LocalExecutor(checkpoint_every=1000)(
            request_200, tmp_path / "a", checkpoint_path=checkpoint, should_cancel=lambda: True
        )
    other = JobRequest(
        scenario=request_200.scenario,
        method=request_200.method,
        budget=request_200.budget,
        seed=request_200.seed + 1,
        search=request_200.search,
        dr=request_200.dr,
    )
    assert LocalCheckpoint(checkpoint, request_fingerprint(request_200)).load() is not None
    assert LocalCheckpoint(checkpoint, request_fingerprint(other)).load() is None
    checkpoint.write_bytes(b"not a pickle")
    assert LocalCheckpoint(checkpoint, request_fingerprint(request_200)).load() is None


def test_cancel_without_a_checkpoint_path_writes_nothing(
    request_200: JobRequest, tmp_path: Path
) -> None:
    polls: list[int] = []

    def should_cancel() -> bool:
        polls.append(1)
        return len(polls) > 3

    with pytest.raises(JobCancelled, match="after 150 evaluations"):
        run_job_locally(request_200, tmp_path / "out", should_cancel=should_cancel)
    assert list(tmp_path.iterdir()) == []


def test_unknown_executor_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown executor"):
        make_executor("gpu")
