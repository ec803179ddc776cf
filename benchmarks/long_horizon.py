"""Random sampling's 100k curves against the QD methods' coverage at 20k: a lower bound.

Usage:
    python benchmarks/long_horizon.py [--curves benchmarks/results/curves.csv]

Archive coverage never decreases, so a QD method's filled cells at 100 000 evaluations
are at least its cells at 20 000. Where ``rand_sample``'s run at 100 000 has fewer cells
than a QD method had at 20 000, random sampling has not caught up with that method by
100 000 whatever the method's own 100k run would show. Per scenario of the 100k set and
QD method with 20k runs (every seed in ``curves.csv``, written by ``benchmarks/methods.py``):
the method's cells at 20k (min and max over its seeds), each ``rand_sample`` 100k seed's
cells at 100k, and the evaluations that seed needed to reach the method's worst and best
20k seed (null: not by 100 000).

Where the QD method has 100k runs of its own, the direct comparison too: its cells at
100k per seed, the ratio of its mean cells to ``rand_sample``'s mean along the curve
(every 20 000 evaluations; means over the seeds each has at 100k), and whether random's
best seed at 100k reaches the method's worst. The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import collections
import csv
import json
from pathlib import Path

SCENARIOS = ("stack-bowl", "peg-in-hole", "mug-on-table")
QD_METHODS = ("cma_mae", "me_scs", "face_alignment")
HORIZON = 100_000
RATIO_EVERY = 20_000


def _first_reaching(curve: list[tuple[int, int]], cells: int) -> int | None:
    """The first evaluation count at which a curve has at least ``cells`` filled cells."""
    return next((evaluations for evaluations, filled in curve if filled >= cells), None)


def _mean_cells_at(curves: list[list[tuple[int, int]]], evaluations: int) -> float:
    """The mean over curves of the filled cells at ``evaluations`` (each curve's point)."""
    cells = [dict(c)[evaluations] for c in curves]
    return sum(cells) / len(cells)


def _direct(rand: dict[int, list[tuple[int, int]]], qd: dict[int, list[tuple[int, int]]]) -> dict:
    """Both methods at 100k: the method's cells, its ratio to random, whether random catches up."""
    steps = range(RATIO_EVERY, HORIZON + 1, RATIO_EVERY)
    return {
        "qd_cells_at_100k": {seed: c[-1][1] for seed, c in sorted(qd.items())},
        "qd_seeds_at_100k": len(qd),
        "ratio_to_rand_mean": {
            e: round(
                _mean_cells_at(list(qd.values()), e) / _mean_cells_at(list(rand.values()), e), 3
            )
            for e in steps
        },
        "rand_best_reaches_qd_worst_at_100k": max(c[-1][1] for c in rand.values())
        >= min(c[-1][1] for c in qd.values()),
    }


def long_horizon(curves_csv: Path) -> dict[str, object]:
    """The comparison of the module docstring, from ``curves.csv``."""
    curves: dict[tuple[str, str, int, int], list[tuple[int, int]]] = collections.defaultdict(list)
    with curves_csv.open(newline="") as f:
        for row in csv.DictReader(f):
            key = (row["scenario"], row["method"], int(row["seed"]), int(row["budget"]))
            curves[key].append((int(row["evaluations"]), int(row["filled"])))
    for points in curves.values():
        points.sort()
    out: dict[str, object] = {}
    for scenario in SCENARIOS:
        rand = {
            seed: points
            for (s, m, seed, budget), points in curves.items()
            if s == scenario and m == "rand_sample" and budget == HORIZON
        }
        for method in QD_METHODS:
            at_20k = [
                points[-1][1]
                for (s, m, _, budget), points in curves.items()
                if s == scenario and m == method and budget == 20_000
            ]
            if not at_20k or not rand:
                continue
            worst, best = min(at_20k), max(at_20k)
            out[f"{scenario} {method}"] = {
                "qd_cells_at_20k": [worst, best],
                "qd_seeds": len(at_20k),
                "rand_cells_at_100k": {seed: c[-1][1] for seed, c in sorted(rand.items())},
                "rand_evaluations_to_qd_worst_20k": {
                    seed: _first_reaching(c, worst) for seed, c in sorted(rand.items())
                },
                "rand_evaluations_to_qd_best_20k": {
                    seed: _first_reaching(c, best) for seed, c in sorted(rand.items())
                },
                "rand_below_qd_at_100k_on_every_seed": all(c[-1][1] < worst for c in rand.values()),
            }
            qd = {
                seed: points
                for (s, m, seed, budget), points in curves.items()
                if s == scenario and m == method and budget == HORIZON
            }
            if qd:
                out[f"{scenario} {method}"].update(_direct(rand, qd))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--curves", type=Path, default=Path("benchmarks/results/curves.csv"))
    args = parser.parse_args()
    print(json.dumps({"benchmark": "long_horizon", "comparisons": long_horizon(args.curves)}))


if __name__ == "__main__":
    main()
