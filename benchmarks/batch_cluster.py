"""`placeit batch` on a two-node Ray cluster: many jobs against one; the catalogue's claim rate.

Usage:
    python benchmarks/batch_cluster.py                          # both parts, defaults
    python benchmarks/batch_cluster.py --parts batch --jobs 8 --budget 3000
    python benchmarks/batch_cluster.py --parts claims --claim-jobs 400 --threads 1 4

Part ``batch``: a Ray cluster of two nodes on this machine (``ray.cluster_utils.Cluster``:
one GCS, two raylets of ``--node-cpus`` CPUs each, on free ports; it stops only its own
processes at the end), then ``placeit batch EXPERIMENT.yaml --ray-address ADDR
--data-dir TMP --executor E`` run as a user runs it, in a subprocess, on each shape:

- ``many (ray-task)``: ``--jobs`` jobs (seeds 0 … jobs − 1) of ``--budget`` evaluations,
  each job one Ray task of 1 CPU, as many at once as the cluster has CPUs;
- ``many (ray)``: the same grid on the distributed runtime, each job ``cluster CPUs /
  concurrency`` evaluator actors and its own archive actor;
- ``one (ray)``: one job of ``jobs × budget`` evaluations on the distributed runtime
  (every CPU an evaluator actor).

Each job is ``--scenario``, ``--method``, DR and the cross-check (defaults), no report
(``--report`` adds it). Per shape: wall seconds of the ``placeit batch`` command, CPU
seconds of this process tree (the cluster's raylets and workers and the command: the
cluster is this process's child), evaluations per wall second and per CPU second,
placements and robust placements (from each job's dataset), and from the catalogue
the jobs' start times: how long after the command started each job was claimed.

Part ``claims``: the queue alone (``placeit.catalog.JobQueue``), on SQLite (a file in a
temporary folder) and on PostgreSQL (a scratch database on ``--postgres-url``, dropped
after; skipped with a message when the server is unreachable). ``--claim-jobs`` jobs
are submitted, then ``--threads`` threads (one queue each, as separate workers) claim,
heartbeat and complete them (a one-file dataset record) until none is left. Reported:
claims per second (the whole claim → heartbeat → complete cycle of a job, per second
of wall time), submissions per second, and whether every job was claimed exactly once.

The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from datetime import datetime
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit, urlunsplit

import pyarrow.parquet as pq
from host import TreeCpuMeter, machine

from placeit.catalog import (
    DatasetFileRecord,
    DatasetRecord,
    JobQueue,
    default_url,
    make_engine,
    upgrade,
)

PLACEIT = Path(sys.executable).parent / "placeit"
SHAPES = ("many-ray-task", "many-ray", "one-ray")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# -- part batch ---------------------------------------------------------------------------


def _experiment(args: argparse.Namespace, name: str, seeds: list[int], budget: int) -> dict:
    return {
        "name": name,
        "scenarios": [args.scenario],
        "methods": [args.method],
        "seeds": seeds,
        "budgets": [budget],
        "report": bool(args.report),
    }


def _datasets(data_dir: Path, jobs: list[dict[str, Any]]) -> tuple[int, int]:
    """Placements and robust placements over the jobs' datasets."""
    placements = robust = 0
    for job in jobs:
        path = data_dir / "datasets" / str(job["dataset_id"]) / "placements.parquet"
        table = pq.read_table(path, columns=["robust"])
        placements += table.num_rows
        robust += int(sum(1 for r in table.column("robust").to_pylist() if r))
    return placements, robust


def _claim_delays(data_dir: Path, ids: list[str], t0: datetime) -> list[float]:
    """Seconds from the command's start to each job's first claim (from the catalogue)."""
    queue = JobQueue(make_engine(default_url(data_dir)))
    out = []
    for job_id in ids:
        started = queue.get(job_id).started_at
        out.append(round((started - t0).total_seconds(), 2) if started else float("nan"))
    return out


def _last_json(stdout: str, shape: str) -> dict[str, Any]:
    """The JSON object ``placeit batch`` prints last (indented, over many lines)."""
    text = stdout.strip()
    start = text.rfind("\n{")
    try:
        value = json.loads(text[start + 1 :] if start >= 0 else text)
    except json.JSONDecodeError as exc:
        raise RuntimeError(
            f"placeit batch ({shape}) printed no JSON summary:\n{text[-3000:]}"
        ) from exc
    return value


def run_shape(shape: str, address: str, args: argparse.Namespace, root: Path) -> dict[str, Any]:
    """One ``placeit batch`` command on the cluster; its figures."""
    executor = "ray-task" if shape == "many-ray-task" else "ray"
    if shape == "one-ray":
        seeds, budget = [0], args.jobs * args.budget
    else:
        seeds, budget = list(range(args.jobs)), args.budget
    data_dir = root / shape
    data_dir.mkdir()
    spec_file = root / f"{shape}.yaml"
    name = f"cluster-{shape}-{uuid.uuid4().hex[:6]}"
    spec_file.write_text(json.dumps(_experiment(args, name, seeds, budget)))  # JSON is YAML
    env = {k: v for k, v in os.environ.items() if k != "PLACEIT_DATABASE_URL"}  # SQLite
    cmd = [str(PLACEIT), "batch", str(spec_file), "--executor", executor]
    cmd += ["--ray-address", address, "--data-dir", str(data_dir), "--quiet"]
    load = os.getloadavg()[0]
    started = datetime.now().astimezone()
    t0 = time.perf_counter()
    with TreeCpuMeter() as meter:  # the cluster's processes are this one's descendants
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    wall, cpu = time.perf_counter() - t0, meter.seconds
    if proc.returncode != 0:
        raise RuntimeError(
            f"placeit batch ({shape}) exited {proc.returncode}:\n{proc.stderr[-3000:]}"
        )
    summary = _last_json(proc.stdout, shape)
    jobs = summary["jobs"]
    evaluations = sum(int(j["evaluations"] or 0) for j in jobs)
    placements, robust = _datasets(data_dir, jobs)
    delays = _claim_delays(data_dir, [j["id"] for j in jobs], started)
    return {
        "shape": shape,
        "executor": executor,
        "jobs": len(jobs),
        "budget_per_job": budget,
        "concurrency": summary["concurrency"],
        "num_evaluators": summary["num_evaluators"],
        "cluster_cpus": summary["cluster_cpus"],
        "cluster_nodes": summary["cluster_nodes"],
        "ok": summary["ok"],
        "wall_s": round(wall, 2),
        "cpu_s": round(cpu, 2),
        "load_average_before": load,
        "evaluations": evaluations,
        "evals_per_wall_s": round(evaluations / wall, 1),
        "evals_per_cpu_s": round(evaluations / cpu, 1) if cpu > 0 else None,
        "placements": placements,
        "robust": robust,
        "robust_per_cpu_minute": round(robust / (cpu / 60.0), 1) if cpu > 0 else None,
        "claimed_after_s": sorted(delays),
    }


def batch_part(args: argparse.Namespace) -> dict[str, Any]:
    """The three shapes on one two-node cluster."""
    from ray.cluster_utils import Cluster

    head = {"num_cpus": args.node_cpus, "gcs_server_port": _free_port(), "include_dashboard": False}
    t0 = time.perf_counter()
    cluster = Cluster(initialize_head=True, head_node_args=head)
    try:
        cluster.add_node(num_cpus=args.node_cpus)
        cluster.wait_for_nodes()
        start_s = time.perf_counter() - t0
        rows = []
        with tempfile.TemporaryDirectory(prefix="placeit-batch-cluster-") as tmp:
            for shape in args.shapes:
                row = run_shape(shape, cluster.address, args, Path(tmp))
                rows.append(row)
                print(json.dumps(row), flush=True)
    finally:
        cluster.shutdown()
    by = {r["shape"]: r for r in rows}
    ratios = {}
    if "one-ray" in by:
        one = by["one-ray"]
        for shape in ("many-ray-task", "many-ray"):
            if shape in by:
                ratios[f"{shape}_over_one"] = {
                    k: round(by[shape][k] / one[k], 3) if one[k] else None
                    for k in ("evals_per_wall_s", "evals_per_cpu_s")
                }
    return {"cluster_start_s": round(start_s, 1), "rows": rows, "ratios": ratios}


# -- part claims --------------------------------------------------------------------------


def _record(job_id: str) -> DatasetRecord:
    path = f"/benchmark/{job_id}"
    file = DatasetFileRecord(
        name="placements.parquet", path=f"{path}/placements.parquet", rows=1, bytes=1,
        sha256="0" * 64,
    )  # fmt: skip
    return DatasetRecord(path=path, files=(file,))


def claim_rate(url: str, n_jobs: int, threads: int) -> dict[str, Any]:
    """Submit n jobs, then ``threads`` workers claim, heartbeat and complete them all."""
    engine = make_engine(url)
    upgrade(engine)
    queue = JobQueue(engine)
    spec = {"scenario": "mug-on-table", "method": "cma_mae", "budget": 100, "seed": 0}
    t0 = time.perf_counter()
    for i in range(n_jobs):
        queue.submit({**spec, "seed": i}, budget=100)
    submit_s = time.perf_counter() - t0
    claimed: list[list[str]] = [[] for _ in range(threads)]

    def work(k: int) -> None:
        own = JobQueue(make_engine(url))
        while True:
            job = own.claim(f"bench-{k}", 60.0)
            if job is None:
                return
            own.heartbeat(job.id, job.attempts, lease_seconds=60.0)
            own.complete(job.id, job.attempts, dataset=_record(job.id))
            claimed[k].append(job.id)

    t0 = time.perf_counter()
    pool = [threading.Thread(target=work, args=(k,)) for k in range(threads)]
    for t in pool:
        t.start()
    for t in pool:
        t.join()
    seconds = time.perf_counter() - t0
    every = [j for ids in claimed for j in ids]
    return {
        "threads": threads,
        "jobs": n_jobs,
        "submits_per_s": round(n_jobs / submit_s, 1),
        "claims_per_s": round(len(every) / seconds, 1),
        "each_claimed_once": len(every) == len(set(every)) == n_jobs,
        "per_thread": [len(ids) for ids in claimed],
    }


def _postgres_database(admin_url: str) -> tuple[str, Any] | None:
    """A scratch database on the server (its URL and a drop function), or None if unreachable."""
    import psycopg

    parts = urlsplit(admin_url)  # postgresql+psycopg://user@host:port/db
    libpq = urlunsplit(("postgresql", parts.netloc, parts.path, parts.query, ""))
    try:
        admin = psycopg.connect(libpq, autocommit=True, connect_timeout=5)
    except psycopg.OperationalError as exc:
        print(f"PostgreSQL unreachable at {admin_url} ({exc}): skipped", file=sys.stderr)
        return None
    name = f"placeit_bench_{uuid.uuid4().hex[:10]}"
    admin.execute(f'CREATE DATABASE "{name}"')

    def drop() -> None:
        admin.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')
        admin.close()

    return urlunsplit((parts.scheme, parts.netloc, f"/{name}", parts.query, "")), drop


def claims_part(args: argparse.Namespace) -> dict[str, Any]:
    """Claim rates on SQLite and PostgreSQL, per number of threads."""
    out: dict[str, Any] = {"sqlite": [], "postgresql": []}
    for threads in args.threads:
        with tempfile.TemporaryDirectory(prefix="placeit-claims-") as tmp:
            row = claim_rate(f"sqlite:///{Path(tmp) / 'catalog.sqlite'}", args.claim_jobs, threads)
            out["sqlite"].append(row)
            print(json.dumps({"database": "sqlite", **row}), flush=True)
        scratch = _postgres_database(args.postgres_url)
        if scratch is None:
            out["postgresql"] = None
            continue
        url, drop = scratch
        try:
            row = claim_rate(url, args.claim_jobs, threads)
        finally:
            drop()
        out["postgresql"].append(row)
        print(json.dumps({"database": "postgresql", **row}), flush=True)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--parts", nargs="+", default=["batch", "claims"], choices=["batch", "claims"]
    )
    parser.add_argument("--scenario", default="mug-on-table")
    parser.add_argument("--method", default="cma_mae")
    parser.add_argument("--jobs", type=int, default=8, help="jobs of the many-jobs shapes")
    parser.add_argument("--budget", type=int, default=3000, help="evaluations per job")
    parser.add_argument("--report", action="store_true", help="end each job with its report")
    parser.add_argument("--node-cpus", type=int, default=1, help="CPUs of each of the two nodes")
    parser.add_argument("--shapes", nargs="+", default=list(SHAPES), choices=SHAPES)
    parser.add_argument("--claim-jobs", type=int, default=400)
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 4])
    parser.add_argument(
        "--postgres-url",
        default=os.environ.get(
            "PLACEIT_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/postgres"
        ),
    )
    args = parser.parse_args()
    if args.jobs < 1 or args.budget < 1 or args.node_cpus < 1 or args.claim_jobs < 1:
        parser.error("--jobs, --budget, --node-cpus and --claim-jobs must be >= 1")
    result: dict[str, Any] = {"benchmark": "batch_cluster", "settings": vars(args)}
    if "batch" in args.parts:
        result["batch"] = batch_part(args)
    if "claims" in args.parts:
        result["claims"] = claims_part(args)
    import ray

    result["machine"] = machine(ray=ray.__version__)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
