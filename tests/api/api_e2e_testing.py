"""End-to-end helpers: a real uvicorn process, a real worker process, the REST flow.

The API runs as ``python -m uvicorn --factory placeit.api.main:app_from_env`` with
``PLACEIT_*`` pointing at a temporary data folder; the worker is the daemon's own
command (``python -m placeit.cli worker``). Both are stopped (SIGTERM, then SIGKILL)
when the context ends.
"""

from __future__ import annotations

import io
import json
import os
import signal
import socket
import subprocess
import sys
import time
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pyarrow.parquet as pq

from placeit.api.keys_cli import create_key
from tests.api.api_testing import cube_stl

E2E_UPLOAD_LIMIT = 256 * 1024
JOB_TIMEOUT_S = 300.0

PLACEMENT_COLUMNS = [
    "scenario", "method", "seed", "eval_index", "pos_x", "pos_y", "pos_z",
    "quat_x", "quat_y", "quat_z", "quat_w", "init_pos_x", "init_pos_y", "init_pos_z",
    "fitness", "variance", "cell", "robust", "dr_variance_mean",
]  # fmt: skip


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _stop(proc: subprocess.Popen[bytes], grace: float = 20.0) -> None:
    if proc.poll() is not None:
        return
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(grace)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(10)


@dataclass
class Stack:
    """A running API + worker."""

    base_url: str
    key: str
    data_dir: Path
    log_dir: Path

    def client(self, **kw: Any) -> httpx.Client:
        return httpx.Client(
            base_url=self.base_url,
            headers={"Authorization": f"Bearer {self.key}"},
            timeout=60.0,
            **kw,
        )

    def logs(self) -> str:
        return "\n".join(
            f"--- {p.name}\n{p.read_text(errors='replace')[-4000:]}"
            for p in sorted(self.log_dir.glob("*.log"))
        )


@contextmanager
def running_stack(tmp: Path, database_url: str | None = None) -> Iterator[Stack]:
    """Starts uvicorn (one process) and one worker on ``tmp``; stops both at exit."""
    data_dir = tmp / "data"
    log_dir = tmp / "logs"
    log_dir.mkdir(parents=True)
    url = database_url or f"sqlite:///{data_dir / 'catalog.sqlite'}"
    key = create_key("e2e", data_dir=data_dir, database_url=url)["key"]
    env = {
        **os.environ,
        "PLACEIT_DATA_DIR": str(data_dir),
        "PLACEIT_DATABASE_URL": url,
        "PLACEIT_MAX_UPLOAD_BYTES": str(E2E_UPLOAD_LIMIT),
        "PLACEIT_SSE_POLL_INTERVAL_S": "0.2",
        "PLACEIT_AUTH_CACHE_SECONDS": "5",
        "PYTHONUNBUFFERED": "1",
    }
    env.pop("RAY_ADDRESS", None)
    port = free_port()
    api_log = (log_dir / "api.log").open("wb")
    worker_log = (log_dir / "worker.log").open("wb")
    api = subprocess.Popen(
        [sys.executable, "-m", "uvicorn", "--factory", "placeit.api.main:app_from_env",
         "--host", "127.0.0.1", "--port", str(port), "--no-access-log"],
        env=env, stdout=api_log, stderr=subprocess.STDOUT,
    )  # fmt: skip
    worker = subprocess.Popen(
        [sys.executable, "-m", "placeit.cli", "worker", "--executor", "local",
         "--processes", "1", "--lease", "6", "--poll-interval", "0.5",
         "--data-dir", str(data_dir), "--database-url", url],
        env=env, stdout=worker_log, stderr=subprocess.STDOUT,
    )  # fmt: skip
    stack = Stack(base_url=f"http://127.0.0.1:{port}", key=key, data_dir=data_dir, log_dir=log_dir)
    try:
        deadline = time.monotonic() + 90.0
        while True:
            if api.poll() is not None:
                raise RuntimeError(f"uvicorn exited with {api.returncode}\n{stack.logs()}")
            try:
                if httpx.get(f"{stack.base_url}/healthz", timeout=2.0).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline:
                raise RuntimeError(f"uvicorn did not start\n{stack.logs()}")
            time.sleep(0.3)
        yield stack
    finally:
        _stop(worker)
        _stop(api)
        api_log.close()
        worker_log.close()


def follow_events(client: httpx.Client, job_id: str) -> list[tuple[str, dict[str, Any]]]:
    """Reads the job's event stream until its ``end`` event."""
    events: list[tuple[str, dict[str, Any]]] = []
    kind: str | None = None
    deadline = time.monotonic() + JOB_TIMEOUT_S
    with client.stream("GET", f"/v1/jobs/{job_id}/events", timeout=JOB_TIMEOUT_S) as r:
        assert r.status_code == 200, r.read()
        for line in r.iter_lines():
            if time.monotonic() > deadline:
                raise TimeoutError(f"job {job_id} did not finish; events so far: {events}")
            if line.startswith("event: "):
                kind = line.removeprefix("event: ")
            elif line.startswith("data: ") and kind is not None:
                events.append((kind, json.loads(line.removeprefix("data: "))))
                if kind in ("end", "timeout"):
                    break
    return events


def oversized_chunked_upload(client: httpx.Client) -> httpx.Response | None:
    """Streams 4× the upload limit with no Content-Length; the 413 response or None.

    ``None`` means the server closed the connection before the client could read the
    answer (also a refusal; the caller checks that nothing was stored).
    """

    def body() -> Iterator[bytes]:
        yield (
            b'--B\r\nContent-Disposition: form-data; name="file"; filename="big.stl"\r\n'
            b"Content-Type: application/octet-stream\r\n\r\n"
        )
        for _ in range(4 * E2E_UPLOAD_LIMIT // 16384):
            yield b"\0" * 16384
        yield b"\r\n--B--\r\n"

    try:
        return client.post(
            "/v1/meshes",
            content=body(),
            headers={"Content-Type": "multipart/form-data; boundary=B"},
        )
    except httpx.TransportError:
        return None


def rest_flow(stack: Stack) -> dict[str, Any]:
    """Upload, POST a scenario and a job, follow it, download and read the dataset."""
    with stack.client() as c:
        ready = c.get("/readyz")
        assert ready.status_code == 200, ready.text

        refused = oversized_chunked_upload(c)
        if refused is not None:
            assert refused.status_code == 413, refused.text
            assert refused.json()["error"]["code"] == "payload_too_large"
        assert not list((stack.data_dir / "meshes").glob("*"))

        mesh = c.post("/v1/meshes", files={"file": ("cube.stl", cube_stl(), "model/stl")})
        assert mesh.status_code == 201, mesh.text
        scenario = c.post(
            "/v1/scenarios",
            json={
                "name": "cube-on-table",
                "object": {"mesh_id": mesh.json()["id"], "mass": 0.2},
                "support": {"builtin": "table"},
            },
        )
        assert scenario.status_code == 201, scenario.text
        body = {
            "scenario_id": scenario.json()["id"],
            "method": "rand_sample",
            "budget": 200,
            "seed": 0,
            "dr": {"trials": 2},
            "search": {"batch_size": 50},
        }
        job = c.post("/v1/jobs", json=body, headers={"Idempotency-Key": "e2e-1"})
        assert job.status_code == 202, job.text
        retry = c.post("/v1/jobs", json=body, headers={"Idempotency-Key": "e2e-1"})
        assert retry.json()["id"] == job.json()["id"]
        job_id = job.json()["id"]

        events = follow_events(c, job_id)
        assert events[-1][0] == "end", (events, stack.logs())
        progress = [e for k, e in events if k == "progress"]
        evaluations = [e["evaluations"] for e in progress]
        assert evaluations == sorted(evaluations)

        final = c.get(f"/v1/jobs/{job_id}").json()
        assert final["status"] == "succeeded", (final, stack.logs())
        assert final["evaluations"] == 200 and final["dataset_id"]
        dataset_id = final["dataset_id"]

        detail = c.get(f"/v1/datasets/{dataset_id}").json()
        rows = detail["counts"]["rows"]["placements.parquet"]

        download = c.get(f"/v1/datasets/{dataset_id}/files/placements.parquet")
        assert download.status_code == 200
        table = pq.read_table(io.BytesIO(download.content))
        assert table.num_rows == rows > 0
        assert set(PLACEMENT_COLUMNS) <= set(table.column_names)
        quats = np.column_stack([table[f"quat_{a}"].to_numpy() for a in "xyzw"])
        assert np.allclose(np.linalg.norm(quats, axis=1), 1.0, atol=1e-6)
        assert (table["scenario"].to_pylist()[0], table["method"].to_pylist()[0]) == (
            "cube-on-table",
            "rand_sample",
        )

        robust = c.get(
            f"/v1/datasets/{dataset_id}/files/placements.parquet", params={"robust": "true"}
        )
        robust_table = pq.read_table(io.BytesIO(robust.content))
        assert robust_table.num_rows == detail["counts"]["robust"]
        assert all(robust_table["robust"].to_pylist())

        bundle = c.get(f"/v1/datasets/{dataset_id}/bundle.zip")
        with zipfile.ZipFile(io.BytesIO(bundle.content)) as zf:
            assert any(n.endswith("README.md") for n in zf.namelist())
        return {"job": final, "rows": rows, "events": len(events)}
