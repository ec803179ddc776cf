"""Fault tests of the worker daemon, with real processes and real databases.

- SIGKILL the worker mid-job: its lease expires, a second worker's reaper requeues the
  job, the second worker resumes from the checkpoint, and the dataset is complete,
  duplicate-free and identical to an undisturbed run;
- cancel mid-run: the job ends ``cancelled`` with no dataset and no files;
- a full disk (RLIMIT_FSIZE) or an unwritable data folder: the job fails with the OS
  reason and no partial file is visible.
"""

from __future__ import annotations

import os
import resource
import shutil
import signal
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from placeit.catalog import JobStatus
from placeit.config import DataLayout
from placeit.engine.scenarios import builtin_scenario
from placeit.engine.scene import resolve_scenario
from placeit.workers.checkpoints import checkpoint_evaluations
from placeit.workers.executors import LocalExecutor
from placeit.workers.jobs import stored_job_spec
from placeit.workers.pipeline import JobContext
from tests.catalog.catalog_testing import fresh_postgres_database
from tests.workers.jobs_testing import (
    SCENARIO,
    Catalogue,
    cli_env,
    job_spec,
    last_json,
    run_placeit,
    start_worker,
    stop_process,
    visible_files,
    wait_for,
    write_yaml,
)

pytestmark = pytest.mark.slow

LEASE = "3"


def _submit(tmp_path: Path, env: dict[str, str], **overrides: object) -> str:
    spec = write_yaml(tmp_path / "job.yaml", job_spec(**overrides))
    return str(last_json(run_placeit(["submit", str(spec), "--json"], env).stdout)["id"])


def test_a_killed_worker_is_replaced_and_the_job_resumes_from_its_checkpoint(
    tmp_path: Path,
) -> None:
    data = tmp_path / "data"
    env = cli_env(data)
    job_id = _submit(tmp_path, env, budget=500)
    layout = DataLayout(data)
    checkpoint = layout.job_dir(job_id) / "search.ckpt"
    cat = Catalogue.sqlite(data)
    try:
        first = start_worker(env, "--lease", LEASE, "--checkpoint-every", "100")
        try:
            wait_for(checkpoint.is_file, timeout=120, interval=0.01)
            os.killpg(first.pid, signal.SIGKILL)  # mid-job: no chance to clean up
            first.wait(timeout=30)
        finally:
            stop_process(first)
        saved = checkpoint_evaluations(checkpoint)
        assert 100 <= saved < 500
        job = cat.job(job_id)
        assert job.status == JobStatus.RUNNING and job.attempts == 1  # orphaned lease

        second = run_placeit(
            ["worker", "--once", "--wait", "60", "--executor", "local", "--processes", "1",
             "--lease", LEASE, "--reap-interval", "0.5", "--poll-interval", "0.2"],
            env,
        )  # fmt: skip
        outcome = last_json(second.stdout)
        assert outcome["job_id"] == job_id and outcome["attempt"] == 2
        assert outcome["status"] == "succeeded"
        assert 'action="reap"' in second.stderr  # the second worker's reaper requeued it
        assert 'action="resume"' in second.stderr and f"evaluations={saved}" in second.stderr

        job = cat.job(job_id)
        assert job.status == JobStatus.SUCCEEDED and job.attempts == 2
        dataset = cat.repo.get_dataset_for_job(job_id)
        evaluations = pq.read_table(dataset.file("evaluations.parquet").path)
        assert evaluations.num_rows == 500
        assert sorted(evaluations.column("eval_index").to_pylist()) == list(range(500))
        card = ["README.md", "meta", "meta/info.json"]  # every dataset carries its card
        assert visible_files(layout.datasets) == sorted(
            [dataset.id]
            + [f"{dataset.id}/{name}" for name in [f.name for f in dataset.files] + card]
        )  # no partial folder of the killed attempt is left, no attempt marker
        assert not layout.job_dir(job_id).exists()

        # Identical to an undisturbed run of the same job.
        spec = stored_job_spec(job)
        reference = tmp_path / "reference"
        LocalExecutor().run(JobContext(spec, reference, mesh_dir=layout.meshes))
        for f in dataset.files:
            got, want = pq.read_table(f.path), pq.read_table(reference / f.name)
            assert got.equals(want, check_metadata=True), f.name
    finally:
        cat.close()


def test_cancel_mid_run_publishes_nothing(tmp_path: Path) -> None:
    data = tmp_path / "data"
    env = cli_env(data)
    job_id = _submit(tmp_path, env, budget=50_000)
    cat = Catalogue.sqlite(data)
    try:
        worker = start_worker(env, "--once", "--wait", "30", "--lease", LEASE)
        try:
            wait_for(lambda: cat.job(job_id).evaluations > 0, timeout=120, interval=0.1)
            cancelled = last_json(run_placeit(["cancel", job_id, "--json"], env).stdout)
            assert cancelled["cancel_requested"] is True
            worker.wait(timeout=60)
        finally:
            out, err = stop_process(worker)
        assert worker.returncode == 1, err
        assert last_json(out)["status"] == "cancelled"
        assert 'action="cancel_seen"' in err
        job = cat.job(job_id)
        assert job.status == JobStatus.CANCELLED
        assert 0 < job.evaluations < 50_000
        assert job.dataset_id is None and cat.repo.list_datasets() == []
        assert visible_files(DataLayout(data).datasets) == []
        assert not DataLayout(data).job_dir(job_id).exists()
    finally:
        cat.close()


@pytest.fixture
def postgres_url() -> Iterator[str]:
    with fresh_postgres_database("placeit_faults") as url:
        yield url


@pytest.mark.postgres
def test_a_full_disk_fails_the_job_with_the_os_reason(tmp_path: Path, postgres_url: str) -> None:
    """RLIMIT_FSIZE makes every write past 40 kB fail with EFBIG, as a full disk would.

    The catalogue is PostgreSQL so that only the worker's own files hit the limit.
    """
    resolve_scenario(builtin_scenario(SCENARIO))  # warm the mesh cache outside the limit
    data = tmp_path / "data"
    env = cli_env(data, postgres_url)
    job_id = _submit(tmp_path, env, max_attempts=1)

    def limit_file_size() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (40_000, 40_000))

    worker = start_worker(env, "--once", preexec_fn=limit_file_size)
    out, err = worker.communicate(timeout=240)
    assert worker.returncode == 1, err
    assert last_json(out)["status"] == "failed"
    cat = Catalogue(postgres_url)
    try:
        job = cat.job(job_id)
    finally:
        cat.close()
    assert job.status == JobStatus.FAILED
    assert (job.last_error or "").startswith("storage_error: ")  # one line, with its code
    assert "File too large" in (job.last_error or "")
    assert visible_files(DataLayout(data).datasets) == []  # no partial file, no temp file
    assert not DataLayout(data).job_dir(job_id).exists()


def _make_unwritable(folder: Path) -> tuple[list[str], list[str]]:
    """Commands that make ``folder`` unwritable and writable again (root ignores modes)."""
    if os.geteuid() != 0:
        return ["chmod", "0555", str(folder)], ["chmod", "0755", str(folder)]
    if shutil.which("chattr") is None:
        pytest.skip("running as root without chattr: cannot make a folder unwritable")
    return ["chattr", "+i", str(folder)], ["chattr", "-i", str(folder)]


def test_an_unwritable_data_folder_fails_the_job_with_the_os_reason(tmp_path: Path) -> None:
    data = tmp_path / "data"
    env = cli_env(data)
    job_id = _submit(tmp_path, env, max_attempts=1)
    datasets = DataLayout(data).datasets
    datasets.mkdir(parents=True)
    lock, unlock = _make_unwritable(datasets)
    if subprocess.run(lock, capture_output=True, check=False).returncode != 0:
        pytest.skip(f"{' '.join(lock)} is not permitted here")
    try:
        worker = run_placeit(
            ["worker", "--once", "--executor", "local", "--processes", "1"], env, check=False
        )
    finally:
        subprocess.run(unlock, check=True)
    assert worker.returncode == 1, worker.stderr
    cat = Catalogue.sqlite(data)
    try:
        job = cat.job(job_id)
    finally:
        cat.close()
    assert job.status == JobStatus.FAILED
    error = job.last_error or ""
    assert error.startswith("storage_error: ")  # one line, with its code
    assert "Operation not permitted" in error or "Permission denied" in error
    assert visible_files(datasets) == []


def test_sigterm_checkpoints_and_requeues_the_running_job(tmp_path: Path) -> None:
    data = tmp_path / "data"
    env = cli_env(data)
    job_id = _submit(tmp_path, env, budget=50_000)
    layout = DataLayout(data)
    cat = Catalogue.sqlite(data)
    try:
        worker = start_worker(env, "--lease", LEASE, "--checkpoint-every", "100")
        try:
            wait_for(lambda: cat.job(job_id).evaluations > 0, timeout=120, interval=0.1)
            worker.send_signal(signal.SIGTERM)  # a deploy stopping the container
            worker.wait(timeout=60)
        finally:
            _, err = stop_process(worker)
        assert worker.returncode == 0, err
        assert 'action="signal"' in err and 'action="exit"' in err
        job = cat.job(job_id)
        assert job.status == JobStatus.QUEUED and job.attempts == 1  # back in line at once
        assert job.requeues == 1 and job.last_error is None  # a stop is not the job's fault
        saved = checkpoint_evaluations(layout.job_dir(job_id) / "search.ckpt")
        assert 0 < saved < 50_000
        assert visible_files(layout.datasets) == []
    finally:
        cat.close()
