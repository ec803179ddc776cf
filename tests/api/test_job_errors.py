"""What ``GET /v1/jobs/ID`` shows of a failed job: a code and one line (issue 32 §7).

A real worker runs the job submitted through the API; its executor fails the way a Ray
task does (a remote traceback with ANSI colours, a pid, an actor id and a path in the
data folder). The response carries none of it: ``last_error`` is ``"<code>: <reason>"``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from placeit.workers.daemon import Worker, WorkerConfig
from placeit.workers.pipeline import JobContext, JobSummary
from tests.api.api_testing import Harness

JOB = {"scenario": "mug-on-table", "method": "rand_sample", "budget": 200, "seed": 1}
QUIET = WorkerConfig(lease_seconds=60, heartbeat_interval=50, progress_interval=1000)


class RayTaskError(RuntimeError):
    """Shaped like Ray's task error."""


@dataclass
class RayFailure:
    """Fails every run with a Ray-shaped traceback naming a file of the data folder."""

    data_dir: Path
    name: str = "ray-failure"

    def run(self, job: JobContext) -> JobSummary:
        raise RayTaskError(
            "\x1b[36mray::EvaluatorActor.evaluate()\x1b[39m (pid=31337, ip=10.0.0.7, "
            "actor_id=0123456789abcdef01000000)\n"
            f'  File "{self.data_dir}/jobs/x/worker.py", line 12, in evaluate\n'
            f"ValueError: cannot read {self.data_dir}/meshes/ab12.stl: truncated"
        )


def test_a_failed_jobs_error_is_one_line_with_a_code(api: Harness) -> None:
    created = api.client.post("/v1/jobs", headers=api.auth(), json={**JOB, "max_attempts": 1})
    assert created.status_code in (200, 201, 202), created.text
    job_id = created.json()["id"]
    ctx = api.ctx
    worker = Worker(ctx.queue, RayFailure(ctx.layout.root), ctx.layout, QUIET)
    outcome = worker.run_once()
    assert outcome is not None and outcome.job_id == job_id and outcome.status == "failed"

    shown = api.client.get(f"/v1/jobs/{job_id}", headers=api.auth())
    assert shown.status_code == 200, shown.text
    error = shown.json()["last_error"]
    assert error == "worker_error: ValueError: cannot read ab12.stl: truncated"
    assert ctx.queue.get(job_id).error_code == "worker_error"
    for leak in ("\x1b", "pid=", "actor_id", "10.0.0.7", str(ctx.layout.root), "\n"):
        assert leak not in shown.text
