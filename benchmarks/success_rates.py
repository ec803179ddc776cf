"""Success rate of random drops (naive space) on every built-in scenario.

Usage:
    python benchmarks/success_rates.py --n 2000 --seed 0

Prints one line per scenario, then one JSON object (the last line) mapping each
scenario to its success rate, status counts, evaluations/s and the share of
successes that stay put (≤ 2 mm, ≤ 2°) when re-simulated for 1 s from the stored pose.
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np

from placeit.engine.evaluator import Evaluator
from placeit.engine.scenarios import builtin_scenario, builtin_scenario_names, scenario_kind
from placeit.engine.validation import resimulate_drift
from placeit.schemas.enums import STATUS_CODES


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scenarios", nargs="*", default=builtin_scenario_names())
    args = parser.parse_args()
    out: dict[str, object] = {}
    for name in args.scenarios:
        genomes = np.random.default_rng(args.seed).uniform(-1.0, 1.0, size=(args.n, 6))
        with Evaluator.from_spec(builtin_scenario(name)) as ev:
            t0 = time.perf_counter()
            res = ev.evaluate(genomes)
            elapsed = time.perf_counter() - t0
            s = res.success
            drift = resimulate_drift(ev.simulation, res.final_pos[s], res.final_quat[s], steps=240)
        stay = drift.within(0.002, math.radians(2.0))
        row = {
            "kind": scenario_kind(name),
            "success_rate": round(float(s.mean()), 4),
            "statuses": {
                st.value: int((res.status == i).sum()) for i, st in enumerate(STATUS_CODES)
            },
            "evals_per_s": round(args.n / elapsed, 1),
            "steps_per_eval": round(float(res.steps.mean()), 1),
            "stay_put": round(float(stay.mean()), 4) if len(stay) else None,
            "stay_put_failures": int((~stay).sum()),
        }
        out[name] = row
        print(name, json.dumps(row), flush=True)
    print(json.dumps({"n": args.n, "seed": args.seed, "scenarios": out}))


if __name__ == "__main__":
    main()
