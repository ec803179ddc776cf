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
from placeit.engine.drops import DropResults
from placeit.engine.evaluator import Evaluator
from placeit.engine.scenarios import load_scenario
from placeit.schemas.enums import STATUS_CODES


def raw_steps(ev: Evaluator, genomes: np.ndarray, fast: DropResults) -> tuple[int, float]:
    """Bare stepping (steps, seconds), replaying the evaluator's own steps and nothing else.

    Each genome: placed at its start pose and stepped for its drop steps; a drop that
    went through the re-placement check is then placed at its final pose and stepped
    for ``verify_steps`` more — exactly the stepSimulation calls the evaluator made.
    """
    sim = ev.simulation
    verify = ev.scenario.spec.sim.verify_steps
    pos, quat = ev.naive_space.initial_poses(genomes)
    start = sim.body_world_from_object(pos, quat)
    final = sim.body_world_from_object(fast.final_pos, fast.final_quat)
    start_quat, final_quat = start.quat(), final.quat()
    checked = np.isfinite(fast.variance) & (fast.variance < ev.scenario.spec.sim.sigma_stable)
    checked &= (fast.status == 0) | (fast.status == 1)  # success, or unstable after the check
    total_steps, elapsed = 0, 0.0
    step, c = pybullet.stepSimulation, sim.client
    for i in range(len(genomes)):
        drop = int(fast.steps[i]) - (verify if checked[i] else 0)
        phases = [(start.position[i], start_quat[i], drop)]
        if checked[i]:
            phases.append((final.position[i], final_quat[i], verify))
        for position, orientation, k in phases:
            if k == 0:
                continue
            sim.place_body(position, orientation)
            t0 = time.perf_counter()
            for _ in range(k):
                step(physicsClientId=c)
            elapsed += time.perf_counter() - t0
            total_steps += k
    return total_steps, elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="mug-on-table")
    parser.add_argument("--n", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    spec = load_scenario(args.scenario)
    genomes = np.random.default_rng(args.seed).uniform(-1.0, 1.0, size=(args.n, 6))
    fast_parts, naive_parts = [], []
    fast_s = naive_s = raw_s = 0.0
    raw_total = 0
    with Evaluator.from_spec(spec) as ev:
        ev.evaluate(genomes[:20])  # warm-up
        # Interleave the three loops chunk by chunk so that they see the same machine
        # load (the machine may be shared): their ratios stay meaningful.
        for chunk in np.array_split(genomes, max(1, args.n // 50)):
            t0 = time.perf_counter()
            fast = ev.evaluate(chunk)
            fast_s += time.perf_counter() - t0
            t0 = time.perf_counter()
            naive = ev.evaluate(chunk, early_exit=False)
            naive_s += time.perf_counter() - t0
            steps, seconds = raw_steps(ev, chunk, fast)
            raw_total += steps
            raw_s += seconds
            fast_parts.append(fast)
            naive_parts.append(naive)
    fast, naive = DropResults.concatenate(fast_parts), DropResults.concatenate(naive_parts)
    raw = raw_total / raw_s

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
