"""Benchmark the fast DR test against the full-length one, and DR against the search.

Usage:
    nice -n 10 python benchmarks/dr.py                       # all nine scenarios + headline
    nice -n 10 python benchmarks/dr.py --scenarios mug-on-table --no-headline

Two parts, each with the engine alone (Evaluator, make_optimizer, run_search):

1. *Agreement.* Per scenario: a CMA-MAE search (``--optimizer``; ``--budget`` evaluations, seed
   ``--seed``); its successful elites (the dataset's placements; at most
   ``--max-placements``, a random subset) are DR-tested twice with the same
   perturbations — the full-length test (``early_exit=False``: every trial all
   δt_DR steps, eq. 4 as written) and the fast one (the default) — in interleaved
   chunks, so both see the same machine load. Reported: agreement of the robust
   label, robust shares, steps and seconds per placement, speed-up (full / fast).
2. *Headline.* mug-on-table, CMA-MAE, ``--headline-budget`` evaluations, default DR
   on every placement, in one process: ``search_seconds`` (ask/evaluate/tell) and
   ``dr_seconds`` (the fast test on all elites).

The last line printed is one JSON object: ``speedup`` (Σ full seconds / Σ fast
seconds over all scenarios, wall clock; ``cpu_speedup`` the same in process CPU
time, which a shared machine disturbs less), ``agreement`` (the minimum over
scenarios), ``dr_seconds``, ``search_seconds``, ``dr_over_search`` (wall clock; the
``headline`` also has them in CPU time) and ``scenarios`` (the per-scenario detail).
``--perturbation paper`` runs the agreement part with the paper's perturbation.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np

from placeit.engine.drops import MEASURE_DIM
from placeit.engine.evaluator import Evaluator
from placeit.engine.qd import MeasurementArchive, make_optimizer
from placeit.engine.scenarios import builtin_scenario, builtin_scenario_names
from placeit.engine.search import run_search
from placeit.engine.search_spaces import make_search_space, space_geometry
from placeit.engine.stability import StabilityResults, draw_perturbations
from placeit.schemas.search import OptimizerName


def search_placements(
    ev: Evaluator, budget: int, seed: int, optimizer_name: str = "cma_mae"
) -> tuple[np.ndarray, np.ndarray, float, int]:
    """A search of the naive space: (positions, quats, seconds, evaluations).

    The placements are the optimiser's final successful elites, as a job stores them.
    """
    spec = ev.scenario.spec
    space = make_search_space("naive", space_geometry(ev))
    optimizer = make_optimizer(
        optimizer_name,
        space.genome_dim,
        MEASURE_DIM,
        spec.measure_resolution,
        None,
        np.random.SeedSequence(seed).spawn(2)[0],
    )
    archive = MeasurementArchive(spec.measure_resolution, MEASURE_DIM)
    t0 = time.perf_counter()
    outcome = run_search(optimizer, lambda g: ev.evaluate(g, space), archive, budget)
    seconds = time.perf_counter() - t0
    elites = outcome.optimizer_elites
    drops = outcome.log.drops
    return drops.final_pos[elites], drops.final_quat[elites], seconds, len(outcome.log)


def compare(
    ev: Evaluator, position: np.ndarray, quat: np.ndarray, seed: int, chunk: int = 10
) -> dict[str, object]:
    """Full-length vs fast DR on the same poses and perturbations (interleaved chunks)."""
    trials = ev.scenario.spec.dr.trials
    perturbations = draw_perturbations(np.random.default_rng(seed), len(position), trials)
    fast_parts, full_parts = [], []
    fast_s = full_s = fast_cpu = full_cpu = 0.0
    for start in range(0, len(position), chunk):
        rows = slice(start, start + chunk)
        args = (position[rows], quat[rows], perturbations.rows(rows))
        t0, c0 = time.perf_counter(), time.process_time()
        fast_parts.append(ev.stability_test(*args, early_exit=True))
        t1, c1 = time.perf_counter(), time.process_time()
        full_parts.append(ev.stability_test(*args, early_exit=False))
        t2, c2 = time.perf_counter(), time.process_time()
        fast_s, fast_cpu = fast_s + t1 - t0, fast_cpu + c1 - c0
        full_s, full_cpu = full_s + t2 - t1, full_cpu + c2 - c1
    fast = StabilityResults.concatenate(fast_parts)
    full = StabilityResults.concatenate(full_parts)
    n = len(position)
    differ = np.flatnonzero(fast.robust != full.robust)
    return {
        "placements": n,
        "agreement": float(np.mean(fast.robust == full.robust)),
        "disagreements": len(differ),
        "robust_full": float(full.robust.mean()),
        "robust_fast": float(fast.robust.mean()),
        "full_seconds": round(full_s, 2),
        "fast_seconds": round(fast_s, 2),
        "full_cpu_seconds": round(full_cpu, 2),
        "fast_cpu_seconds": round(fast_cpu, 2),
        "speedup": round(full_s / fast_s, 2),
        "cpu_speedup": round(full_cpu / fast_cpu, 2),
        "full_ms_per_placement": round(1000 * full_s / n, 2),
        "fast_ms_per_placement": round(1000 * fast_s / n, 2),
        "full_steps_per_placement": float(full.steps_run.mean()),
        "fast_steps_per_placement": round(float(fast.steps_run.mean()), 1),
        "fast_trials_run": round(float(fast.trials_run.mean()), 2),
        "returned_full": round(float(np.mean(full.returned)), 4),
        "returned_fast": round(float(np.mean(fast.returned)), 4),
        # The disagreeing poses' full-length means (how close to σ^DR they are).
        "disagree_full_mean": [float(v) for v in full.variance_mean[differ]],
        "disagree_fast_mean": [float(v) for v in fast.variance_mean[differ]],
    }


def headline(budget: int, seed: int, optimizer_name: str = "cma_mae") -> dict[str, object]:
    """mug-on-table: search then default DR on every placement, one process."""
    with Evaluator.from_spec(builtin_scenario("mug-on-table")) as ev:
        c0 = time.process_time()
        position, quat, search_s, evaluations = search_placements(ev, budget, seed, optimizer_name)
        search_cpu = time.process_time() - c0
        trials = ev.scenario.spec.dr.trials
        perturbations = draw_perturbations(np.random.default_rng(seed + 1), len(position), trials)
        t0, c0 = time.perf_counter(), time.process_time()
        dr = ev.stability_test(position, quat, perturbations)
        dr_s, dr_cpu = time.perf_counter() - t0, time.process_time() - c0
    return {
        "scenario": "mug-on-table",
        "method": optimizer_name,
        "evaluations": evaluations,
        "placements": len(position),
        "robust_share": round(float(dr.robust.mean()), 4),
        "search_seconds": round(search_s, 1),
        "dr_seconds": round(dr_s, 1),
        "dr_over_search": round(dr_s / search_s, 3),
        "search_cpu_seconds": round(search_cpu, 1),
        "dr_cpu_seconds": round(dr_cpu, 1),
        "dr_over_search_cpu": round(dr_cpu / search_cpu, 3),
        "dr_ms_per_placement": round(1000 * dr_s / max(len(position), 1), 2),
        "dr_steps_per_placement": round(float(dr.steps_run.mean()), 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="+", default=builtin_scenario_names())
    parser.add_argument("--budget", type=int, default=3000, help="search per scenario")
    parser.add_argument("--max-placements", type=int, default=300)
    parser.add_argument("--headline-budget", type=int, default=20000)
    parser.add_argument("--no-headline", action="store_true")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--optimizer",
        choices=[o.value for o in OptimizerName],
        default="cma_mae",
        help="optimiser of every search",
    )
    parser.add_argument(
        "--perturbation", choices=["kick", "paper"], default="kick", help="agreement part only"
    )
    args = parser.parse_args()

    per_scenario: dict[str, dict[str, object]] = {}
    for name in args.scenarios:
        spec = builtin_scenario(name)
        spec = spec.model_copy(
            update={"dr": spec.dr.model_copy(update={"perturbation": args.perturbation})}
        )
        with Evaluator.from_spec(spec) as ev:
            position, quat, search_s, _ = search_placements(
                ev, args.budget, args.seed, args.optimizer
            )
            if len(position) > args.max_placements:
                keep = np.sort(
                    np.random.default_rng(args.seed).choice(
                        len(position), args.max_placements, replace=False
                    )
                )
                position, quat = position[keep], quat[keep]
            row = compare(ev, position, quat, args.seed + 1)
        row["search_seconds"] = round(search_s, 1)
        per_scenario[name] = row
        print(
            f"{name:24s} n={row['placements']:4d} agreement={row['agreement']:.4f} "
            f"robust full/fast={row['robust_full']:.3f}/{row['robust_fast']:.3f} "
            f"steps full/fast={row['full_steps_per_placement']:.0f}/"
            f"{row['fast_steps_per_placement']:.0f} speedup={row['speedup']:.2f}",
            flush=True,
        )
    full_s = sum(float(r["full_seconds"]) for r in per_scenario.values())
    fast_s = sum(float(r["fast_seconds"]) for r in per_scenario.values())
    full_cpu = sum(float(r["full_cpu_seconds"]) for r in per_scenario.values())
    fast_cpu = sum(float(r["fast_cpu_seconds"]) for r in per_scenario.values())
    result: dict[str, object] = {
        "speedup": round(full_s / fast_s, 2) if fast_s > 0 else None,
        "cpu_speedup": round(full_cpu / fast_cpu, 2) if fast_cpu > 0 else None,
        "agreement": min(float(r["agreement"]) for r in per_scenario.values()),
    }
    if not args.no_headline:
        head = headline(args.headline_budget, args.seed, args.optimizer)
        print(
            f"headline: search {head['search_seconds']} s, DR {head['dr_seconds']} s "
            f"({head['placements']} placements), DR/search {head['dr_over_search']}",
            flush=True,
        )
        result |= {
            "dr_seconds": head["dr_seconds"],
            "search_seconds": head["search_seconds"],
            "dr_over_search": head["dr_over_search"],
            "headline": head,
        }
    result |= {
        "perturbation": args.perturbation,
        "budget": args.budget,
        "max_placements": args.max_placements,
        "seed": args.seed,
        "scenarios": per_scenario,
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
