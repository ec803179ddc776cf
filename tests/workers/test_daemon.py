"""The worker daemon in-process, on real SQLite and PostgreSQL catalogues.

The executor is the real local one; where a test needs a competing worker it is a
real second claim on the same database, not a fake.
"""

from __future__ import annotations

import dataclasses
import shutil
import sqlite3
import threading
import time
from dataclasses import dataclass, field
from datetime import timedelta
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq
import pytest

from placeit.catalog import (
    DatasetNotFound,
    JobQueue,
    JobStatus,
    make_engine,
    utcnow,
)
from placeit.config import DataLayout
from placeit.datasets.catalogue import export_dataset, verify_dataset
from placeit.engine.grasping.hand import hand_geometry
from placeit.schemas.grasping import HandSpec
from placeit.schemas.jobs import JobSpec
from placeit.workers.daemon import AttemptStop, LeaseKeeper, Worker, WorkerConfig
from placeit.workers.executors import LocalExecutor
from placeit.workers.jobs import resolve_job_spec, submit_job
from placeit.workers.pipeline import JobContext, JobProgress, JobSummary
from tests.catalog.catalog_testing import FakeClock
from tests.workers.jobs_testing import Catalogue, job_spec, visible_files

QUIET = WorkerConfig(
    lease_seconds=60, heartbeat_interval=50, poll_interval=0.1, progress_interval=1000
)
"""A config whose first heartbeat (or progress report) never comes during these short jobs."""


def _submit(cat: Catalogue, **overrides: Any) -> str:
    spec = resolve_job_spec(JobSpec.model_validate(job_spec(**overrides)))
    return submit_job(cat.queue, spec).id


def test_a_job_runs_to_a_verified_dataset(catalogue: Catalogue, data_dir: Path) -> None:
    job_id = _submit(catalogue)
    layout = DataLayout(data_dir)
    worker = Worker(catalogue.queue, LocalExecutor(), layout, QUIET)
    outcome = worker.run_once()
    assert outcome is not None and outcome.status == "succeeded", outcome
    job = catalogue.job(job_id)
    assert job.status == JobStatus.SUCCEEDED and job.evaluations == 200
    assert job.progress["stage"] == "done"
    dataset = catalogue.repo.get_dataset_for_job(job_id)
    assert dataset.id == job.dataset_id == outcome.dataset_id
    assert Path(dataset.path) == layout.dataset_dir(dataset.id)
    published = visible_files(layout.datasets)
    assert {
        dataset.id, f"{dataset.id}/evaluations.parquet", f"{dataset.id}/placements.parquet",
        f"{dataset.id}/README.md", f"{dataset.id}/meta/info.json",
    } <= set(published)  # fmt: skip
    assert not [p for p in published if ".partial-" in p]
    assert f"{dataset.id}/.placeit-attempt" not in published  # dropped once recorded
    assert not layout.job_dir(job_id).exists()  # checkpoint folder cleaned up
    assert verify_dataset(dataset).ok
    assert dataset.file("evaluations.parquet").rows == 200
    assert dataset.meta["summary"]["evaluations"] == 200
    assert dataset.meta["placeit"]["seed"] == 0

    # A tampered file is detected, and export refuses to bundle it.
    path = Path(dataset.file("placements.parquet").path)
    path.write_bytes(path.read_bytes()[:-10])
    report = verify_dataset(dataset)
    assert not report.ok
    assert any("sha256" in p for f in report.files for p in f.problems)
    with pytest.raises(ValueError, match="does not match the catalogue"):
        export_dataset(dataset, job, data_dir.parent / "bundle")
    assert not (data_dir.parent / "bundle").exists()


@dataclass
class InterferingExecutor:
    """The real executor, then a second worker takes the job over (lease expired)."""

    cat: Catalogue
    inner: LocalExecutor = field(default_factory=LocalExecutor)
    taken: list[Any] = field(default_factory=list)
    name: str = "interfering"

    def run(self, job: JobContext) -> JobSummary:
        summary = self.inner.run(job)
        assert sorted(p.name for p in job.out_dir.iterdir()) == [
            "README.md",
            "evaluations.parquet",
            "meta",
            "placements.parquet",
        ]
        self.cat.queue.reap(now=utcnow() + timedelta(seconds=3600))
        self.taken.append(self.cat.queue.claim("other-worker", 60))
        return summary


def test_a_stale_attempts_complete_is_refused_and_its_files_removed(
    catalogue: Catalogue, data_dir: Path, caplog: pytest.LogCaptureFixture
) -> None:
    job_id = _submit(catalogue)
    layout = DataLayout(data_dir)
    executor = InterferingExecutor(catalogue)
    with caplog.at_level("INFO", logger="placeit"):
        outcome = Worker(catalogue.queue, executor, layout, QUIET).run_once()
    assert outcome is not None and outcome.status == "lost"
    actions = [getattr(r, "action", None) for r in caplog.records]
    assert "fence" in actions and "complete_refused" in actions  # refused by the queue
    assert executor.taken[0] is not None and executor.taken[0].id == job_id
    job = catalogue.job(job_id)
    assert job.status == JobStatus.RUNNING
    assert job.attempts == 2 and job.lease_owner == "other-worker"
    assert job.dataset_id is None
    with pytest.raises(DatasetNotFound):
        catalogue.repo.get_dataset_for_job(job_id)
    assert catalogue.repo.list_datasets() == []
    assert visible_files(layout.datasets) == []  # neither partial nor published files


def test_a_missing_mesh_fails_the_job_for_good(
    catalogue: Catalogue, data_dir: Path, primitive_dir: Path, tmp_path: Path
) -> None:
    meshes = tmp_path / "meshes"
    meshes.mkdir()
    shutil.copy(primitive_dir / "cube.stl", meshes / "cube.stl")
    scenario = tmp_path / "cube.yaml"
    scenario.write_text(
        f"name: cube\nobject: {{mesh: {meshes / 'cube.stl'}, mass: 0.2}}\n"
        f"support: {{mesh: {primitive_dir / 'plane.stl'}}}\n"
    )
    job_id = _submit(catalogue, scenario=str(scenario), max_attempts=3)
    (meshes / "cube.stl").unlink()  # the spec embeds the scenario, not the mesh bytes
    outcome = Worker(catalogue.queue, LocalExecutor(), DataLayout(data_dir), QUIET).run_once()
    assert outcome is not None and outcome.status == "failed"
    job = catalogue.job(job_id)
    assert job.status == JobStatus.FAILED and job.attempts == 1  # not retried
    assert "cube.stl" in (job.last_error or "")
    assert visible_files(DataLayout(data_dir).datasets) == []


def test_shutdown_requeues_the_job_and_the_next_attempt_resumes(
    catalogue: Catalogue, data_dir: Path, caplog: pytest.LogCaptureFixture
) -> None:
    job_id = _submit(catalogue)
    layout = DataLayout(data_dir)
    stop = threading.Event()
    batches: list[int] = []

    @dataclass
    class StopAfterTwoBatches:
        name: str = "stop-after-two"

        def run(self, job: JobContext) -> JobSummary:
            outer = job.on_progress

            def on_progress(p: JobProgress) -> None:
                outer(p)
                if p.stage == "search" and p.evaluations:
                    batches.append(p.evaluations)
                    if len(batches) == 2:
                        stop.set()  # what SIGTERM does

            return LocalExecutor().run(dataclasses.replace(job, on_progress=on_progress))

    worker = Worker(catalogue.queue, StopAfterTwoBatches(), layout, QUIET, stop_event=stop)
    outcome = worker.run_once()
    assert outcome is not None and outcome.status == "queued"
    job = catalogue.job(job_id)
    assert job.status == JobStatus.QUEUED and job.attempts == 1
    assert job.requeues == 1 and job.last_error is None  # a hand-back is not a failure
    assert (layout.job_dir(job_id) / "search.ckpt").is_file()
    assert visible_files(layout.datasets) == []

    with caplog.at_level("INFO", logger="placeit.workers.pipeline"):
        outcome = Worker(catalogue.queue, LocalExecutor(), layout, QUIET).run_once()
    assert outcome is not None and outcome.status == "succeeded"
    assert [r.evaluations for r in caplog.records if getattr(r, "action", "") == "resume"] == [100]
    dataset = catalogue.repo.get_dataset_for_job(job_id)
    evals = pq.read_table(dataset.file("evaluations.parquet").path)
    assert sorted(evals.column("eval_index").to_pylist()) == list(range(200))


def test_the_reaper_removes_partial_folders_of_dead_attempts(
    catalogue: Catalogue, data_dir: Path
) -> None:
    job_id = _submit(catalogue)
    layout = DataLayout(data_dir)
    dead = layout.partial_dir(job_id, 1, "d" * 32)  # the job is queued: attempt 1 is dead
    dead.mkdir(parents=True)
    (dead / "evaluations.parquet").write_bytes(b"partial")
    published = layout.dataset_dir("e" * 32)
    published.mkdir()
    Worker(catalogue.queue, LocalExecutor(), layout, QUIET).reap()
    assert not dead.exists()
    assert published.exists()  # only partial folders are swept


def test_a_checkpoint_that_cannot_be_resumed_is_discarded_not_fed_to_the_search(
    catalogue: Catalogue, data_dir: Path, caplog: pytest.LogCaptureFixture
) -> None:
    job_id = _submit(catalogue)
    layout = DataLayout(data_dir)
    checkpoint = layout.job_dir(job_id) / "search.ckpt"
    checkpoint.parent.mkdir(parents=True)
    checkpoint.write_bytes(b"PLACEIT-CKPT\nnot a header")  # damaged, or another version
    with caplog.at_level("INFO", logger="placeit"):
        outcome = Worker(catalogue.queue, LocalExecutor(), layout, QUIET).run_once()
    assert outcome is not None and outcome.status == "succeeded"
    actions = [getattr(r, "action", None) for r in caplog.records]
    assert "checkpoint_discarded" in actions and "resume" not in actions


def test_an_orphan_of_an_uncertain_completion_is_removed_once_its_attempt_is_over(
    catalogue: Catalogue, data_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The database goes away while an attempt records its dataset (issue 17 §4).

    The attempt cannot tell whether its commit landed, so it keeps the folder it renamed
    into place; the job's lease expires, a second attempt publishes under another id,
    and the first folder is owned by no catalogue row. The reaper removes it then — and
    not while its attempt could still be committing.
    """
    _submit(catalogue)
    layout = DataLayout(data_dir)
    first = Worker(catalogue.queue, LocalExecutor(), layout, QUIET)

    def database_away(*args: object, **kwargs: object) -> None:
        # Not an outage the catalogue recognised (that is waited out): an error that
        # leaves the attempt unable to tell whether its commit landed.
        raise RuntimeError("server closed the connection during COMMIT")

    with monkeypatch.context() as patched:
        patched.setattr(catalogue.queue, "complete", database_away)
        patched.setattr(catalogue.queue, "get", database_away)
        patched.setattr(catalogue.queue, "fail", database_away)
        outcome = first.run_once()
    assert outcome is not None and outcome.status == "unknown"
    orphans = [p for p in layout.datasets.iterdir() if not p.name.startswith(".")]
    assert len(orphans) == 1  # renamed into place, recorded nowhere
    first.reap()
    assert orphans[0].exists()  # its attempt still holds the lease: it may be committing

    catalogue.queue.reap(now=utcnow() + timedelta(seconds=3600))  # the lease expires
    second = Worker(catalogue.queue, LocalExecutor(), layout, QUIET)
    outcome = second.run_once()
    assert outcome is not None and outcome.status == "succeeded"
    assert outcome.dataset_id != orphans[0].name
    second.reap()
    assert not orphans[0].exists()
    assert [p.name for p in layout.datasets.iterdir()] == [outcome.dataset_id]
    assert verify_dataset(catalogue.repo.get_dataset(outcome.dataset_id)).ok
    published = layout.dataset_dir(outcome.dataset_id)
    assert not (published / ".placeit-attempt").exists()  # a recorded dataset has no marker


def test_a_qdgp_job_publishes_its_pair_files_and_caches_grasps_in_the_data_folder(
    data_dir: Path,
) -> None:
    catalogue = Catalogue.sqlite(data_dir)
    try:
        qdgp = {"grasp_budget": 100, "pairs_per_placement": 2, "max_placements": 3}
        job_id = _submit(catalogue, qdgp=qdgp, crosscheck=False)
        layout = DataLayout(data_dir)
        outcome = Worker(catalogue.queue, LocalExecutor(), layout, QUIET).run_once()
        assert outcome is not None and outcome.status == "succeeded", outcome
        dataset = catalogue.repo.get_dataset_for_job(job_id)
        names = {f.name for f in dataset.files}
        assert {"grasps.parquet", "grasp_place_pairs.parquet"} <= names
        assert verify_dataset(dataset).ok
        assert dataset.meta["summary"]["qdgp"]["grasp_evaluations_by_this_attempt"] == 100
        assert len(list(layout.grasps.iterdir())) == 1  # outlives the job's working folder
        assert not layout.job_dir(job_id).exists()
        # The next job of the same object and seed finds its grasps in the cache.
        again = _submit(catalogue, qdgp=qdgp, crosscheck=False, budget=150)
        outcome = Worker(catalogue.queue, LocalExecutor(), layout, QUIET).run_once()
        assert outcome is not None and outcome.status == "succeeded", outcome
        second = catalogue.repo.get_dataset_for_job(again)
        assert second.meta["summary"]["qdgp"]["grasp_evaluations_by_this_attempt"] == 0
    finally:
        catalogue.close()


@dataclass
class HandMeshExecutor:
    """Loads a hand whose palm is ``palm`` with the real loader, as a QDGP job does."""

    palm: str
    calls: int = 0
    name: str = "hand-mesh"

    def run(self, job: JobContext) -> JobSummary:
        self.calls += 1
        hand_geometry(HandSpec(palm_mesh=self.palm))
        raise AssertionError("the palm mesh should not load")


@pytest.mark.parametrize("palm", ["/etc/passwd", "/no/such/folder/palm.stl"])
def test_an_error_a_retry_cannot_fix_fails_the_job_at_once_without_server_paths(
    catalogue: Catalogue, data_dir: Path, palm: str
) -> None:
    """A palm mesh of the wrong type or missing fails at the first attempt (issue 32 §1)."""
    job_id = _submit(catalogue, max_attempts=3)
    executor = HandMeshExecutor(palm)
    worker = Worker(catalogue.queue, executor, DataLayout(data_dir), QUIET)
    assert worker.run(max_jobs=3, idle_exit=lambda: True) == 1
    job = catalogue.job(job_id)
    assert job.status == JobStatus.FAILED and job.attempts == 1 and executor.calls == 1
    error = job.last_error or ""
    assert error.startswith("invalid_spec: ") and "\n" not in error
    assert "/etc" not in error and "/no/such" not in error and str(data_dir) not in error
    assert Path(palm).name in error  # the reason still says which file


class RayTaskError(RuntimeError):
    """An error shaped like Ray's: a remote traceback with colours, pid and actor id."""


def test_a_ray_traceback_reaches_the_api_as_one_line_with_a_code(
    catalogue: Catalogue, data_dir: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """``last_error`` holds ``<code>: <reason>``; the traceback is in the worker log (§7)."""
    job_id = _submit(catalogue, max_attempts=2)
    mesh = data_dir / "meshes" / "ab12.stl"
    message = (
        "\x1b[36mray::ArchiveActor.tell()\x1b[39m (pid=4242, ip=10.1.2.3, "
        "actor_id=6f3c9a0b1c2d3e4f5a6b7c8d01000000)\n"
        '  File "/opt/placeit/services/workers/ray_actors.py", line 88, in tell\n'
        "    raise ArchiveFull(path)\n"
        f"ArchiveFull: the archive at {mesh} is full"
    )

    @dataclass
    class RayFailure:
        name: str = "ray-failure"

        def run(self, job: JobContext) -> JobSummary:
            raise RayTaskError(message)

    worker = Worker(catalogue.queue, RayFailure(), DataLayout(data_dir), QUIET)
    with caplog.at_level("WARNING", logger="placeit.workers.daemon"):
        outcome = worker.run_once()
    assert outcome is not None and outcome.status == "queued"  # retryable
    job = catalogue.job(job_id)
    assert job.last_error == "worker_error: ArchiveFull: the archive at ab12.stl is full"
    assert outcome.error == job.last_error
    logged = "\n".join(r.exc_text or "" for r in caplog.records if r.exc_info)
    assert "pid=4242" in logged and str(mesh) in logged  # the detail stays in the log


@dataclass
class FailsOnceExecutor:
    """Fails its first run with a transient error, then runs the job for real."""

    runs: int = 0
    name: str = "fails-once"

    def run(self, job: JobContext) -> JobSummary:
        self.runs += 1
        if self.runs == 1:
            raise ConnectionResetError("the evaluator's connection was reset")
        return LocalExecutor().run(job)


def test_a_job_that_succeeds_after_a_failed_attempt_shows_no_error(
    catalogue: Catalogue, data_dir: Path
) -> None:
    job_id = _submit(catalogue, max_attempts=3)
    worker = Worker(catalogue.queue, FailsOnceExecutor(), DataLayout(data_dir), QUIET)
    first = worker.run_once()
    assert first is not None and first.status == "queued"
    assert (catalogue.job(job_id).last_error or "").startswith("worker_error: ")
    second = worker.run_once()
    assert second is not None and second.status == "succeeded"
    job = catalogue.job(job_id)
    assert job.status == JobStatus.SUCCEEDED and job.last_error is None


def test_an_outage_of_the_catalogue_while_recording_uses_no_attempt(tmp_path: Path) -> None:
    """The catalogue is locked by another process while the dataset is recorded (§8).

    A plain SQLite connection holds the write lock for a second; the worker's engine
    waits only 50 ms per try, so it meets a real "database is locked", i.e. the
    catalogue is unavailable. The worker keeps its published folder and records it
    once the lock is gone: one attempt, no error, the dataset catalogued.
    """
    data_dir = tmp_path / "data"
    cat = Catalogue.sqlite(data_dir)
    impatient = make_engine(cat.url, sqlite_busy_timeout_ms=50)
    try:
        job_id = _submit(cat, max_attempts=1)
        held: list[threading.Timer] = []

        @dataclass
        class LockedWhenDone:
            name: str = "locked-when-done"

            def run(self, job: JobContext) -> JobSummary:
                summary = LocalExecutor().run(job)
                other = sqlite3.connect(
                    data_dir / "catalog.sqlite", isolation_level=None, check_same_thread=False
                )
                other.execute("BEGIN EXCLUSIVE")
                release = threading.Timer(1.0, lambda: (other.execute("COMMIT"), other.close()))
                release.start()
                held.append(release)
                return summary

        worker = Worker(JobQueue(impatient), LockedWhenDone(), DataLayout(data_dir), QUIET)
        outcome = worker.run_once()
        held[0].join(10)
        assert outcome is not None and outcome.status == "succeeded", outcome
        job = cat.job(job_id)
        assert job.status == JobStatus.SUCCEEDED and job.attempts == 1 and job.requeues == 0
        assert job.last_error is None
        assert verify_dataset(cat.repo.get_dataset_for_job(job_id)).ok
    finally:
        impatient.dispose()
        cat.close()


@dataclass
class StopMidBatch:
    """The real executor; the worker is told to stop (SIGTERM) at the 2nd poll of the job.

    With batches of 200 sent in chunks of 64, the 1st cancel poll comes before the
    search and the 2nd between two chunks of the first batch.
    """

    stop: threading.Event
    name: str = "stop-mid-batch"
    polls: int = 0

    def run(self, job: JobContext) -> JobSummary:
        inner = job.should_cancel
        assert inner is not None

        def should_cancel() -> bool:
            self.polls += 1
            if self.polls == 2:
                self.stop.set()  # what the SIGTERM handler does
            return bool(inner())

        return LocalExecutor().run(dataclasses.replace(job, should_cancel=should_cancel))


def test_the_stop_poll_abandons_a_batch_for_a_cancel_but_not_for_a_shutdown(
    catalogue: Catalogue, data_dir: Path
) -> None:
    job = catalogue.queue.claim("w", 60) if _submit(catalogue) else None
    assert job is not None
    keeper = LeaseKeeper(catalogue.queue, job, QUIET, data_dir / "work")
    shutdown = threading.Event()
    poll = AttemptStop(keeper, shutdown)
    assert not poll() and not poll.abandon_batch()
    shutdown.set()  # SIGTERM: stop, but finish the batch and checkpoint
    assert poll() and not poll.abandon_batch()
    keeper.cancel_requested.set()  # a user's cancel: abandon the batch
    assert poll() and poll.abandon_batch()


def test_a_shutdown_in_the_middle_of_a_batch_checkpoints_its_end(
    catalogue: Catalogue, data_dir: Path, caplog: pytest.LogCaptureFixture
) -> None:
    job_id = _submit(catalogue, budget=400, search={"batch_size": 200, "mu": 200})
    layout = DataLayout(data_dir)
    stop = threading.Event()
    worker = Worker(catalogue.queue, StopMidBatch(stop), layout, QUIET, stop_event=stop)
    outcome = worker.run_once()
    assert outcome is not None and outcome.status == "queued"
    assert catalogue.job(job_id).requeues == 1
    with caplog.at_level("INFO", logger="placeit.workers.pipeline"):
        outcome = Worker(catalogue.queue, LocalExecutor(), layout, QUIET).run_once()
    assert outcome is not None and outcome.status == "succeeded"
    resumed = [r.evaluations for r in caplog.records if getattr(r, "action", "") == "resume"]
    assert resumed == [200]  # the interrupted batch was finished and checkpointed


def test_a_worker_that_saw_the_catalogue_down_does_not_reap_for_a_lease(tmp_path: Path) -> None:
    """Leases that expired in an outage are not reaped at once when it ends (§8).

    The catalogue is really locked by another connection while the worker tries to
    reap and claim (its engine waits 50 ms per try). Once the lock is gone, a job whose
    lease expired meanwhile is left to its worker for one more lease — it had no way to
    heartbeat — and only then requeued.
    """
    data_dir = tmp_path / "data"
    cat = Catalogue.sqlite(data_dir)
    impatient = make_engine(cat.url, sqlite_busy_timeout_ms=50)
    clock = FakeClock()
    try:
        job_id = _submit(cat, max_attempts=3)
        queue = JobQueue(impatient, clock=clock)
        assert queue.claim("worker-cut-off-by-the-outage", 60) is not None
        clock.advance(120)  # its lease expired during the outage
        config = WorkerConfig(lease_seconds=1.0, poll_interval=0.05, reap_interval=0.01)
        worker = Worker(queue, LocalExecutor(), DataLayout(data_dir), config)
        other = sqlite3.connect(
            data_dir / "catalog.sqlite", isolation_level=None, check_same_thread=False
        )
        other.execute("BEGIN EXCLUSIVE")
        release = threading.Timer(0.5, other.execute, args=("COMMIT",))
        release.start()
        assert worker.run(max_jobs=1, idle_exit=lambda: True) == 0  # claims failed, then none
        release.join(10)
        other.close()
        job = cat.job(job_id)
        assert job.status == JobStatus.RUNNING and job.lease_owner == "worker-cut-off-by-the-outage"
        deadline = time.monotonic() + 30
        while not worker.reap() and time.monotonic() < deadline:
            time.sleep(0.1)  # the hold lasts one lease (1 s) after the last failure
        job = cat.job(job_id)
        assert job.status == JobStatus.QUEUED and job.lease_owner is None
    finally:
        impatient.dispose()
        cat.close()
