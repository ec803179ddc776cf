"""How long a job waits for its first batch on the Ray executor: cold vs prepared.

Each measurement is a fresh Python process (a new embedded Ray), as a worker daemon
is when it starts:

- ``cold``: the job is run at once; the clock starts at the run (what a claim is):
  Ray starts, the evaluator and archive actors start, the scene is built.
- ``prepared``: ``RayExecutor.prepare()`` first (what ``placeit worker`` / ``placeit
  serve`` now do when they start), then the clock starts at the run.

Printed: per mode the seconds from the run to the first told batch, and a JSON object
last: ``cold_first_batch_s``, ``prepared_first_batch_s``, ``prepare_s``.

    python benchmarks/warm_start.py --repeats 2
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import textwrap

CHILD = textwrap.dedent(
    """
    import json, sys, tempfile, time
    from pathlib import Path
    from placeit.engine.scenarios import builtin_scenario
    from placeit.schemas.jobs import JobSpec
    from placeit.workers.executors import RayExecutor
    from placeit.workers.pipeline import JobContext
    from placeit.workers.ray_driver import connect

    prepared = sys.argv[1] == "prepared"
    budget, method = int(sys.argv[2]), sys.argv[4]
    connect(num_cpus=int(sys.argv[3]) or None)
    executor = RayExecutor(num_evaluators=2)
    prepare_s = executor.prepare() if prepared else 0.0
    spec = JobSpec(scenario=builtin_scenario("mug-on-table"), method=method,
                   budget=budget, seed=0, dr={"trials": 0}, crosscheck=False, report=False)
    marks = {}
    def on_progress(p):
        if p.stage == "search" and p.evaluations and "first" not in marks:
            marks["first"] = time.perf_counter()
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        executor.run(JobContext(spec, Path(d) / "out", on_progress=on_progress))
    print(json.dumps({"first_batch_s": marks["first"] - t0, "prepare_s": prepare_s}))
    """
)


def measure(mode: str, budget: int = 1080, num_cpus: int = 0, method: str = "cma_mae") -> dict:
    """One fresh process's seconds to the first told batch (``num_cpus`` 0: all)."""
    out = subprocess.run(
        [sys.executable, "-c", CHILD, mode, str(budget), str(num_cpus), method],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--budget", type=int, default=1080, help="evaluations of the job")
    parser.add_argument("--method", default="cma_mae", help="search method of the job")
    parser.add_argument(
        "--num-cpus", type=int, default=0, help="CPUs of each embedded Ray (0: all)"
    )
    args = parser.parse_args()
    runs: dict[str, list[dict]] = {"cold": [], "prepared": []}
    for _ in range(args.repeats):
        for mode, results in runs.items():  # interleaved, so machine load drifts alike
            result = measure(mode, args.budget, args.num_cpus, args.method)
            results.append(result)
            print(f"{mode}: first batch after {result['first_batch_s']:.2f} s", flush=True)
    print(
        json.dumps(
            {
                "cold_first_batch_s": round(
                    statistics.median(r["first_batch_s"] for r in runs["cold"]), 2
                ),
                "prepared_first_batch_s": round(
                    statistics.median(r["first_batch_s"] for r in runs["prepared"]), 2
                ),
                "prepare_s": round(statistics.median(r["prepare_s"] for r in runs["prepared"]), 2),
                "runs": runs,
            }
        )
    )


if __name__ == "__main__":
    main()
