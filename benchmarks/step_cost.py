"""Cheaper Bullet steps, measured for agreement: fewer solver iterations, coarser hulls.

Usage:
    python benchmarks/step_cost.py                                 # four scenarios
    python benchmarks/step_cost.py --scenarios mug-on-table --n 2000

A search evaluation is a Bullet drop: its cost is the steps it needs times the cost of
a step, and the evaluator spends ~90 % of its time inside ``stepSimulation``
(``benchmarks/evaluator.py``). A step in contact costs what Bullet's collision
detection and constraint solver cost. Both can be made cheaper by changing the
physics: fewer solver iterations (``sim.solver_iterations``, default 50) or object
hulls with fewer vertices (the job simplifies each hull to at most 64). This measures
what each buys and what it changes, on the same genomes, against the defaults:

- ``cpu_s``: CPU seconds of ``Evaluator.evaluate`` on ``--n`` random genomes (the
  variants interleaved chunk by chunk, so that they see the same machine);
- ``steps``: steps simulated (fewer iterations can take longer to settle);
- ``success_agreement``: share of genomes with the default's success decision;
- ``successes``: how many drops are placements.

Each variant is a Bullet scene of its own. The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from object_files import object_with_hulls

from placeit.engine.drops import DropResults
from placeit.engine.evaluator import Evaluator
from placeit.engine.meshes import simplify_hull
from placeit.engine.scenarios import builtin_scenario
from placeit.engine.scene import resolve_scenario
from placeit.schemas.scenario import ScenarioSpec

DEFAULT_SCENARIOS = ["mug-on-table", "stack-bowl", "spoon-in-mug", "screwdriver-on-support"]


def with_hull_vertices(spec: ScenarioSpec, vertices: int, folder: Path) -> ScenarioSpec:
    """The scenario with its object's hulls simplified to at most ``vertices`` each."""
    resolved = resolve_scenario(spec)
    obj = object_with_hulls(
        resolved.object.mesh,
        [simplify_hull(hull, vertices) for hull in resolved.object.hulls],
        resolved.mass,
        resolved.object_friction,
        folder,
        f"{spec.name}-hull-{vertices}",
    )
    return spec.model_copy(update={"object": type(spec.object).model_validate(obj)})


def variants(
    spec: ScenarioSpec, vertices: list[int], iterations: list[int], folder: Path
) -> Iterator[tuple[str, ScenarioSpec]]:
    """(name, spec) of the default and of each cheaper variant."""
    yield "default", spec
    for n in iterations:
        sim = spec.sim.model_copy(update={"solver_iterations": n})
        yield f"solver_iterations={n}", spec.model_copy(update={"sim": sim})
    for n in vertices:
        yield f"hull_vertices={n}", with_hull_vertices(spec, n, folder)


def measure(scenario: str, args: argparse.Namespace, folder: Path) -> dict[str, Any]:
    """Every variant of one scenario on the same genomes."""
    spec = builtin_scenario(scenario)
    genomes = np.random.default_rng(args.seed).uniform(-1.0, 1.0, size=(args.n, 6))
    scenes = dict(variants(spec, args.hull_vertices, args.solver_iterations, folder))
    evaluators = {name: Evaluator.from_spec(s) for name, s in scenes.items()}
    seconds = dict.fromkeys(scenes, 0.0)
    parts: dict[str, list[DropResults]] = {name: [] for name in scenes}
    try:
        for ev in evaluators.values():
            ev.evaluate(genomes[:10])  # warm-up
        for chunk in np.array_split(genomes, max(1, args.n // 50)):
            for name, ev in evaluators.items():
                t0 = time.process_time()
                parts[name].append(ev.evaluate(chunk))
                seconds[name] += time.process_time() - t0
    finally:
        for ev in evaluators.values():
            ev.close()
    results = {name: DropResults.concatenate(p) for name, p in parts.items()}
    base = results["default"]
    rows = {}
    for name, res in results.items():
        rows[name] = {
            "cpu_s": round(seconds[name], 3),
            "cpu_vs_default": round(seconds[name] / seconds["default"], 3),
            "steps": int(res.steps.sum()),
            "successes": int(res.success.sum()),
            "success_agreement": round(float(np.mean(res.success == base.success)), 4),
        }
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="*", default=DEFAULT_SCENARIOS)
    parser.add_argument("--n", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--solver-iterations", type=int, nargs="*", default=[20, 10])
    parser.add_argument("--hull-vertices", type=int, nargs="*", default=[32, 16])
    args = parser.parse_args()
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="placeit-step-cost-") as tmp:
        for scenario in args.scenarios:
            out[scenario] = measure(scenario, args, Path(tmp))
            print(json.dumps({"scenario": scenario, **out[scenario]}), flush=True)
    print(
        json.dumps(
            {
                "benchmark": "step_cost",
                "n": args.n,
                "seed": args.seed,
                "scenarios": out,
                "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
            }
        )
    )


if __name__ == "__main__":
    main()
