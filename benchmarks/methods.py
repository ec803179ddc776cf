"""Compare the search methods on the scenarios: coverage curves over evaluations.

Usage:
    python benchmarks/methods.py --budget 20000 --seeds 0 1 2 --jobs 2
    python benchmarks/methods.py --scenarios mug-on-table --methods cma_mae rand_sample \
        --variant alpha=0.01 --budget 20000 --seeds 0 1 2
    python benchmarks/methods.py --scenarios stack-bowl peg-in-hole mug-on-table \
        --methods rand_sample me_scs cma_mae face_alignment --budget 100000 --order cheap
    python benchmarks/methods.py --scenarios banana-on-table --methods rand_sample cma_mae \
        --budget 100000 --engine mujoco --dr-max 0   # search in MuJoCo, no DR test
    python benchmarks/methods.py --reach --seeds 0 --budget 20000   # reachable-set runs
    python benchmarks/methods.py --methods                          # rebuild outputs only

Every run (scenario × method × seed × budget × parameters) is cached in
``benchmarks/cache/<config hash>.json`` as soon as it finishes, so a long comparison
can be completed over several invocations. A run records its config, its search
seconds and its curves (coverage, filled cells, QD-score, success rate every
CURVE_STEP evaluations); since cache version 4 also the set of filled cells of the
measurement archive (``cells``) and the DR test of the optimiser's successful elites
(``dr``: DR parameters, elites, tested, robust, survival rate, seconds). Older runs
are as valid as before; they only lack ``cells`` and ``dr``. With ``--store-measures``
a run also records the 6-D measures of every successful evaluation and its evaluation
index (``measures``, float64, compressed), so that ``benchmarks/resolution.py`` can
re-bin it on another grid; without it the record is as before.

Long runs checkpoint into ``<cache>/partial/`` (not committed) every
``--checkpoint-every`` evaluations and when ``--max-seconds`` is up, and resume from
there in the next invocation. ``--reach`` makes sure every scenario outside the
100k set has a few runs with cells (REACH_SET); where such a config is cached without
cells, the new run is filed beside it as ``<config hash>.reach.json`` (a second run of
the same config: it feeds the reachable-set estimate and the DR table, never the
curves, which keep the first run).

Each invocation rewrites, from everything cached: ``results/curves.csv``;
``results/runs.csv`` (one row per run, final values); ``results/coverage.png`` (the
20 000-evaluation runs: one panel per scenario, mean and min–max over seeds) and one
``coverage-<budget in k>k.png`` per other budget (with a row of ratios to rand_sample);
``results/summary.md`` (per budget: coverage, reachable coverage, QD-score, elite
pose variance, DR survival, robust coverage, ratios along the curve; then the
reachable-set estimate). The last line printed is one JSON object with all of it.
Runs of another engine (``--engine mujoco``: search and DR test in MuJoCo) get panels
and table columns of their own (``banana-on-table (MuJoCo)``); their labels in the CSVs
end in ``@engine=mujoco``.
"""

from __future__ import annotations

import argparse
import base64
import contextlib
import csv
import functools
import hashlib
import json
import math
import os
import pickle
import time
import zlib
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import fields
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from placeit.engine.search import SearchOutcome
    from placeit.engine.stability import Perturbations, StabilityResults
    from placeit.schemas.scenario import DRParams

HERE = Path(__file__).resolve().parent
CACHE = HERE / "cache"
RESULTS = HERE / "results"
QD = ("me_rand", "me_scs", "cma_mae", "contact_me_rand", "contact_me_scs", "contact_cma_mae")
CURVE_STEP = 500
CACHE_VERSION = 4
FIGURE_BUDGET = 20_000  # the budget drawn in coverage.png; others get coverage-<budget>.png
CELLS_ENCODING = "bitset/packbits-little/zlib/base64"
MEASURES_ENCODING = "float64-le+int64-le/zlib/base64"
REACH_ROLE = "reach"
#: Scenario fields that are a run's choice, not the scenario's definition: a run that
#: differs from today's default there is current, and its label says so
#: (``cma_mae@engine=mujoco``).
RUN_CHOICES = {("sim", "engine")}
ENGINES = ("bullet", "mujoco")
ENGINE_NAMES = {"bullet": "Bullet", "mujoco": "MuJoCo"}
CURVE_FRACTIONS = (0.1, 0.2, 0.4, 0.6, 0.8, 1.0)  # where the ratio tables read the curves

#: Fields added to a config section after runs had been cached, with the value every
#: earlier run used. A cached config that lacks a field today's identity has gets it
#: from here, so a new switch whose default keeps the old behaviour does not orphan
#: the cache (if the default changes, the filled-in value differs from today's and the
#: runs are superseded, as they should be). A missing field that is not listed leaves
#: the run superseded (reported in the JSON as ``superseded_because``).
LEGACY_FIELDS: dict[str, dict[str, object]] = {
    # issue 14: eq. 2's window (before it: the last step); issue 19: the engine (Bullet)
    "sim": {"contact_window": "last", "engine": "bullet"},
    "search": {},
    "dr": {"perturbation": "kick"},  # issue 14: before it, a velocity kick
    # issue 14: before the switch the contact prior's orientation was free (the axis is
    # only read by "cone")
    "space": {"contact_orientation": "free", "contact_axis": [0.0, 0.0, 1.0]},
}

#: The SearchParams fields each search space reads (the optimisers' are
#: ``OPTIMIZER_PARAMS``); a run's config holds them under ``space`` when its method's
#: space reads any — those of ``DEFAULT_OMITTED`` (issue 30: ``face_support``,
#: ``pca_offset``) only when not at their default, so the runs cached before the
#: switches keep their keys.
SPACE_PARAMS: dict[str, tuple[str, ...]] = {
    "contact": ("contact_orientation", "contact_axis"),
    "face_alignment": ("face_support",),
    "pca_alignment": ("pca_offset",),
}

#: Reachable-set runs for the scenarios outside the 100k set: per scenario the best
#: QD method at 20 000 evaluations (RESULTS §3b), rand_sample (uniform in the naive
#: space, the least biased sampler), and the best method when it is not a QD one.
REACH_SET: dict[str, tuple[str, ...]] = {
    "banana-on-table": ("contact_cma_mae", "rand_sample"),
    "bowl-on-plate": ("cma_mae", "rand_sample"),
    "hanging-mug": ("cma_mae", "rand_sample"),
    "power-drill-on-table": ("contact_cma_mae", "rand_sample"),
    "screwdriver-on-support": ("me_scs", "rand_sample", "face_alignment"),
    "spoon-in-mug": ("cma_mae", "rand_sample"),
}


# -- run identity ----------------------------------------------------------------------


def _config(
    scenario: str,
    method: str,
    seed: int,
    budget: int,
    variant: dict[str, str],
    engine: str = "bullet",
) -> dict:
    """A run's identity: only what changes its outcome (the optimiser's own parameters,
    and the physics engine of the search and its DR test, ``sim.engine``)."""
    from placeit.schemas.search import DEFAULT_OMITTED, SearchParams, method_parts, params_for

    params = SearchParams(**variant) if variant else SearchParams()
    optimizer, space = method_parts(method)
    identity = _scenario_identity(scenario)
    config = {
        "scenario": scenario,
        "method": method,
        "seed": seed,
        "budget": budget,
        "search": params_for(optimizer, params),
        **identity,
        "sim": {**identity["sim"], "engine": engine},
        "cache_version": CACHE_VERSION,
    }
    read = [f for f in SPACE_PARAMS.get(space.value, ()) if f in SearchParams.model_fields]
    space_values = {
        f: _json_value(getattr(params, f))
        for f in read
        if f not in DEFAULT_OMITTED or getattr(params, f) != SearchParams.model_fields[f].default
    }
    if space_values:
        config["space"] = space_values
    return config


def _json_value(value: object) -> object:
    """A SearchParams value as its JSON dump has it (tuples as lists)."""
    return list(value) if isinstance(value, tuple) else value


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
def _dr_identity(scenario: str) -> str:
    """Today's default DR parameters of ``scenario`` (JSON, sorted keys)."""
    from placeit.engine.scenarios import builtin_scenario

    return json.dumps(builtin_scenario(scenario).dr.model_dump(mode="json"), sort_keys=True)


@functools.cache
def _cell_count(scenario: str) -> int:
    """Cells of the scenario's measurement archive (6⁶ for the built-ins)."""
    return math.prod(_scenario_identity(scenario)["resolution"])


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
    supports as triangles (``"trimesh"``). Version 4 changes no field of the config:
    its runs also record the filled cells and the DR test (``cells``, ``dr``), which
    older runs lack. Then :data:`LEGACY_FIELDS` fills in fields added since.
    """
    version = config.get("cache_version", 1)
    upgraded = {k: v for k, v in config.items() if k != "variant"}
    if version < 2:
        from placeit.schemas.search import OPTIMIZER_PARAMS, method_parts

        read = OPTIMIZER_PARAMS[method_parts(config["method"])[0]]
        upgraded["search"] = {k: config["search"][k] for k in read}
    if version < 3:
        sim = {**config["sim"], "support_collision": "trimesh"}
        upgraded["sim"] = _sim_identity(config["scenario"], sim)
    upgraded["cache_version"] = CACHE_VERSION
    today = _config(config["scenario"], config["method"], 0, 1, {})
    for section in ("sim", "search", "space"):
        if section not in today:
            continue
        ours = upgraded.get(section, {})
        missing = {
            k: v for k, v in LEGACY_FIELDS[section].items() if k in today[section] and k not in ours
        }
        if missing:
            upgraded[section] = {**ours, **missing}
    return upgraded


def _superseded_because(config: dict) -> list[str]:
    """The fields in which a cached run's scenario differs from today's (empty: current).

    Runs of an older scenario definition stay in the cache (they are evidence of the
    change) but are left out of the curves, the tables and the figures.
    """
    identity = _scenario_identity(config["scenario"])
    differ = []
    for key, value in identity.items():
        if isinstance(value, dict):
            ours = config.get(key, {})
            differ += [
                f"{key}.{k}"
                for k in sorted(set(value) | set(ours))
                if value.get(k) != ours.get(k) and (key, k) not in RUN_CHOICES
            ]
        elif config.get(key) != value:
            differ.append(key)
    return differ


def _engine(config: dict) -> str:
    """The physics engine a run searched and DR-tested in (runs before it: Bullet)."""
    return config.get("sim", {}).get("engine", "bullet")


def _is_current(config: dict) -> bool:
    """Whether a cached run used today's scenario (simulation, measures, release box)."""
    return not _superseded_because(config)


def _config_key(config: dict) -> str:
    return hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()[:20]


def _cache_file(cache: Path, config: dict, role: str = "run") -> Path:
    """Where the run of this config is cached: named by a hash of the config.

    ``role="reach"`` is the second run of a config whose first run has no cells.
    """
    key = _config_key(config)
    return cache / (f"{key}.json" if role == "run" else f"{key}.{role}.json")


def _label(config: dict) -> str:
    """The method's name, plus every parameter that differs from today's defaults."""
    from placeit.schemas.search import SearchParams, method_parts, params_for

    defaults = {
        **params_for(method_parts(config["method"])[0], SearchParams()),
        **{f: _json_value(getattr(SearchParams(), f)) for f in SearchParams.model_fields},
    }
    ours = {**config["search"], **config.get("space", {})}
    changed = {k: v for k, v in ours.items() if k in defaults and defaults[k] != v}
    engine = _engine(config)
    return (
        config["method"]
        + "".join(f"@{k}={_short(v)}" for k, v in sorted(changed.items()))
        + ("" if engine == "bullet" else f"@engine={engine}")
    )


def _without_engine(label: str) -> str:
    """A label without its engine part (the figures name the engine per panel)."""
    return "@".join(part for part in label.split("@") if not part.startswith("engine="))


def _short(value: object) -> str:
    """A parameter value as a label shows it (lists without spaces)."""
    if isinstance(value, list | tuple):
        return "(" + ",".join(f"{v:g}" if isinstance(v, float) else str(v) for v in value) + ")"
    return str(value)


# -- filled cells ------------------------------------------------------------------------


def encode_cells(cells: np.ndarray, total: int) -> dict:
    """A set of cell indices as a compressed bitset (about 1–8 kB for 6⁶ cells).

    Args:
        cells: (k,) int cell indices in ``[0, total)``.
        total: number of cells of the archive.
    """
    mask = np.zeros(total, dtype=bool)
    mask[np.asarray(cells, dtype=np.int64)] = True
    packed = np.packbits(mask, bitorder="little").tobytes()
    return {
        "encoding": CELLS_ENCODING,
        "total": int(total),
        "filled": int(mask.sum()),
        "data": base64.b64encode(zlib.compress(packed, 9)).decode("ascii"),
    }


def decode_cells(record: dict) -> np.ndarray:
    """(k,) sorted int64 cell indices of a record written by :func:`encode_cells`."""
    if record.get("encoding") != CELLS_ENCODING:
        raise ValueError(f"unknown cell encoding {record.get('encoding')!r}")
    raw = np.frombuffer(zlib.decompress(base64.b64decode(record["data"])), dtype=np.uint8)
    mask = np.unpackbits(raw, count=record["total"], bitorder="little").astype(bool)
    cells = np.flatnonzero(mask).astype(np.int64)
    if len(cells) != record["filled"]:
        raise ValueError(f"cell record holds {len(cells)} cells, says {record['filled']}")
    return cells


def encode_measures(eval_index: np.ndarray, measures: np.ndarray) -> dict:
    """The measures of a run's successes, losslessly compressed.

    Args:
        eval_index: (k,) int evaluation index (ask order, from 0) of each success.
        measures: (k, m) float measures of those evaluations, each in [-1, 1].
    """
    index = np.ascontiguousarray(eval_index, dtype="<i8")
    values = np.ascontiguousarray(measures, dtype="<f8")
    if values.ndim != 2 or len(values) != len(index):
        raise ValueError(f"measures {values.shape} do not match {len(index)} evaluation indices")

    def pack(array: np.ndarray) -> str:
        return base64.b64encode(zlib.compress(array.tobytes(), 6)).decode("ascii")

    return {
        "encoding": MEASURES_ENCODING,
        "rows": len(index),
        "dims": int(values.shape[1]),
        "eval_index": pack(index),
        "values": pack(values),
    }


def decode_measures(record: dict) -> tuple[np.ndarray, np.ndarray]:
    """``(eval_index (k,) int64, measures (k, m) float64)`` of :func:`encode_measures`."""
    if record.get("encoding") != MEASURES_ENCODING:
        raise ValueError(f"unknown measures encoding {record.get('encoding')!r}")

    def unpack(text: str, dtype: str) -> np.ndarray:
        return np.frombuffer(zlib.decompress(base64.b64decode(text)), dtype=dtype)

    index = unpack(record["eval_index"], "<i8").astype(np.int64)
    values = unpack(record["values"], "<f8").reshape(-1, record["dims"]).astype(np.float64)
    if len(index) != record["rows"] or len(values) != record["rows"]:
        raise ValueError(f"measures record holds {len(index)} rows, says {record['rows']}")
    return index, values


# -- one run -----------------------------------------------------------------------------


def _seeds(seed: int) -> list[np.random.SeedSequence]:
    """The run's seed children: [0] the optimiser, [1] the DR perturbations (the
    service's rule, ``SeedSequence(seed).spawn(2)``), [2] which elites a capped DR
    test picks."""
    return np.random.SeedSequence(seed).spawn(3)


def run_one(
    config: dict,
    *,
    checkpoint: Path | None = None,
    deadline: float = math.inf,
    checkpoint_every: int = 10_000,
    dr_max: int | None = None,
    processes: int = 1,
    store_measures: bool = False,
) -> dict:
    """One search and its DR test, resumable from ``checkpoint``.

    Args:
        config: from :func:`_config`.
        checkpoint: where the search is checkpointed (resumed from if it holds this
            config); removed when the run is done.
        deadline: ``time.time()`` after which the search checkpoints and stops.
        checkpoint_every: evaluations between checkpoints.
        dr_max: DR-test at most this many elites (a random subset); None: all, 0: no DR.
        processes: evaluation processes (> 1: the engine's process pool, which splits
            each batch bit-exactly: the same run, on more cores).
        store_measures: also record the measures of every successful evaluation
            (``measures``, see :func:`encode_measures`).

    Returns:
        ``{"status": "done", "run": record}`` (the cache entry) or
        ``{"status": "paused", "evaluations": n, "seconds": s}``.
    """
    from placeit.engine.drops import MEASURE_DIM
    from placeit.engine.evaluator import open_evaluator
    from placeit.engine.qd import MeasurementArchive, make_optimizer
    from placeit.engine.scenarios import builtin_scenario
    from placeit.engine.scene import resolve_scenario
    from placeit.engine.search import Search
    from placeit.engine.search_spaces import make_search_space, space_geometry
    from placeit.schemas.search import MethodName, SearchParams, method_parts
    from placeit.workers.local import PoolBackend

    spec = builtin_scenario(config["scenario"])
    engine = _engine(config)
    if engine != spec.sim.engine:
        spec = spec.model_copy(update={"sim": spec.sim.model_copy(update={"engine": engine})})
    optimizer_name, space_name = method_parts(MethodName(config["method"]))
    t0 = time.perf_counter()
    before, segments, search = 0.0, 1, None
    if checkpoint is not None and checkpoint.exists():
        saved = pickle.loads(checkpoint.read_bytes())  # our own file
        if saved["config"] == config:
            search = Search.from_state(saved["search"])
            before, segments = saved["seconds"], saved["segments"] + 1

    def save(search: Search) -> None:
        blob = {
            "config": config,
            "seconds": before + time.perf_counter() - t0,
            "segments": segments,
            "search": search.state(),
        }
        tmp = checkpoint.with_name(f".{checkpoint.name}.tmp")
        tmp.write_bytes(pickle.dumps(blob, protocol=pickle.HIGHEST_PROTOCOL))
        tmp.replace(checkpoint)

    params = SearchParams(**config["search"], **config.get("space", {}))
    resolved = resolve_scenario(spec)
    with contextlib.ExitStack() as stack:
        ev = stack.enter_context(open_evaluator(resolved))
        space = make_search_space(space_name, space_geometry(ev), params=params)
        evaluate = functools.partial(ev.evaluate, space=space)
        stability = ev.stability_test
        if processes > 1:
            backend = PoolBackend(resolved, space_name, params, processes=processes)
            stack.callback(backend.close)
            evaluate, stability = backend.evaluate, backend.stability
        if search is None:
            optimizer = make_optimizer(
                optimizer_name,
                space.genome_dim,
                MEASURE_DIM,
                spec.measure_resolution,
                params,
                _seeds(config["seed"])[0],
            )
            archive = MeasurementArchive(spec.measure_resolution, MEASURE_DIM)
            search = Search(optimizer, archive, config["budget"])
        saved_at = search.evaluations
        while not search.done:
            if checkpoint is not None and time.time() >= deadline:
                save(search)
                return {
                    "status": "paused",
                    "evaluations": search.evaluations,
                    "seconds": before + time.perf_counter() - t0,
                }
            search.tell(evaluate(search.ask()))
            if (
                checkpoint is not None
                and search.evaluations - saved_at >= checkpoint_every
                and not search.done
            ):
                save(search)
                saved_at = search.evaluations
        outcome = search.outcome()
        seconds = before + time.perf_counter() - t0
        dr = None if dr_max == 0 else _dr_test(stability, spec.dr, outcome, config["seed"], dr_max)
    at = np.arange(CURVE_STEP, config["budget"] + 1, CURVE_STEP)
    points = outcome.curve.at(at)
    cells = outcome.archive.data()["cell"]
    record = {
        "config": config,
        "seconds": seconds,
        "evaluations": at.tolist(),
        **{k: np.asarray(v).tolist() for k, v in points.items() if k != "evaluations"},
        "cells": encode_cells(cells, outcome.archive.cells),
    }
    if dr is not None:
        record["dr"] = dr
    if store_measures:
        drops = outcome.log.drops
        success = np.flatnonzero(drops.success)
        record["measures"] = encode_measures(success, drops.measures[success])
    if segments > 1:
        record["segments"] = segments
    if processes > 1:
        record["processes"] = processes  # seconds are wall seconds on this many cores
    if checkpoint is not None:
        checkpoint.unlink(missing_ok=True)
    return {"status": "done", "run": record}


def _dr_test(
    stability: Callable[[np.ndarray, np.ndarray, Perturbations], StabilityResults],
    dr_params: DRParams,
    outcome: SearchOutcome,
    seed: int,
    dr_max: int | None,
) -> dict:
    """DR survival of the optimiser's successful elites (the dataset's placements).

    ``stability`` runs the DR tests of poses (an evaluator's, or a process pool's).

    The perturbations are drawn for all elites from the DR seed child, as the service
    does, so a tested elite gets the label the service would give it; with ``dr_max``
    a random subset of that many elites (third seed child) is tested.
    """
    from placeit.engine.stability import draw_perturbations

    elites = outcome.optimizer_elites
    _, dr_seed, pick_seed = _seeds(seed)
    perturbations = draw_perturbations(
        np.random.default_rng(dr_seed), len(elites), dr_params.trials
    )
    chosen = np.arange(len(elites))
    if dr_max is not None and len(elites) > dr_max:
        chosen = np.sort(
            np.random.default_rng(pick_seed).choice(len(elites), dr_max, replace=False)
        )
    index = elites[chosen]
    t0 = time.perf_counter()
    robust = np.zeros(0, dtype=bool)
    if len(index):
        subset = type(perturbations)(
            **{f.name: getattr(perturbations, f.name)[chosen] for f in fields(perturbations)}
        )
        drops = outcome.log.drops
        robust = stability(drops.final_pos[index], drops.final_quat[index], subset).robust
    return {
        "params": dr_params.model_dump(mode="json"),
        "elites": len(elites),
        "tested": len(index),
        "sample": "all" if len(index) == len(elites) else f"random {len(index)}",
        "robust": int(robust.sum()),
        "survival": float(robust.mean()) if len(index) else None,
        "robust_cells": encode_cells(outcome.log.cells[index[robust]], outcome.archive.cells),
        "seconds": time.perf_counter() - t0,
    }


# -- the cache ---------------------------------------------------------------------------


def _load_cached(cache: Path) -> list[dict]:
    """Every cached run, re-filed under its current key first if its config is older.

    Each run gets ``role`` in memory: ``"run"``, or ``"reach"`` for a second run of a
    config (``<key>.reach.json``). An older file whose current key is already taken is
    left where it is, unread (a copy of a run re-filed meanwhile, or another run of the
    same config: the one filed first is kept).
    """
    runs = []
    for path in sorted(cache.glob("*.json")):
        role = REACH_ROLE if path.name.endswith(f".{REACH_ROLE}.json") else "run"
        try:
            run = json.loads(path.read_text())
        except FileNotFoundError:  # another invocation re-filed it meanwhile
            continue
        config = _upgraded(run["config"])
        target = _cache_file(cache, config, role)
        if target != path and target.exists():
            print(f"left alone: {path.name}, its run is filed as {target.name}", flush=True)
            continue
        if config != run["config"] or target != path:
            run["config"] = config
            _write_atomically(target, run)
            if target != path:
                path.unlink(missing_ok=True)
        runs.append({**run, "role": role})
    return runs


def _write_atomically(path: Path, run: dict) -> None:
    tmp = path.with_name(f".{path.stem}.tmp")
    tmp.write_text(json.dumps(run))
    tmp.replace(path)


def _partial_dir(cache: Path) -> Path:
    """Checkpoints of unfinished runs (ignored by git: they are large and transient)."""
    partial = cache / "partial"
    partial.mkdir(parents=True, exist_ok=True)
    ignore = partial / ".gitignore"
    if not ignore.exists():
        ignore.write_text("*\n")
    return partial


def _refile_checkpoints(cache: Path, partial: Path) -> None:
    """Rename checkpoints made under an older key, as :func:`_load_cached` does runs."""
    for path in sorted(partial.glob("*.ckpt")):
        saved = pickle.loads(path.read_bytes())  # our own file
        config = _upgraded(saved["config"])
        role = REACH_ROLE if path.name.endswith(f".{REACH_ROLE}.ckpt") else "run"
        target = partial / (_cache_file(cache, config, role).name.removesuffix(".json") + ".ckpt")
        if target != path and not target.exists():
            saved["config"] = config
            tmp = target.with_name(f".{target.name}.tmp")
            tmp.write_bytes(pickle.dumps(saved, protocol=pickle.HIGHEST_PROTOCOL))
            tmp.replace(target)
            path.unlink()


def _claim(partial: Path, name: str) -> bool:
    """Take the lock on a run for this process; False if a live process holds it."""
    lock = partial / f"{name}.lock"
    try:
        fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        try:
            pid = int(lock.read_text() or 0)
            os.kill(pid, 0)
        except (ValueError, ProcessLookupError, FileNotFoundError):
            lock.write_text(str(os.getpid()))  # stale: its process is gone
            return True
        except PermissionError:
            return False
        return pid == os.getpid()
    with os.fdopen(fd, "w") as fh:
        fh.write(str(os.getpid()))
    return True


def _release(partial: Path, name: str) -> None:
    (partial / f"{name}.lock").unlink(missing_ok=True)


# -- which runs the tables use -----------------------------------------------------------


def _select(runs: list[dict]) -> dict:
    """Split the cached runs into what the outputs use.

    Returns:
        ``curves``: the current first runs (one per scenario, label, budget and seed);
        ``cells``: every current run that recorded its cells; ``dr``: per (scenario,
        label, budget, seed) the DR record made with today's DR parameters (first run
        before second); ``superseded``: counts of the fields that made runs not current.
    """
    current, superseded = [], {}
    for run in runs:
        why = _superseded_because(run["config"])
        if why:
            for field in why:
                superseded[field] = superseded.get(field, 0) + 1
        else:
            current.append(run)
    curves, duplicates = {}, 0
    for run in current:
        if run["role"] != "run":
            continue
        key = _run_key(run["config"])
        duplicates += key in curves
        curves.setdefault(key, run)
    dr, dr_other_params = {}, 0
    for run in sorted(current, key=lambda r: r["role"] != "run"):
        if "dr" not in run:
            continue
        if not _dr_is_current(run):
            dr_other_params += 1
            continue
        dr.setdefault(_run_key(run["config"]), run)
    return {
        "curves": list(curves.values()),
        "cells": [r for r in current if "cells" in r],
        "dr": dr,
        "superseded": superseded,
        "superseded_runs": len(runs) - len(current),
        "duplicates": duplicates,
        "dr_with_other_params": dr_other_params,
    }


def _run_key(config: dict) -> tuple[str, str, int, int]:
    """(column, label without the engine, budget, seed): one run of the tables."""
    return (_column(config), _without_engine(_label(config)), config["budget"], config["seed"])


def _column(config: dict) -> str:
    """The tables' column of a run: its scenario, with the engine when not Bullet
    (``banana-on-table (MuJoCo)``), so that runs of two engines are never averaged."""
    return _column_of(config["scenario"], _engine(config))


def _column_of(scenario: str, engine: str) -> str:
    return scenario if engine == "bullet" else f"{scenario} ({ENGINE_NAMES[engine]})"


def _scenario_of(column: str) -> str:
    """The scenario of a tables' column (``_column``)."""
    return column.split(" (", maxsplit=1)[0]


def _dr_is_current(run: dict) -> bool:
    """Whether the run's DR test used today's default DR parameters of its scenario."""
    params = dict(run["dr"]["params"])
    today = json.loads(_dr_identity(run["config"]["scenario"]))
    for k, v in LEGACY_FIELDS["dr"].items():
        if k in today:
            params.setdefault(k, v)
    return json.dumps(params, sort_keys=True) == json.dumps(today, sort_keys=True)


def _unions(cell_runs: list[dict]) -> dict[str, dict]:
    """Per column (scenario, and engine when not Bullet: ``_column``): the union of the
    cells any run filled (the reachable-set estimate). One per engine: a pose one engine
    rests in, the other may not."""
    by_column: dict[str, list[dict]] = {}
    for run in cell_runs:
        by_column.setdefault(_column(run["config"]), []).append(run)
    out = {}
    for column, members in sorted(by_column.items()):
        union = np.unique(np.concatenate([decode_cells(r["cells"]) for r in members]))
        out[column] = {
            "cells": len(union),
            "of_total": round(len(union) / _cell_count(_scenario_of(column)), 5),
            "runs": len(members),
            "runs_by_budget": {
                str(b): sum(r["config"]["budget"] == b for r in members)
                for b in sorted({r["config"]["budget"] for r in members})
            },
            "methods": sorted({_label(r["config"]) for r in members}),
            "largest_run": max(r["cells"]["filled"] for r in members),
            "set": union,
        }
    return out


# -- outputs -----------------------------------------------------------------------------


def _write_outputs(selection: dict, results: Path) -> dict:
    results.mkdir(parents=True, exist_ok=True)
    runs = selection["curves"]
    unions = _unions(selection["cells"])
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
    _write_runs_csv(selection, unions, results / "runs.csv")
    # the 20k comparison first, then the other budgets in ascending order
    budgets = sorted({r["config"]["budget"] for r in runs}, key=lambda b: (b != FIGURE_BUDGET, b))
    by_budget = {}
    for budget in budgets:
        members = [r for r in runs if r["config"]["budget"] == budget]
        summary = _summarise(members)
        _add_measures(summary, members, unions, selection["dr"])
        by_budget[str(budget)] = summary
        name = "coverage.png" if budget == FIGURE_BUDGET else f"coverage-{budget // 1000}k.png"
        if budget == FIGURE_BUDGET:
            _figure(members, results / name, unions)
        else:  # with the 20k runs of the methods still missing at this budget
            short = [r for r in runs if r["config"]["budget"] == FIGURE_BUDGET]
            _figure(members, results / name, unions, ratio_row=True, floors=short)
    reach = {s: {k: v for k, v in u.items() if k != "set"} for s, u in unions.items()}
    second = _second_runs(selection)
    (results / "summary.md").write_text(_document(by_budget, reach, second), encoding="utf-8")
    return {"budgets": by_budget, "reachable_set": reach, "second_runs": second}


def _second_runs(selection: dict) -> list[dict]:
    """Each second run (``--reach``) beside the first run of its config: filled cells
    at the budget of both (equal when the engine still gives the first run's outcome)."""
    first = {_config_key(r["config"]): r for r in selection["curves"]}
    out = []
    for run in selection["cells"]:
        base = first.get(_config_key(run["config"])) if run["role"] != "run" else None
        if base is not None:
            c = run["config"]
            out.append(
                {
                    "scenario": c["scenario"],
                    "method": _label(c),
                    "seed": c["seed"],
                    "budget": c["budget"],
                    "filled_first": base["filled"][-1],
                    "filled_second": run["filled"][-1],
                    "same_curves": all(
                        base[k] == run[k] for k in ("coverage", "filled", "qd_score")
                    ),
                }
            )
    return sorted(out, key=lambda r: (r["scenario"], r["method"], r["budget"], r["seed"]))


def _write_runs_csv(selection: dict, unions: dict, path: Path) -> None:
    """One row per current run (first runs and second runs alike): final values."""
    used = {id(r) for r in selection["curves"]}
    rows = []
    for run in selection["cells"] + [r for r in selection["curves"] if "cells" not in r]:
        c = run["config"]
        union = unions.get(_column(c), {}).get("cells")
        dr = run.get("dr", {})
        rows.append(
            {
                "scenario": c["scenario"],
                "method": _label(c),
                "seed": c["seed"],
                "budget": c["budget"],
                "role": run["role"],
                "in_curves": id(run) in used,
                "seconds": round(run["seconds"], 1),
                "filled": run["filled"][-1],
                "coverage": run["coverage"][-1],
                "reachable_coverage": "" if not union else run["filled"][-1] / union,
                "qd_score": run["qd_score"][-1],
                "success_rate": run["success_rate"][-1],
                "has_cells": "cells" in run,
                "dr_elites": dr.get("elites", ""),
                "dr_tested": dr.get("tested", ""),
                "dr_robust": dr.get("robust", ""),
                "dr_survival": "" if dr.get("survival") is None else dr["survival"],
                "dr_seconds": "" if not dr else round(dr["seconds"], 1),
            }
        )
    rows.sort(key=lambda r: (r["scenario"], r["method"], r["budget"], r["seed"], r["role"]))
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]) if rows else ["scenario"])
        writer.writeheader()
        writer.writerows(rows)


def _method_order(label: str) -> tuple[int, str]:
    from placeit.schemas.search import MethodName

    return ([x.value for x in MethodName].index(label.split("@", maxsplit=1)[0]), label)


def _markdown(summary: dict) -> str:
    """Mean coverage at the budget, method × scenario (seeds in brackets), as Markdown."""
    scenarios = sorted(summary)
    labels = sorted(
        {m for s in scenarios for m in summary[s]["coverage_at_budget"]}, key=_method_order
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


def _table(summary: dict, key: str, fmt, *, mark=None, footer: list[str] | None = None) -> str:
    """A method × scenario table of ``summary[s][key][label] = {"mean", "seeds", ...}``.

    Empty cells: no run measured it. ``mark(summary[s], label)`` returns a suffix.
    """
    scenarios = sorted(summary)
    labels = sorted({m for s in scenarios for m in summary[s][key]}, key=_method_order)
    if not labels and not footer:
        return "(No run has measured this yet.)\n"
    lines = ["| method | " + " | ".join(scenarios) + " |", "|---" * (len(scenarios) + 1) + "|"]
    for label in labels:
        cells = []
        for s in scenarios:
            v = summary[s][key].get(label)
            suffix = mark(summary[s], label) if mark and v else ""
            cells.append("" if v is None else f"{fmt(v['mean'])}{suffix} ({v['seeds']})")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines + (footer or [])) + "\n"


def _document(by_budget: dict, reach: dict, second: list[dict]) -> str:
    """summary.md: per budget the comparison tables, then the reachable-set estimate."""
    parts = []
    for budget, summary in by_budget.items():
        scenarios = sorted(summary)
        b = int(budget)
        union_row = " | ".join(
            f"{reach[s]['cells']:,} ({reach[s]['runs']})" if s in reach else "—" for s in scenarios
        )
        parts += [
            f"## {b:,} evaluations\n",
            "Coverage of the measurement archive (all cells, 6⁶ for the built-ins) at the "
            "budget, mean over the seeds (their number in brackets); bold: the best QD "
            "method:\n",
            _markdown(summary),
            "Reachable coverage: filled cells / |union of the cells any run filled for the "
            "scenario| (the reachable-set estimate, last section), mean over the seeds; "
            "empty where no run recorded its cells. † some seed filled more cells than the "
            "union holds: the union is an underestimate there.\n",
            _table(
                summary,
                "reachable_coverage",
                lambda v: f"{v:.3f}",
                mark=lambda e, m: "†" if m in e["union_underestimated"] else "",
                footer=[f"| \\|union\\| (runs with cells) | {union_row} |"]
                if any(s in reach for s in scenarios)
                else None,
            ),
            "QD-score at the budget in 10⁶, Σ over filled cells of (best fitness − f_min) "
            "with f_min = −10⁴, mean over the seeds. With fitness = −σ ≥ −σ_st = −10⁻⁶ it is "
            "10⁴ × filled cells − Σσ: it ranks like coverage; its quality part, Σσ, is the "
            "next table.\n",
            _table(summary, "qd_score", lambda v: f"{v / 1e6:.2f}"),
            "Mean pose variance σ of the measurement archive's best success per cell "
            "(10⁴ − QD-score / filled cells, in 10⁻⁹ m² + rad²; lower is steadier), mean over "
            "the seeds:\n",
            _table(summary, "elite_sigma", lambda v: f"{v * 1e9:.2f}"),
            "DR survival: robust share of the optimiser's successful elites (the "
            "dataset's placements) under the scenario's default DR test, mean over the "
            "seeds that ran it (their number in brackets); * a random subset of the "
            "elites was tested.\n",
            _table(
                summary,
                "dr_survival",
                lambda v: f"{v:.3f}",
                mark=lambda e, m: "*" if e["dr_survival"][m]["sampled"] else "",
            ),
            "Robust coverage: robust elites (survival × elites) / all cells, mean over the "
            "seeds that ran the DR test:\n",
            _table(summary, "robust_coverage", lambda v: f"{v:.4f}"),
            _ratio_table(summary, b),
        ]
    parts += [
        "## Reachable-set estimate\n",
        "Per scenario, the union of the cells filled by every run that recorded them "
        "(all methods, seeds and budgets); a lower bound of the reachable set, growing "
        "with every run.\n",
    ]
    if not reach:
        parts.append("(No run has recorded its cells yet.)")
    else:
        parts += [
            "| scenario | \\|union\\| | of all cells | runs (by budget) | methods | largest run |",
            "|---|---|---|---|---|---|",
        ]
    for s, u in reach.items():
        by = ", ".join(f"{n}×{int(b):,}" for b, n in u["runs_by_budget"].items())
        parts.append(
            f"| {s} | {u['cells']:,} | {u['of_total']:.4f} | {u['runs']} ({by}) | "
            f"{', '.join(u['methods'])} | {u['largest_run']:,} |"
        )
    if second:
        parts += [
            "",
            "Second runs (`--reach`: a config cached without cells, run again to record "
            "them; the tables' curves keep the first run) against the first run, filled "
            "cells at the budget:",
            "",
            "| scenario | method | seed | budget | first | second | same curves |",
            "|---|---|---|---|---|---|---|",
        ]
        parts += [
            f"| {r['scenario']} | {r['method']} | {r['seed']} | {r['budget']:,} | "
            f"{r['filled_first']:,} | {r['filled_second']:,} | "
            f"{'yes' if r['same_curves'] else 'no'} |"
            for r in second
        ]
    return "\n".join(parts) + "\n"


def _ratio_table(summary: dict, budget: int) -> str:
    """Each method's seed-mean coverage over rand_sample's along the curve."""
    rows = [
        (s, m, v)
        for s in sorted(summary)
        for m, v in sorted(summary[s]["along_curve"].items())
        if m in _ahead_of_best_qd(summary[s])
    ]
    if not rows:
        return ""
    at = rows[0][2]["at"]
    head = " | ".join(f"{x:,}" for x in at)
    lines = [
        "The best QD method (bold) and any method ahead of it at the budget: seed-mean "
        "coverage over rand_sample's along the curve (evaluations in the header); "
        "late growth: new cells per 10 000 evaluations over the last fifth of the budget "
        "(rand_sample's in brackets); catch-up: from this evaluation count on "
        "rand_sample's mean coverage is at least the method's.\n",
        f"| scenario | method | {head} | late growth | catch-up |",
        "|---" * (len(at) + 4) + "|",
    ]
    for s, m, v in sorted(rows, key=lambda r: (r[0], _method_order(r[1]))):
        ratios = " | ".join("—" if r is None else f"{r:.2f}" for r in v["ratio"])
        best = "**" if summary[s]["best_qd"] == m else ""
        growth = (
            "—"
            if v["late_growth"] is None
            else f"{v['late_growth']:.0f} ({v['rand_late_growth']:.0f})"
        )
        lines.append(f"| {s} | {best}{m}{best} | {ratios} | {growth} | {v['catch_up']} |")
    return "\n".join(lines) + "\n"


def _ahead_of_best_qd(entry: dict) -> set[str]:
    """The best QD method and every method with a higher mean coverage at the budget."""
    best = entry["best_qd"]
    if best is None:
        return set(entry["along_curve"])
    cov = entry["coverage_at_budget"]
    return {m for m in entry["along_curve"] if m == best or cov[m] > cov[best]}


def _summarise(runs: list[dict]) -> dict:
    """Per scenario: coverage at the budget by method (mean, spread, seeds), best QD
    method and its ratio to ``rand_sample`` (of the means, and conservatively: its worst
    seed over random's best; and the evaluations its seed-mean curve needs to reach
    random's coverage at the budget), and each variant against its default-parameter
    method on the seeds both have. ``runs``: one budget's."""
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


def _add_measures(summary: dict, runs: list[dict], unions: dict, dr: dict) -> None:
    """Add to one budget's summary, per scenario and method: reachable coverage,
    QD-score, elite σ, DR survival, robust coverage and the ratios along the curve."""
    from placeit.engine.qd.measurement import DEFAULT_F_MIN

    groups = _group_runs(runs)
    for scenario, entry in summary.items():  # a column: the scenario (and engine)
        union = unions.get(scenario, {}).get("cells")
        total = _cell_count(_scenario_of(scenario))
        entry.update(
            reachable_coverage={},
            union_underestimated=[],
            qd_score={},
            elite_sigma={},
            dr_survival={},
            robust_coverage={},
            along_curve={},
        )
        for (s, label), members in sorted(groups.items()):
            if s != scenario:
                continue
            filled = [m["filled"][-1] for m in members]
            qd = [m["qd_score"][-1] for m in members]
            if union:
                entry["reachable_coverage"][label] = _stat([f / union for f in filled])
                if max(filled) > union:
                    entry["union_underestimated"].append(label)
            entry["qd_score"][label] = _stat(qd)
            sigma = [-DEFAULT_F_MIN - q / f for q, f in zip(qd, filled, strict=True) if f]
            if sigma:
                entry["elite_sigma"][label] = _stat(sigma)
            group = (scenario, label, members[0]["config"]["budget"])
            tests = [  # first runs' DR, else second runs' (``dr`` has one per seed)
                rec["dr"]
                for key, rec in sorted(dr.items())
                if key[:3] == group and rec["dr"]["survival"] is not None
            ]
            if tests:
                entry["dr_survival"][label] = {
                    **_stat([t["survival"] for t in tests]),
                    "tested": sum(t["tested"] for t in tests),
                    "elites": sum(t["elites"] for t in tests),
                    "sampled": any(t["tested"] < t["elites"] for t in tests),
                }
                entry["robust_coverage"][label] = _stat(
                    [t["survival"] * t["elites"] / total for t in tests]
                )
        rand = groups.get((scenario, "rand_sample"))
        if rand:
            for (s, label), members in sorted(groups.items()):
                if s == scenario and label != "rand_sample":
                    entry["along_curve"][label] = _along_curve(members, rand)


def _stat(values: list[float]) -> dict:
    return {
        "mean": float(np.mean(values)),
        "min": float(np.min(values)),
        "max": float(np.max(values)),
        "seeds": len(values),
    }


def _along_curve(members: list[dict], rand: list[dict]) -> dict:
    """A method's seed-mean coverage over rand_sample's at CURVE_FRACTIONS of the
    budget, the late growth of both, and where rand_sample catches up (if it does)."""
    x, y = _coverage_curves(members)
    xr, yr = _coverage_curves(rand)
    n = min(len(x), len(xr))
    x, mean, rand_mean = x[:n], y[:, :n].mean(axis=0), yr[:, :n].mean(axis=0)
    budget = int(x[-1])
    at = sorted(
        {max(CURVE_STEP, round(f * budget / CURVE_STEP) * CURVE_STEP) for f in CURVE_FRACTIONS}
    )
    ratio = []
    for a in at:
        i = int(np.searchsorted(x, a))
        ratio.append(round(float(mean[i] / rand_mean[i]), 3) if rand_mean[i] > 0 else None)
    ahead = mean > rand_mean
    if ahead[-1]:
        catch_up = f"not by {budget:,}"
    elif not ahead.any():
        catch_up = "never ahead"
    else:
        catch_up = f"{int(x[np.flatnonzero(ahead)[-1] + 1]):,}"
    cells = _cell_count(members[0]["config"]["scenario"])
    late = min(int(np.searchsorted(x, 0.8 * budget, side="right")) - 1, len(x) - 2)

    def growth(curve: np.ndarray) -> float | None:
        if late < 0:  # a one-point curve
            return None
        return float((curve[-1] - curve[late]) * cells / (x[-1] - x[late]) * 10_000)

    return {
        "at": at,
        "ratio": ratio,
        "catch_up": catch_up,
        "late_growth": growth(mean),
        "rand_late_growth": growth(rand_mean),
    }


def _evaluations_to_reach(members: list[dict], coverage: float) -> int | None:
    """First evaluation count (a multiple of CURVE_STEP) at which the seed-mean
    coverage curve of ``members`` reaches ``coverage``; None if it never does."""
    x, y = _coverage_curves(members)
    reached = np.flatnonzero(y.mean(axis=0) >= coverage)
    return int(x[reached[0]]) if len(reached) else None


def _group_runs(runs: list[dict]) -> dict[tuple[str, str], list[dict]]:
    """The runs by (column, method label without the engine), one member per seed;
    the column is the scenario, with the engine when not Bullet (``_column``)."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for run in runs:
        c = run["config"]
        groups.setdefault((_column(c), _without_engine(_label(c))), []).append(run)
    return groups


def _figure_groups(runs: list[dict]) -> dict[tuple[tuple[str, str], str], list[dict]]:
    """The runs of a figure by panel, (scenario, engine), and label without the engine
    (the panel's title names it), one member per seed."""
    groups: dict[tuple[tuple[str, str], str], list[dict]] = {}
    for run in runs:
        c = run["config"]
        panel = (c["scenario"], _engine(c))
        groups.setdefault((panel, _without_engine(_label(c))), []).append(run)
    return groups


def _coverage_curves(members: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    """(n,) evaluation counts and (seeds, n) coverages, cut to the shortest curve."""
    n = min(len(m["coverage"]) for m in members)
    x = np.asarray(members[0]["evaluations"][:n])
    return x, np.array([m["coverage"][:n] for m in members])


def _figure(
    runs: list[dict],
    path: Path,
    unions: dict,
    *,
    ratio_row: bool = False,
    floors: list[dict] | None = None,
) -> None:
    """Coverage over evaluations, one panel per scenario: seed mean and min–max band.

    With a reachable-set estimate for the scenario, the right axis reads the same
    curves as a share of it. ``ratio_row``: under each panel, every method's seed-mean
    coverage over rand_sample's. ``floors``: shorter runs (the 20k comparison's) of the
    figure's methods; where a method has no run at the figure's budget on a scenario,
    its short seed-mean curve is drawn thin, then its final level dotted to the budget
    — a floor, since coverage never decreases.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter

    groups = _figure_groups(runs)
    scenarios = sorted({panel for panel, _ in groups})  # (scenario, engine) each
    if not scenarios:
        return
    budget = max(r["config"]["budget"] for r in runs)
    cols = min(3, len(scenarios))
    rows = (len(scenarios) + cols - 1) // cols
    if ratio_row:
        height = [3.6] * rows + [2.4] * rows
        fig, axes = plt.subplots(
            2 * rows,
            cols,
            figsize=(5 * cols, sum(height) + 0.4),
            squeeze=False,
            gridspec_kw={"height_ratios": height},
        )
    else:  # coverage.png's layout
        fig, axes = plt.subplots(rows, cols, figsize=(5 * cols, 3.6 * rows), squeeze=False)
    labels = sorted({m for _, m in groups})
    colours = plt.get_cmap("tab20" if len(labels) > 10 else "tab10")
    short = {  # a floor is drawn in a panel of its own scenario and engine
        key: members
        for key, members in _figure_groups(floors or []).items()
        if key[0] in scenarios and key[1] in labels and key not in groups
    }
    for i, panel in enumerate(scenarios):
        scenario, engine = panel
        ax = axes[i // cols, i % cols]
        for k, label in enumerate(labels):
            members = groups.get((panel, label))
            if (panel, label) in short:  # never also in groups
                x, y = _coverage_curves(short[(panel, label)])
                level = y.mean(axis=0)
                ax.plot(x, level, "-", color=colours(k), lw=0.8, alpha=0.6, label="_floor")
                ax.plot([x[-1], budget], [level[-1]] * 2, ":", color=colours(k), label="_floor")
            if not members:
                continue
            x, y = _coverage_curves(members)
            style = "-" if label.split("@")[0] in QD else "--"
            ax.plot(x, y.mean(axis=0), style, color=colours(k), label=label)
            ax.fill_between(x, y.min(axis=0), y.max(axis=0), color=colours(k), alpha=0.15)
        seeds = {len(m) for (p, _), m in groups.items() if p == panel}
        noun = "seed" if seeds == {1} else "seeds"
        if engine != "bullet":
            noun += f", {ENGINE_NAMES[engine]}"
        if any(p == panel for p, _ in short):
            noun += "; thin + dotted: 20k runs only"
        ax.set_title(f"{scenario} ({'/'.join(map(str, sorted(seeds)))} {noun})")
        ax.set_xlabel("evaluations")
        ax.set_ylabel("coverage cvg(Φˢ)")
        ax.grid(alpha=0.3)
        union = unions.get(_column_of(scenario, engine), {}).get("cells")
        if union:
            scale = _cell_count(scenario) / union
            right = ax.secondary_yaxis(
                "right", functions=(lambda c, s=scale: c * s, lambda r, s=scale: r / s)
            )
            right.set_ylabel(f"share of reachable est. ({union:,} cells)", fontsize=8)
        panels = [ax]
        if ratio_row:
            panels.append(axes[rows + i // cols, i % cols])
            _ratio_panel(panels[-1], groups, panel, labels, colours, short)
        for a in panels:  # 5k, 10k, …: full numbers run into each other
            a.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v / 1000:g}k" if v else "0"))
            if budget > FIGURE_BUDGET:  # where the 20k comparison stops
                a.axvline(FIGURE_BUDGET, color="0.5", lw=0.8, ls=":")
    used = len(scenarios)
    for ax in [axes[r, c] for r in range(rows) for c in range(cols)][used:]:
        ax.axis("off")
    if ratio_row:
        for ax in [axes[rows + r, c] for r in range(rows) for c in range(cols)][used:]:
            ax.axis("off")
    legend: dict[str, object] = {}  # every method of any panel, once
    for ax in axes.flat:
        for handle, name in zip(*ax.get_legend_handles_labels(), strict=True):
            if not name.startswith("_"):
                legend.setdefault(name, handle)
    names = sorted(legend, key=labels.index)
    bottom = 0.4 / (sum(height) + 0.4) if ratio_row else 0.06
    fig.legend(
        [legend[n] for n in names], names, loc="lower center", ncol=min(6, len(names)), fontsize=8
    )
    fig.tight_layout(rect=(0, bottom, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _ratio_panel(
    ax, groups: dict, panel: tuple[str, str], labels: list[str], colours, short: dict | None = None
) -> None:
    """Every method's seed-mean coverage over rand_sample's, against evaluations.

    ``panel``: (scenario, engine), as ``groups`` is keyed. ``short``: runs that stop
    before rand_sample's (keyed like ``groups``): their ratio
    along their curve, then their final level over rand_sample's dotted (a floor).
    """
    from matplotlib.ticker import FuncFormatter

    short = short or {}
    rand = groups.get((panel, "rand_sample"))
    ax.axhline(1.0, color="0.3", lw=0.8)
    others = [
        lab
        for lab in labels
        if lab != "rand_sample" and ((panel, lab) in groups or (panel, lab) in short)
    ]
    if not rand or not others:
        ax.set_title(f"{_column_of(*panel)}: against rand_sample", fontsize=9)
        ax.text(
            0.5, 0.5, "no run to compare yet", transform=ax.transAxes,
            ha="center", va="center", color="0.4", fontsize=9,
        )  # fmt: skip
        ax.set_xticks([])
        ax.set_yticks([])
        return
    if rand:
        xr, yr = _coverage_curves(rand)
        for k, label in enumerate(labels):
            members = groups.get((panel, label)) or short.get((panel, label))
            if not members or label == "rand_sample":
                continue
            x, y = _coverage_curves(members)
            n = min(len(x), len(xr))
            base = yr[:, :n].mean(axis=0)
            mean = y[:, :n].mean(axis=0)
            ok = (base > 0) & (mean > 0)
            floor = (panel, label) in short
            style = "-" if label.split("@")[0] in QD else "--"
            ax.plot(
                x[:n][ok], mean[ok] / base[ok], style, color=colours(k), label="_ratio",
                **({"lw": 0.8, "alpha": 0.6} if floor else {}),
            )  # fmt: skip
            if floor and len(xr) > n:
                later = yr[:, n - 1 :].mean(axis=0)
                ax.plot(xr[n - 1 :], mean[n - 1] / later, ":", color=colours(k), label="_ratio")
    ax.set_yscale("log", base=2)
    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:.3g}"))
    ax.set_xlabel("evaluations")
    ax.set_ylabel("coverage / rand_sample's (log)")
    ax.set_title(f"{_column_of(*panel)}: against rand_sample", fontsize=9)
    ax.grid(alpha=0.3, which="both")


# -- planning ----------------------------------------------------------------------------


def _estimate_seconds(config: dict, runs: list[dict]) -> float:
    """A run's expected search seconds: the cached seconds per evaluation of the same
    scenario and method (any budget) × its budget; else the method's over all
    scenarios; else every run's."""
    label, scenario = _label(config), config["scenario"]

    def rate(members: list[dict]) -> float | None:  # core-seconds per evaluation
        rates = [r["seconds"] * r.get("processes", 1) / r["config"]["budget"] for r in members]
        return float(np.mean(rates)) if rates else None

    for members in (
        [r for r in runs if r["config"]["scenario"] == scenario and _label(r["config"]) == label],
        [r for r in runs if _label(r["config"]) == label],
        runs,
    ):
        per = rate(members)
        if per is not None:
            return per * config["budget"]
    return math.nan


def _todo(args, cache: Path, runs: list[dict], variant: dict[str, str]) -> list[tuple[dict, str]]:
    """The runs to make, as (config, role), in the order asked for."""
    if args.reach:
        pairs = [(m, s) for s, methods in REACH_SET.items() for m in methods]
    else:
        pairs = [(m, s) for m in args.methods for s in args.scenarios]
    with_cells = {_config_key(r["config"]) for r in runs if "cells" in r}
    todo = []
    for seed in args.seeds:  # seed-major: a first full picture comes early
        for method, scenario in pairs:
            config = _config(scenario, method, seed, args.budget, variant, args.engine)
            if not _cache_file(cache, config).exists():
                todo.append((config, "run"))
            elif (
                args.reach
                and _config_key(config) not in with_cells
                and not _cache_file(cache, config, REACH_ROLE).exists()
            ):
                todo.append((config, REACH_ROLE))
    current = [r for r in runs if _is_current(r["config"])]
    if args.order == "cheap":
        todo.sort(key=lambda item: _estimate_seconds(item[0], current))
    elif args.order == "seed-cheap":
        todo.sort(
            key=lambda item: (
                args.seeds.index(item[0]["seed"]),
                _estimate_seconds(item[0], current),
            )
        )
    if args.reverse:
        todo.reverse()
    return todo


def main() -> None:
    from placeit.engine.scenarios import builtin_scenario_names
    from placeit.schemas.search import MethodName

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="*", default=builtin_scenario_names())
    parser.add_argument("--methods", nargs="*", default=[m.value for m in MethodName])
    parser.add_argument("--seeds", nargs="*", type=int, default=[0, 1, 2])
    parser.add_argument("--budget", type=int, default=20_000)
    parser.add_argument("--variant", nargs="*", default=[], help="search overrides, k=v")
    parser.add_argument(
        "--engine",
        choices=ENGINES,
        default="bullet",
        help="the physics engine of the searches and their DR tests (a run's choice: "
        "its label says @engine=mujoco; the figures name the engine per panel)",
    )
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument(
        "--max-seconds",
        type=float,
        default=math.inf,
        help="no run starts after this many seconds, and running runs checkpoint and "
        "stop then (the next invocation resumes them)",
    )
    parser.add_argument(
        "--reverse",
        action="store_true",
        help="work the to-do list from its end, so that a second invocation "
        "over the same runs meets the first in the middle",
    )
    parser.add_argument(
        "--order",
        choices=("seed", "cheap", "seed-cheap"),
        default="seed",
        help="seed: seed-major (every scenario's seed 0 first); cheap: by the expected "
        "seconds (cached seconds per evaluation of the same scenario and method); "
        "seed-cheap: seed-major, the cheapest first within each seed",
    )
    parser.add_argument(
        "--reach",
        action="store_true",
        help="reachable-set runs: REACH_SET's scenarios and methods (instead of "
        "--scenarios/--methods) at --seeds and --budget, made where no run of the "
        "config has recorded its cells",
    )
    parser.add_argument(
        "--dr-max",
        type=int,
        default=None,
        help="DR-test at most this many elites per run (a random subset; default: all; "
        "0: no DR test)",
    )
    parser.add_argument(
        "--processes",
        type=int,
        default=1,
        help="evaluation processes per run (the same results for any number: batches are "
        "split bit-exactly); with --jobs 1, one long run on every core, so that it ends "
        "within one sitting",
    )
    parser.add_argument("--checkpoint-every", type=int, default=10_000)
    parser.add_argument(
        "--store-measures",
        action="store_true",
        help="also record the measures of every successful evaluation (for "
        "benchmarks/resolution.py; about 0.5 MB per 10 000 successes); a run already "
        "cached without them is not made again: use another --cache",
    )
    parser.add_argument(
        "--dry-run", action="store_true", help="list the runs to make with their cost; run none"
    )
    parser.add_argument("--cache", type=Path, default=CACHE)
    parser.add_argument("--results", type=Path, default=RESULTS)
    args = parser.parse_args()
    if args.budget < CURVE_STEP or args.budget % CURVE_STEP:
        parser.error(
            f"--budget must be a positive multiple of {CURVE_STEP} (the curves are "
            f"sampled every {CURVE_STEP} evaluations), got {args.budget}"
        )
    if args.dr_max is not None and args.dr_max < 0:
        parser.error(f"--dr-max must be >= 0, got {args.dr_max}")
    cache, results = args.cache, args.results
    variant = dict(item.split("=", 1) for item in args.variant)

    cache.mkdir(parents=True, exist_ok=True)
    runs = _load_cached(cache)  # re-files runs cached under an older key scheme
    todo = _todo(args, cache, runs, variant)
    current = [r for r in runs if _is_current(r["config"])]
    estimates = [_estimate_seconds(c, current) for c, _ in todo]
    total_h = float(np.nansum(estimates)) / 3600
    unknown = int(np.isnan(estimates).sum())
    print(
        f"{len(todo)} runs to do, about {total_h:.2f} core-hours of search"
        + (f" (+ {unknown} runs with no cached run to estimate from)" if unknown else ""),
        flush=True,
    )
    if args.dry_run:
        for (config, role), seconds in zip(todo, estimates, strict=True):
            print(
                f"  {config['scenario']} {_label(config)} seed {config['seed']} "
                f"budget {config['budget']}{' (second run, for cells)' if role != 'run' else ''}"
                f": ~{seconds / 60:.1f} core-min",
                flush=True,
            )
        print(json.dumps({"todo": len(todo), "estimated_core_hours": round(total_h, 2)}))
        return
    partial = _partial_dir(cache)
    _refile_checkpoints(cache, partial)
    start = time.time()
    deadline = start + args.max_seconds
    failed: list[str] = []
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        pending = {}
        queue = list(todo)
        while queue or pending:
            while queue and len(pending) < args.jobs and time.time() < deadline:
                config, role = queue.pop(0)
                target = _cache_file(cache, config, role)
                name = target.name.removesuffix(".json")
                if target.exists() or not _claim(partial, name):
                    continue  # another invocation finished it or is running it
                future = pool.submit(
                    run_one,
                    config,
                    checkpoint=partial / f"{name}.ckpt",
                    deadline=deadline,
                    checkpoint_every=args.checkpoint_every,
                    dr_max=args.dr_max,
                    processes=args.processes,
                    store_measures=args.store_measures,
                )
                pending[future] = (config, role, target, name)
            if not pending:
                break
            done = next(as_completed(pending))
            config, role, target, name = pending.pop(done)
            where = f"{config['scenario']} {_label(config)} seed {config['seed']}"
            try:
                result = done.result()
            except Exception as exc:  # one broken run must not lose the others
                failed.append(f"{where} budget {config['budget']}: {exc!r}")
                print(f"{where}: FAILED {exc!r}", flush=True)
                continue
            finally:
                _release(partial, name)
            if result["status"] == "paused":
                print(
                    f"{where}: paused at {result['evaluations']:,} evaluations "
                    f"after {result['seconds']:.0f} s (checkpointed)",
                    flush=True,
                )
                continue
            run = result["run"]
            if role != "run":
                run["role"] = role
            _write_atomically(target, run)
            dr = run.get("dr")
            survival = (
                f", DR survival {dr['survival']:.3f} of {dr['tested']} in {dr['seconds']:.0f} s"
                if dr and dr["survival"] is not None
                else ""
            )
            print(
                f"{where}{' (second run)' if role != 'run' else ''}: coverage "
                f"{run['coverage'][-1]:.5f} in {run['seconds']:.0f} s{survival}",
                flush=True,
            )
    selection = _select(_load_cached(cache))
    summary = _write_outputs(selection, results)
    summary["superseded_runs_in_cache"] = selection["superseded_runs"]
    summary["superseded_because"] = selection["superseded"]
    summary["duplicate_runs_left_out"] = selection["duplicates"]
    summary["dr_tests_with_other_params"] = selection["dr_with_other_params"]
    summary["failed_runs"] = failed
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
