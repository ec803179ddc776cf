"""Benchmark MuJoCo against Bullet: as drop evaluators, in a search, and as a cross-check.

Usage:
    python benchmarks/engines.py                      # parts 1-3 (the JSON headline)
    python benchmarks/engines.py --study              # the MuJoCo settings study only
    python benchmarks/engines.py --n 2000 --budget 20000 --quick-budget 3000 --seed 0
    python benchmarks/engines.py --parts 1             # part 1 only
    python benchmarks/engines.py --parts 4             # Bullet checking MuJoCo's placements

1. **Evaluators on the same genomes** (``--scenario``, default mug-on-table): ``--n``
   random genomes of the naive space, evaluated by the Bullet ``Evaluator`` in this
   process (1 thread) and on 2 worker processes, and by ``MujocoEvaluator`` on 1 and
   2 threads, interleaved chunk by chunk so that all four see the same machine load.
   ``agreement`` is the share of genomes with the same success decision in both
   engines (also per status).
2. **A 20k CMA-MAE search** with either evaluator (same seed, same optimiser
   settings): coverage of the fixed measurement archive, successes, seconds. The
   Bullet search's placements (the optimiser's successful elites) are then DR-tested
   in Bullet and cross-checked in MuJoCo with the same perturbation draws, and the
   cross-check's cost is stated as a share of that 20k job (search + DR + check).
3. **The cross-check on all nine built-in scenarios**: a quick Bullet search per
   scenario (``--quick-budget`` evaluations), Bullet DR labels, MuJoCo cross-check;
   the share of Bullet-robust placements MuJoCo confirms (``mj_stays``,
   ``mj_robust``), the same for non-robust ones, the disagreements grouped by kind
   with one described example each, and for mug-on-table the robust rate per
   resting mode (upright, side, flipped: the paper's Fig. 7 artefact).
4. **Bullet checking MuJoCo** (``--parts 4``, the cross-check of a MuJoCo job): a
   quick MuJoCo search per scenario, MuJoCo DR labels, then Bullet's cross-check with
   its early exits and at full length on the same placements and draws: the share of
   MuJoCo-robust placements Bullet confirms (``bt_stays``, ``bt_robust``), whether the
   early exits change any decision, and the CPU seconds per placement of each.

``--optimizer`` replaces CMA-MAE in parts 2 and 3 and in the warm-up search
(``--warm-up-budget`` evaluations before anything is timed; 0 skips it): small runs
that check the script, not its figures.

``--study``: drift of resting boxes and mugs, creep on a slope, sliding above the
friction limit, Bullet-successful mug poses that stay in MuJoCo, DR agreement and
MuJoCo evals/s, per solver/contact setting (how ``MujocoSettings`` was chosen).

The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import os
import platform
import tempfile
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import mujoco
import numpy as np
import pybullet
import trimesh
from scipy.spatial.transform import Rotation

from placeit.engine.crosscheck import CrossCheckParams
from placeit.engine.drops import MEASURE_DIM, DropResults
from placeit.engine.evaluator import Evaluator
from placeit.engine.evaluator_base import EvaluatorBase
from placeit.engine.mujoco_eval import MujocoEvaluator
from placeit.engine.mujoco_scene import MujocoSettings
from placeit.engine.qd import MeasurementArchive, make_optimizer
from placeit.engine.scenarios import builtin_scenario_names, load_scenario, scenario_kind
from placeit.engine.scene import ResolvedScenario, resolve_scenario
from placeit.engine.search import Search, SearchOutcome
from placeit.engine.search_spaces import make_search_space, space_geometry
from placeit.engine.stability import StabilityResults, draw_perturbations
from placeit.schemas.enums import STATUS_CODES
from placeit.schemas.scenario import ScenarioSpec
from placeit.schemas.search import OptimizerName

CHUNK = 100  # genomes per interleaved timing chunk


# -- worker processes for Bullet on 2 cores ------------------------------------------


class _Worker:
    evaluator: Evaluator | None = None


def _init_worker(spec_json: str) -> None:
    _Worker.evaluator = Evaluator.from_spec(ScenarioSpec.model_validate_json(spec_json))


def _evaluate(genomes: np.ndarray) -> DropResults:
    if _Worker.evaluator is None:
        raise RuntimeError("worker used before its initializer ran")
    return _Worker.evaluator.evaluate(genomes)


def _warm(_: int) -> int:
    return os.getpid()


# -- part 1: evaluators on the same genomes -------------------------------------------


def compare_evaluators(spec: ScenarioSpec, n: int, seed: int) -> dict:
    """evals/s of both engines on 1 and 2 threads, same genomes, and their agreement."""
    genomes = np.random.default_rng(seed).uniform(-1.0, 1.0, size=(n, 6))
    resolved = resolve_scenario(spec)
    seconds = dict.fromkeys(("bullet_1", "bullet_2", "mujoco_1", "mujoco_2"), 0.0)
    cpu = dict.fromkeys(seconds, 0.0)  # this process's CPU time (not the Bullet workers')
    results: dict[str, list[DropResults]] = {k: [] for k in seconds}
    ctx = multiprocessing.get_context("spawn")
    with (
        Evaluator(resolved) as bullet,
        MujocoEvaluator(resolved, threads=1) as mj1,
        MujocoEvaluator(resolved, threads=2) as mj2,
        ProcessPoolExecutor(
            2, mp_context=ctx, initializer=_init_worker, initargs=(spec.model_dump_json(),)
        ) as pool,
    ):
        list(pool.map(_warm, range(4)))
        bullet.evaluate(genomes[:20])
        mj1.evaluate(genomes[:20])
        mj2.evaluate(genomes[:20])
        runs = {
            "bullet_1": bullet.evaluate,
            "bullet_2": lambda g: DropResults.concatenate(
                list(pool.map(_evaluate, np.array_split(g, 2)))
            ),
            "mujoco_1": mj1.evaluate,
            "mujoco_2": mj2.evaluate,
        }
        for c, chunk in enumerate(np.array_split(genomes, max(1, n // CHUNK))):
            order = list(runs) if c % 2 == 0 else list(reversed(runs))
            for name in order:
                t0, c0 = time.perf_counter(), time.process_time()
                results[name].append(runs[name](chunk))
                seconds[name] += time.perf_counter() - t0
                cpu[name] += time.process_time() - c0
    out = {k: DropResults.concatenate(v) for k, v in results.items()}
    for a, b in (("bullet_1", "bullet_2"), ("mujoco_1", "mujoco_2")):
        if not np.array_equal(out[a].status, out[b].status):
            raise RuntimeError(f"{a} and {b} decided differently: evaluation is not pure")
    bl, mj = out["bullet_1"], out["mujoco_1"]
    names = [s.value for s in STATUS_CODES]
    confusion = Counter(
        (names[int(a)], names[int(b)]) for a, b in zip(bl.status, mj.status, strict=True)
    )
    return {
        "scenario": spec.name,
        "n": n,
        "evals_per_s": {k: round(n / v, 1) for k, v in seconds.items()},
        # CPU per evaluation is what a loaded machine does not distort (1-thread runs).
        "cpu_ms_per_eval": {
            "bullet": round(cpu["bullet_1"] / n * 1e3, 3),
            "mujoco": round(cpu["mujoco_1"] / n * 1e3, 3),
            "mujoco_2_threads": round(cpu["mujoco_2"] / n * 1e3, 3),
        },
        "agreement": round(float(np.mean(bl.success == mj.success)), 4),
        "status_agreement": round(float(np.mean(bl.status == mj.status)), 4),
        "success_rate": {
            "bullet": round(float(bl.success.mean()), 4),
            "mujoco": round(float(mj.success.mean()), 4),
        },
        "steps_per_eval": {
            "bullet": round(float(bl.steps.mean()), 2),
            "mujoco": round(float(mj.steps.mean()), 2),
        },
        "confusion_bullet_to_mujoco": {f"{a}->{b}": c for (a, b), c in sorted(confusion.items())},
        "final_pose_gap_mm_median": round(
            float(
                np.median(
                    np.linalg.norm(bl.final_pos - mj.final_pos, axis=1)[bl.success & mj.success]
                )
            )
            * 1e3,
            3,
        )
        if np.any(bl.success & mj.success)
        else None,
    }


# -- part 2: a 20k CMA-MAE search with either engine ------------------------------------


def searches(
    evaluators: dict[str, Evaluator | MujocoEvaluator],
    budget: int,
    seed: int,
    optimizer_name: str = "cma_mae",
) -> dict[str, tuple[dict, SearchOutcome]]:
    """One search per evaluator (CMA-MAE by default), same seed, batch by batch in lock-step.

    Alternating the batches makes every search see the same machine load; each one's
    time is its own asks, evaluations and tells.
    """
    runs = {}
    for name, ev in evaluators.items():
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
        runs[name] = (Search(optimizer, archive, budget), ev, space)
    seconds = dict.fromkeys(runs, 0.0)
    while not all(r[0].done for r in runs.values()):
        for name, (state, ev, space) in runs.items():
            if state.done:
                continue
            t0 = time.perf_counter()
            state.tell(ev.evaluate(state.ask(), space))
            seconds[name] += time.perf_counter() - t0
    out = {}
    for name, (state, _, _) in runs.items():
        outcome = state.outcome()
        out[name] = (
            {
                "budget": budget,
                "seconds": round(seconds[name], 1),
                "evals_per_s": round(budget / seconds[name], 1),
                "coverage": round(outcome.archive.coverage, 4),
                "filled": outcome.archive.filled,
                "success_rate": round(float(outcome.log.drops.success.mean()), 4),
                "placements": len(outcome.optimizer_elites),
            },
            outcome,
        )
    return out


def warm_up(seed: int, budget: int = 600, optimizer_name: str = "cma_mae") -> None:
    """pyribs compiles its CMA-MAE code on first use: pay that before anything is timed."""
    spec = load_scenario("mug-on-table")
    with MujocoEvaluator(resolve_scenario(spec)) as ev:
        searches({"warm": ev}, budget, seed + 1, optimizer_name)


def search_comparison(
    spec: ScenarioSpec, budget: int, seed: int, optimizer_name: str = "cma_mae"
) -> dict:
    """Both searches, then the Bullet job's DR and cross-check (and their costs)."""
    resolved = resolve_scenario(spec)
    paper = replace(
        resolved,
        spec=spec.model_copy(update={"dr": spec.dr.model_copy(update={"perturbation": "paper"})}),
    )
    with Evaluator(resolved) as bullet, MujocoEvaluator(resolved) as mj:
        both = searches({"bullet": bullet, "mujoco": mj}, budget, seed, optimizer_name)
        (bl, outcome), (mjs, _) = both["bullet"], both["mujoco"]
        idx = outcome.optimizer_elites
        pos, quat = outcome.log.drops.final_pos[idx], outcome.log.drops.final_quat[idx]
        perturbations = draw_perturbations(
            np.random.default_rng(np.random.SeedSequence(seed).spawn(2)[1]),
            len(idx),
            spec.dr.trials,
        )
        t0 = time.perf_counter()
        labels = bullet.stability_test(pos, quat, perturbations)
        dr_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        check = mj.crosscheck(pos, quat, perturbations)
        check_s = time.perf_counter() - t0
        # The stays early exit against the full second, on every placement.
        full_d, full_a = mj.resimulate_drift(pos, quat, steps=round(1.0 / spec.sim.dt))
    full_stays = (full_d <= 0.005) & (full_a <= math.radians(5.0))
    with Evaluator(paper) as bullet_p, MujocoEvaluator(paper) as mj_p:
        labels_p = bullet_p.stability_test(pos, quat, perturbations)
        check_p = mj_p.crosscheck(pos, quat, perturbations)
    job_s = bl["seconds"] + dr_s + check_s
    return {
        "bullet": bl,
        "mujoco": mjs,
        "job": {
            "placements": len(idx),
            "search_s": bl["seconds"],
            "dr_s": round(dr_s, 1),
            "crosscheck_s": round(check_s, 1),
            "crosscheck_share_of_job": round(check_s / job_s, 4),
            "crosscheck_s_per_placement": round(check_s / max(len(idx), 1), 4),
            "dr_s_per_placement": round(dr_s / max(len(idx), 1), 4),
            "search_s_per_eval": round(bl["seconds"] / budget, 5),
            "crosscheck_per_placement_in_evals": round(
                (check_s / max(len(idx), 1)) / (bl["seconds"] / budget), 1
            ),
            "mj_dr_steps_per_placement": round(float(check.stability.steps_run.mean()), 1),
            "bullet_dr_steps_per_placement": round(float(labels.steps_run.mean()), 1),
            **_confirmation(labels, check),
        },
        "stays_early_exit": {
            "same_decision": round(float(np.mean(full_stays == check.stays)), 4),
            "max_drift_gap_mm": round(float(np.max(np.abs(full_d - check.pos_drift))) * 1e3, 4)
            if len(idx)
            else None,
            "max_angle_gap_deg": round(
                math.degrees(float(np.max(np.abs(full_a - check.rot_drift)))), 5
            )
            if len(idx)
            else None,
        },
        "modes_kick": _modes(quat, labels, check),
        "paper_perturbation": {
            **_confirmation(labels_p, check_p),
            "modes": _modes(quat, labels_p, check_p),
        },
    }


def _confirmation(labels: StabilityResults, check: object) -> dict:
    """Shares of Bullet-robust (and non-robust) placements MuJoCo confirms."""
    robust, stays, mj_robust = labels.robust, check.stays, check.robust

    def share(mask: np.ndarray, of: np.ndarray) -> float | None:
        return round(float(mask[of].mean()), 4) if of.any() else None

    return {
        "robust": int(robust.sum()),
        "nonrobust": int((~robust).sum()),
        "robust_mj_stays": share(stays, robust),
        "robust_mj_robust": share(mj_robust, robust),
        "nonrobust_mj_stays": share(stays, ~robust),
        "nonrobust_mj_robust": share(mj_robust, ~robust),
        "engines_agree": int((robust & mj_robust).sum()),
        # robust_in both_engines (the default): what is exported as robust, and how
        # much of it MuJoCo's at-rest check confirms
        "engines_agree_mj_stays": share(stays, robust & mj_robust),
        "label_agreement": share(robust == mj_robust, np.ones(len(robust), bool)),
    }


def _modes(quat: np.ndarray, labels: StabilityResults, check: object) -> dict:
    """Robust rates and median σ_DR per resting mode (upright / side / flipped)."""
    mode = _mode(quat)
    out = {}
    for m in ("upright", "side", "flipped"):
        sel = mode == m
        if not sel.any():
            out[m] = {"placements": 0}
            continue
        out[m] = {
            "placements": int(sel.sum()),
            "bullet_robust": round(float(labels.robust[sel].mean()), 4),
            "mujoco_robust": round(float(check.robust[sel].mean()), 4),
            "mujoco_stays": round(float(check.stays[sel].mean()), 4),
            "bullet_sigma_dr_median": float(np.median(labels.variance_mean[sel])),
            "mujoco_sigma_dr_median": float(np.median(check.stability.variance_mean[sel])),
        }
    return out


# -- part 3: the cross-check on the built-in scenarios ----------------------------------


def _mode(quat: np.ndarray) -> np.ndarray:
    """'upright' / 'side' / 'flipped': where the object's +z axis points (support frame)."""
    up = Rotation.from_quat(quat).apply([0.0, 0.0, 1.0])[:, 2]
    return np.where(
        up > math.cos(math.radians(30)),
        "upright",
        np.where(up < -math.cos(math.radians(30)), "flipped", "side"),
    )


def _kind(robust: bool, stays: bool, mj_robust: bool) -> str | None:
    if robust and not stays:
        return "robust in Bullet, moves at rest in MuJoCo"
    if robust and not mj_robust:
        return "robust in Bullet, not robust in MuJoCo (stays at rest)"
    if not robust and mj_robust:
        return "not robust in Bullet, robust in MuJoCo"
    return None


def _describe(
    check: dict,
    i: int,
    pos: np.ndarray,
    quat: np.ndarray,
    labels: StabilityResults,
    mj: StabilityResults,
    drift: tuple[float, float],
) -> str:
    tilt = math.degrees(math.acos(np.clip(Rotation.from_quat(quat).apply([0, 0, 1.0])[2], -1, 1)))
    mode = _mode(quat[None])[0]
    where = np.round(pos * 1000, 1).tolist()
    return (
        f"{check['scenario']} placement {i}: object +z tilted {tilt:.0f}° from up ({mode}), "
        f"origin at {where} mm; Bullet σ_DR mean {labels.variance_mean[i]:.2e}, "
        f"MuJoCo σ_DR mean {mj.variance_mean[i]:.2e}; MuJoCo drift at rest "
        f"{drift[0] * 1000:.2f} mm / {math.degrees(drift[1]):.2f}° in 1 s"
    )


def _quick_placements(
    engine: str,
    evaluator: EvaluatorBase,
    spec: ScenarioSpec,
    budget: int,
    seed: int,
    optimizer_name: str,
) -> tuple[dict, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A quick search in one engine, its placements (optimiser elites) and DR draws.

    Returns:
        The search's info, the elites' (k,) indices into the evaluation log, their
        (k, 3) positions (m) and (k, 4) quaternions in the support frame, and
        (k, trials) perturbation draws from ``seed``.
    """
    info, outcome = searches({engine: evaluator}, budget, seed, optimizer_name)[engine]
    idx = outcome.optimizer_elites
    pos, quat = outcome.log.drops.final_pos[idx], outcome.log.drops.final_quat[idx]
    perturbations = draw_perturbations(np.random.default_rng(seed), len(idx), spec.dr.trials)
    return info, idx, pos, quat, perturbations


def crosscheck_scenarios(
    names: list[str], budget: int, seed: int, optimizer_name: str = "cma_mae"
) -> dict:
    rows, kinds, examples, modes = [], Counter(), {}, {}
    for name in names:
        spec = load_scenario(name)
        resolved = resolve_scenario(spec)
        with Evaluator(resolved) as bullet, MujocoEvaluator(resolved) as mj:
            info, idx, pos, quat, perturbations = _quick_placements(
                "bullet", bullet, spec, budget, seed, optimizer_name
            )
            t0 = time.perf_counter()
            labels = bullet.stability_test(pos, quat, perturbations)
            dr_s = time.perf_counter() - t0
            t0 = time.perf_counter()
            check = mj.crosscheck(pos, quat, perturbations)
            check_s = time.perf_counter() - t0
        robust, stays, mj_robust = labels.robust, check.stays, check.robust
        row = {
            "scenario": name,
            "kind": scenario_kind(name),
            "placements": len(idx),
            **_confirmation(labels, check),
            "search_s_per_eval": round(info["seconds"] / budget, 5),
            "dr_s_per_placement": round(dr_s / max(len(idx), 1), 4),
            "crosscheck_s_per_placement": round(check_s / max(len(idx), 1), 4),
            "median_pos_drift_mm": round(float(np.median(check.pos_drift)) * 1e3, 3)
            if len(idx)
            else None,
        }
        rows.append(row)
        print(json.dumps(row), flush=True)
        for i in range(len(idx)):
            kind = _kind(bool(robust[i]), bool(stays[i]), bool(mj_robust[i]))
            if kind is None:
                continue
            kinds[(name, kind)] += 1
            if (name, kind) not in examples:
                examples[(name, kind)] = _describe(
                    row,
                    i,
                    pos[i],
                    quat[i],
                    labels,
                    check.stability,
                    (float(check.pos_drift[i]), float(check.rot_drift[i])),
                )
        if scenario_kind(name) == "table-top":
            modes[name] = _modes(quat, labels, check)
    return {
        "budget": budget,
        "rows": rows,
        "disagreements": [
            {"scenario": s, "kind": k, "count": c, "example": examples[(s, k)]}
            for (s, k), c in sorted(kinds.items())
        ],
        "modes": modes,
    }


def bullet_checks_mujoco(
    names: list[str], budget: int, seed: int, optimizer_name: str = "cma_mae"
) -> dict:
    """Part 4: MuJoCo-searched placements cross-checked in Bullet, fast and full length.

    Per scenario: a quick MuJoCo search, MuJoCo DR labels, then Bullet's cross-check
    twice on the same placements and draws: with its early exits (the job's stage) and
    without (every step of the 1 s at rest and of every DR trial). Reports how many
    MuJoCo-robust placements Bullet confirms, whether the early exits change any bit,
    and what each costs per placement.
    """
    rows = []
    full_params = CrossCheckParams(early_exit=False)
    for name in names:
        spec = load_scenario(name)
        resolved = resolve_scenario(spec)
        with Evaluator(resolved) as bullet, MujocoEvaluator(resolved) as mj:
            info, idx, pos, quat, perturbations = _quick_placements(
                "mujoco", mj, spec, budget, seed, optimizer_name
            )
            labels = mj.stability_test(pos, quat, perturbations)
            t0 = time.process_time()
            fast = bullet.crosscheck(pos, quat, perturbations)
            fast_s = time.process_time() - t0
            t0 = time.process_time()
            full = bullet.crosscheck(pos, quat, perturbations, full_params, early_exit=False)
            full_s = time.process_time() - t0
        robust, n = labels.robust, max(len(idx), 1)

        def share(mask: np.ndarray, of: np.ndarray) -> float | None:
            return round(float(mask[of].mean()), 4) if of.any() else None

        row = {
            "scenario": name,
            "kind": scenario_kind(name),
            "placements": len(idx),
            "mujoco_robust": int(robust.sum()),
            "robust_bt_stays": share(fast.stays, robust),
            "robust_bt_robust": share(fast.robust, robust),
            "nonrobust_bt_robust": share(fast.robust, ~robust),
            # robust_in both_engines (the default): the exported robust placements
            "engines_agree": int((robust & fast.robust).sum()),
            "engines_agree_bt_stays": share(fast.stays, robust & fast.robust),
            "early_exit_equal_stays": share(fast.stays == full.stays, np.ones(len(idx), bool)),
            "early_exit_equal_robust": share(fast.robust == full.robust, np.ones(len(idx), bool)),
            "max_drift_difference_mm": round(
                float(np.max(np.abs(fast.pos_drift - full.pos_drift), initial=0.0)) * 1e3, 4
            ),
            "crosscheck_cpu_s_per_placement": round(fast_s / n, 4),
            "full_length_cpu_s_per_placement": round(full_s / n, 4),
            "search_s_per_eval": round(info["seconds"] / budget, 5),
        }
        rows.append(row)
        print(json.dumps(row), flush=True)
    robust_total = sum(r["mujoco_robust"] for r in rows)
    confirmed = sum(round((r["robust_bt_stays"] or 0.0) * r["mujoco_robust"]) for r in rows)
    agreed = sum(r["engines_agree"] for r in rows)
    agreed_stays = sum(
        round((r["engines_agree_bt_stays"] or 0.0) * r["engines_agree"]) for r in rows
    )
    return {
        "budget": budget,
        "rows": rows,
        "mujoco_robust": robust_total,
        "robust_bt_stays_overall": round(confirmed / robust_total, 4) if robust_total else None,
        "engines_agree": agreed,
        "engines_agree_bt_stays_overall": round(agreed_stays / agreed, 4) if agreed else None,
    }


# -- the settings study ---------------------------------------------------------------


def _analytic(folder: Path, slope_deg: float = 0.0, mu: float = 0.8) -> ResolvedScenario:
    half = math.radians(slope_deg) / 2.0
    return resolve_scenario(
        ScenarioSpec.model_validate(
            {
                "name": "study",
                "object": {
                    "mesh": str(folder / "cube.stl"),
                    "mass": 0.2,
                    "friction": [mu, 0.001, 0.0001],
                },
                "support": {
                    "mesh": str(folder / "plane.stl"),
                    "friction": [mu, 0.001, 0.0001],
                    "pose": {"quaternion": [math.sin(half), 0.0, 0.0, math.cos(half)]},
                },
            }
        )
    )


def settings_study(seed: int, n_poses: int) -> dict:
    """Resting drift, creep and agreement with Bullet per MuJoCo setting."""
    folder = Path(tempfile.mkdtemp(prefix="placeit-study-"))
    trimesh.creation.box((0.05,) * 3).export(folder / "cube.stl")
    plane = trimesh.creation.box((1.0, 1.0, 0.02))
    plane.apply_translation((0.0, 0.0, -0.01))
    plane.export(folder / "plane.stl")
    flat, slope10, slope30 = (
        _analytic(folder),
        _analytic(folder, 10.0),
        _analytic(folder, 30.0, 0.5),
    )
    mug = resolve_scenario(load_scenario("mug-on-table"))
    base = MujocoSettings()
    settings = {
        "S0 MuJoCo defaults (pyramidal, condim 3)": replace(
            base,
            cone="pyramidal",
            impratio=1.0,
            noslip_iterations=0,
            condim=3,
            solref=(0.02, 1.0),
            solimp=(0.9, 0.95, 0.001, 0.5, 2.0),
            integrator="euler",
        ),
        "S1 elliptic, condim 6": replace(
            base,
            impratio=1.0,
            noslip_iterations=0,
            solref=(0.02, 1.0),
            solimp=(0.9, 0.95, 0.001, 0.5, 2.0),
        ),
        "S2 + impratio 10": replace(
            base, noslip_iterations=0, solref=(0.02, 1.0), solimp=(0.9, 0.95, 0.001, 0.5, 2.0)
        ),
        "S3 + noslip 3": replace(base, solref=(0.02, 1.0), solimp=(0.9, 0.95, 0.001, 0.5, 2.0)),
        "S4 + solimp 0.95/0.99": replace(base, solref=(0.02, 1.0)),
        "S5 + solref 0.01 (chosen)": base,
        "S5 noslip 1": replace(base, noslip_iterations=1),
        "S5 with condim 3": replace(base, condim=3),
        "S5 pyramidal": replace(base, cone="pyramidal", impratio=1.0),
        "S5 solimp 0.99/0.999": replace(base, solimp=(0.99, 0.999, 0.001, 0.5, 2.0)),
        "S5 dt/2 (2 substeps)": replace(base, substeps=2),
        "S5 + 1 mm touch gap": replace(base, touch_distance=1e-3),
    }
    # Bullet's resting mug poses (upright, on its side, flipped) and Bullet successes.
    rng = np.random.default_rng(seed)
    with Evaluator(mug) as bullet:
        q = Rotation.from_euler("x", [[0.0], [90.0], [180.0]], degrees=True).as_quat()
        rest = bullet.evaluate_poses(np.array([[0, 0, 0.01], [0, 0, 0.06], [0, 0, 0.13]]), q)
        genomes = rng.uniform(-1.0, 1.0, size=(6 * n_poses, 6))
        drops = bullet.evaluate(genomes)
        ok = np.flatnonzero(drops.success)[:n_poses]
        pos, quat = drops.final_pos[ok], drops.final_quat[ok]
        perturbations = draw_perturbations(rng, len(ok), mug.spec.dr.trials)
        labels = bullet.stability_test(pos, quat, perturbations)
        sample = genomes[: 2 * n_poses]
        t0 = time.perf_counter()
        bullet_sample = bullet.evaluate(sample)
        bullet_s = time.perf_counter() - t0
    if not np.all(rest.success):
        raise RuntimeError(f"Bullet's mug did not come to rest: {rest.status_names()}")
    rows = {}
    for label, st in settings.items():
        row: dict[str, object] = {}
        for case, scenario, seconds in (
            ("cube_flat", flat, 5.0),
            ("slope_10deg", slope10, 5.0),
            ("slope_30deg_mu_0.5", slope30, 1.0),
        ):
            with MujocoEvaluator(scenario, settings=st) as ev:
                d, a = ev.resimulate_drift(
                    np.array([[0, 0, 0.025]]),
                    np.array([[0, 0, 0, 1.0]]),
                    steps=round(seconds / scenario.spec.sim.dt),
                )
            row[case] = {
                "mm": round(float(d[0]) * 1e3, 3),
                "deg": round(math.degrees(float(a[0])), 3),
            }
        with MujocoEvaluator(mug, settings=st) as ev:
            d, a = ev.resimulate_drift(rest.final_pos, rest.final_quat, steps=5 * 240)
            row["mug_upright_side_flipped_5s_mm"] = np.round(d * 1e3, 3).tolist()
            row["mug_upright_side_flipped_5s_deg"] = np.round(np.degrees(a), 3).tolist()
            check = ev.crosscheck(pos, quat, perturbations)
            row["bullet_successes_mj_stays"] = round(float(check.stays.mean()), 4)
            row["dr_label_agreement"] = round(float(np.mean(check.robust == labels.robust)), 4)
            row["bullet_robust_mj_robust"] = round(float(check.robust[labels.robust].mean()), 4)
            ev.evaluate(sample[:20])
            t0 = time.perf_counter()
            mj = ev.evaluate(sample)
            mj_s = time.perf_counter() - t0
            row["drop_agreement"] = round(float(np.mean(mj.success == bullet_sample.success)), 4)
            row["mujoco_evals_per_s"] = round(len(sample) / mj_s, 1)
        rows[label] = row
        print(json.dumps({label: row}), flush=True)
    return {
        "poses": len(ok),
        "bullet_robust": int(labels.robust.sum()),
        "bullet_evals_per_s": round(len(sample) / bullet_s, 1),
        "settings": rows,
    }


def machine() -> dict:
    return {
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
        "cpus": os.cpu_count(),
        "load_avg": [round(x, 2) for x in os.getloadavg()],
        "mujoco": mujoco.__version__,
        "pybullet": getattr(pybullet, "__version__", "3.2.x"),
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="mug-on-table")
    parser.add_argument("--n", type=int, default=2000, help="genomes of part 1")
    parser.add_argument("--budget", type=int, default=20000, help="evaluations of part 2")
    parser.add_argument(
        "--quick-budget", type=int, default=3000, help="evaluations per scenario, parts 3 and 4"
    )
    parser.add_argument(
        "--scenarios", nargs="*", default=None, help="parts 3 and 4 (default: all nine)"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--study", action="store_true", help="run the MuJoCo settings study only")
    parser.add_argument("--study-poses", type=int, default=150)
    parser.add_argument(
        "--optimizer",
        choices=[o.value for o in OptimizerName],
        default="cma_mae",
        help="optimiser of the searches of parts 2 and 3",
    )
    parser.add_argument(
        "--warm-up-budget",
        type=int,
        default=600,
        help="evaluations of the JIT warm-up search before timing (0: none)",
    )
    parser.add_argument(
        "--parts", type=int, nargs="*", default=[1, 2, 3], help="which parts to run (1 2 3 4)"
    )
    args = parser.parse_args()

    if args.study:
        study = settings_study(args.seed, args.study_poses)
        print(json.dumps({"study": study, **machine()}))
        return
    spec = load_scenario(args.scenario)
    t0 = time.perf_counter()
    if args.warm_up_budget > 0:
        warm_up(args.seed, args.warm_up_budget, args.optimizer)
    result: dict[str, object] = {}
    if 1 in args.parts:
        part1 = compare_evaluators(spec, args.n, args.seed)
        print(json.dumps({"part1": part1}), flush=True)
        rates = part1["evals_per_s"]
        result |= {
            "bullet_evals_per_s": rates["bullet_1"],
            "mujoco_evals_per_s": rates["mujoco_1"],
            "mujoco_threads": 1,
            "agreement": part1["agreement"],
            "evals_per_s_2": {
                "bullet_processes": rates["bullet_2"],
                "mujoco_threads": rates["mujoco_2"],
            },
            "status_agreement": part1["status_agreement"],
        }
    if 2 in args.parts:
        part2 = search_comparison(spec, args.budget, args.seed, args.optimizer)
        print(json.dumps({"part2": part2}), flush=True)
        result |= {
            "coverage_20k": {
                "bullet": part2["bullet"]["coverage"],
                "mujoco": part2["mujoco"]["coverage"],
            },
            "crosscheck_share_of_20k_job": part2["job"]["crosscheck_share_of_job"],
        }
    quick = (args.scenarios or builtin_scenario_names(), args.quick_budget, args.seed)
    if 3 in args.parts:
        part3 = crosscheck_scenarios(*quick, args.optimizer)
        print(json.dumps({"part3": part3}), flush=True)
        keys = ("placements", "robust", "robust_mj_stays", "robust_mj_robust")
        keys += ("nonrobust_mj_stays", "nonrobust_mj_robust")
        result["crosscheck"] = {r["scenario"]: {k: r[k] for k in keys} for r in part3["rows"]}
    if 4 in args.parts:
        part4 = bullet_checks_mujoco(*quick, args.optimizer)
        print(json.dumps({"part4": part4}), flush=True)
        result["bullet_checks_mujoco"] = {
            "robust_bt_stays_overall": part4["robust_bt_stays_overall"],
            "rows": {r["scenario"]: r for r in part4["rows"]},
        }
    result |= {"seconds": round(time.perf_counter() - t0, 1), **machine()}
    print(json.dumps(result))


if __name__ == "__main__":
    main()
