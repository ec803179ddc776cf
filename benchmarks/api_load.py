"""API latency benchmark: ``placeit serve`` as users run it, with its own job running.

Default (``--target serve``), on loopback only (127.0.0.1):

1. ``placeit serve`` is started as a user types it (a subprocess, its default executor,
   a fresh data folder, nothing tuned), an API key is created, two meshes are uploaded
   (a 6 × 5 × 4 cm box and a 60 × 40 × 2 cm slab), a scenario puts one on the other and
   a long job (``--method``, default ``cma_mae``) is submitted through the API. The
   measurement starts once the job evaluates (plus ``--settle`` seconds).
2. ``--clients`` (default 100) paced clients poll ``GET /v1/jobs/{id}`` every
   ``--interval`` seconds (default 0.5 s: 200 requests/s offered), each on its own
   keep-alive connection, **open loop**: a client sends on its schedule whatever the
   answers (pipelined behind a slow answer), and a request's latency runs from its
   scheduled send time to the end of its response (no coordinated omission). The
   client is a few lines of asyncio over raw sockets, so that it costs the 2-core box
   as little CPU as possible. ``--warmup`` seconds are sent but not recorded, then
   ``--duration`` seconds are measured. ``--idle`` measures the same without the job
   running (``serve --no-worker``), as a baseline.
3. The CPU share and the CPU *wait* share (runnable but not running, from
   ``/proc/<pid>/task/*/schedstat``) of every process of serve's tree over the window,
   with its niceness, session and autogroup, are recorded: they say where the time
   goes (the API waiting for a CPU the search holds, or the API busy itself).

``--client httpx`` / ``httpx-shared`` replace the open-loop client by closed-loop httpx
clients (one each, or one ``AsyncClient`` shared by all, as issue 17 was first
measured): they show how much of a latency figure is the client's own CPU on the same
cores and its waiting for answers (coordinated omission).

The last line of output is one JSON object: ``p50_ms, p99_ms, rps`` (answered per
second), ``offered_rps, errors, late_sends``, the job's evaluations per second during
the window, the load average before the run and the per-process table.

``--target phases`` runs the older benchmark: a uvicorn process and a separate
one-process local worker, status polls and dataset listing at several concurrencies
(paced and closed-loop, httpx clients), and downloads of a 1 000 000-row file.

Usage::

    .venv/bin/python benchmarks/api_load.py                    # serve, ~2 minutes
    .venv/bin/python benchmarks/api_load.py --clients 20       # fewer pollers
    .venv/bin/python benchmarks/api_load.py --target phases    # the older phases, ~3 min
    .venv/bin/python benchmarks/api_load.py --target phases --quick
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import contextlib
import json
import os
import platform
import shlex
import signal
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pyarrow as pa
from host import process_tree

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
        elif pa.types.is_boolean(t):
            columns.append(pa.array(rng.random(n) < 0.5, type=t))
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
    shared: bool = False,
) -> dict[str, Any]:
    """``concurrency`` clients hit ``path``; each waits ``interval_s`` between requests.

    Closed loop: a client sends its next request only after the last one answered (and
    the rest of the interval), and latency runs from the actual send. ``shared``: all
    clients share one ``httpx.AsyncClient`` (its connection pool), as in issue 17's
    first measurement.
    """
    latencies: list[float] = []
    errors = 0
    budget = max_requests
    # One client (one connection) per simulated user, as separate users would be. A
    # single AsyncClient shared by 100 tasks spends its time in its own pool
    # bookkeeping (throughput collapses to ~50 requests/s even on /healthz).
    if shared:
        limits = httpx.Limits(max_connections=concurrency, max_keepalive_connections=concurrency)
        one = httpx.AsyncClient(base_url=base_url, headers=headers, timeout=30.0, limits=limits)
        clients = [one] * concurrency
    else:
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
        await asyncio.gather(*(c.aclose() for c in dict.fromkeys(clients)))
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


# ------------------------------------------------------------------ placeit serve


def _first_word(path: Path) -> str:
    """The first word of a /proc file, or ``""`` where the file is absent or empty.

    ``/proc/<pid>/autogroup`` is empty on kernels built without autogroup scheduling
    and in some containers, so its absence or emptiness is not an error.
    """
    try:
        words = path.read_text().split()
    except OSError:
        return ""
    return words[0] if words else ""


def proc_sample(pid: int) -> dict[str, Any] | None:
    """CPU ticks, niceness, run delay and name of one process (``None`` if gone).

    ``run_delay_ns`` sums ``/proc/<pid>/task/*/schedstat`` field 2: the time its threads
    were runnable but waiting for a CPU.
    """
    base = Path(f"/proc/{pid}")
    try:
        raw = (base / "stat").read_text()
        name = raw[raw.index("(") + 1 : raw.rindex(")")]
        fields = raw.rsplit(")", 1)[1].split()
        delay = 0
        for task in (base / "task").iterdir():
            with contextlib.suppress(OSError, ValueError, IndexError):
                delay += int((task / "schedstat").read_text().split()[1])
        autogroup = _first_word(base / "autogroup")
        cmdline = (base / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return None
    return {
        "pid": pid,
        "name": name,
        "cmd": cmdline[:100],
        "nice": int(fields[16]),
        "policy": {0: "other", 3: "batch", 5: "idle"}.get(int(fields[38]), fields[38]),
        "session": int(fields[3]),
        "autogroup": autogroup,
        "ticks": int(fields[11]) + int(fields[12]),
        "run_delay_ns": delay,
    }


def tree_usage(
    before: list[dict[str, Any]], after: list[dict[str, Any]], seconds: float
) -> list[dict[str, Any]]:
    """Per-process CPU % and CPU-wait % over a window, from two :func:`proc_sample` lists."""
    hz = os.sysconf("SC_CLK_TCK")
    first = {p["pid"]: p for p in before}
    out = []
    for p in after:
        b = first.get(p["pid"], {"ticks": 0, "run_delay_ns": 0})
        cpu = (p["ticks"] - b["ticks"]) / hz / seconds * 100.0
        wait = (p["run_delay_ns"] - b["run_delay_ns"]) / 1e9 / seconds * 100.0
        out.append(
            {k: p[k] for k in ("pid", "name", "nice", "policy", "session", "autogroup", "cmd")}
            | {"cpu_pct": round(cpu, 1), "cpu_wait_pct": round(wait, 1)}
        )
    return sorted(out, key=lambda r: -r["cpu_pct"])


async def _read_response(reader: asyncio.StreamReader) -> int:
    """Reads one HTTP/1.1 response with a ``Content-Length``; returns its status."""
    head = await reader.readuntil(b"\r\n\r\n")
    lines = head.split(b"\r\n")
    status = int(lines[0].split()[1])
    length = 0
    for line in lines[1:]:
        name, _, value = line.partition(b":")
        if name.strip().lower() == b"content-length":
            length = int(value)
    if length:
        await reader.readexactly(length)
    return status


async def open_loop(
    host: str,
    port: int,
    request: bytes,
    *,
    clients: int,
    interval_s: float,
    duration_s: float,
    warmup_s: float,
    seed: int = 0,
) -> dict[str, Any]:
    """Open-loop paced load: each client sends on its schedule, whatever the answers.

    ``clients`` connections (one each, opened first); client ``i`` sends ``request``
    at ``t0 + offset_i + k * interval_s`` (offsets spread uniformly over the interval),
    HTTP/1.1-pipelined behind an unanswered request rather than waiting for it. A
    request's latency is measured from its *scheduled* send time to the end of its
    response, so a slow answer that delays later sends is counted in full (no
    coordinated omission). Requests scheduled in the first ``warmup_s`` are not
    recorded; requests unanswered 10 s after the last send count as errors.

    Returns:
        ``requests, errors, late_sends, p50_ms, p99_ms, p999_ms, max_ms, rps`` (answered
        requests per second over the measured window), ``offered_rps``.
    """
    rng = np.random.default_rng(seed)
    conns = [await asyncio.open_connection(host, port) for _ in range(clients)]
    loop = asyncio.get_running_loop()
    t0 = loop.time() + 0.5
    measured_from = t0 + warmup_s
    end = measured_from + duration_s
    latencies: list[float] = []
    errors = 0
    late = 0
    answered_in_window = 0

    async def client(
        reader: asyncio.StreamReader, writer: asyncio.StreamWriter, offset: float
    ) -> None:
        nonlocal errors, late, answered_in_window
        pending: collections.deque[float] = collections.deque()
        sent_all = asyncio.Event()
        total = 0

        async def receive() -> None:
            nonlocal errors, answered_in_window
            received = 0
            while not (sent_all.is_set() and received == total):
                status = await _read_response(reader)
                done = loop.time()
                scheduled = pending.popleft()
                received += 1
                if scheduled < measured_from:
                    continue
                if status == 200:
                    latencies.append((done - scheduled) * 1000.0)
                    if done <= end:
                        answered_in_window += 1
                else:
                    errors += 1

        receiver = asyncio.create_task(receive())
        k = 0
        while True:
            at = t0 + offset + k * interval_s
            if at >= end:
                break
            delay = at - loop.time()
            if delay > 0:
                await asyncio.sleep(delay)
            elif delay < -0.005 and at >= measured_from:
                late += 1
            pending.append(at)
            writer.write(request)
            total += 1
            k += 1
        sent_all.set()
        try:
            await asyncio.wait_for(receiver, timeout=10.0)
        except (TimeoutError, asyncio.IncompleteReadError, ConnectionError):
            errors += sum(1 for s in pending if s >= measured_from)
        writer.close()

    await asyncio.gather(*(client(r, w, float(rng.uniform(0, interval_s))) for r, w in conns))
    return {
        "clients": clients,
        "interval_s": interval_s,
        "offered_rps": round(clients / interval_s, 1),
        "seconds": duration_s,
        "requests": len(latencies),
        "errors": errors,
        "late_sends": late,
        "rps": round(answered_in_window / duration_s, 1),
        "p50_ms": round(percentile(latencies, 50), 2),
        "p90_ms": round(percentile(latencies, 90), 2),
        "p99_ms": round(percentile(latencies, 99), 2),
        "p999_ms": round(percentile(latencies, 99.9), 2),
        "max_ms": round(max(latencies), 2) if latencies else float("nan"),
    }


def _multipart(filename: str, data: bytes) -> tuple[bytes, str]:
    boundary = uuid.uuid4().hex
    body = (
        (
            f'--{boundary}\r\nContent-Disposition: form-data; name="file"; filename="{filename}"'
            "\r\nContent-Type: application/octet-stream\r\n\r\n"
        ).encode()
        + data
        + f"\r\n--{boundary}--\r\n".encode()
    )
    return body, f"multipart/form-data; boundary={boundary}"


def _box_stl(x: float, y: float, z: float) -> bytes:
    import trimesh

    return bytes(trimesh.creation.box((x, y, z)).export(file_type="stl"))


def serve_command(
    port: int, data_dir: Path, extra: list[str], placeit: str | None = None
) -> list[str]:
    """``placeit serve`` as a user types it (the console script when installed)."""
    if placeit:
        head = shlex.split(placeit)
    else:
        script = Path(sys.executable).with_name("placeit")
        head = [str(script)] if script.exists() else [sys.executable, "-m", "placeit.cli"]
    return [*head, "serve", "--port", str(port), "--data-dir", str(data_dir), *extra]


def serve_main(args: argparse.Namespace) -> dict[str, Any]:
    """Measures ``placeit serve`` with its own job running (see the module docstring)."""
    with tempfile.TemporaryDirectory(prefix="placeit-bench-") as tmp:
        data_dir = (args.data_dir or Path(tmp) / "data").absolute()
        created = create_key("benchmark", data_dir=data_dir)
        headers = {"Authorization": f"Bearer {created['key']}"}
        port = free_port()
        base = f"http://{HOST}:{port}"
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        env.pop("RAY_ADDRESS", None)
        extra = shlex.split(args.serve_args) + (["--no-worker"] if args.idle else [])
        cmd = serve_command(port, data_dir, extra, args.placeit)
        log(f"starting: {' '.join(cmd)}")
        server = start(cmd, env, Path(tmp) / "serve.log")
        job_id = None
        try:
            wait_until(lambda: httpx.get(f"{base}/readyz").status_code == 200, 120, "serve")
            with httpx.Client(base_url=base, headers=headers, timeout=60.0) as api:
                meshes = {}
                for role, blob in (
                    ("object", _box_stl(0.06, 0.05, 0.04)),
                    ("support", _box_stl(0.6, 0.4, 0.02)),
                ):
                    body, ctype = _multipart(f"{role}.stl", blob)
                    r = api.post("/v1/meshes", content=body, headers={"Content-Type": ctype})
                    r.raise_for_status()
                    meshes[role] = r.json()["id"]
                scenario = api.post(
                    "/v1/scenarios",
                    json={
                        "name": "box-on-slab",
                        "object": {"mesh_id": meshes["object"], "mass": 0.2},
                        "support": {"mesh_id": meshes["support"]},
                    },
                )
                scenario.raise_for_status()
                job = api.post(
                    "/v1/jobs",
                    json={
                        "scenario_id": scenario.json()["id"],
                        "method": args.method,
                        "budget": args.budget,
                    },
                )
                job.raise_for_status()
                job_id = job.json()["id"]
                if not args.idle:
                    wait_until(
                        lambda: api.get(f"/v1/jobs/{job_id}").json()["evaluations"] > 0,
                        300,
                        "the job's first evaluations",
                    )
                    log(f"job {job_id} ({args.method}) is evaluating")
                time.sleep(args.settle)
                before_job = api.get(f"/v1/jobs/{job_id}").json()
            request = (
                f"GET /v1/jobs/{job_id} HTTP/1.1\r\nHost: {HOST}:{port}\r\n"
                f"Authorization: Bearer {created['key']}\r\nAccept: application/json\r\n\r\n"
            ).encode()
            tree_before = [s for p in process_tree(server.pid) if (s := proc_sample(p))]
            load_before = os.getloadavg()
            t_start = time.monotonic()
            epoch_start = time.time()
            if args.client == "raw":
                result = asyncio.run(
                    open_loop(
                        HOST, port, request, clients=args.clients, interval_s=args.interval,
                        duration_s=args.duration, warmup_s=args.warmup,
                    )
                )  # fmt: skip
            else:
                result = asyncio.run(
                    load_phase(
                        base, headers, f"/v1/jobs/{job_id}", concurrency=args.clients,
                        duration_s=args.duration, max_requests=10**9, interval_s=args.interval,
                        shared=args.client == "httpx-shared",
                    )
                )  # fmt: skip
                result.update(clients=args.clients, offered_rps=args.clients / args.interval)
            seconds = time.monotonic() - t_start
            tree_after = [s for p in process_tree(server.pid) if (s := proc_sample(p))]
            with httpx.Client(base_url=base, headers=headers, timeout=60.0) as api:
                after_job = api.get(f"/v1/jobs/{job_id}").json()
            usage = tree_usage(tree_before, tree_after, seconds)
            log(json.dumps(result))
            for row in usage[:12]:
                log(json.dumps(row))
            evals = after_job["evaluations"] - before_job["evaluations"]
            result.update(
                target="serve",
                client=args.client,
                command=" ".join(cmd),
                method=args.method,
                idle=args.idle,
                job_running_throughout=after_job["status"] == "running",
                job_evaluations_per_s=round(evals / seconds, 1),
                loadavg_before=[round(x, 2) for x in load_before],
                window_epoch=[round(epoch_start, 2), round(time.time(), 2)],
                processes=usage[:12],
            )
            return result
        finally:
            if job_id is not None:
                with contextlib.suppress(httpx.HTTPError):
                    httpx.post(f"{base}/v1/jobs/{job_id}/cancel", headers=headers, timeout=10)
            stop(server, grace=60.0)


def phases_main(args: argparse.Namespace) -> dict[str, Any]:
    """The older phases: uvicorn + a one-process local worker (see the docstring)."""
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
    return summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--target", choices=("serve", "phases"), default="serve")
    serve = parser.add_argument_group("--target serve")
    serve.add_argument("--clients", type=int, default=100, help="paced clients (connections)")
    serve.add_argument(
        "--interval", type=float, default=0.5, help="seconds between a client's polls"
    )
    serve.add_argument("--duration", type=float, default=None, help="measured seconds (serve: 30)")
    serve.add_argument("--warmup", type=float, default=5.0, help="seconds sent, not recorded")
    serve.add_argument("--settle", type=float, default=5.0, help="seconds after the job starts")
    serve.add_argument("--method", default="cma_mae")
    serve.add_argument("--budget", type=int, default=1_000_000)
    serve.add_argument("--serve-args", default="", help="extra `placeit serve` options")
    serve.add_argument(
        "--placeit",
        default=None,
        help="the `placeit` command to run (default: this venv's console script), e.g. to "
        "measure another version",
    )
    serve.add_argument(
        "--client",
        choices=("raw", "httpx", "httpx-shared"),
        default="raw",
        help="raw: the open-loop socket client; httpx: closed-loop httpx clients, one each "
        "(the older phases); httpx-shared: one AsyncClient for all (issue 17's first run)",
    )
    serve.add_argument(
        "--idle",
        action="store_true",
        help="no job running (serve --no-worker; the polled job stays queued): the baseline",
    )
    phases = parser.add_argument_group("--target phases")
    phases.add_argument("--concurrency", default="1,10,50,100")
    phases.add_argument("--max-requests", type=int, default=20_000, help="per phase")
    phases.add_argument(
        "--poll-interval", type=float, default=1.0, help="paced clients: seconds between polls"
    )
    phases.add_argument("--modes", default="paced,closed_loop", help="paced, closed_loop")
    phases.add_argument("--endpoints", default="status,datasets", help="status, datasets")
    phases.add_argument("--rows", type=int, default=1_000_000, help="rows of the big file")
    phases.add_argument("--downloads", type=int, default=3)
    phases.add_argument("--database-url", default=None, help="default: SQLite in the data dir")
    phases.add_argument(
        "--worker-nice",
        type=int,
        default=10,
        help="niceness of the worker (placeit serve's default: the API outranks batch work)",
    )
    phases.add_argument("--quick", action="store_true", help="small and short (smoke test)")
    parser.add_argument("--data-dir", type=Path, default=None, help="default: a temp folder")
    args = parser.parse_args()
    if args.target == "serve":
        args.duration = 30.0 if args.duration is None else args.duration
        summary = serve_main(args)
    else:
        args.duration = 8.0 if args.duration is None else args.duration
        summary = phases_main(args)
    summary["machine"] = f"{platform.machine()} {os.cpu_count()} cpus, {platform.python_version()}"
    summary["date"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
