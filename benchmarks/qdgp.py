"""QDGP engine benchmark: grasp search (QD vs random) and grasp–place pair validation.

Usage:
    nice -n 10 python benchmarks/qdgp.py --grasp-budget 1000 --place-budget 1000

Per object (mug, power drill, bowl, peg): a grasp search with each of ``--methods`` at
the same budget in the ``--space`` grasp space (default: approach), reporting the
distinct successful grasps (filled cells of the 5-D grasp archive), successes, grasp
evaluations/s and the robustness of the successes. Then, for each scenario of the
object (mug-on-table and hanging-mug share the mug's grasps), a quick placement search
(``--place-method``, ``--place-budget`` drops), a DR test of its placements, and the
validation of the pairs (placements × grasp elites; ``--pairing geometry_first``,
the default: ``validate_ranked``, geometric checks down the ranking until
``--pairs-per-placement`` pass, then their release simulations; ``ranked``: the top
``--pairs-per-placement`` of ``rank_pairs``, each checked then released): geometric
checks, pairs tried (release-simulated), valid share, valid share at robust and at
non-robust placements, placements with a valid pair, pair validations/s (geometric
checks and releases), the pairs' statuses (why they failed) and the cost of QDGP
relative to the placement search. ``--carry-axis up`` carries the object in
vertically instead of along the hand's approach axis. Pairs use the grasps of the
method with the most filled cells. ``--agreement N`` re-evaluates N of those grasps
(half successes) at half the time step and reports how often the outcome agrees.
Engine only (no workers, no Ray). The last line is JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np
from scipy.spatial.transform import Rotation

from placeit.engine.evaluator import Evaluator
from placeit.engine.grasping.evaluation import GraspEvaluator
from placeit.engine.grasping.hand import hand_geometry
from placeit.engine.grasping.pairing import (
    PairValidator,
    hand_in_support,
    rank_pairs,
    validate_ranked,
)
from placeit.engine.grasping.runner import search_grasps
from placeit.engine.grasping.spaces import make_grasp_space
from placeit.engine.qd import MeasurementArchive, make_optimizer
from placeit.engine.scenarios import builtin_scenario
from placeit.engine.scene import resolve_scenario
from placeit.engine.search import run_search
from placeit.engine.stability import draw_perturbations
from placeit.schemas.grasping import PAIR_STATUS_CODES, QdgpOptions
from placeit.schemas.search import SearchParams

OBJECTS: dict[str, list[str]] = {
    "mug": ["mug-on-table", "hanging-mug"],
    "power_drill": ["power-drill-on-table"],
    "bowl": ["bowl-on-plate"],
    "peg": ["peg-in-hole"],
}


def grasp_runs(
    scenario: str, methods: list[str], budget: int, space_name: str, seed: int
) -> tuple[dict[str, dict[str, object]], dict[str, object]]:
    """Grasp searches of one object with each method; returns rows and the outcomes."""
    resolved = resolve_scenario(builtin_scenario(scenario))
    rows: dict[str, dict[str, object]] = {}
    outcomes: dict[str, object] = {}
    for method in methods:
        options = QdgpOptions(grasp_method=method, grasp_budget=budget, grasp_space=space_name)
        space = make_grasp_space(
            space_name, resolved.object.mesh, hand_geometry(options.hand_spec())
        )
        t0 = time.perf_counter()
        out = search_grasps(resolved, space, options, np.random.SeedSequence(seed))
        elapsed = time.perf_counter() - t0
        res = out.results
        succ = res.success
        names, counts = np.unique(res.status_names(), return_counts=True)
        rows[method] = {
            "filled_cells": out.archive.filled,
            "coverage": round(out.archive.coverage, 5),
            "successes": int(succ.sum()),
            "success_rate": round(float(succ.mean()), 4),
            "robust_successes": int((res.robustness[succ] >= 0.8).sum()),
            "mean_robustness": round(float(res.robustness[succ].mean()), 3) if succ.any() else None,
            "evals_per_s": round(len(res) / elapsed, 2),
            "seconds": round(elapsed, 1),
            "steps_per_eval": round(float(res.steps.mean()), 1),
            "statuses": {str(k): int(v) for k, v in zip(names, counts, strict=True)},
        }
        outcomes[method] = (out, options, resolved)
        print(f"  grasps {scenario} {method}: {json.dumps(rows[method])}", flush=True)
    return rows, outcomes


def dt_agreement(
    outcome: object, options: QdgpOptions, resolved: object, n: int, seed: int
) -> dict:
    """Re-evaluate a sample of simulated grasps at half the time step: do outcomes agree?"""
    res = outcome.results
    simulated = np.flatnonzero(np.isfinite(res.variance))
    rng = np.random.default_rng(seed)
    # Half successes, half simulated failures (when there are that many).
    succ, fail = simulated[res.success[simulated]], simulated[~res.success[simulated]]
    k = min(n // 2, len(succ))
    pick = np.concatenate([rng.permutation(succ)[:k], rng.permutation(fail)[: n - k]])
    if len(pick) == 0:
        return {"sampled": 0}
    fine = options.grasp_eval.model_copy(update={"dt": 0.5 * options.grasp_eval.dt})
    with GraspEvaluator.from_scenario(
        resolved, options.hand_spec(), fine, outcome.perturbations
    ) as ev:
        t0 = time.perf_counter()
        again = ev.evaluate_poses(res.pose_pos[pick], res.pose_quat[pick])
        elapsed = time.perf_counter() - t0
    return {
        "sampled": len(pick),
        "sampled_successes": int(k),
        "status_agreement": round(float((again.status == res.status[pick]).mean()), 4),
        "success_agreement": round(float((again.success == res.success[pick]).mean()), 4),
        "robustness_mean_abs_diff": round(
            float(np.nanmean(np.abs(again.robustness - res.robustness[pick]))), 4
        ),
        "evals_per_s_at_half_dt": round(len(pick) / elapsed, 2),
    }


def placements(
    scenario: str, method: str, budget: int, seed: int, dr_trials: int, max_placements: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, object]:
    """A quick placement search + DR: (pos, quat, robust, seconds, resolved scenario)."""
    spec = builtin_scenario(scenario)
    ev = Evaluator.from_spec(spec)
    t0 = time.perf_counter()
    optimizer = make_optimizer(method, 6, 6, spec.measure_resolution, SearchParams(), seed)
    archive = MeasurementArchive(spec.measure_resolution, 6)
    outcome = run_search(optimizer, ev.evaluate, archive, budget)
    idx = outcome.optimizer_elites
    if len(idx) == 0:
        idx = outcome.log.elite_indices()
    rng = np.random.default_rng(seed)
    idx = idx[rng.permutation(len(idx))[:max_placements]]
    drops = outcome.log.drops
    pos, quat = drops.final_pos[idx], drops.final_quat[idx]
    if len(idx):
        stab = ev.stability_test(pos, quat, draw_perturbations(rng, len(idx), dr_trials))
        robust = stab.robust
    else:
        robust = np.zeros(0, dtype=bool)
    elapsed = time.perf_counter() - t0
    resolved = ev.scenario
    ev.close()
    return pos, quat, robust, elapsed, resolved


def pair_run(
    resolved: object,
    grasp_outcome: object,
    options: QdgpOptions,
    pos: np.ndarray,
    quat: np.ndarray,
    robust: np.ndarray,
    limit: int,
    selection: str,
) -> dict[str, object]:
    out = grasp_outcome
    res = out.results
    elites = out.elite_indices()
    gpos, gquat = res.hand_pos[elites], res.hand_quat[elites]
    width, rob = res.finger_width[elites], res.robustness[elites]
    with PairValidator(resolved, options.hand_spec(), options.pairing) as validator:
        # Placements reaching 5 mm or more below the support's top (inserted, nested, hung).
        top = validator.scene.simulation.support_bounds[1, 2]
        verts = np.asarray(resolved.object.mesh.vertices)
        lowest = np.array([(Rotation.from_quat(q).apply(verts)[:, 2]).min() for q in quat])
        low = pos[:, 2] + lowest < top - 0.005
        t0 = time.perf_counter()
        if selection == "geometry_first":
            p_idx, g_idx, pr = validate_ranked(validator, pos, quat, gpos, gquat, width, rob, limit)
        else:
            p_idx, g_idx = rank_pairs(rob, gquat, quat, validator.up, limit)
            hp, hq = hand_in_support(pos[p_idx], quat[p_idx], gpos[g_idx], gquat[g_idx])
            pr = validator.validate(pos[p_idx], quat[p_idx], hp, hq, width[g_idx])
        elapsed = time.perf_counter() - t0
        if len(p_idx) == 0:
            return {"pairs_tried": 0, "grasps": len(elites), "placements": len(pos)}
    valid = pr.valid
    at_robust = robust[p_idx]
    per_place = np.bincount(p_idx[valid], minlength=len(pos))
    statuses = {s.value: int((pr.status == i).sum()) for i, s in enumerate(PAIR_STATUS_CODES)}
    low_pairs = low[p_idx]
    released = pr.collision_free & pr.approach_free
    # "Tried": release-simulated (geometry_first) or validated (ranked) pairs.
    tried = released if selection == "geometry_first" else np.ones(len(pr), dtype=bool)
    return {
        "placements": len(pos),
        "robust_placements": int(robust.sum()),
        "grasps": len(elites),
        "selection": selection,
        "geometric_checks": len(pr),
        "pairs_tried": int(tried.sum()),
        "valid": int(valid.sum()),
        "valid_share": round(float(valid[tried].mean()), 4) if tried.any() else None,
        "valid_share_robust": (
            round(float(valid[tried & at_robust].mean()), 4) if (tried & at_robust).any() else None
        ),
        "valid_share_non_robust": (
            round(float(valid[tried & ~at_robust].mean()), 4)
            if (tried & ~at_robust).any()
            else None
        ),
        "placements_with_valid_pair": int((per_place > 0).sum()),
        "robust_placements_with_valid_pair": int(((per_place > 0) & robust).sum()),
        "releases_run": int(released.sum()),
        "release_ok_share": round(float(pr.release_ok[released].mean()), 4)
        if released.any()
        else None,
        "median_release_pos_error_mm": (
            round(float(np.nanmedian(pr.release_pos_error)) * 1000, 2) if released.any() else None
        ),
        "pair_validations_per_s": round(len(pr) / elapsed, 2),
        "placements_below_support_top": int(low.sum()),
        "valid_share_below_top": (
            round(float(valid[tried & low_pairs].mean()), 4) if (tried & low_pairs).any() else None
        ),
        "below_top_placements_with_valid_pair": int(((per_place > 0) & low).sum()),
        "seconds": round(elapsed, 1),
        "statuses": statuses,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", nargs="*", default=list(OBJECTS))
    parser.add_argument("--methods", nargs="*", default=["me_scs", "cma_mae", "random"])
    parser.add_argument("--grasp-budget", type=int, default=1000)
    parser.add_argument("--space", default="approach")
    parser.add_argument("--place-method", default="cma_mae")
    parser.add_argument("--place-budget", type=int, default=1000)
    parser.add_argument("--max-placements", type=int, default=30)
    parser.add_argument("--dr-trials", type=int, default=5)
    parser.add_argument("--pairs-per-placement", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--pairing",
        choices=["geometry_first", "ranked"],
        default="geometry_first",
        help="geometry_first: validate_ranked (geometric checks down the ranking until "
        "pairs_per_placement pass, then their releases); ranked: the top "
        "pairs_per_placement of rank_pairs, each checked and released",
    )
    parser.add_argument("--carry-axis", choices=["hand", "up"], default="hand")
    parser.add_argument(
        "--agreement", type=int, default=0, help="grasps re-evaluated at dt / 2 (0: off)"
    )
    args = parser.parse_args()
    t_start = time.perf_counter()
    summary: dict[str, object] = {}
    ratios: dict[str, dict[str, float | None]] = {}
    for obj in args.objects:
        scenarios = OBJECTS[obj]
        print(f"== {obj}", flush=True)
        rows, outcomes = grasp_runs(
            scenarios[0], args.methods, args.grasp_budget, args.space, args.seed
        )
        base = rows.get("random", {}).get("filled_cells")
        ratios[obj] = {
            m: (round(rows[m]["filled_cells"] / base, 2) if base else None)
            for m in args.methods
            if m != "random"
        }
        # Pairs use the grasps of the method with the most filled cells (ties: first).
        pairing_method = max(args.methods, key=lambda m: rows[m]["filled_cells"])
        grasp_outcome, options, resolved_obj = outcomes[pairing_method]
        agreement = (
            dt_agreement(grasp_outcome, options, resolved_obj, args.agreement, args.seed)
            if args.agreement
            else None
        )
        if agreement is not None:
            print(f"  dt agreement ({pairing_method}): {json.dumps(agreement)}", flush=True)
        options = options.model_copy(
            update={
                "pairs_per_placement": args.pairs_per_placement,
                "pairing": options.pairing.model_copy(update={"carry_axis": args.carry_axis}),
            }
        )
        grasp_seconds = rows[pairing_method]["seconds"]
        pairs: dict[str, object] = {}
        for scenario in scenarios:
            pos, quat, robust, place_s, resolved = placements(
                scenario,
                args.place_method,
                args.place_budget,
                args.seed,
                args.dr_trials,
                args.max_placements,
            )
            row = pair_run(
                resolved,
                grasp_outcome,
                options,
                pos,
                quat,
                robust,
                args.pairs_per_placement,
                args.pairing,
            )
            row["placement_search_seconds"] = round(place_s, 1)
            row["qdgp_cost_vs_placement"] = round(
                (grasp_seconds + row.get("seconds", 0.0)) / place_s, 2
            )
            pairs[scenario] = row
            print(f"  pairs {scenario}: {json.dumps(row)}", flush=True)
        summary[obj] = {
            "grasps": rows,
            "qd_vs_random_cells": ratios[obj],
            "pairing_grasps_from": pairing_method,
            "dt_agreement": agreement,
            "pairs": pairs,
        }
    print(
        json.dumps(
            {
                "benchmark": "qdgp",
                "grasp_budget": args.grasp_budget,
                "grasp_space": args.space,
                "place_method": args.place_method,
                "place_budget": args.place_budget,
                "pairs_per_placement": args.pairs_per_placement,
                "pairing": args.pairing,
                "carry_axis": args.carry_axis,
                "seed": args.seed,
                "machine": f"{platform.machine()}, {os.cpu_count()} cpus, "
                f"Python {platform.python_version()}",
                "load_avg_1m": round(os.getloadavg()[0], 2),
                "total_seconds": round(time.perf_counter() - t_start, 1),
                "qd_vs_random_cells": ratios,
                "objects": summary,
                "ratio_note": "filled grasp cells of the method / filled cells of random",
                "valid_share_note": "valid pairs / pairs tried (release-simulated for "
                "geometry_first; all validated for ranked)",
            }
        )
    )


if __name__ == "__main__":
    main()
