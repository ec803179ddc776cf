"""Compare the search methods on the scenarios: coverage curves over evaluations.

Usage:
    python benchmarks/methods.py --budget 20000 --seeds 0 1 2 --jobs 2
    python benchmarks/methods.py --scenarios mug-on-table --methods cma_mae rand_sample \
        --variant alpha=0.01 --budget 20000 --seeds 0 1 2

Every run (scenario × method × seed × budget × parameters) is cached in
``benchmarks/cache/<config hash>.json`` as soon as it finishes, so a long comparison
can be completed over several invocations (``--max-seconds`` stops launching new runs).
Each invocation rewrites ``benchmarks/results/curves.csv`` and the figure
``benchmarks/results/coverage.png`` (one panel per scenario, coverage vs evaluations,
mean and min–max over seeds) from everything cached. The last line printed is one
JSON object: per scenario, each method's mean coverage at the budget and the ratio
of the best QD method to ``rand_sample``.
"""

from __future__ import annotations

import argparse
import csv
import functools
import hashlib
import json
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
CACHE = HERE / "cache"
RESULTS = HERE / "results"
QD = ("me_rand", "me_scs", "cma_mae", "contact_me_rand", "contact_me_scs", "contact_cma_mae")
CURVE_STEP = 500
CACHE_VERSION = 3


def _config(scenario: str, method: str, seed: int, budget: int, variant: dict[str, str]) -> dict:
    """A run's identity: only what changes its outcome (the optimiser's own parameters)."""
    from placeit.schemas.search import SearchParams, method_parts, params_for

    params = SearchParams(**variant) if variant else SearchParams()
    return {
        "scenario": scenario,
        "method": method,
        "seed": seed,
        "budget": budget,
        "search": params_for(method_parts(method)[0], params),
        **_scenario_identity(scenario),
        "cache_version": CACHE_VERSION,
    }


@functools.cache
def _scenario_identity(scenario: str) -> dict:
    """Today's definition of ``scenario`` as far as a run's outcome goes."""
    from placeit.engine.scenarios import builtin_scenario

    spec = builtin_scenario(scenario)
    return {
        "sim": _sim_identity(scenario, spec.sim.model_dump(mode="json")),
        "resolution": list(spec.measure_resolution),
        "release_height": spec.release_height,
    }


@functools.cache
def _support_is_convex(scenario: str) -> bool:
    from placeit.engine.scenarios import builtin_scenario
    from placeit.engine.scene import resolve_scenario

    return resolve_scenario(builtin_scenario(scenario)).support.is_convex


def _sim_identity(scenario: str, sim: dict) -> dict:
    """The simulation parameters that change a run of ``scenario``.

    A convex support is one convex shape whatever ``support_collision`` says, and
    ``support_max_faces`` only matters for a concave support simulated as triangles.
    """
    sim = dict(sim)
    if _support_is_convex(scenario):
        sim.pop("support_collision", None)
        sim.pop("support_max_faces", None)
    elif sim.get("support_collision") == "hulls":
        sim.pop("support_max_faces", None)
    return sim


def _upgraded(config: dict) -> dict:
    """An older config in today's form (same run, same outcome, current key).

    Version 1 keyed a run by every SearchParams field, so changing a default that the
    method does not read (e.g. CMA-MAE's alpha for rand_sample) would have orphaned
    the whole cache; version 2 keeps only the fields the method's optimiser reads.
    Version 3 adds ``sim.support_collision``: runs before it simulated concave
    supports as triangles (``"trimesh"``).
    """
    version = config.get("cache_version", 1)
    if version == CACHE_VERSION:
        return config
    upgraded = {k: v for k, v in config.items() if k != "variant"}
    if version < 2:
        from placeit.schemas.search import OPTIMIZER_PARAMS, method_parts

        read = OPTIMIZER_PARAMS[method_parts(config["method"])[0]]
        upgraded["search"] = {k: config["search"][k] for k in read}
    if version < 3:
        sim = {**config["sim"], "support_collision": "trimesh"}
        upgraded["sim"] = _sim_identity(config["scenario"], sim)
    upgraded["cache_version"] = CACHE_VERSION
    return upgraded


def _is_current(config: dict) -> bool:
    """Whether a cached run used today's scenario (simulation, measures, release box).

    Runs of an older scenario definition stay in the cache (they are evidence of the
    change) but are left out of the curves and the figure.
    """
    identity = _scenario_identity(config["scenario"])
    return all(config[k] == v for k, v in identity.items())


def _cache_file(cache: Path, config: dict) -> Path:
    """Where the run of this config is cached: named by a hash of the config."""
    key = hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()[:20]
    return cache / f"{key}.json"


def _label(config: dict) -> str:
    """The method's name, plus every parameter that differs from today's defaults."""
    from placeit.schemas.search import SearchParams, method_parts, params_for

    defaults = params_for(method_parts(config["method"])[0], SearchParams())
    changed = {k: v for k, v in config["search"].items() if defaults[k] != v}
    return config["method"] + "".join(f"@{k}={v}" for k, v in sorted(changed.items()))


def run_one(config: dict) -> dict:
    """One search; returns the curve sampled every CURVE_STEP evaluations."""
    from placeit.engine.drops import MEASURE_DIM
    from placeit.engine.evaluator import Evaluator
    from placeit.engine.qd import MeasurementArchive, make_optimizer
    from placeit.engine.scenarios import builtin_scenario
    from placeit.engine.search import run_search
    from placeit.engine.search_spaces import make_search_space, space_geometry
    from placeit.schemas.search import MethodName, SearchParams, method_parts

    spec = builtin_scenario(config["scenario"])
    optimizer_name, space_name = method_parts(MethodName(config["method"]))
    params = SearchParams(**config["search"])
    t0 = time.perf_counter()
    with Evaluator.from_spec(spec) as ev:
        space = make_search_space(space_name, space_geometry(ev))
        optimizer = make_optimizer(
            optimizer_name,
            space.genome_dim,
            MEASURE_DIM,
            spec.measure_resolution,
            params,
            np.random.SeedSequence(config["seed"]).spawn(2)[0],
        )
        archive = MeasurementArchive(spec.measure_resolution, MEASURE_DIM)
        outcome = run_search(optimizer, lambda g: ev.evaluate(g, space), archive, config["budget"])
    at = np.arange(CURVE_STEP, config["budget"] + 1, CURVE_STEP)
    points = outcome.curve.at(at)
    return {
        "config": config,
        "seconds": time.perf_counter() - t0,
        "evaluations": at.tolist(),
        **{k: np.asarray(v).tolist() for k, v in points.items() if k != "evaluations"},
    }


def _load_cached(cache: Path) -> list[dict]:
    """Every cached run, re-filed under its current key first if its config is older."""
    runs = []
    for path in sorted(cache.glob("*.json")):
        run = json.loads(path.read_text())
        config = _upgraded(run["config"])
        target = _cache_file(cache, config)
        if config is not run["config"] or target != path:
            run["config"] = config
            _write_atomically(target, run)
            if target != path:
                path.unlink()
        runs.append(run)
    return runs


def _write_atomically(path: Path, run: dict) -> None:
    tmp = path.with_name(f".{path.stem}.tmp")
    tmp.write_text(json.dumps(run))
    tmp.replace(path)


def _write_outputs(runs: list[dict], results: Path) -> dict:
    results.mkdir(parents=True, exist_ok=True)
    rows = []
    for run in runs:
        c = run["config"]
        label = _label(c)
        for i, ev in enumerate(run["evaluations"]):
            rows.append(
                {
                    "scenario": c["scenario"],
                    "method": label,
                    "seed": c["seed"],
                    "budget": c["budget"],
                    "evaluations": ev,
                    "coverage": run["coverage"][i],
                    "filled": run["filled"][i],
                    "qd_score": run["qd_score"][i],
                    "success_rate": run["success_rate"][i],
                }
            )
    rows.sort(key=lambda r: (r["scenario"], r["method"], r["budget"], r["seed"], r["evaluations"]))
    with (results / "curves.csv").open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]) if rows else ["scenario"])
        writer.writeheader()
        writer.writerows(rows)
    summary = _summarise(runs)
    _figure(runs, results / "coverage.png")
    (results / "summary.md").write_text(_markdown(summary), encoding="utf-8")
    return summary


def _markdown(summary: dict) -> str:
    """Mean coverage at the budget, method × scenario (seeds in brackets), as Markdown."""
    from placeit.schemas.search import MethodName

    scenarios = sorted(summary)
    labels = sorted(
        {m for s in scenarios for m in summary[s]["coverage_at_budget"]},
        key=lambda m: ([x.value for x in MethodName].index(m.split("@")[0]), m),
    )
    lines = ["| method | " + " | ".join(scenarios) + " |", "|---" * (len(scenarios) + 1) + "|"]
    for label in labels:
        cells = []
        for s in scenarios:
            value = summary[s]["coverage_at_budget"].get(label)
            best = summary[s]["best_qd"] == label
            cell = "" if value is None else f"{value:.4f} ({summary[s]['seeds'][label]})"
            cells.append(f"**{cell}**" if best and cell else cell)
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    for title, key in (
        ("best QD / rand_sample", "best_qd_over_rand"),
        ("best QD worst seed / rand_sample best seed", "best_qd_worst_seed_over_rand_best_seed"),
    ):
        ratios = [summary[s][key] for s in scenarios]
        lines.append(
            f"| {title} | " + " | ".join("" if r is None else f"{r:.2f}×" for r in ratios) + " |"
        )
    reach = [summary[s]["best_qd_evaluations_to_rand_at_budget"] for s in scenarios]
    lines.append(
        "| evaluations the best QD method needs for rand_sample's coverage at the budget | "
        + " | ".join("—" if r is None else f"{r:,}" for r in reach)
        + " |"
    )
    variant_labels = sorted({v for s in scenarios for v in summary[s]["variants"]})
    if variant_labels:
        lines += [
            "",
            "Variants against their default-parameter method (mean ratio over "
            "the seeds both have; seeds in brackets):",
            "",
        ]
        lines.append("| variant | " + " | ".join(scenarios) + " |")
        lines.append("|---" * (len(scenarios) + 1) + "|")
        for label in variant_labels:
            cells = []
            for s in scenarios:
                v = summary[s]["variants"].get(label)
                cells.append(
                    "" if v is None else f"{v['mean_ratio_to_default']:.3f} ({len(v['seeds'])})"
                )
            lines.append(f"| {label} / {label.split('@')[0]} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _summarise(runs: list[dict]) -> dict:
    """Per scenario: coverage at the budget by method (mean, spread, seeds), best QD
    method and its ratio to ``rand_sample`` (of the means, and conservatively: its worst
    seed over random's best; and the evaluations its seed-mean curve needs to reach
    random's coverage at the budget), and each variant against its default-parameter
    method on the seeds both have."""
    groups = _group_runs(runs)
    final: dict[str, dict[str, dict[int, float]]] = {}
    for (scenario, label), members in groups.items():
        final.setdefault(scenario, {})[label] = {
            m["config"]["seed"]: m["coverage"][-1] for m in members
        }
    out: dict[str, dict] = {}
    for scenario, methods in sorted(final.items()):
        means = {m: float(np.mean(list(v.values()))) for m, v in methods.items()}
        qd = {m: v for m, v in means.items() if m in QD}  # default parameters only
        best = max(qd, key=qd.get) if qd else None
        rand = methods.get("rand_sample")
        variants = {}
        for label, by_seed in sorted(methods.items()):
            base = methods.get(label.split("@")[0]) if "@" in label else None
            common = sorted(set(by_seed) & set(base or {}))
            if base and common:
                ratios = [by_seed[k] / base[k] for k in common if base[k] > 0]
                variants[label] = {
                    "seeds": common,
                    "mean_ratio_to_default": round(float(np.mean(ratios)), 3),
                }
        out[scenario] = {
            "coverage_at_budget": {m: round(v, 5) for m, v in sorted(means.items())},
            "coverage_min_max": {
                m: [round(min(v.values()), 5), round(max(v.values()), 5)]
                for m, v in sorted(methods.items())
            },
            "seeds": {m: len(v) for m, v in methods.items()},
            "best_qd": best,
            "best_qd_over_rand": round(qd[best] / means["rand_sample"], 3)
            if best and rand
            else None,
            "best_qd_worst_seed_over_rand_best_seed": round(
                min(methods[best].values()) / max(rand.values()), 3
            )
            if best and rand
            else None,
            "best_qd_evaluations_to_rand_at_budget": _evaluations_to_reach(
                groups[(scenario, best)], means["rand_sample"]
            )
            if best and rand
            else None,
            "variants": variants,
        }
    return out


def _evaluations_to_reach(members: list[dict], coverage: float) -> int | None:
    """First evaluation count (a multiple of CURVE_STEP) at which the seed-mean
    coverage curve of ``members`` reaches ``coverage``; None if it never does."""
    x, y = _coverage_curves(members)
    reached = np.flatnonzero(y.mean(axis=0) >= coverage)
    return int(x[reached[0]]) if len(reached) else None


def _group_runs(runs: list[dict]) -> dict[tuple[str, str], list[dict]]:
    """The runs by (scenario, method label), one member per seed."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for run in runs:
        c = run["config"]
        groups.setdefault((c["scenario"], _label(c)), []).append(run)
    return groups


def _coverage_curves(members: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    """(n,) evaluation counts and (seeds, n) coverages, cut to the shortest curve."""
    n = min(len(m["coverage"]) for m in members)
    x = np.asarray(members[0]["evaluations"][:n])
    return x, np.array([m["coverage"][:n] for m in members])


def _figure(runs: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenarios = sorted({r["config"]["scenario"] for r in runs})
    if not scenarios:
        return
    cols = 3
    rows = (len(scenarios) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(5 * cols, 3.6 * rows), squeeze=False)
    groups = _group_runs(runs)
    colours = plt.get_cmap("tab20")
    labels = sorted({m for _, m in groups})
    for ax, scenario in zip(axes.flat, scenarios, strict=False):
        for k, label in enumerate(labels):
            members = groups.get((scenario, label))
            if not members:
                continue
            x, y = _coverage_curves(members)
            style = "-" if label.split("@")[0] in QD else "--"
            ax.plot(x, y.mean(axis=0), style, color=colours(k), label=label)
            ax.fill_between(x, y.min(axis=0), y.max(axis=0), color=colours(k), alpha=0.15)
        seeds = {len(m) for (sc, _), m in groups.items() if sc == scenario}
        ax.set_title(f"{scenario} ({'/'.join(map(str, sorted(seeds)))} seeds)")
        ax.set_xlabel("evaluations")
        ax.set_ylabel("coverage cvg(Φˢ)")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(scenarios) :]:
        ax.axis("off")
    legend: dict[str, object] = {}  # every method of any panel, once
    for ax in axes.flat:
        for handle, name in zip(*ax.get_legend_handles_labels(), strict=True):
            legend.setdefault(name, handle)
    names = sorted(legend, key=labels.index)
    fig.legend([legend[n] for n in names], names, loc="lower center", ncol=6, fontsize=8)
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    from placeit.engine.scenarios import builtin_scenario_names
    from placeit.schemas.search import MethodName

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="*", default=builtin_scenario_names())
    parser.add_argument("--methods", nargs="*", default=[m.value for m in MethodName])
    parser.add_argument("--seeds", nargs="*", type=int, default=[0, 1, 2])
    parser.add_argument("--budget", type=int, default=20_000)
    parser.add_argument("--variant", nargs="*", default=[], help="search overrides, k=v")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--max-seconds", type=float, default=float("inf"))
    parser.add_argument(
        "--reverse",
        action="store_true",
        help="work the to-do list from its end, so that a second invocation "
        "over the same runs meets the first in the middle",
    )
    parser.add_argument("--cache", type=Path, default=CACHE)
    parser.add_argument("--results", type=Path, default=RESULTS)
    args = parser.parse_args()
    if args.budget < CURVE_STEP or args.budget % CURVE_STEP:
        parser.error(
            f"--budget must be a positive multiple of {CURVE_STEP} (the curves are "
            f"sampled every {CURVE_STEP} evaluations), got {args.budget}"
        )
    cache, results = args.cache, args.results
    variant = dict(item.split("=", 1) for item in args.variant)

    cache.mkdir(parents=True, exist_ok=True)
    _load_cached(cache)  # re-files runs cached under an older key scheme
    todo = []
    for seed in args.seeds:  # seed-major: a first full picture comes early
        for method in args.methods:
            for scenario in args.scenarios:
                config = _config(scenario, method, seed, args.budget, variant)
                if not _cache_file(cache, config).exists():
                    todo.append(config)
    if args.reverse:
        todo.reverse()
    print(f"{len(todo)} runs to do", flush=True)
    start = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        pending = {}
        queue = list(todo)
        while queue or pending:
            while queue and len(pending) < args.jobs:
                if time.perf_counter() - start > args.max_seconds:
                    queue.clear()
                    break
                config = queue.pop(0)
                if _cache_file(cache, config).exists():
                    continue  # another invocation finished it meanwhile
                pending[pool.submit(run_one, config)] = config
            if not pending:
                break
            done = next(as_completed(pending))
            config = pending.pop(done)
            result = done.result()
            _write_atomically(_cache_file(cache, config), result)
            print(
                f"{config['scenario']} {_label(config)} "
                f"seed {config['seed']}: coverage {result['coverage'][-1]:.5f} "
                f"in {result['seconds']:.0f} s",
                flush=True,
            )
    runs = _load_cached(cache)
    current = [r for r in runs if _is_current(r["config"])]
    summary = _write_outputs(current, results)
    summary["superseded_runs_in_cache"] = len(runs) - len(current)
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
