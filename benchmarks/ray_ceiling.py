"""The Ray runtime's ceiling: one job's archive actor against 2 … 128 evaluators.

Usage:
    python benchmarks/ray_ceiling.py --evaluators 2 8 32 128 --sleep-ms 5 --batches 30

Everything but the engine is the production code: the job's search is the real
:class:`~placeit.workers.ray_driver.RaySearch` on a real
:class:`~placeit.workers.ray_actors.ArchiveActor` (started and JIT-warmed by
``new_archive_actor``; its :class:`CheckpointedSearch`: the optimiser, the measurement
archive, the evaluation log, checkpoints as in production into a temporary folder),
fed by the real :class:`~placeit.workers.ray_driver.EvaluatorPool` (guided chunks, two
in flight per evaluator, results reassembled in order) in the pipeline's loop (a batch
sent in parts of ``SEARCH_CHUNK`` × evaluators, :func:`placeit.engine.search.drive`).
Only the evaluator actors stand in for the engine:

- a **bank** of real results: ``--bank`` random genomes of the scenario evaluated once
  by the real engine in this process. An evaluator answers a genome with the bank's
  row picked by a hash of the genome's bytes, its measures replaced by the genome's
  own values (so that the archives see as many cells as a search would; the same
  genome always gets the same result, whichever evaluator and chunk it went to, so
  every run of one method ends with the same archive);
- ``zero``: the answer comes back at once (the archive does its full insertion work
  on it: optimiser tell, measurement archive, log, checkpoints);
- ``sleep``: the evaluator first sleeps ``--sleep-ms`` per genome, standing for a real
  evaluation's time (5 ms ≈ the 5.4 ms of CPU of one CMA-MAE evaluation on
  mug-on-table, RESULTS §4) without using a CPU: on 2 cores, 128 evaluators that
  compute could not be measured, 128 that sleep can.

An evaluator process costs ≈ 200 MB RSS (numpy, Ray, the engine's result types; an
engine evaluator ≈ 460 MB), so 128 processes would not fit beside the other users of a
24 GiB machine: at most ``--max-processes`` stand-in processes (default 8) are started
once, and one process stands for several evaluators — a threaded actor that runs at
most as many chunks at once as it stands for (a semaphore; its other threads wait).
Each evaluator is one slot of the pool; the slots of one process share its queue.

Per evaluator count and mode (``pool``), from the first tell to the last:
``evals_per_s`` (evaluation results told to the archive per second: the tell rate of
single evaluations' results), ``tells_per_s`` (tell calls, one per batch); for sleep,
``ideal_evals_per_s`` = evaluators / sleep and ``efficiency`` = measured / ideal; per
process group — the driver (this process), the archive actor, the evaluator processes,
Ray's own processes (raylet, GCS, idle workers) — CPU ms per 1000 evaluations and CPU
share of the wall time; for the driver's job thread and the archive actor's thread,
the share of the wall time they ran, waited for a CPU (runnable, not scheduled: the
neighbours' doing on a shared machine) and ``busy`` = the two together (the rest they
had nothing to do), and their CPU ms per 1000 evaluations; ``evaluators_used_per_call``
(the evaluators that returned at least one chunk of a pool call, mean over calls; the
pool's ``on_chunk`` hook counts them); the evaluator processes' memory.
``saturation`` names the first count whose sleep-bound rate grew less than half as
fast as the evaluators from the previous count, and the largest count with an
efficiency ≥ 0.8.

``jobs``: on the largest count, ``--jobs`` J jobs at once (sleep), each on its own
archive actor with 1/J of the evaluators, driven by one thread each in this process as
``placeit batch`` drives its jobs: their summed rate against the one job's.

``alone``: the driver asks and tells the archive actor directly (``RaySearch``), with
zero-cost results from the bank, in batches of ``--alone-batch-sizes`` (random
sampling, whose batch size is free) and at CMA-MAE's batch (540); the same loop on a
:class:`Search` in this process (``inprocess_tells_per_s``) gives the part of the time
that is the archive's own work rather than Ray's round trips.

Prints one JSON line per measurement; the last line is the summary.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import math
import os
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import ray
from host import machine as host_machine
from host import process_tree
from ray.actor import ActorHandle

from placeit.engine.drops import MEASURE_DIM, DropResults
from placeit.engine.evaluator import Evaluator
from placeit.engine.qd import MeasurementArchive, make_optimizer
from placeit.engine.scenarios import load_scenario
from placeit.engine.search import Search, SearchProgress, drive
from placeit.engine.search_spaces import make_search_space, space_geometry
from placeit.schemas.layout import stage_seed
from placeit.schemas.scenario import ScenarioSpec
from placeit.schemas.search import (
    MethodName,
    OptimizerName,
    SearchParams,
    SearchSpaceName,
    method_parts,
)
from placeit.workers.checkpoints import SearchSetup
from placeit.workers.pipeline import default_registry
from placeit.workers.pipeline.loops import SEARCH_CHUNK
from placeit.workers.ray_actors import SceneHandle
from placeit.workers.ray_driver import (
    ChunkEvent,
    EvaluatorPool,
    RaySearch,
    connect,
    new_archive_actor,
)

SEARCH_SEED_KEY = default_registry().seed_keys()["search"]
"""The search stage's seed key: a job's search seed is this child of the job seed."""

_CLK_TCK = os.sysconf("SC_CLK_TCK")


# ----------------------------------------------------------------------------- the bank


def real_bank(spec: ScenarioSpec, method: MethodName, n: int, seed: int) -> tuple[DropResults, int]:
    """n random genomes of the method's search space evaluated by the real engine.

    Returns:
        The n results, and the space's genome length d.
    """
    _, space_name = method_parts(method)
    with Evaluator.from_spec(spec) as ev:
        space = make_search_space(space_name, space_geometry(ev))
        genomes = np.random.default_rng(seed).uniform(-1.0, 1.0, (n, space.genome_dim))
        return ev.evaluate(genomes, space), int(space.genome_dim)


def replay(bank: DropResults, genomes: np.ndarray) -> DropResults:
    """The bank's answer to genomes (n, d): a row per genome, measures from the genome.

    The row is picked by a hash of the genome's bytes, so the answer depends on the
    genome only. The measures are the genome's values (cycled to 6 columns; genomes lie
    in [-1, 1] like measures), so successes spread over the archive's cells as a
    search's do; the measures of failures are not read by the archives.
    """
    genomes = np.ascontiguousarray(genomes, dtype=np.float64)
    key = genomes.view(np.uint64).sum(axis=1, dtype=np.uint64) if len(genomes) else genomes[:, 0]
    rows = bank.rows((key % np.uint64(len(bank))).astype(np.int64))
    columns = np.arange(MEASURE_DIM) % max(1, genomes.shape[1])
    return dataclasses.replace(rows, measures=genomes[:, columns].copy())


# ----------------------------------------------------------------------- the stand-ins


@dataclasses.dataclass(frozen=True)
class StandInInfo:
    """What a stand-in evaluator reports (the fields of ``EvaluatorInfo`` the pool reads).

    Attributes:
        pid: its process id.
        scene_ref: hex id of the scene object it was given (None: none).
        scene: always None (no engine scene).
    """

    pid: int
    scene_ref: str | None
    scene: None = None


@ray.remote(num_cpus=0, max_restarts=0)
class StandInEvaluators:
    """Evaluators that answer from the bank, at once or after a sleep per genome.

    One process stands for ``evaluators`` evaluators (:meth:`configure`): each call is
    one chunk, and at most that many run at once (threads of an actor created with a
    ``max_concurrency`` at least as large; the others wait their turn). With
    ``sleep_s`` > 0 a call sleeps ``sleep_s`` × rows first (no CPU used while it waits).

    Args:
        bank: real results to answer from (see :func:`replay`).
    """

    def __init__(self, bank: DropResults) -> None:
        self._bank = bank
        self._sleep_s = 0.0
        self._turns = threading.Semaphore(1)
        self._scene_ref: str | None = None
        self._lock = threading.Lock()
        self._calls = 0
        self._evaluations = 0

    def configure(self, sleep_s: float, evaluators: int) -> int:
        """Set the sleep per genome (s) and the evaluators; zero the counters; the pid.

        Call it between runs only (no call in progress).
        """
        with self._lock:
            self._sleep_s, self._calls, self._evaluations = float(sleep_s), 0, 0
            self._turns = threading.Semaphore(max(1, evaluators))
        return os.getpid()

    def load(self, scene: SceneHandle, space: str, params: SearchParams) -> StandInInfo:
        """Take a job (nothing to build)."""
        self._scene_ref = scene.ref.hex()
        return self.ping()

    def unload(self) -> None:
        """Drop the job."""
        self._scene_ref = None

    def ping(self) -> StandInInfo:
        """Liveness."""
        return StandInInfo(pid=os.getpid(), scene_ref=self._scene_ref)

    def call(self, method: str, genomes: np.ndarray) -> DropResults:
        """``evaluate`` of a chunk of genomes (n, d), answered from the bank.

        Raises:
            ValueError: another method than ``evaluate``.
        """
        if method != "evaluate":
            raise ValueError(f"a stand-in evaluator only evaluates, not {method!r}")
        with self._turns:
            if self._sleep_s > 0.0:
                time.sleep(self._sleep_s * len(genomes))
            out = replay(self._bank, genomes)
        with self._lock:
            self._calls += 1
            self._evaluations += len(genomes)
        return out

    def counts(self) -> tuple[int, int]:
        """(calls, evaluations) since :meth:`configure`."""
        with self._lock:
            return self._calls, self._evaluations


# ------------------------------------------------------------------- process accounting


def process_cpu(pid: int) -> float:
    """CPU seconds (user + system, every thread) of a process so far (0: it is gone)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / _CLK_TCK


def thread_sched(pid: int, tid: int) -> np.ndarray:
    """(on CPU, runnable but waiting for a CPU) seconds of one thread of a process."""
    try:
        with open(f"/proc/{pid}/task/{tid}/schedstat") as fh:
            running, waiting, _ = fh.read().split()
    except OSError:
        return np.zeros(2)
    return np.array([int(running), int(waiting)]) / 1e9


def memory_mb(pid: int) -> dict[str, float]:
    """RSS and PSS (shared pages split between their users) of a process, MB."""
    out = {"rss_mb": 0.0, "pss_mb": 0.0}
    try:
        with open(f"/proc/{pid}/smaps_rollup") as fh:
            for line in fh:
                key = line.split(":", 1)[0]
                if key in ("Rss", "Pss"):
                    out[f"{key.lower()}_mb"] = int(line.split()[1]) / 1024
    except OSError:
        pass
    return out


def descendants(root: int) -> list[int]:
    """Process ids of every descendant of ``root`` (Ray's processes for the driver)."""
    return process_tree(root)[1:]


class Meter:
    """CPU and scheduling of the driver, the archive actor, evaluators and Ray, between marks.

    The driver's thread is the one that creates the meter (it drives the job); the
    archive actor's is its main thread (Ray runs a sync actor's methods there).

    Args:
        archive_pid: the archive actor's process.
        evaluator_pids: the evaluator processes.
    """

    def __init__(self, archive_pid: int, evaluator_pids: list[int]) -> None:
        self._threads = {
            "driver": (os.getpid(), threading.get_native_id()),
            "archive": (archive_pid, archive_pid),
        }
        self.groups: dict[str, list[int]] = {
            "driver": [os.getpid()],
            "archive": [archive_pid],
            "evaluators": sorted(set(evaluator_pids)),
        }
        taken = {archive_pid, *evaluator_pids}
        self.groups["ray"] = [p for p in descendants(os.getpid()) if p not in taken]
        self._t0 = 0.0
        self._cpu0: dict[str, float] = {}
        self._sched0: dict[str, np.ndarray] = {}

    def _cpu(self) -> dict[str, float]:
        return {k: sum(process_cpu(p) for p in pids) for k, pids in self.groups.items()}

    def _sched(self) -> dict[str, np.ndarray]:
        return {k: thread_sched(*ids) for k, ids in self._threads.items()}

    def start(self) -> None:
        """The first mark."""
        self._t0, self._cpu0, self._sched0 = time.perf_counter(), self._cpu(), self._sched()

    def stop(self, evaluations: int) -> dict[str, Any]:
        """Wall seconds, and per group CPU ms per 1000 evaluations and busy share, since start."""
        wall = time.perf_counter() - self._t0
        cpu, sched = self._cpu(), self._sched()
        out: dict[str, Any] = {"seconds": wall}
        for k in self.groups:
            used = cpu[k] - self._cpu0[k]
            out[k] = {
                "cpu_ms_per_1000_evals": 1e6 * used / max(1, evaluations),
                "cpu_share": used / wall,
            }
        for k in ("driver", "archive"):
            running, waiting = (sched[k] - self._sched0[k]) / wall
            out[k]["thread"] = {
                "running": float(running),
                "cpu_wait": float(waiting),
                "busy": min(1.0, float(running + waiting)),
                "cpu_ms_per_1000_evals": 1e6 * float(running) * wall / max(1, evaluations),
            }
        return out


# ----------------------------------------------------------------------------- the runs


def search_setup(
    optimizer: OptimizerName,
    params: SearchParams,
    genome_dim: int,
    spec: ScenarioSpec,
    budget: int,
    seed: int,
    work: Path,
) -> SearchSetup:
    """A job's search as the search stage builds it (default checkpoints, in ``work``)."""
    return SearchSetup(
        stage="search",
        identity="ray-ceiling",
        optimizer=optimizer,
        genome_dim=genome_dim,
        measure_resolution=tuple(spec.measure_resolution),
        params=params,
        budget=budget,
        seed=stage_seed(seed, SEARCH_SEED_KEY),
        checkpoint_path=work / "search.ckpt",
    )


def actor_pid(actor: ActorHandle) -> int:
    """The process id of any actor."""
    return int(ray.get(actor.__ray_call__.remote(lambda _self: os.getpid())))


def start_hosts(bank_ref: ray.ObjectRef, most: int, max_processes: int) -> list[ActorHandle]:
    """min(most, max_processes) stand-in processes, able to stand for ``most`` evaluators."""
    count = min(most, max_processes)
    threads = math.ceil(most / count)
    return [
        StandInEvaluators.options(max_concurrency=threads).remote(bank_ref) for _ in range(count)
    ]


def deal(hosts: list[ActorHandle], n: int) -> tuple[list[ActorHandle], list[int]]:
    """n evaluator slots on the first min(n, len(hosts)) processes; (slots, per process).

    Slot i is process i mod p, so the processes stand for n // p or n // p + 1 each.
    """
    count = min(n, len(hosts))
    return [hosts[i % count] for i in range(n)], [len(range(p, n, count)) for p in range(count)]


def run_pool(
    archive: ActorHandle,
    setup: SearchSetup,
    slots: list[ActorHandle],
    evaluator_pids: list[int],
    scene: SceneHandle,
    space: SearchSpaceName,
) -> dict[str, Any]:
    """One job's search on a pool of stand-in slots; its rates and its processes' shares.

    Timed from the first tell to the last (``t0``, ``t1``: ``time.perf_counter()``).
    """
    pool = EvaluatorPool(len(slots), new_actor=lambda slot: slots[slot])
    busy_slots: dict[int, set[int]] = {}  # pool call → the slots that returned a chunk

    def on_chunk(event: ChunkEvent) -> None:
        busy_slots.setdefault(event.batch, set()).add(event.slot)

    pool.load(scene, space, setup.params, on_chunk=on_chunk)
    pool.wait_ready()
    search = RaySearch(setup, host=archive)
    meter = Meter(actor_pid(archive), evaluator_pids)
    chunk = SEARCH_CHUNK * pool.size  # the pipeline sends a batch in parts of this
    marks: list[int] = []

    def evaluate(genomes: np.ndarray) -> DropResults:
        genomes = np.ascontiguousarray(genomes, dtype=np.float64)
        parts = [
            pool.map("evaluate", len(part), part)
            for part in (genomes[a : a + chunk] for a in range(0, len(genomes), chunk))
        ]
        return parts[0] if len(parts) == 1 else DropResults.concatenate(parts)

    def on_batch(progress: SearchProgress) -> None:
        if not marks:
            meter.start()
        marks.append(progress.evaluations)

    try:
        final = drive(search, evaluate, on_batch=on_batch)
        evaluated = final.evaluations - marks[0]
        timed = meter.stop(evaluated)
        t1 = time.perf_counter()
        outcome = search.outcome()
        stats = search.stats()
    finally:
        pool.unload()
        search.release()
    wall = timed.pop("seconds")
    return {
        "evals_per_s": evaluated / wall,
        "tells_per_s": (len(marks) - 1) / wall,
        "seconds": wall,
        "t0": t1 - wall,
        "t1": t1,
        "batches": len(marks),
        "budget": setup.budget,
        "evaluations": final.evaluations,
        "timed_evaluations": evaluated,
        "evaluators_used_per_call": float(np.mean([len(v) for v in busy_slots.values()])),
        "checkpointed_at": stats["checkpointed_at"],
        "archive": {
            "filled": outcome.archive.filled,
            "successes": outcome.archive.successes,
            "qd_score": outcome.archive.qd_score,
        },
        "cpu": timed,
    }


def run_jobs(
    archives: list[ActorHandle],
    setups: list[SearchSetup],
    hosts: list[ActorHandle],
    n: int,
    scene: SceneHandle,
    space: SearchSpaceName,
    sleep_s: float,
) -> tuple[list[dict[str, Any]], int, int]:
    """len(archives) jobs at once on n evaluators, one thread each (as ``placeit batch``).

    The evaluators are split evenly between the jobs. Returns the jobs' runs, and the
    calls and evaluations the evaluator processes served.
    """
    slots, per_process = deal(hosts, n)
    used = hosts[: len(per_process)]
    pids = ray.get([h.configure.remote(sleep_s, k) for h, k in zip(used, per_process, strict=True)])
    jobs = len(archives)
    share = len(slots) // jobs
    runs: list[dict[str, Any] | None] = [None] * jobs
    errors: list[BaseException] = []

    def work(j: int) -> None:
        try:
            part = slots[j * share : (j + 1) * share]
            runs[j] = run_pool(archives[j], setups[j], part, pids, scene, space)
        except BaseException as exc:  # raised in the main thread below
            errors.append(exc)

    if jobs == 1:
        work(0)
    else:
        threads = [threading.Thread(target=work, args=(j,), name=f"job-{j}") for j in range(jobs)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    if errors:
        raise errors[0]
    counts = ray.get([h.counts.remote() for h in used])
    done = [r for r in runs if r is not None]
    return done, int(sum(c[0] for c in counts)), int(sum(c[1] for c in counts))


def sweep(
    args: argparse.Namespace,
    spec: ScenarioSpec,
    genome_dim: int,
    archives: list[ActorHandle],
    hosts: list[ActorHandle],
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Every evaluator count in every mode (one job), then ``--jobs`` jobs at once."""
    optimizer, space = method_parts(MethodName(args.method))
    params = SearchParams()
    probe = make_optimizer(optimizer, genome_dim, MEASURE_DIM, spec.measure_resolution, params, 0)
    batch = len(probe.ask())
    budget = args.batches * batch
    scene = SceneHandle(ref=ray.put(spec.name), name=spec.name, nbytes=0)
    memory = [memory_mb(p) for p in ray.get([h.configure.remote(0.0, 1) for h in hosts])]
    rows, job_rows = [], []

    def setups(jobs: int, tmp: str) -> list[SearchSetup]:
        return [
            search_setup(optimizer, params, genome_dim, spec, budget, args.seed, Path(tmp) / str(j))
            for j in range(jobs)
        ]

    for n in args.evaluators:
        used = memory[: min(n, len(hosts))]
        modes = [(m, 1) for m in args.modes]
        if n == max(args.evaluators):
            modes += [("sleep", j) for j in args.jobs if j > 1 and n % j == 0]
        for mode, jobs in modes:
            sleep_s = args.sleep_ms / 1e3 if mode == "sleep" else 0.0
            with tempfile.TemporaryDirectory() as tmp:
                runs, calls, served = run_jobs(
                    archives[:jobs], setups(jobs, tmp), hosts, n, scene, space, sleep_s
                )
            row: dict[str, Any] = {
                "part": "pool" if jobs == 1 else "jobs",
                "mode": mode,
                "evaluators": n,
                "jobs": jobs,
                "processes": len(used),
                "evaluators_per_process": math.ceil(n / len(used)),
                "batch": batch,
                "evaluated_by_evaluators": served,
                "chunks": calls,
                "evaluator_memory_mb": {
                    "rss_each": max(m["rss_mb"] for m in used),
                    "pss_total": sum(m["pss_mb"] for m in used),
                },
            }
            if jobs == 1:
                row |= runs[0]
            else:
                t0, t1 = max(r["t0"] for r in runs), min(r["t1"] for r in runs)
                row |= {
                    "evals_per_s": sum(r["evals_per_s"] for r in runs),
                    "per_job_evals_per_s": [r["evals_per_s"] for r in runs],
                    "overlap_s": t1 - t0,
                    "budget": sum(r["budget"] for r in runs),
                    "evaluations": sum(r["evaluations"] for r in runs),
                    "archive": runs[0]["archive"],
                    "same_archives": all(r["archive"] == runs[0]["archive"] for r in runs),
                    "driver_thread_busy": [r["cpu"]["driver"]["thread"]["busy"] for r in runs],
                }
            if mode == "sleep":
                row["ideal_evals_per_s"] = n / sleep_s
                row["efficiency"] = row["evals_per_s"] / row["ideal_evals_per_s"]
            for key in ("t0", "t1"):
                row.pop(key, None)
            print(json.dumps(_rounded(row)), flush=True)
            (rows if jobs == 1 else job_rows).append(row)
    return rows, job_rows


def alone(
    args: argparse.Namespace,
    spec: ScenarioSpec,
    bank: DropResults,
    genome_dim: int,
    archive: ActorHandle,
) -> list[dict[str, Any]]:
    """The archive actor alone: ask + tell from the driver with zero-cost results."""
    cases: list[tuple[OptimizerName, SearchParams]] = [
        (OptimizerName.RANDOM, SearchParams(batch_size=b)) for b in args.alone_batch_sizes
    ]
    if args.alone_cma_mae:
        cases.append((OptimizerName.CMA_MAE, SearchParams()))
    rows = []
    pid = actor_pid(archive)
    for optimizer, params in cases:
        probe = make_optimizer(
            optimizer, genome_dim, MEASURE_DIM, spec.measure_resolution, params, 0
        )
        batch = len(probe.ask())
        budget = max(2, args.alone_batches) * batch
        with tempfile.TemporaryDirectory() as tmp:
            setup = search_setup(optimizer, params, genome_dim, spec, budget, args.seed, Path(tmp))
            search = RaySearch(setup, host=archive)
            meter = Meter(pid, [])
            try:
                progress = search.tell(replay(bank, search.ask()))  # then timed
                first = progress.evaluations
                meter.start()
                tells = 0
                while progress.evaluations < progress.budget:
                    progress = search.tell(replay(bank, search.ask()))
                    tells += 1
                timed = meter.stop(progress.evaluations - first)
            finally:
                search.release()
        wall = timed.pop("seconds")
        inproc = inprocess_rate(optimizer, params, genome_dim, spec, bank, budget, args.seed)
        row = {
            "part": "alone",
            "optimizer": optimizer.value,
            "batch": batch,
            "evaluations": progress.evaluations,
            "tells_per_s": (progress.evaluations - first) / wall,
            "tell_calls_per_s": tells / wall,
            "ms_per_tell_call": 1e3 * wall / tells,
            "inprocess_tells_per_s": inproc,
            "cpu": timed,
        }
        print(json.dumps(_rounded(row)), flush=True)
        rows.append(row)
    return rows


def inprocess_rate(
    optimizer: OptimizerName,
    params: SearchParams,
    genome_dim: int,
    spec: ScenarioSpec,
    bank: DropResults,
    budget: int,
    seed: int,
) -> float:
    """Evaluations per second through ask + tell of a :class:`Search` in this process."""
    res = spec.measure_resolution
    search = Search(
        make_optimizer(
            optimizer, genome_dim, MEASURE_DIM, res, params, stage_seed(seed, SEARCH_SEED_KEY)
        ),
        MeasurementArchive(res, MEASURE_DIM),
        budget,
    )
    search.tell(replay(bank, search.ask()))
    first, t0 = search.evaluations, time.perf_counter()
    while not search.done:
        search.tell(replay(bank, search.ask()))
    return (search.evaluations - first) / (time.perf_counter() - t0)


def saturation(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Where the sleep-bound rate stops growing with the evaluators.

    Saturated at n: from the previous count m, the rate grew by less than half of
    n / m. ``linear_up_to``: the largest count with an efficiency of at least 0.8.
    """
    sleep = sorted((r for r in rows if r["mode"] == "sleep"), key=lambda r: r["evaluators"])
    saturated = None
    for prev, row in itertools.pairwise(sleep):
        growth = row["evals_per_s"] / prev["evals_per_s"]
        if growth < 0.5 * row["evaluators"] / prev["evaluators"]:
            saturated = row["evaluators"]
            break
    linear = [r["evaluators"] for r in sleep if r["efficiency"] >= 0.8]
    return {
        "saturates_at": saturated,
        "linear_up_to": max(linear) if linear else None,
        "max_evals_per_s": max((r["evals_per_s"] for r in rows), default=None),
    }


def _rounded(value: Any) -> Any:
    if isinstance(value, float):
        return round(value, 4) if abs(value) < 10 else round(value, 1)
    if isinstance(value, dict):
        return {k: _rounded(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_rounded(v) for v in value]
    return value


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="mug-on-table")
    parser.add_argument("--method", default="cma_mae", help="the job's method (pool runs)")
    parser.add_argument("--evaluators", type=int, nargs="+", default=[2, 8, 32, 128])
    parser.add_argument("--modes", nargs="+", choices=["zero", "sleep"], default=["zero", "sleep"])
    parser.add_argument("--sleep-ms", type=float, default=5.0, help="per evaluation (sleep)")
    parser.add_argument("--batches", type=int, default=30, help="batches of each pool run")
    parser.add_argument("--max-processes", type=int, default=8, help="evaluator processes")
    parser.add_argument("--bank", type=int, default=256, help="real evaluations replayed")
    parser.add_argument("--alone-batch-sizes", type=int, nargs="*", default=[1, 10, 100, 1000])
    parser.add_argument("--alone-batches", type=int, default=200, help="batches per size")
    parser.add_argument(
        "--alone-cma-mae",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="the archive alone at CMA-MAE's batch too (compiles its JIT code here)",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--num-cpus", type=int, default=None, help="CPUs of the embedded Ray")
    parser.add_argument(
        "--jobs",
        type=int,
        nargs="*",
        default=[4],
        help="also run this many jobs at once on the most evaluators (sleep), one thread each",
    )
    parser.add_argument("--skip-pool", action="store_true", help="only the archive alone")
    args = parser.parse_args()
    if args.batches < 2 or args.alone_batches < 2:
        parser.error("--batches and --alone-batches must be at least 2 (rates run tell to tell)")

    spec = load_scenario(args.scenario)
    method = MethodName(args.method)
    load_before = os.getloadavg()
    t0 = time.process_time()
    bank, genome_dim = real_bank(spec, method, args.bank, args.seed)
    bank_s = time.process_time() - t0
    connect(num_cpus=args.num_cpus)
    try:
        archives = [new_archive_actor() for _ in range(max([1, *args.jobs]))]
        hosts = (
            []
            if args.skip_pool
            else start_hosts(ray.put(bank), max(args.evaluators), args.max_processes)
        )
        pool_rows, job_rows = (
            ([], []) if args.skip_pool else sweep(args, spec, genome_dim, archives, hosts)
        )
        alone_rows = alone(args, spec, bank, genome_dim, archives[0])
    finally:
        ray.shutdown()
    summary = {
        "benchmark": "ray_ceiling",
        "scenario": spec.name,
        "method": method.value,
        "sleep_ms": args.sleep_ms,
        "bank": {"evaluations": len(bank), "successes": int(bank.success.sum()), "cpu_s": bank_s},
        "pool": [_pool_summary(r) for r in pool_rows],
        "saturation": saturation(pool_rows) if pool_rows else None,
        "jobs": [
            {
                k: r[k]
                for k in (
                    "jobs",
                    "evaluators",
                    "evals_per_s",
                    "per_job_evals_per_s",
                    "efficiency",
                    "overlap_s",
                    "evaluations",
                    "budget",
                    "evaluated_by_evaluators",
                    "same_archives",
                    "driver_thread_busy",
                )
            }
            for r in job_rows
        ],
        "alone": {
            f"{r['optimizer']}@{r['batch']}": {
                "tells_per_s": r["tells_per_s"],
                "inprocess_tells_per_s": r["inprocess_tells_per_s"],
                "ms_per_tell_call": r["ms_per_tell_call"],
                "archive_thread_busy": r["cpu"]["archive"]["thread"]["busy"],
                "archive_cpu_ms_per_1000_evals": r["cpu"]["archive"]["cpu_ms_per_1000_evals"],
            }
            for r in alone_rows
        },
        "load_before": [round(x, 2) for x in load_before],
        "load_after": [round(x, 2) for x in os.getloadavg()],
        "machine": machine(),
    }
    print(json.dumps(_rounded(summary)))


def _pool_summary(row: dict[str, Any]) -> dict[str, Any]:
    """The figures of one pool run that the summary line keeps."""
    keys = (
        "mode",
        "evaluators",
        "processes",
        "evals_per_s",
        "tells_per_s",
        "efficiency",
        "evaluations",
        "budget",
        "evaluated_by_evaluators",
        "evaluators_used_per_call",
        "archive",
    )
    cpu = row["cpu"]
    return {k: row[k] for k in keys if k in row} | {
        "busy": {f"{g}_thread": cpu[g]["thread"]["busy"] for g in ("driver", "archive")},
        "thread_cpu_ms_per_1000_evals": {
            g: cpu[g]["thread"]["cpu_ms_per_1000_evals"] for g in ("driver", "archive")
        },
        "cpu_share": {g: cpu[g]["cpu_share"] for g in cpu},
        "cpu_ms_per_1000_evals": {g: cpu[g]["cpu_ms_per_1000_evals"] for g in cpu},
    }


def machine() -> dict[str, object]:
    """CPU model, cores, Python and Ray versions."""
    return host_machine(ray=ray.__version__)


if __name__ == "__main__":
    main()
