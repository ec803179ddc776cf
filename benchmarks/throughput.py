"""Throughput of a whole job: stage seconds (wall and CPU) and robust placements per CPU-minute.

Usage:
    python benchmarks/throughput.py                        # mug-on-table, 100k, both engines
    python benchmarks/throughput.py --rounds 3             # bullet, mujoco, bullet, … interleaved
    python benchmarks/throughput.py --budget 2000 --engines mujoco

For each engine of ``--engines`` (``sim.engine`` of the scenario; ``--rounds`` times,
interleaved, so that both see the same machine), one job as ``placeit run SCENARIO
--method M --budget B --seed S`` runs it: every default stage (search, DR, the
cross-check in the other engine, labels, the dataset, the report), in this process
with ``--processes`` evaluation processes (the CLI's executor), its dataset written to a
temporary folder and removed. Per stage: wall seconds (the job's own stage clock) and
CPU seconds of the whole process tree (this process and its evaluation processes, read
from ``/proc`` at every stage change). Per job: wall and CPU seconds, robust
placements, robust placements per CPU-minute, coverage, search evaluations per second.
Then per engine the median over its rounds, and MuJoCo's ratios to Bullet. One JSON line
per job; the last line is the summary.

The search against raw stepping (``--raw-sample N``, default 5000; 0: off): N of the
job's simulated evaluations (uniform, seeded) are replayed in this process with nothing
but the engine's stepping — each from its own initial pose for as many steps as its
evaluation took (the drop, plus the re-placement check where it ran): Bullet's
``stepSimulation`` one body at a time, MuJoCo's batch rollout (``MujocoRunner.run``
without checks, the evaluations grouped by step count). ``raw`` reports evaluations
and steps per CPU second, and ``search_over_raw`` the search stage's simulated steps
(every evaluation's ``steps``) per CPU second of its whole process tree over the
replay's steps per CPU second: the share of the search's CPU spent stepping the engine
(the checks of the early exits, the labels, pyribs, the pool and the checkpoints are
the rest). Evaluations that were not simulated (an overlapping start) cost no step.

CPU seconds are the figure to compare on a shared machine: wall seconds drift with the
load, CPU seconds much less (RESULTS.md quotes both, and the load average).
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from host import tree_cpu_seconds

from placeit.engine.bullet import pybullet
from placeit.engine.evaluator import open_evaluator
from placeit.engine.scenarios import builtin_scenario
from placeit.engine.scene import resolve_scenario
from placeit.schemas.datasets import EVALUATIONS_FILE
from placeit.schemas.jobs import JobSpec
from placeit.schemas.scenario import ScenarioSpec
from placeit.workers.executors import LocalExecutor
from placeit.workers.pipeline import JobContext, JobProgress

ENGINES = ("bullet", "mujoco")
#: What the raw replay reads of ``evaluations.parquet``: each evaluation's steps and start.
RAW_COLUMNS = ["steps", *(f"init_pos_{a}" for a in "xyz"), *(f"init_quat_{a}" for a in "xyzw")]


class StageCpu:
    """CPU seconds of the process tree between stage changes (an ``on_progress`` callback)."""

    def __init__(self) -> None:
        self.marks: list[tuple[str, float]] = [("start", tree_cpu_seconds())]

    def __call__(self, progress: JobProgress) -> None:
        """Marks the CPU time at the first event of each new stage."""
        if progress.stage != self.marks[-1][0]:
            self.marks.append((progress.stage, tree_cpu_seconds()))

    def per_stage(self, end: float) -> dict[str, float]:
        """CPU seconds per stage (a stage entered twice adds up), given the CPU at the end."""
        out: dict[str, float] = {}
        bounds = [*self.marks, ("end", end)]
        for (name, t0), (_, t1) in itertools.pairwise(bounds[1:]):
            out[name] = out.get(name, 0.0) + (t1 - t0)
        first = bounds[1][1] if len(bounds) > 2 else end
        out["before the first stage"] = first - bounds[0][1]
        return {k: round(v, 2) for k, v in out.items()}


def run_job(scenario: str, engine: str, args: argparse.Namespace) -> dict[str, Any]:
    """One whole job with ``sim.engine = engine``; its figures."""
    base = builtin_scenario(scenario)
    spec = JobSpec(
        scenario=base.model_copy(update={"sim": base.sim.model_copy(update={"engine": engine})}),
        method=args.method,
        budget=args.budget,
        seed=args.seed,
    )
    cpu = StageCpu()
    with tempfile.TemporaryDirectory(prefix="placeit-throughput-") as tmp:
        load = os.getloadavg()[0]
        t0, c0 = time.perf_counter(), tree_cpu_seconds()
        summary = LocalExecutor(processes=args.processes).run(
            JobContext(spec, Path(tmp) / "out", on_progress=cpu)
        )
        wall, cpu_end = time.perf_counter() - t0, tree_cpu_seconds()
        evaluations = pq.read_table(Path(tmp) / "out" / EVALUATIONS_FILE, columns=RAW_COLUMNS)
    stage_cpu = cpu.per_stage(cpu_end)
    raw = None
    if args.raw_sample > 0:
        raw = raw_stepping(spec.scenario, evaluations, args.raw_sample, args.seed)
        search_steps = int(np.sum(evaluations.column("steps").to_numpy()))
        search_cpu = stage_cpu.get("search")
        rate = search_steps / search_cpu if search_cpu else None
        raw["search_steps_per_cpu_s"] = round(rate, 1) if rate else None
        raw["search_over_raw"] = (
            round(rate / raw["steps_per_cpu_s"], 4) if rate and raw["steps_per_cpu_s"] else None
        )
    cpu_s = cpu_end - c0
    robust = summary.robust
    return {
        "engine": engine,
        "scenario": scenario,
        "method": args.method,
        "budget": args.budget,
        "seed": args.seed,
        "wall_s": round(wall, 2),
        "cpu_s": round(cpu_s, 2),
        "load_average_before": load,
        "stage_wall_s": {k: round(v, 2) for k, v in summary.stage_seconds.items()},
        "stage_cpu_s": stage_cpu,
        "evaluations": summary.evaluations,
        "evals_per_s": summary.evals_per_s,
        "placements": summary.placements,
        "robust": robust,
        # robust_in both_engines: robust is robust in both engines; the search's own label
        "robust_search_engine": summary.stages.get("crosscheck", {}).get("robust_search_engine"),
        "robust_per_cpu_minute": round(robust / (cpu_s / 60.0), 1) if robust and cpu_s else None,
        "coverage": summary.coverage,
        "raw": raw,
    }


def raw_stepping(
    scenario: ScenarioSpec, evaluations: pa.Table, sample: int, seed: int
) -> dict[str, Any]:
    """Replay a sample of a job's evaluations with nothing but the engine's stepping.

    Args:
        scenario: the job's scenario (its ``sim.engine`` is the engine replayed).
        evaluations: the job's ``evaluations.parquet`` (initial poses, steps).
        sample: evaluations to replay at most (uniform among the simulated ones).
        seed: the sample's seed.

    Returns:
        Evaluations and steps replayed, CPU seconds, evaluations and steps per CPU second.
    """
    steps_all = evaluations.column("steps").to_numpy().astype(np.int64)
    simulated = np.flatnonzero(steps_all > 0)
    rng = np.random.default_rng(seed)
    rows = np.sort(rng.permutation(simulated)[: min(sample, len(simulated))])
    initial = np.column_stack([evaluations.column(name).to_numpy() for name in RAW_COLUMNS[1:]])
    pos, quat, steps = initial[rows, :3], initial[rows, 3:], steps_all[rows]
    engine = scenario.sim.engine
    with open_evaluator(resolve_scenario(scenario)) as evaluator:
        if engine == "bullet":
            sim = evaluator.simulation
            start = sim.body_world_from_object(pos, quat)
            start_quat, step, client = start.quat(), pybullet.stepSimulation, sim.client
            t0 = time.process_time()
            for i in range(len(rows)):
                sim.place_body(start.position[i], start_quat[i])
                for _ in range(int(steps[i])):
                    step(physicsClientId=client)
            seconds = time.process_time() - t0
        else:
            runner = evaluator.runner
            qpos = evaluator.simulation.qpos_from_object(pos, quat)
            t0 = time.process_time()
            for k in np.unique(steps):
                ids = np.flatnonzero(steps == k)
                for b in range(0, len(ids), runner.block):
                    q = qpos[ids[b : b + runner.block]]
                    runner.run(q, np.zeros((len(q), 6)), int(k), record=False)
            seconds = time.process_time() - t0
    total = int(steps.sum())
    return {
        "engine": engine,
        "evaluations": len(rows),
        "steps": total,
        "cpu_s": round(seconds, 2),
        "evals_per_cpu_s": round(len(rows) / seconds, 1) if seconds > 0 else None,
        "steps_per_cpu_s": round(total / seconds, 1) if seconds > 0 else None,
    }


def _median(rows: list[dict[str, Any]], key: str) -> float | None:
    values = [r[key] for r in rows if r.get(key) is not None]
    return statistics.median(values) if values else None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="mug-on-table")
    parser.add_argument("--method", default="cma_mae")
    parser.add_argument("--budget", type=int, default=100_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--engines", nargs="+", default=list(ENGINES), choices=ENGINES)
    parser.add_argument("--rounds", type=int, default=1, help="jobs per engine, interleaved")
    parser.add_argument("--processes", type=int, default=2, help="evaluation processes")
    parser.add_argument(
        "--raw-sample", type=int, default=5000, help="evaluations replayed raw (0: none)"
    )
    args = parser.parse_args()
    if args.rounds < 1 or args.budget < 1:
        parser.error("--rounds and --budget must be >= 1")
    runs: list[dict[str, Any]] = []
    for _ in range(args.rounds):
        for engine in args.engines:
            row = run_job(args.scenario, engine, args)
            runs.append(row)
            print(json.dumps(row), flush=True)
    keys = ("wall_s", "cpu_s", "robust", "robust_per_cpu_minute", "coverage", "evals_per_s")
    per_engine = {
        engine: {k: _median([r for r in runs if r["engine"] == engine], k) for k in keys}
        for engine in args.engines
    }
    ratios = None
    if set(per_engine) == set(ENGINES):
        b, m = per_engine["bullet"], per_engine["mujoco"]
        ratios = {
            k: round(m[k] / b[k], 3) if m[k] is not None and b[k] else None
            for k in ("wall_s", "cpu_s", "robust_per_cpu_minute", "coverage", "evals_per_s")
        }
    print(
        json.dumps(
            {
                "benchmark": "throughput",
                "settings": vars(args),
                "runs": runs,
                "median": per_engine,
                "mujoco_over_bullet": ratios,
                "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
            }
        )
    )


if __name__ == "__main__":
    main()
