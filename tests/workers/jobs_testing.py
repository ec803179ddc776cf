"""Helpers for the job, worker and batch tests (named uniquely to import unambiguously).

Workers run as real processes (``python -m placeit.cli worker …``) on real catalogues
(a SQLite file in the data folder, or a fresh PostgreSQL database).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import yaml

from placeit.catalog import Job, JobQueue, Repository, make_engine, upgrade
from placeit.catalog.database import default_url

TINY_SEARCH: dict[str, int] = {
    "batch_size": 50,
    "mu": 50,
    "lambda_": 50,
    "n_emitters": 2,
    "emitter_batch": 20,
}
"""Small optimiser batches so that 200-evaluation jobs take a few batches."""

SCENARIO = "mug-on-table"


def job_spec(**overrides: Any) -> dict[str, Any]:
    """A tiny job spec (200 evaluations, DR with 1 trial, no report: tests of the report
    ask for it)."""
    spec: dict[str, Any] = {
        "scenario": SCENARIO,
        "method": "me_rand",
        "budget": 200,
        "seed": 0,
        "dr": {"trials": 1},
        "search": dict(TINY_SEARCH),
        "report": False,
    }
    spec.update(overrides)
    return spec


def run_mujoco_job(out: Path, **overrides: Any) -> Path:
    """Run :func:`job_spec` on the mug searched and DR-tested in MuJoCo, in process.

    Its cross-check is in Bullet (columns ``bt_*``). Returns ``out``, the dataset folder.
    """
    from placeit.engine.scenarios import builtin_scenario
    from placeit.schemas.jobs import JobSpec
    from placeit.workers.executors import LocalExecutor
    from placeit.workers.jobs import resolve_job_spec
    from placeit.workers.pipeline import JobContext

    scenario = builtin_scenario(SCENARIO)
    sim = scenario.sim.model_copy(update={"engine": "mujoco"})
    embedded = scenario.model_copy(update={"sim": sim}).model_dump(mode="json")
    spec = resolve_job_spec(JobSpec.model_validate(job_spec(scenario=embedded, **overrides)))
    LocalExecutor().run(JobContext(spec, out))
    return out


def write_yaml(path: Path, data: dict[str, Any]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def cli_env(data_dir: Path, database_url: str | None = None, **extra: str) -> dict[str, str]:
    """The environment of a ``placeit`` subprocess using ``data_dir``."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PLACEIT_", "RAY_"))}
    env["PLACEIT_DATA_DIR"] = str(data_dir)
    if database_url:
        env["PLACEIT_DATABASE_URL"] = database_url
    env["PYTHONUNBUFFERED"] = "1"
    env.update(extra)
    return env


def placeit_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "placeit.cli", *args]


def run_placeit(
    args: Sequence[str], env: dict[str, str], *, timeout: float = 240, check: bool = True
) -> subprocess.CompletedProcess[str]:
    """Runs ``placeit ARGS`` to completion."""
    proc = subprocess.run(
        placeit_cmd(*args), env=env, capture_output=True, text=True, timeout=timeout, check=False
    )
    if check and proc.returncode != 0:
        raise AssertionError(
            f"placeit {' '.join(args)} exited {proc.returncode}\n"
            f"stdout:\n{proc.stdout}\nstderr:\n{proc.stderr[-6000:]}"
        )
    return proc


def last_json(text: str) -> Any:
    """The JSON document printed last on stdout (rich pretty-prints over lines).

    Text after the document is ignored: ``ray job submit`` prints its own status lines
    after the entrypoint's output.
    """
    start = text.rfind("\n{")
    start = 0 if start < 0 and text.lstrip().startswith("{") else start + 1
    document, _ = json.JSONDecoder().raw_decode(text[start:])
    return document


def start_worker(
    env: dict[str, str], *args: str, preexec_fn: Callable[[], None] | None = None
) -> subprocess.Popen[str]:
    """Starts ``placeit worker ARGS`` in the background (its own process group)."""
    return subprocess.Popen(
        placeit_cmd("worker", "--executor", "local", "--processes", "1", *args),
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        preexec_fn=preexec_fn,  # noqa: PLW1509 - only setrlimit/signal, no locks taken
    )


def stop_process(proc: subprocess.Popen[str], timeout: float = 30) -> tuple[str, str]:
    """Ends a process we started (its group) and returns its output."""
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
    out, err = proc.communicate(timeout=timeout)
    return out, err


def wait_for(predicate: Callable[[], Any], timeout: float, interval: float = 0.05) -> Any:
    """Polls ``predicate`` until it returns something truthy."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"condition not met within {timeout} s")


class Catalogue:
    """Direct access to a test catalogue (the same database the processes use)."""

    def __init__(self, url: str) -> None:
        self.url = url
        self.engine = make_engine(url)
        upgrade(self.engine)
        self.queue = JobQueue(self.engine)
        self.repo = Repository(self.engine)

    @classmethod
    def sqlite(cls, data_dir: Path) -> Catalogue:
        return cls(default_url(data_dir))

    def job(self, job_id: str) -> Job:
        return self.queue.get(job_id)

    def close(self) -> None:
        self.engine.dispose()


def visible_files(folder: Path) -> list[str]:
    """Every file and folder under ``folder`` (relative), hidden ones included."""
    if not folder.exists():
        return []
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))
