"""Deployment benchmark: Table I in simulation — pick-and-place of random vs robust placements.

Usage:
    nice -n 10 python benchmarks/deploy.py --episodes 20

The paper executed 120 placements on a real Franka Panda: success 0.62 for random
placements, 0.90 for DR-robust ones. Here, per scenario (``--scenarios``, default the
seven below), one QDGP job (``--method``, ``--budget`` placement evaluations, DR,
``--grasp-budget`` grasp evaluations, ``--pair-placements`` placements paired; the
pipeline itself, in this process), then for each of ``--selects`` — ``random`` (any
placement with a usable pair, whatever its DR label), ``robust`` (DR-robust ones) and
``non_robust`` (the others) — ``--episodes``
episodes in each world of ``--worlds`` (``placeit deploy``'s code: the pick side from
the grasp cache, the episodes from the deploy stage's seed). Each (scenario, select,
world) cell is reported on its own: episodes, success rate, every outcome class,
median IK / planning / execution seconds; then the pooled success rate per (select,
world). Caches and datasets go to ``--work`` (default ``./deploy-bench``). The last
line is JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq

from placeit.datasets.deployments import wilson_interval
from placeit.engine.deploy.contracts import OUTCOMES
from placeit.engine.scenarios import builtin_scenario
from placeit.schemas.datasets import GRASP_PLACE_PAIRS_FILE
from placeit.schemas.deploy import DEPLOY_WORLDS, DeployOptions
from placeit.schemas.jobs import JobSpec
from placeit.workers.deploy_folder import deploy_folder
from placeit.workers.deploy_selection import NoUsablePairsError
from placeit.workers.executors import LocalExecutor
from placeit.workers.pipeline import JobContext

SCENARIOS = (
    "banana-on-table",
    "mug-on-table",
    "peg-in-hole",
    "spoon-in-mug",
    "bowl-on-plate",
    "screwdriver-on-support",
    "hanging-mug",
)
"""The seven scenarios of the paper's Table I, in its order (``--scenarios`` to change)."""

SELECTS = ("random", "robust", "non_robust")
"""The selections compared: the paper's two, and the placements DR did not pass (the
contrast that tests the label where nearly every placement is robust)."""


def _job(scenario: str, args: argparse.Namespace, work: Path) -> tuple[Path, float]:
    """The scenario's QDGP dataset (made unless already there) and the seconds it took."""
    out = work / "datasets" / scenario
    if (out / "grasp_place_pairs.parquet").is_file():
        return out, 0.0
    spec = JobSpec(
        scenario=builtin_scenario(scenario),
        method=args.method,
        budget=args.budget,
        seed=args.seed,
        dr={"trials": args.dr_trials},
        qdgp={
            "grasp_budget": args.grasp_budget,
            "pairs_per_placement": args.pairs_per_placement,
            "max_placements": args.pair_placements,
            "pair_order": args.pair_order,
        },
        crosscheck=False,
        report=False,
    )
    t0 = time.perf_counter()
    LocalExecutor().run(
        JobContext(spec, out, work_dir=work / "jobs" / scenario, grasp_dir=work / "grasps")
    )
    return out, time.perf_counter() - t0


def _pair_shares(folder: Path) -> dict[str, Any]:
    """The dataset's QDGP valid share per release simulated and per candidate pair."""
    pairs = pq.read_table(folder / GRASP_PLACE_PAIRS_FILE, columns=["valid", "release_pos_error"])
    valid = pairs["valid"].to_numpy(zero_copy_only=False).astype(bool)
    released = np.isfinite(
        pairs["release_pos_error"].to_numpy(zero_copy_only=False).astype(np.float64)
    )
    return {
        "candidate_pairs": len(valid),
        "releases_simulated": int(released.sum()),
        "valid_pairs": int(valid.sum()),
        "valid_share_of_releases": float(valid.sum() / released.sum()) if released.any() else None,
        "valid_share_of_candidates": float(valid.mean()) if len(valid) else None,
    }


def _pooled_rates(acc: dict[str, int]) -> dict[str, Any]:
    """Pooled counts with the success rates (all episodes, executed ones) and intervals."""
    n, k = acc["episodes"], acc["success"]
    executed = n - acc["ik_failed"] - acc["plan_failed"]
    return {
        **acc,
        "success_rate": k / n if n else None,
        "success_interval": wilson_interval(k, n),
        "executed": executed,
        "success_rate_executed": k / executed if executed else None,
        "success_interval_executed": wilson_interval(k, executed),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="*", default=list(SCENARIOS))
    parser.add_argument("--worlds", nargs="*", default=list(DEPLOY_WORLDS), choices=DEPLOY_WORLDS)
    parser.add_argument("--episodes", type=int, default=20, help="per (scenario, select, world)")
    parser.add_argument("--method", default="cma_mae")
    parser.add_argument("--budget", type=int, default=2000)
    parser.add_argument("--dr-trials", type=int, default=5)
    parser.add_argument("--grasp-budget", type=int, default=1000)
    parser.add_argument("--pairs-per-placement", type=int, default=5)
    parser.add_argument("--pair-placements", type=int, default=100)
    parser.add_argument(
        "--pair-order",
        default="uniform",
        choices=("uniform", "robust_first"),
        help="which placements --pair-placements keeps (uniform: in their dataset proportions, "
        "so that the random selection is random over the dataset)",
    )
    parser.add_argument("--pick-budget", type=int, default=1000)
    parser.add_argument(
        "--grasp-tries", type=int, default=DeployOptions().grasp_tries,
        help="(grasp, pick pose) alternatives per episode (deploy.grasp_tries)",
    )  # fmt: skip
    parser.add_argument(
        "--jobs-only", action="store_true", help="make the datasets (and their caches), then stop"
    )
    parser.add_argument("--selects", nargs="+", default=list(SELECTS), choices=SELECTS)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--work", type=Path, default=Path("deploy-bench"))
    args = parser.parse_args()
    work = args.work.resolve()
    cells: dict[str, Any] = {}
    pooled: dict[str, dict[str, dict[str, int]]] = {}
    t_start = time.perf_counter()
    for scenario in args.scenarios:
        folder, job_s = _job(scenario, args, work)
        row: dict[str, Any] = {"job_seconds": job_s}
        if args.jobs_only:
            print(json.dumps({"scenario": scenario, **row}), flush=True)
            continue
        row["qdgp"] = _pair_shares(folder)
        for select in args.selects:
            options = DeployOptions(
                episodes=args.episodes, select=select, worlds=tuple(args.worlds),
                pick_budget=args.pick_budget, grasp_tries=args.grasp_tries,
            )  # fmt: skip
            t0 = time.perf_counter()
            try:
                done = deploy_folder(folder, options, grasp_dir=work / "grasps")
            except NoUsablePairsError as exc:
                row[select] = {"error": str(exc)}
                continue
            row[select] = {"seconds": time.perf_counter() - t0, "worlds": done.rates}
            for world, rates in done.rates.items():
                acc = pooled.setdefault(select, {}).setdefault(
                    world, {"episodes": 0, **dict.fromkeys(OUTCOMES, 0)}
                )
                acc["episodes"] += int(rates["episodes"])
                for name, count in rates["outcomes"].items():
                    acc[name] += int(count)
        cells[scenario] = row
        print(json.dumps({"scenario": scenario, **row}, default=float), flush=True)
    summary = {
        select: {world: _pooled_rates(acc) for world, acc in worlds.items()}
        for select, worlds in pooled.items()
    }
    print(
        json.dumps(
            {
                "benchmark": "deploy",
                "paper_table_i": {"random": 0.62, "robust": 0.90},
                "settings": {
                    k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()
                },
                "scenarios": cells,
                "pooled": summary,
                "seconds": time.perf_counter() - t_start,
                "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
            },
            default=float,
        )
    )


if __name__ == "__main__":
    main()
