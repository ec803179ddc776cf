"""Benchmark the drop evaluator against bare stepping and a naive fixed-T loop.

Usage:
    python benchmarks/evaluator.py --scenario mug-on-table --n 2000 --seed 0

Measured in one run, on one scene, with the same genomes:
- ``evals_per_s``, ``steps_per_eval``: the evaluator as shipped (early exit);
- ``raw_steps_per_s``: bare ``stepSimulation`` calls, each genome stepped for as many
  steps as the evaluator used on it (same contacts, nothing else done);
- ``naive_evals_per_s``: a loop that always simulates T steps (no early exit);
- ``speedup`` = evals_per_s / naive_evals_per_s;
- ``agreement``: share of genomes on which both loops make the same success decision;
- ``overhead`` = 1 − evals_per_s × steps_per_eval / raw_steps_per_s.

The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np

from placeit.engine.bullet import pybullet
from placeit.engine.evaluator import Evaluator
from placeit.engine.scenarios import load_scenario
from placeit.schemas.enums import STATUS_CODES


def raw_steps_per_s(ev: Evaluator, genomes: np.ndarray, steps: np.ndarray) -> float:
    """Bare stepping rate: each genome's start pose, then ``steps[i]`` stepSimulation calls."""
    sim = ev.simulation
    pos, quat = ev.naive_space.initial_poses(genomes)
    start = sim.body_world_from_object(pos, quat)
    start_quat = start.quat()
    total_steps, elapsed = 0, 0.0
    step, c = pybullet.stepSimulation, sim.client
    for i in range(len(genomes)):
        k = int(steps[i])
        if k == 0:
            continue
        sim.place_body(start.position[i], start_quat[i])
        t0 = time.perf_counter()
        for _ in range(k):
            step(physicsClientId=c)
        elapsed += time.perf_counter() - t0
        total_steps += k
    return total_steps / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="mug-on-table")
    parser.add_argument("--n", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    spec = load_scenario(args.scenario)
    genomes = np.random.default_rng(args.seed).uniform(-1.0, 1.0, size=(args.n, 6))
    with Evaluator.from_spec(spec) as ev:
        ev.evaluate(genomes[:20])  # warm-up
        t0 = time.perf_counter()
        fast = ev.evaluate(genomes)
        fast_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        naive = ev.evaluate(genomes, early_exit=False)
        naive_s = time.perf_counter() - t0
        raw = raw_steps_per_s(ev, genomes, fast.steps)

    evals_per_s = args.n / fast_s
    steps_per_eval = float(fast.steps.mean())
    statuses = {s.value: int((fast.status == i).sum()) for i, s in enumerate(STATUS_CODES)}
    result = {
        "scenario": spec.name,
        "n": args.n,
        "seed": args.seed,
        "evals_per_s": round(evals_per_s, 1),
        "steps_per_eval": round(steps_per_eval, 2),
        "raw_steps_per_s": round(raw, 1),
        "naive_evals_per_s": round(args.n / naive_s, 1),
        "naive_steps_per_eval": round(float(naive.steps.mean()), 2),
        "speedup": round(naive_s / fast_s, 3),
        "agreement": round(float(np.mean(fast.success == naive.success)), 4),
        "overhead": round(1.0 - evals_per_s * steps_per_eval / raw, 4),
        "success_rate": round(float(fast.success.mean()), 4),
        "naive_success_rate": round(float(naive.success.mean()), 4),
        "statuses": statuses,
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
