"""`placeit batch` on a real multi-process local Ray cluster.

A head node (`ray start --head`, 1 CPU) and a second node (`ray start --address`,
1 CPU) — two raylets, two process trees — then a 2-job experiment submitted as a Ray
job. ``ray job submit`` needs the Jobs API of the full dashboard (``ray[default]``:
aiohttp, grpcio, …); where those packages are missing the dashboard cannot run, so the
test starts the entrypoint exactly as Ray's job supervisor would — the same command
with ``RAY_ADDRESS`` set to the cluster — and says so in its output.

Teardown never uses ``ray stop --force``: that kills every Ray process on the machine,
including other users'. The cluster's processes are ended by their process groups and,
as a safety net, by pid for any process whose command line names this cluster's
temporary folder.
"""

from __future__ import annotations

import contextlib
import importlib.util
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from placeit.catalog import JobStatus
from placeit.config import DataLayout
from placeit.datasets.catalogue import verify_dataset
from tests.workers.jobs_testing import (
    TINY_SEARCH,
    Catalogue,
    cli_env,
    job_spec,
    last_json,
    run_placeit,
    start_worker,
    stop_process,
    wait_for,
    write_yaml,
)

pytestmark = [pytest.mark.ray, pytest.mark.slow]

RAY = str(Path(sys.executable).with_name("ray"))
PLACEIT = str(Path(sys.executable).with_name("placeit"))
JOBS_API = all(importlib.util.find_spec(m) is not None for m in ("aiohttp", "aiohttp_cors"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class LocalCluster:
    """A two-node Ray cluster on this machine, started with ``ray start``."""

    temp_dir: Path
    gcs_port: int = field(default_factory=_free_port)
    dashboard_port: int | None = None
    groups: list[int] = field(default_factory=list)
    token: str = field(default_factory=lambda: secrets.token_hex(32))

    @property
    def address(self) -> str:
        return f"127.0.0.1:{self.gcs_port}"

    @property
    def auth_env(self) -> dict[str, str]:
        """Token authentication (Ray's default for `ray start`), with this cluster's token.

        Every node and driver needs the same token; passing it by environment keeps
        the test away from the user's ``~/.ray/auth_token``.
        """
        return {"RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": self.token}

    def _ray_start(self, *args: str) -> None:
        proc = subprocess.Popen(
            [RAY, "start", *args, "--disable-usage-stats", "--object-store-memory=100000000"],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,  # its daemons stay in this process group
            env={**os.environ, "RAY_USAGE_STATS_ENABLED": "0", **self.auth_env},
        )
        self.groups.append(proc.pid)
        out, _ = proc.communicate(timeout=180)
        if proc.returncode != 0:
            raise RuntimeError(f"ray start {' '.join(args)} failed:\n{out}")

    def start(self) -> None:
        head = [
            "--head", f"--port={self.gcs_port}", "--num-cpus=1", f"--temp-dir={self.temp_dir}",
            f"--dashboard-agent-listen-port={_free_port()}",
        ]  # fmt: skip
        if JOBS_API:
            self.dashboard_port = _free_port()
            head += [
                "--include-dashboard=true", "--dashboard-host=127.0.0.1",
                f"--dashboard-port={self.dashboard_port}",
            ]  # fmt: skip
        else:
            head.append("--include-dashboard=false")
        self._ray_start(*head)
        self._ray_start(
            f"--address={self.address}", "--num-cpus=1",
            f"--dashboard-agent-listen-port={_free_port()}",
        )  # fmt: skip

    def _own_pids(self) -> list[int]:
        marker = str(self.temp_dir).encode()
        pids = []
        for entry in Path("/proc").iterdir():
            if not entry.name.isdigit() or int(entry.name) == os.getpid():
                continue
            try:
                if marker in (entry / "cmdline").read_bytes():
                    pids.append(int(entry.name))
            except OSError:
                continue
        return pids

    def _alive(self) -> bool:
        for pgid in self.groups:
            try:
                os.killpg(pgid, 0)
                return True
            except ProcessLookupError:
                continue
            except PermissionError:
                return True
        return False

    def stop(self) -> None:
        for sig in (signal.SIGTERM, signal.SIGKILL):
            for pgid in self.groups:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(pgid, sig)
            deadline = time.monotonic() + (3 if sig == signal.SIGTERM else 10)
            while self._alive() and time.monotonic() < deadline:
                time.sleep(0.2)
        for pid in self._own_pids():
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)


@pytest.fixture(scope="module")
def cluster() -> Iterator[LocalCluster]:
    # A short path: Ray's Unix socket paths must stay under 108 bytes.
    temp_dir = Path(tempfile.mkdtemp(prefix="prt-", dir="/tmp"))
    c = LocalCluster(temp_dir)
    try:
        c.start()
        yield c
    finally:
        c.stop()
        shutil.rmtree(temp_dir, ignore_errors=True)


def _experiment(tmp_path: Path, name: str, seeds: list[int]) -> Path:
    return write_yaml(
        tmp_path / f"{name}.yaml",
        {"name": name, "scenarios": ["mug-on-table"], "methods": ["me_rand", "rand_sample"],
         "seeds": seeds, "budgets": [200], "dr": {"trials": 1}, "search": TINY_SEARCH},
    )  # fmt: skip


def _submit_batch(
    cluster: LocalCluster, env: dict[str, str], args: list[str]
) -> tuple[int, str, str]:
    """Runs ``placeit batch ARGS`` as a Ray job (or as its supervisor would run it)."""
    if JOBS_API:
        runtime_env = {"env_vars": {k: env[k] for k in env if k.startswith("PLACEIT_")}}
        cmd = [
            RAY, "job", "submit", "--address", f"http://127.0.0.1:{cluster.dashboard_port}",
            "--runtime-env-json", json.dumps(runtime_env), "--", PLACEIT, "batch", *args,
        ]  # fmt: skip
        proc = subprocess.run(
            cmd,
            env={**env, **cluster.auth_env},
            capture_output=True,
            text=True,
            timeout=600,
            check=False,
        )
        return proc.returncode, proc.stdout, proc.stderr
    print(
        "ray job submit needs the dashboard's Jobs API (ray[default]: aiohttp, …), which is "
        "not installed here; running the entrypoint as the job supervisor does, with "
        f"RAY_ADDRESS={cluster.address}"
    )
    proc = subprocess.run(
        [PLACEIT, "batch", *args],
        env={**env, **cluster.auth_env, "RAY_ADDRESS": cluster.address},
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    return proc.returncode, proc.stdout, proc.stderr


def _check_datasets(cat: Catalogue, summary: dict[str, object]) -> None:
    for job in summary["jobs"]:  # type: ignore[attr-defined]
        assert job["status"] == "succeeded", job
        dataset = cat.repo.get_dataset(job["dataset_id"])
        assert dataset.job_id == job["id"]
        assert verify_dataset(dataset).ok
        table = pq.read_table(dataset.file("evaluations.parquet").path)
        assert sorted(table.column("eval_index").to_pylist()) == list(range(200))


def test_a_batch_runs_on_a_two_node_cluster(cluster: LocalCluster, tmp_path: Path) -> None:
    data = tmp_path / "data"
    env = cli_env(data)
    exp = _experiment(tmp_path, "ray-smoke", [0])
    code, out, err = _submit_batch(cluster, env, [str(exp)])
    assert code == 0, f"{out}\n{err[-8000:]}"
    summary = last_json(out)
    assert summary["ok"] is True and summary["counts"] == {"succeeded": 2}
    assert summary["cluster_nodes"] == 2 and summary["cluster_cpus"] == 2
    assert summary["concurrency"] == 2  # both jobs at once, one CPU each
    assert summary["executor"] == "ray"  # the distributed runtime is the default
    assert summary["workers"] == 2
    cat = Catalogue.sqlite(data)
    try:
        _check_datasets(cat, summary)
        assert len(cat.repo.list_datasets()) == 2

        # Running the same experiment again reuses its jobs: nothing new is computed.
        code, out, err = _submit_batch(cluster, env, [str(exp)])
        assert code == 0, err[-4000:]
        again = last_json(out)
        assert [j["id"] for j in again["jobs"]] == [j["id"] for j in summary["jobs"]]
        assert again["workers"] == 0  # no evaluator actors started for finished jobs
        assert len(cat.repo.list_datasets()) == 2

        # One Ray task per job (the local engine in each), sharing the same CPUs.
        tasks = _experiment(tmp_path, "ray-tasks", [1])
        code, out, err = _submit_batch(cluster, env, [str(tasks), "--executor", "ray-task"])
        assert code == 0, f"{out}\n{err[-8000:]}"
        summary = last_json(out)
        assert summary["executor"] == "ray-task" and summary["counts"] == {"succeeded": 2}
        _check_datasets(cat, summary)
    finally:
        cat.close()


def test_sigterm_stops_a_ray_worker_after_checkpointing_its_job(
    cluster: LocalCluster, tmp_path: Path
) -> None:
    """``ray.init`` takes SIGTERM over (a stack dump, then exit) unless the worker keeps
    its handler: a deploy stopping a Ray-executor worker must requeue the job."""
    data = tmp_path / "data"
    env = {**cli_env(data), **cluster.auth_env, "RAY_ADDRESS": cluster.address}
    spec = write_yaml(tmp_path / "job.yaml", job_spec(budget=50_000))
    job_id = str(last_json(run_placeit(["submit", str(spec), "--json"], env).stdout)["id"])
    cat = Catalogue.sqlite(data)
    try:
        worker = start_worker(env, "--executor", "ray", "--checkpoint-every", "100")
        try:
            wait_for(lambda: cat.job(job_id).evaluations > 0, timeout=240, interval=0.2)
            worker.send_signal(signal.SIGTERM)
            worker.wait(timeout=120)
        finally:
            _, err = stop_process(worker)
        assert worker.returncode == 0, err[-6000:]
        assert "SIGTERM received" not in err, err[-6000:]
        assert 'action="signal"' in err and 'action="exit"' in err
        job = cat.job(job_id)
        assert job.status == JobStatus.QUEUED and job.attempts == 1
        assert job.requeues == 1 and job.last_error is None  # a stop is not the job's fault
        assert (DataLayout(data).job_dir(job_id) / "search.ckpt").is_file()
    finally:
        cat.close()
