"""Concave supports simulated as convex parts ('hulls') or as triangles ('trimesh').

Usage:
    python benchmarks/support_collision.py --n 1000 --seed 0

For every built-in scenario whose support is concave: the same ``n`` random genomes of
the naive space evaluated with ``SimParams.support_collision`` = ``"trimesh"`` and
``"hulls"``; evaluations/s, success rate of each, and the share of genomes whose
success decision agrees. The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from placeit.engine.evaluator import Evaluator
from placeit.engine.scenarios import builtin_scenario, builtin_scenario_names


def measure(name: str, mode: str, genomes: np.ndarray) -> dict:
    spec = builtin_scenario(name)
    spec = spec.model_copy(update={"sim": spec.sim.model_copy(update={"support_collision": mode})})
    with Evaluator.from_spec(spec) as ev:
        if ev.scenario.support.is_convex:
            return {}
        ev.evaluate(genomes[:20])  # warm up
        t0 = time.perf_counter()
        res = ev.evaluate(genomes)
        seconds = time.perf_counter() - t0
        parts = len(ev.scenario.support.hulls)
    return {
        "evals_per_s": len(genomes) / seconds,
        "success": res.success,
        "support_parts": parts,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scenarios", nargs="*", default=builtin_scenario_names())
    args = parser.parse_args()
    genomes = np.random.default_rng(args.seed).uniform(-1.0, 1.0, size=(args.n, 6))
    out: dict[str, dict] = {}
    for name in args.scenarios:
        tri = measure(name, "trimesh", genomes)
        if not tri:
            continue  # convex support: one convex shape either way
        hulls = measure(name, "hulls", genomes)
        out[name] = {
            "support_parts": hulls["support_parts"],
            "trimesh_evals_per_s": round(tri["evals_per_s"], 1),
            "hulls_evals_per_s": round(hulls["evals_per_s"], 1),
            "speedup": round(hulls["evals_per_s"] / tri["evals_per_s"], 2),
            "trimesh_success": round(float(tri["success"].mean()), 4),
            "hulls_success": round(float(hulls["success"].mean()), 4),
            "agreement": round(float((tri["success"] == hulls["success"]).mean()), 4),
        }
        print(name, out[name], flush=True)
    print(json.dumps({"n": args.n, "seed": args.seed, "load": os.getloadavg(), "scenarios": out}))


if __name__ == "__main__":
    main()
