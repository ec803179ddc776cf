"""Benchmark the Ray runtime: 1 vs 2 evaluator actors, Ray vs the plain loop, tell rate.

Usage:
    python benchmarks/scaling.py --scenario mug-on-table --methods cma_mae rand_sample \\
        --budget 24000 --seed 0

For each method (the first one gives the headline figures), on one embedded local Ray
(one CPU per core, no dashboard):

- ``plain_evals_per_s``: the plain engine loop in this process on one core
  (``run_search`` with ``Evaluator.evaluate``), warmed up;
- ``evals_per_s_1``, ``evals_per_s_2``: the Ray executor (search only, no DR)
  with 1 and 2 ``EvaluatorActor``s, timed from the first ask to the last tell (actor
  start-up excluded); the archive actor checkpoints every 2000 evaluations as in
  production. The Ray runs evaluate exactly the plain loop's genomes (checked);
- ``speedup_2_vs_1`` = evals_per_s_2 / evals_per_s_1;
- ``ray_overhead`` = 1 − evals_per_s_1 / plain_evals_per_s;
- these are measured ``--repeats`` times (default 3) in interleaved rounds (plain, ×1,
  ×2, then ×2, ×1, plain, …): the rates printed are medians over rounds, the ratios
  medians of the per-round ratios, and every round is in ``rounds``;
- ``shares``: for the evaluating processes (this one for the plain loop, the actors
  for Ray), the mean share of the wall time they ran, waited for a CPU (runnable, not
  scheduled: another process had it) and idled (no work: the runtime's barriers and
  messages), from ``/proc/<pid>/schedstat``. On a shared machine this says whether a
  low figure is the runtime's fault or the neighbours'; ``uncontended_estimate``
  divides each rate by (1 − waiting share).

Then the archive actor alone with a zero-cost evaluator (DropResults synthesised with
random successes and measures, nothing simulated): ``archive_tells_per_s`` is the
number of evaluations per second that go through ``ask`` + ``tell`` on the actor with
the default checkpointing (every 2000 evaluations, at most one start per 2 s),
``archive_tells_per_s_every_2000`` without the time limit,
``archive_tells_per_s_no_checkpoint`` without checkpoints, and
``inprocess_tells_per_s`` the same loop on a ``Search`` in this process.

The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import ray
from host import machine as host_machine

from placeit.engine.drops import MEASURE_DIM, DropResults
from placeit.engine.evaluator import Evaluator
from placeit.engine.qd import MeasurementArchive, make_optimizer
from placeit.engine.scenarios import load_scenario
from placeit.engine.search import Search, run_search
from placeit.engine.search_spaces import make_search_space, space_geometry
from placeit.schemas.enums import Status, status_code
from placeit.schemas.jobs import JobSpec
from placeit.schemas.layout import stage_seed
from placeit.schemas.scenario import ScenarioSpec
from placeit.schemas.search import MethodName, SearchParams, method_parts
from placeit.workers.checkpoints import (
    DEFAULT_CHECKPOINT_EVERY,
    DEFAULT_CHECKPOINT_MIN_INTERVAL_S,
    SearchSetup,
)
from placeit.workers.executors import RayExecutor
from placeit.workers.pipeline import JobContext, default_registry
from placeit.workers.ray_actors import ArchiveActor
from placeit.workers.ray_driver import BatchEvent, ChunkEvent, connect

SEARCH_SEED_KEY = default_registry().seed_keys()["search"]
"""The search stage's seed key: a job's search seed is this child of the job seed."""

_FAILURES = np.array([status_code(s) for s in (Status.UNSTABLE, Status.FELL, Status.OVERLAP)])


def schedstat(pid: int) -> np.ndarray:
    """(on CPU, runnable but waiting for a CPU) seconds of a process's main thread.

    The main thread is the one that evaluates (Ray runs a sync actor's methods there).
    """
    with open(f"/proc/{pid}/task/{pid}/schedstat") as fh:
        running, waiting, _ = fh.read().split()
    return np.array([int(running), int(waiting)]) / 1e9


def shares(
    before: np.ndarray, after: np.ndarray, wall: float, n: int, evaluations: int
) -> dict[str, float]:
    """Mean share of the wall time each of n processes ran, waited for a CPU, idled;
    and their CPU milliseconds per evaluation."""
    run, wait = (after - before) / wall / n
    return {
        "running": run,
        "cpu_wait": wait,
        "idle": max(0.0, 1.0 - run - wait),
        "cpu_ms_per_eval": 1e3 * (after - before)[0] / evaluations,
    }


def plain_loop(
    spec: ScenarioSpec, method: MethodName, budget: int, seed: int, warm_budget: int = 600
) -> dict:
    """The engine loop in this process, after a warm-up of ``warm_budget`` evaluations."""
    optimizer_name, space_name = method_parts(method)
    with Evaluator.from_spec(spec) as ev:
        space = make_search_space(space_name, space_geometry(ev))
        res = spec.measure_resolution

        def evaluate(genomes: np.ndarray) -> DropResults:
            return ev.evaluate(genomes, space)

        warm = make_optimizer(optimizer_name, space.genome_dim, MEASURE_DIM, res, None, 99)
        run_search(warm, evaluate, MeasurementArchive(res, MEASURE_DIM), warm_budget)  # JIT
        optimizer = make_optimizer(
            optimizer_name,
            space.genome_dim,
            MEASURE_DIM,
            res,
            None,
            stage_seed(seed, SEARCH_SEED_KEY),
        )
        s0, t0 = schedstat(os.getpid()), time.perf_counter()
        out = run_search(optimizer, evaluate, MeasurementArchive(res, MEASURE_DIM), budget)
        wall = time.perf_counter() - t0
        s1 = schedstat(os.getpid())
    return {
        "evals_per_s": budget / wall,
        "seconds": wall,
        "shares": shares(s0, s1, wall, 1, budget),
        "log": out.log,
        "genome_dim": space.genome_dim,
    }


def ray_run(spec: ScenarioSpec, method: MethodName, budget: int, seed: int, n: int) -> dict:
    """The Ray executor with n evaluators (no DR); rate, CPU shares and genomes."""
    marks: list[tuple[float, np.ndarray, int]] = []
    pids: list[int] = []
    evaluators: list[tuple] = []
    engine_cpu: list[float] = []

    def on_chunk(event: ChunkEvent) -> None:
        evaluators[:] = [event.evaluators]

    def on_tell(event: BatchEvent) -> None:
        infos = None
        if event.batch == 0:
            infos = ray.get([a.ping.remote() for a in evaluators[0]])
            pids.extend(info.pid for info in infos)
        if event.batch == 0 or event.progress.evaluations >= budget:
            stats = sum(schedstat(p) for p in pids)
            marks.append((time.perf_counter(), stats, event.progress.evaluations))
            infos = infos or ray.get([a.ping.remote() for a in evaluators[0]])
            engine_cpu.append(sum(info.engine_cpu_s for info in infos))

    job = JobSpec(
        scenario=spec, method=method, budget=budget, seed=seed, dr={"trials": 0}, report=False
    )
    executor = RayExecutor(num_evaluators=n, on_chunk=on_chunk, on_tell=on_tell)
    with tempfile.TemporaryDirectory() as tmp:
        summary = executor.run(JobContext(job, Path(tmp) / "out", work_dir=Path(tmp) / "job"))
        table = pq.read_table(Path(tmp) / "out" / "evaluations.parquet", columns=["genome"])
        genomes = np.array(table.column("genome").to_pylist())
    if len(marks) < 2:
        raise ValueError(
            f"--budget {budget} fits in one batch of {method.value}; the rate is timed from "
            "the first tell to the last, so give it at least two batches"
        )
    (t0, c0, e0), (t1, c1, e1) = marks
    share = shares(c0, c1, t1 - t0, n, e1 - e0)
    # Of the actors' CPU time, the part inside the engine (the rest: Ray's per-call work).
    share["engine_share_of_cpu"] = (engine_cpu[1] - engine_cpu[0]) / (c1 - c0)[0]
    return {
        "evals_per_s": summary.evals_per_s,
        "seconds": summary.search_seconds,
        "shares": share,
        "genomes": genomes,
    }


def measure_rounds(
    spec: ScenarioSpec,
    method: MethodName,
    budget: int,
    seed: int,
    repeats: int,
    warm_budget: int = 600,
) -> list[dict]:
    """``repeats`` rounds of the plain loop and Ray with 1 and 2 actors, interleaved.

    A shared VM's speed drifts by ±5 % over minutes, as much as the effect measured;
    alternating the order (plain, ×1, ×2 then ×2, ×1, plain, …) puts each Ray run next
    to a plain run, and the figures reported are medians over rounds.
    """
    rounds = []
    for r in range(repeats):
        order = ["plain", "ray_1", "ray_2"] if r % 2 == 0 else ["ray_2", "ray_1", "plain"]
        runs: dict[str, dict] = {"order": order}
        for kind in order:
            if kind == "plain":
                runs[kind] = plain_loop(spec, method, budget, seed, warm_budget)
            else:
                runs[kind] = ray_run(spec, method, budget, seed, int(kind[-1]))
            print(
                f"{method.value} round {r}: {kind} {runs[kind]['evals_per_s']:.1f} evals/s "
                f"({_fmt(runs[kind]['shares'])})",
                flush=True,
            )
        for kind in ("ray_1", "ray_2"):
            runs[kind]["same_genomes"] = bool(
                np.array_equal(runs[kind]["genomes"], runs["plain"]["log"].genomes)
            )
        rounds.append(runs)
    return rounds


def synthetic_drops(rng: np.random.Generator, n: int) -> DropResults:
    """n outcomes without simulation: 30 % successes, random measures."""
    success = rng.random(n) < 0.3
    status = np.where(success, status_code(Status.SUCCESS), rng.choice(_FAILURES, n))
    variance = np.where(success | (status == status_code(Status.UNSTABLE)), 1e-7, np.nan)
    variance = variance * rng.uniform(0.01, 1.0, n)
    quat = rng.normal(size=(n, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    return DropResults(
        init_pos=rng.uniform(-0.5, 0.5, (n, 3)),
        init_quat=quat,
        final_pos=rng.uniform(-0.5, 0.5, (n, 3)),
        final_quat=quat.copy(),
        status=status.astype(np.int8),
        variance=variance,
        fitness=-variance,
        measures=rng.uniform(-1.0, 1.0, (n, MEASURE_DIM)),
        steps=np.full(n, 200, dtype=np.int32),
    )


def tell_rate(
    spec: ScenarioSpec,
    method: MethodName,
    dim: int,
    budget: int,
    checkpoint_every: int,
    min_interval_s: float = DEFAULT_CHECKPOINT_MIN_INTERVAL_S,
) -> float:
    """Evaluations per second through the archive actor's ask + tell, nothing simulated."""
    optimizer_name, _ = method_parts(method)
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        setup = SearchSetup(
            stage="search",
            identity="benchmark",
            optimizer=optimizer_name,
            genome_dim=dim,
            measure_resolution=tuple(spec.measure_resolution),
            params=SearchParams(),
            budget=budget,
            seed=stage_seed(0, SEARCH_SEED_KEY),
            checkpoint_path=Path(tmp) / "search.ckpt",
            checkpoint_every=checkpoint_every,
            checkpoint_min_interval_s=min_interval_s,
        )
        actor = ArchiveActor.remote()
        try:
            ray.get(actor.warm_up.remote())
            ray.get(actor.open.remote(setup))
            told, t0 = 0, time.perf_counter()
            while told < budget:
                genomes = ray.get(actor.call.remote("ask"))
                drops = synthetic_drops(rng, len(genomes))
                told = ray.get(actor.call.remote("tell", drops)).evaluations
            return told / (time.perf_counter() - t0)
        finally:
            ray.kill(actor, no_restart=True)


def inprocess_tell_rate(spec: ScenarioSpec, method: MethodName, dim: int, budget: int) -> float:
    """The same loop on a Search in this process (no actor, no checkpoint)."""
    optimizer_name, _ = method_parts(method)
    res = spec.measure_resolution
    rng = np.random.default_rng(0)
    warm = Search(
        make_optimizer(optimizer_name, dim, MEASURE_DIM, res, None, 1),
        MeasurementArchive(res, MEASURE_DIM),
        2000,
    )
    while not warm.done:
        warm.tell(synthetic_drops(rng, len(warm.ask())))
    search = Search(
        make_optimizer(optimizer_name, dim, MEASURE_DIM, res, None, 0),
        MeasurementArchive(res, MEASURE_DIM),
        budget,
    )
    t0 = time.perf_counter()
    while not search.done:
        search.tell(synthetic_drops(rng, len(search.ask())))
    return budget / (time.perf_counter() - t0)


def _fmt(share: dict[str, float]) -> str:
    return ", ".join(f"{k} {v:.2f}" for k, v in share.items())


def _round(share: dict[str, float]) -> dict[str, float]:
    return {k: round(v, 3) for k, v in share.items()}


def _uncontended(run: dict) -> float:
    return run["evals_per_s"] / (1.0 - run["shares"]["cpu_wait"])


def machine() -> dict[str, object]:
    """CPU model, cores, Python and Ray versions."""
    return host_machine(ray=ray.__version__)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="mug-on-table")
    parser.add_argument("--methods", nargs="+", default=["cma_mae", "rand_sample"])
    parser.add_argument("--budget", type=int, default=24_000)
    parser.add_argument("--tell-budget", type=int, default=100_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--repeats", type=int, default=3, help="rounds of (plain, Ray ×1, Ray ×2), interleaved"
    )
    parser.add_argument(
        "--warm-budget", type=int, default=600, help="evaluations of the plain loop's warm-up"
    )
    parser.add_argument(
        "--num-cpus", type=int, default=None, help="CPUs of the embedded Ray (default: all)"
    )
    args = parser.parse_args()

    spec = load_scenario(args.scenario)
    load_before = os.getloadavg()
    results: dict[str, dict[str, object]] = {}
    connect(num_cpus=args.num_cpus)  # embedded default: one CPU per core, no dashboard
    try:
        for name in args.methods:
            method = MethodName(name)
            rounds = measure_rounds(
                spec, method, args.budget, args.seed, args.repeats, args.warm_budget
            )
            plain = rounds[0]["plain"]
            dim = plain["genome_dim"]
            tells = tell_rate(spec, method, dim, args.tell_budget, DEFAULT_CHECKPOINT_EVERY)
            tells_2000 = tell_rate(spec, method, dim, args.tell_budget, DEFAULT_CHECKPOINT_EVERY, 0)
            tells_nock = tell_rate(spec, method, dim, args.tell_budget, 10 * args.tell_budget)
            inproc = inprocess_tell_rate(spec, method, dim, args.tell_budget)
            print(
                f"{name}: tells/s {tells:.0f} (every 2000 whatever the rate {tells_2000:.0f}, "
                f"no checkpoint {tells_nock:.0f}, "
                f"in-process {inproc:.0f})",
                flush=True,
            )
            rates = {k: [r[k]["evals_per_s"] for r in rounds] for k in ("plain", "ray_1", "ray_2")}
            med = {k: float(np.median(v)) for k, v in rates.items()}
            per_round_overhead = [
                1.0 - r1 / p for p, r1 in zip(rates["plain"], rates["ray_1"], strict=True)
            ]
            per_round_speedup = [
                r2 / r1 for r1, r2 in zip(rates["ray_1"], rates["ray_2"], strict=True)
            ]
            results[name] = {
                "plain_evals_per_s": round(med["plain"], 1),
                "evals_per_s_1": round(med["ray_1"], 1),
                "evals_per_s_2": round(med["ray_2"], 1),
                "speedup_2_vs_1": round(float(np.median(per_round_speedup)), 3),
                "ray_overhead": round(float(np.median(per_round_overhead)), 4),
                "rounds": [
                    {
                        "order": r["order"],
                        **{f"{k}_evals_per_s": round(r[k]["evals_per_s"], 1) for k in rates},
                        "ray_overhead": round(o, 4),
                        "speedup_2_vs_1": round(sp, 3),
                        "shares": {k: _round(r[k]["shares"]) for k in rates},
                        # The rates if the evaluating processes had not waited for a
                        # CPU (the machine is shared): evals / (wall − waiting time).
                        "uncontended_estimate": {k: round(_uncontended(r[k]), 1) for k in rates},
                    }
                    for r, o, sp in zip(rounds, per_round_overhead, per_round_speedup, strict=True)
                ],
                "same_genomes": all(
                    r[k]["same_genomes"] for r in rounds for k in ("ray_1", "ray_2")
                ),
                "archive_tells_per_s": round(tells),
                "archive_tells_per_s_every_2000": round(tells_2000),
                "archive_tells_per_s_no_checkpoint": round(tells_nock),
                "inprocess_tells_per_s": round(inproc),
            }
    finally:
        ray.shutdown()
    head = results[args.methods[0]]
    keys = ("evals_per_s_1", "evals_per_s_2", "speedup_2_vs_1", "ray_overhead")
    print(
        json.dumps(
            {
                **{k: head[k] for k in keys},
                "archive_tells_per_s": head["archive_tells_per_s"],
                "method": args.methods[0],
                "scenario": spec.name,
                "budget": args.budget,
                "tell_budget": args.tell_budget,
                "by_method": results,
                "load_before": [round(x, 2) for x in load_before],
                "load_after": [round(x, 2) for x in os.getloadavg()],
                "machine": machine(),
            }
        )
    )


if __name__ == "__main__":
    main()
