"""How much the heatmap's weight changes the map: rank correlations between the three.

Usage:
    placeit run mug-on-table --method cma_mae --budget 5000 --seed 0 --out out/mug-5k
    python benchmarks/heatmap_weights.py out/mug-5k

Computes the contact heatmap of the dataset's placements with each weight
(``robustness``, ``paper``, ``frequency``; ``placeit.datasets.analysis.heatmap``) and
prints one JSON object (one line): Spearman's rank correlation (scipy.stats.spearmanr) between the
per-vertex scores of each pair, over every vertex and over the vertices some placement
touches, and the largest score difference.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

from placeit.datasets.analysis import load_placements, read_metadata, scene_geometry
from placeit.datasets.analysis.heatmap import (
    DEFAULT_FITNESS_OFFSET,
    HEATMAP_WEIGHTS,
    contact_heatmap,
)


def compare(dataset: Path) -> dict:
    """The three maps of ``dataset`` and their pairwise rank correlations."""
    meta = read_metadata(dataset)
    offset = float(meta.get("search", {}).get("f_min", DEFAULT_FITNESS_OFFSET))
    scene = scene_geometry(dataset)
    placements = load_placements(dataset)
    maps = {
        w: contact_heatmap(placements, scene, weight=w, fitness_offset=offset)
        for w in HEATMAP_WEIGHTS
    }
    touched = maps["frequency"].contacts > 0
    pairs = {}
    for a, b in itertools.combinations(HEATMAP_WEIGHTS, 2):
        sa, sb = maps[a].score, maps[b].score
        pairs[f"{a}~{b}"] = {
            "spearman_all": _rho(sa, sb),
            "spearman_touched": _rho(sa[touched], sb[touched]),
            "max_abs_difference": float(np.max(np.abs(sa - sb))),
        }
    return {
        "benchmark": "heatmap_weights",
        "dataset": str(dataset),
        "placements": len(placements),
        "robust": int((placements.robust & placements.dr_ran).sum()),
        "vertices": len(maps["frequency"].vertices),
        "touched_vertices": int(touched.sum()),
        "fitness_offset": offset,
        "pairs": pairs,
    }


def _rho(a: np.ndarray, b: np.ndarray) -> float | None:
    """Spearman's ρ, or None when either side is constant (ρ is undefined)."""
    if len(a) < 2 or np.ptp(a) == 0 or np.ptp(b) == 0:
        return None
    rho = float(spearmanr(a, b).statistic)
    return None if math.isnan(rho) else rho


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset", type=Path, help="a dataset folder made with the DR filter")
    args = parser.parse_args(argv)
    print(json.dumps(compare(args.dataset)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
