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

from host import tree_cpu_seconds

from placeit.engine.scenarios import builtin_scenario
from placeit.schemas.jobs import JobSpec
from placeit.workers.executors import LocalExecutor
from placeit.workers.pipeline import JobContext, JobProgress

ENGINES = ("bullet", "mujoco")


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
        "stage_cpu_s": cpu.per_stage(cpu_end),
        "evaluations": summary.evaluations,
        "evals_per_s": summary.evals_per_s,
        "placements": summary.placements,
        "robust": robust,
        # robust_in both_engines: robust is robust in both engines; the search's own label
        "robust_search_engine": summary.stages.get("crosscheck", {}).get("robust_search_engine"),
        "robust_per_cpu_minute": round(robust / (cpu_s / 60.0), 1) if robust and cpu_s else None,
        "coverage": summary.coverage,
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
