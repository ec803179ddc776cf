"""API load benchmark: status polls and dataset listing under concurrency, and downloads.

On loopback only (127.0.0.1), against a real uvicorn process with a real worker running
a job the whole time:

1. A data folder gets an API key, 20 datasets — one of them with a 1 000 000-row
   ``placements.parquet`` written with the real schema — registered in the catalogue
   as a worker would, and a long job submitted through the API, which the worker
   (``placeit worker``, local executor, one process) runs during the measurements.
2. For each concurrency (default 1, 10, 50, 100) and each endpoint
   (``GET /v1/jobs/{id}`` status polls, ``GET /v1/datasets`` listing), that many
   clients (one httpx AsyncClient, one connection each) send requests for
   ``--duration`` seconds or ``--max-requests`` requests, whichever comes first:
   *paced* clients poll every ``--poll-interval`` seconds (what a status poller does),
   *closed-loop* clients send the next request as soon as the last one answered
   (saturation throughput). p50/p99 latency and requests/s are recorded.
3. The 1M-row file is downloaded ``--downloads`` times (streamed, 1 MiB reads); the
   best MB/s is recorded, and the robust-only filtered download is timed once.

Every phase is bounded, the job is cancelled and both processes are stopped at the
end. The last line of output is one JSON object with ``p50_ms, p99_ms, rps,
concurrency, download_mb_per_s`` (DESIGN.md §6c) — the paced status polls at the
highest concurrency — plus the detail of every phase.

Usage::

    .venv/bin/python benchmarks/api_load.py                  # ~3 minutes
    .venv/bin/python benchmarks/api_load.py --quick          # smoke run, ~1 minute
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import platform
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pyarrow as pa

from placeit.api.keys_cli import create_key
from placeit.catalog import DatasetFileRecord, DatasetRecord, JobQueue, make_engine, upgrade
from placeit.datasets.files import with_metadata, write_parquet_atomic
from placeit.schemas.datasets import (
    EVALUATIONS_FILE,
    EVALUATIONS_SCHEMA,
    PLACEMENTS_FILE,
    PLACEMENTS_SCHEMA,
)
from placeit.schemas.enums import Status

HOST = "127.0.0.1"


def log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def free_port() -> int:
    with socket.socket() as s:
        s.bind((HOST, 0))
        return int(s.getsockname()[1])


# ------------------------------------------------------------------ the data


def synthetic_table(schema: pa.Schema, n: int, rng: np.random.Generator) -> pa.Table:
    """A table of the real dataset schema with random values, built vectorised."""
    statuses = np.asarray([s.value for s in Status], dtype=object)
    columns: list[pa.Array] = []
    for f in schema:
        t = f.type
        if f.name == "status":
            columns.append(pa.array(statuses[rng.integers(0, len(statuses), n)], type=t))
        elif f.name in ("scenario", "method"):
            value = "mug-on-table" if f.name == "scenario" else "cma_mae"
            columns.append(pa.DictionaryArray.from_arrays(np.zeros(n, np.int32), [value]).cast(t))
        elif f.name == "robust":
            columns.append(pa.array(rng.random(n) < 0.7, type=t))
        elif pa.types.is_floating(t):
            columns.append(pa.array(rng.normal(size=n), type=t))
        elif pa.types.is_integer(t):
            columns.append(pa.array(np.arange(n) % (2**31 - 1), type=t))
        elif pa.types.is_list(t):
            values = pa.array(rng.uniform(-1, 1, n * 6))
            offsets = pa.array(np.arange(0, 6 * n + 1, 6, dtype=np.int32))
            columns.append(pa.ListArray.from_arrays(offsets, values).cast(t))
        else:
            raise TypeError(f"no generator for {f.name}: {t}")
    return pa.Table.from_arrays(columns, schema=schema)


def register_dataset(
    queue: JobQueue, owner: str, folder: Path, placements: int, evaluations: int, seed: int
) -> str:
    """Writes a dataset and records it as a worker would (claim → files → complete)."""
    rng = np.random.default_rng(seed)
    spec = {"scenario": {"name": "mug-on-table"}, "method": "cma_mae", "seed": seed}
    job = queue.submit(spec, owner=owner, budget=max(evaluations, 1))
    claimed = queue.claim("benchmark-loader", 600.0)
    if claimed is None or claimed.id != job.id:
        raise RuntimeError("another job was queued while datasets were being registered")
    meta = {"schema_version": "1.0", "scenario": {"name": "mug-on-table"}, "seed": seed}
    files = []
    for name, schema, n in (
        (PLACEMENTS_FILE, PLACEMENTS_SCHEMA, placements),
        (EVALUATIONS_FILE, EVALUATIONS_SCHEMA, evaluations),
    ):
        written = write_parquet_atomic(
            with_metadata(synthetic_table(schema, n, rng), meta), folder / name
        )
        files.append(
            DatasetFileRecord(
                name=name, path=str(written.path), rows=written.rows, bytes=written.bytes,
                sha256=written.sha256,
            )
        )  # fmt: skip
    done = queue.complete(
        job.id,
        claimed.attempts,
        dataset=DatasetRecord(
            path=str(folder),
            files=tuple(files),
            meta={"summary": {"placements": placements}, "job_spec": spec, "placeit": meta},
        ),
    )
    assert done.dataset_id is not None
    return done.dataset_id


# ------------------------------------------------------------------ the load


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q)) if values else float("nan")


async def load_phase(
    base_url: str,
    headers: dict[str, str],
    path: str,
    *,
    concurrency: int,
    duration_s: float,
    max_requests: int,
    interval_s: float,
) -> dict[str, Any]:
    """``concurrency`` clients hit ``path``; each waits ``interval_s`` between requests."""
    latencies: list[float] = []
    errors = 0
    budget = max_requests
    # One client (one connection) per simulated user, as separate users would be. A
    # single AsyncClient shared by 100 tasks spends its time in its own pool
    # bookkeeping (throughput collapses to ~50 requests/s even on /healthz).
    clients = [
        httpx.AsyncClient(base_url=base_url, headers=headers, timeout=30.0)
        for _ in range(concurrency)
    ]
    try:
        await asyncio.gather(*(c.get("/healthz") for c in clients))  # connect first
        start = time.perf_counter()
        deadline = start + duration_s

        async def one_client(index: int, client: httpx.AsyncClient) -> None:
            nonlocal errors, budget
            rng = np.random.default_rng(index)
            if interval_s > 0:  # spread the pollers over the interval
                await asyncio.sleep(float(rng.uniform(0, interval_s)))
            while time.perf_counter() < deadline and budget > 0:
                budget -= 1
                sent = time.perf_counter()
                try:
                    r = await client.get(path)
                    ok = r.status_code == 200
                except httpx.HTTPError:
                    ok = False
                done = time.perf_counter()
                if ok:
                    latencies.append((done - sent) * 1000.0)
                else:
                    errors += 1
                if interval_s > 0:
                    await asyncio.sleep(max(0.0, interval_s - (done - sent)))

        await asyncio.gather(*(one_client(i, c) for i, c in enumerate(clients)))
        elapsed = time.perf_counter() - start
    finally:
        await asyncio.gather(*(c.aclose() for c in clients))
    return {
        "concurrency": concurrency,
        "requests": len(latencies),
        "errors": errors,
        "seconds": round(elapsed, 2),
        "rps": round(len(latencies) / elapsed, 1) if elapsed > 0 else 0.0,
        "p50_ms": round(percentile(latencies, 50), 2),
        "p99_ms": round(percentile(latencies, 99), 2),
        "max_ms": round(max(latencies), 2) if latencies else float("nan"),
    }


def download(base_url: str, headers: dict[str, str], path: str, **params: str) -> dict[str, Any]:
    """Streams a file and times it."""
    size = 0
    with httpx.Client(base_url=base_url, headers=headers, timeout=300.0) as client:
        start = time.perf_counter()
        with client.stream("GET", path, params=params) as r:
            r.raise_for_status()
            for chunk in r.iter_raw(1 << 20):
                size += len(chunk)
        elapsed = time.perf_counter() - start
    return {
        "bytes": size,
        "seconds": round(elapsed, 3),
        "mb_per_s": round(size / 1e6 / elapsed, 1),
        "rows": int(r.headers.get("x-placeit-rows", "0")),
    }


# ------------------------------------------------------------------ processes


def start(
    cmd: list[str], env: dict[str, str], log_path: Path, nice: int = 0
) -> subprocess.Popen[bytes]:
    fh = log_path.open("wb")
    return subprocess.Popen(
        cmd,
        env=env,
        stdout=fh,
        stderr=subprocess.STDOUT,
        preexec_fn=(lambda: os.nice(nice)) if nice else None,  # noqa: PLW1509 - nice only
    )


def stop(proc: subprocess.Popen[bytes], grace: float = 30.0) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(grace)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)


def wait_until(predicate: Any, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if predicate():
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.3)
    raise TimeoutError(f"timed out waiting for {what}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--concurrency", default="1,10,50,100")
    parser.add_argument("--duration", type=float, default=8.0, help="seconds per phase")
    parser.add_argument("--max-requests", type=int, default=20_000, help="per phase")
    parser.add_argument(
        "--poll-interval", type=float, default=1.0, help="paced clients: seconds between polls"
    )
    parser.add_argument("--modes", default="paced,closed_loop", help="paced, closed_loop")
    parser.add_argument("--endpoints", default="status,datasets", help="status, datasets")
    parser.add_argument("--rows", type=int, default=1_000_000, help="rows of the big file")
    parser.add_argument("--downloads", type=int, default=3)
    parser.add_argument("--data-dir", type=Path, default=None, help="default: a temp folder")
    parser.add_argument("--database-url", default=None, help="default: SQLite in the data dir")
    parser.add_argument(
        "--worker-nice",
        type=int,
        default=10,
        help="niceness of the worker (placeit serve's default: the API outranks batch work)",
    )
    parser.add_argument("--quick", action="store_true", help="small and short (smoke test)")
    args = parser.parse_args()
    if args.quick:
        args.concurrency, args.duration, args.rows, args.downloads = "1,10", 2.0, 50_000, 1
    levels = [int(c) for c in args.concurrency.split(",")]

    with tempfile.TemporaryDirectory(prefix="placeit-bench-") as tmp:
        data_dir = (args.data_dir or Path(tmp) / "data").absolute()
        url = args.database_url or f"sqlite:///{data_dir / 'catalog.sqlite'}"
        logs = Path(tmp) / "logs"
        logs.mkdir()
        created = create_key("benchmark", data_dir=data_dir, database_url=url)
        headers = {"Authorization": f"Bearer {created['key']}"}
        engine = make_engine(url)
        upgrade(engine)
        queue = JobQueue(engine)
        t0 = time.perf_counter()
        big_id = register_dataset(
            queue, created["id"], data_dir / "datasets" / "big", args.rows, 1000, seed=0
        )
        for i in range(19):
            register_dataset(
                queue, created["id"], data_dir / "datasets" / f"small-{i}", 50, 200, i + 1
            )
        engine.dispose()
        log(f"datasets written in {time.perf_counter() - t0:.1f} s")

        env = {
            **os.environ,
            "PLACEIT_DATA_DIR": str(data_dir),
            "PLACEIT_DATABASE_URL": url,
            "PYTHONUNBUFFERED": "1",
        }
        env.pop("RAY_ADDRESS", None)
        port = free_port()
        base = f"http://{HOST}:{port}"
        api = start(
            [sys.executable, "-m", "uvicorn", "--factory", "placeit.api.main:app_from_env",
             "--host", HOST, "--port", str(port), "--no-access-log", "--log-level", "warning"],
            env, logs / "api.log",
        )  # fmt: skip
        worker = start(
            [sys.executable, "-m", "placeit.cli", "worker", "--executor", "local",
             "--processes", "1", "--lease", "6", "--poll-interval", "0.5",
             "--data-dir", str(data_dir), "--database-url", url, "--quiet"],
            env, logs / "worker.log", nice=args.worker_nice,
        )  # fmt: skip
        results: dict[str, Any] = {}
        job_id = None
        try:
            wait_until(lambda: httpx.get(f"{base}/healthz").status_code == 200, 90, "uvicorn")
            job = httpx.post(
                f"{base}/v1/jobs",
                headers=headers,
                json={"scenario": "mug-on-table", "method": "me_rand", "budget": 1_000_000},
            ).json()
            job_id = job["id"]
            wait_until(
                lambda: (
                    httpx.get(f"{base}/v1/jobs/{job_id}", headers=headers).json()["status"]
                    == "running"
                ),
                120,
                "the job to run",
            )
            log(f"job {job_id} is running")
            phases: list[dict[str, Any]] = []
            intervals = {"paced": args.poll_interval, "closed_loop": 0.0}
            paths = {"status": f"/v1/jobs/{job_id}", "datasets": "/v1/datasets"}
            for mode in args.modes.split(","):
                interval = intervals[mode]
                for endpoint in args.endpoints.split(","):
                    path = paths[endpoint]
                    for c in levels:
                        phase = asyncio.run(
                            load_phase(base, headers, path, concurrency=c, duration_s=args.duration,
                                       max_requests=args.max_requests, interval_s=interval)
                        )  # fmt: skip
                        phase.update(mode=mode, endpoint=endpoint)
                        phases.append(phase)
                        log(json.dumps(phase))
            status = httpx.get(f"{base}/v1/jobs/{job_id}", headers=headers).json()
            running = status["status"] == "running"
            path = f"/v1/datasets/{big_id}/files/{PLACEMENTS_FILE}"
            downloads = [download(base, headers, path) for _ in range(args.downloads)]
            for d in downloads:
                log(f"download {json.dumps(d)}")
            filtered = download(base, headers, path, robust="true")
            log(f"filtered download {json.dumps(filtered)}")
            results = {
                "phases": phases,
                "downloads": downloads,
                "filtered_download": filtered,
                "job_running_throughout": running,
                "job_evaluations_during_benchmark": status["evaluations"],
            }
        finally:
            if job_id is not None:
                with contextlib.suppress(httpx.HTTPError):
                    httpx.post(f"{base}/v1/jobs/{job_id}/cancel", headers=headers, timeout=10)
            stop(worker)
            stop(api)

    top = max(levels)
    head = next(
        p for p in results["phases"]
        if p["mode"] == "paced" and p["endpoint"] == "status" and p["concurrency"] == top
    )  # fmt: skip
    closed = next(
        (p for p in results["phases"]
         if p["mode"] == "closed_loop" and p["endpoint"] == "status" and p["concurrency"] == top),
        {"p50_ms": None, "p99_ms": None, "rps": None},
    )  # fmt: skip
    summary = {
        "p50_ms": head["p50_ms"],
        "p99_ms": head["p99_ms"],
        "rps": head["rps"],
        "concurrency": top,
        "download_mb_per_s": max(d["mb_per_s"] for d in results["downloads"]),
        "poll_interval_s": args.poll_interval,
        "closed_loop_p50_ms": closed["p50_ms"],
        "closed_loop_p99_ms": closed["p99_ms"],
        "closed_loop_rps": closed["rps"],
        "download_bytes": results["downloads"][0]["bytes"],
        "download_rows": args.rows,
        "filtered_download_s": results["filtered_download"]["seconds"],
        "job_running_throughout": results["job_running_throughout"],
        "machine": f"{platform.machine()} {os.cpu_count()} cpus, {platform.python_version()}",
        "phases": results["phases"],
    }
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
