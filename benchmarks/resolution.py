"""Coverage on coarser grids: the cached runs of ``benchmarks/methods.py`` re-binned.

Usage:
    python benchmarks/resolution.py --cache /tmp/res/cache --resolutions 6 5 4 3
    python benchmarks/resolution.py --scenarios peg-in-hole stack-bowl --budgets 100000

Is the descriptor's resolution (6⁶ cells for the built-in scenarios) why a method leads
random sampling? Each run is scored again on a grid of ``r`` cells per measure
dimension over the same measures, without simulating anything:

- a run made with ``methods.py --store-measures`` holds the measures of every success,
  so it is re-binned at any ``r``, along its whole curve (pyribs' binning, the
  measurement archive's own :class:`MeasureGrid`; the re-binned curve counts the cells
  filled by exactly the first ``e`` evaluations, where the run's own curve is read at
  the last batch boundary before ``e``: at the run's own resolution the two agree at the
  budget and the run's is never above, which is checked and reported as
  ``native_matches``);
- a run that holds only its filled cells (``cells``) is coarsened exactly where ``r``
  divides its resolution (6 → 3, 2): a fine cell lies in one coarse cell, so the coarse
  cells filled are the images of the fine ones. (pyribs adds ε = 10⁻⁶ before flooring;
  the image of a fine cell can differ from binning the measure directly only for a
  measure less than ε/2 of a coarse cell width below a coarse boundary.) Only the final
  cells are stored, so these give one point, at the run's budget.

Per scenario, budget and resolution: every method's mean filled cells over its seeds
and its ratio to ``--reference``'s mean (default ``rand_sample``). Markdown tables go
to stdout; the last line printed is one JSON object with all of it.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import methods  # the sibling benchmark whose cache this reads (benchmarks/ on sys.path)
import numpy as np

HERE = Path(__file__).resolve().parent


FRACTIONS = methods.CURVE_FRACTIONS  # where a re-binned curve is read, of the budget


def filled_along(
    eval_index: np.ndarray, measures: np.ndarray, resolution: int, at: np.ndarray
) -> np.ndarray:
    """Filled cells of a grid of ``resolution`` cells per dimension after ``at`` evaluations.

    Args:
        eval_index: (k,) int evaluation index (ask order, from 0) of each success.
        measures: (k, m) measures of those successes, in [-1, 1] (outside: edge cells).
        resolution: cells per measure dimension (≥ 1).
        at: (p,) evaluation counts.

    Returns:
        (p,) int64: the cells holding a success among the first ``at[i]`` evaluations.
    """
    from placeit.engine.qd.measurement import MeasureGrid, resolve_resolution

    index = np.asarray(eval_index, dtype=np.int64)
    values = np.asarray(measures, dtype=np.float64)
    if values.ndim != 2 or len(values) != len(index):
        raise ValueError(f"measures {values.shape} do not match {len(index)} evaluation indices")
    grid = MeasureGrid(resolve_resolution(resolution, values.shape[1]))
    cells = grid.cell_of(values)
    order = np.argsort(index, kind="stable")
    _, first = np.unique(cells[order], return_index=True)
    first_eval = np.sort(index[order][first])  # when each cell was first filled
    return np.searchsorted(first_eval, np.asarray(at, dtype=np.int64), side="left").astype(np.int64)


def coarsened(cells: np.ndarray, dims: tuple[int, ...], factor: int) -> np.ndarray:
    """The cells of a grid ``factor`` times coarser that hold the given fine cells.

    Args:
        cells: (k,) flat cell indices of the grid ``dims`` (pyribs' C order).
        dims: cells per dimension of the fine grid; each divisible by ``factor``.
        factor: fine cells per coarse cell along each dimension (≥ 1).

    Returns:
        (j,) sorted unique flat indices of the coarse grid ``dims // factor``.
    """
    if factor < 1 or any(d % factor for d in dims):
        raise ValueError(f"factor {factor} does not divide the resolution {dims}")
    multi = np.unravel_index(np.asarray(cells, dtype=np.int64), dims)
    coarse = tuple(d // factor for d in dims)
    return np.unique(np.ravel_multi_index(tuple(m // factor for m in multi), coarse))


def _current_runs(cache: Path) -> list[dict]:
    """Every run of ``cache`` made with today's scenario, under today's config (read only)."""
    runs = []
    for path in sorted(cache.glob("*.json")):
        run = json.loads(path.read_text())
        run["config"] = methods._upgraded(run["config"])
        if methods._is_current(run["config"]):
            run["role"] = "reach" if path.name.endswith(".reach.json") else "run"
            runs.append(run)
    return runs


def _pick(runs: list[dict]) -> dict[tuple[str, str, int, int], dict]:
    """Per (column, label, budget, seed) one run (``methods._run_key``; the column is the
    scenario, with the engine when not Bullet): one with measures, else with cells."""
    best: dict[tuple[str, str, int, int], dict] = {}
    rank = {"measures": 0, "cells": 1}
    for run in runs:
        kind = "measures" if "measures" in run else "cells" if "cells" in run else None
        if kind is None:
            continue
        key = methods._run_key(run["config"])
        if key not in best or rank[kind] < rank[best[key]["kind"]]:
            best[key] = {"kind": kind, "run": run}
    return best


def _rescore(entry: dict, resolutions: list[int]) -> dict[int, dict]:
    """Filled cells of one run at each resolution it can be scored at."""
    run, config = entry["run"], entry["run"]["config"]
    dims = tuple(config["resolution"])
    budget = config["budget"]
    out: dict[int, dict] = {}
    if entry["kind"] == "measures":
        index, values = methods.decode_measures(run["measures"])
        at = np.asarray(run["evaluations"], dtype=np.int64)
        marks = np.asarray([round(f * budget) for f in FRACTIONS], dtype=np.int64)
        for r in resolutions:
            curve = filled_along(index, values, r, at)
            point = {
                "filled": int(curve[-1]),
                "cells": r ** len(dims),
                "along": dict(
                    zip(marks.tolist(), filled_along(index, values, r, marks).tolist(), strict=True)
                ),
            }
            if dims == (r,) * len(dims):
                # the run's curve is read at the last batch boundary (it lags the exact
                # count within a batch); at the budget both are exact
                stored = np.asarray(run["filled"], dtype=np.int64)
                point["native_matches"] = bool(curve[-1] == stored[-1] and np.all(stored <= curve))
            out[r] = point
        return out
    fine = methods.decode_cells(run["cells"])
    for r in resolutions:
        if all(d % r == 0 for d in dims) and len(set(dims)) == 1:
            out[r] = {
                "filled": len(coarsened(fine, dims, dims[0] // r)),
                "cells": r ** len(dims),
            }
    return out


def resolution_table(
    cache: Path,
    resolutions: list[int],
    *,
    scenarios: list[str] | None = None,
    budgets: list[int] | None = None,
    reference: str = "rand_sample",
) -> dict:
    """The comparison of the module docstring over the runs of ``cache``."""
    picked = _pick(_current_runs(cache))
    groups: dict[tuple[str, int], dict[str, dict[int, dict]]] = {}
    for (scenario, label, budget, seed), entry in sorted(picked.items()):
        if (scenarios and scenario not in scenarios) or (budgets and budget not in budgets):
            continue
        scores = _rescore(entry, resolutions)
        methods_here = groups.setdefault((scenario, budget), {})
        methods_here.setdefault(label, {})[seed] = {"kind": entry["kind"], "scores": scores}
    out: dict[str, dict] = {}
    for (scenario, budget), by_method in groups.items():
        table: dict[str, dict] = {}
        ref = by_method.get(reference, {})
        for label, seeds in sorted(by_method.items(), key=lambda kv: methods._method_order(kv[0])):
            row: dict[str, dict] = {}
            for r in resolutions:
                mine = [s["scores"][r]["filled"] for s in seeds.values() if r in s["scores"]]
                theirs = [s["scores"][r]["filled"] for s in ref.values() if r in s["scores"]]
                if not mine:
                    continue
                mean = sum(mine) / len(mine)
                cells = next(s["scores"][r]["cells"] for s in seeds.values() if r in s["scores"])
                cell = {
                    "seeds": sorted(k for k, s in seeds.items() if r in s["scores"]),
                    "filled": mine,
                    "coverage": round(mean / cells, 5),
                    "ratio_to_reference": _ratio(mine, theirs),
                }
                along = [s["scores"][r].get("along") for s in seeds.values() if r in s["scores"]]
                ref_along = [s["scores"][r].get("along") for s in ref.values() if r in s["scores"]]
                if all(along) and ref_along and all(ref_along):
                    cell["ratio_along"] = {
                        str(e): _ratio([a[e] for a in along], [a[e] for a in ref_along])
                        for e in along[0]
                    }
                native = [
                    s["scores"][r]["native_matches"]
                    for s in seeds.values()
                    if "native_matches" in s["scores"].get(r, {})
                ]
                if native:
                    cell["native_matches"] = all(native)
                row[str(r)] = cell
            table[label] = row
        out.setdefault(scenario, {})[str(budget)] = table
    return out


def _ratio(mine: list[int], theirs: list[int]) -> float | None:
    """Mean of ``mine`` over mean of ``theirs`` (None when ``theirs`` is empty or zero)."""
    if not theirs or not sum(theirs):
        return None
    return round((sum(mine) / len(mine)) / (sum(theirs) / len(theirs)), 3)


def _markdown(table: dict, resolutions: list[int], reference: str) -> str:
    lines = []
    for scenario, by_budget in sorted(table.items()):
        for budget, rows in sorted(by_budget.items(), key=lambda kv: int(kv[0])):
            head = [f"{r}⁶ ({r**6:,} cells)" for r in resolutions]
            lines += [
                f"### {scenario}, {int(budget):,} evaluations "
                f"(mean filled cells; × {reference}'s mean)",
                "",
                "| method | " + " | ".join(head) + " |",
                "|---|" + "---|" * len(resolutions),
            ]
            for label, row in rows.items():
                cells = []
                for r in resolutions:
                    c = row.get(str(r))
                    if c is None:
                        cells.append("—")
                        continue
                    mean = sum(c["filled"]) / len(c["filled"])
                    ratio = c["ratio_to_reference"]
                    cells.append(
                        f"{mean:,.0f} ({len(c['seeds'])})"
                        + ("" if ratio is None else f", {ratio:.2f}×")
                    )
                lines.append(f"| {label} | " + " | ".join(cells) + " |")
            lines.append("")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cache", type=Path, default=HERE / "cache")
    parser.add_argument("--resolutions", nargs="*", type=int, default=[6, 5, 4, 3, 2])
    parser.add_argument("--scenarios", nargs="*", default=None)
    parser.add_argument("--budgets", nargs="*", type=int, default=None)
    parser.add_argument("--reference", default="rand_sample")
    args = parser.parse_args()
    if any(r < 1 for r in args.resolutions):
        parser.error(f"--resolutions must be positive, got {args.resolutions}")
    if not args.resolutions:
        parser.error("give at least one resolution")
    table = resolution_table(
        args.cache,
        args.resolutions,
        scenarios=args.scenarios,
        budgets=args.budgets,
        reference=args.reference,
    )
    print(_markdown(table, args.resolutions, args.reference))
    print(
        json.dumps(
            {"resolutions": args.resolutions, "reference": args.reference, "scenarios": table}
        )
    )


if __name__ == "__main__":
    main()
