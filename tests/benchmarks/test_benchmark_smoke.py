"""Every benchmark script runs: a tiny budget, its JSON last line, the keys that matter.

Each script of ``benchmarks/`` (but the helpers in :data:`HELPERS`) is run as a
subprocess, as a person runs it, on a budget that takes seconds, from a temporary
working folder; whatever it writes (caches, results, data folders) goes into that
folder, never into ``benchmarks/``. The checks are on the structure and the invariants
of its last line (one JSON object, docs/design.md §6b), never on timings. Scripts that
start Ray get an embedded local Ray of 2 CPUs through their own flag.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[2]
BENCHMARKS = ROOT / "benchmarks"
PLACEIT = Path(sys.executable).parent / "placeit"

#: Scripts of ``benchmarks/`` that are not benchmarks (a viewer; modules the others import).
HELPERS = frozenset({"show_dataset.py", "host.py", "object_files.py"})

#: The scripts a smoke test below runs (filled by :func:`smoke`).
SMOKED: set[str] = set()

_TestFn = Callable[..., None]


def smoke(script: str) -> Callable[[_TestFn], _TestFn]:
    """Mark a test as the smoke test of ``benchmarks/<script>``."""

    def register(test: _TestFn) -> _TestFn:
        SMOKED.add(script)
        return test

    return register


def run_benchmark(script: str, *args: str, cwd: Path) -> dict[str, Any]:
    """Run ``benchmarks/<script> args…`` in ``cwd``; its last line of output, parsed.

    ``RAY_ADDRESS`` is dropped so that a Ray script starts its own embedded Ray.
    """
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    proc = subprocess.run(
        [sys.executable, str(BENCHMARKS / script), *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 0, f"{script} exited {proc.returncode}:\n{proc.stderr[-4000:]}"
    lines = proc.stdout.strip().splitlines()
    assert lines, f"{script} printed nothing:\n{proc.stderr[-4000:]}"
    result = json.loads(lines[-1])
    assert isinstance(result, dict), f"{script}'s last line is not a JSON object"
    return result


def is_share(value: object) -> bool:
    return isinstance(value, int | float) and 0.0 <= value <= 1.0


def test_every_benchmark_script_has_a_smoke_test() -> None:
    scripts = {p.name for p in BENCHMARKS.glob("*.py")}
    assert scripts >= HELPERS, "a helper listed here is gone: update HELPERS"
    assert scripts - HELPERS == SMOKED


# -- engine only, seconds each ----------------------------------------------------------


@smoke("calibration.py")
def test_calibration(tmp_path: Path) -> None:
    out = run_benchmark("calibration.py", "--n", "10", "--seed", "0", cwd=tmp_path)
    assert 0 < out["cube_at_rest_n"] <= 10
    assert set(out["sphere_rolling"]) == {"2deg", "5deg", "10deg", "20deg"}
    assert set(out["settle_steps"]) == {"mug-on-table", "banana-on-table", "power-drill-on-table"}
    assert all(0 <= row["n"] <= 10 for row in out["settle_steps"].values())


@smoke("evaluator.py")
def test_evaluator(tmp_path: Path) -> None:
    out = run_benchmark("evaluator.py", "--n", "20", "--seed", "0", cwd=tmp_path)
    keys = ("evals_per_s", "steps_per_eval", "raw_steps_per_s", "naive_evals_per_s")
    keys += ("speedup", "agreement", "overhead")
    assert set(keys) <= set(out)  # the last line's contract (docs/design.md §6c)
    assert out["scenario"] == "mug-on-table" and out["n"] == 20
    assert sum(out["statuses"].values()) == 20
    assert is_share(out["agreement"])
    # The naive loop always simulates T steps; the shipped one stops early.
    assert out["naive_steps_per_eval"] >= out["steps_per_eval"]


@smoke("success_rates.py")
def test_success_rates(tmp_path: Path) -> None:
    out = run_benchmark(
        "success_rates.py", "--n", "20", "--scenarios", "mug-on-table", cwd=tmp_path
    )
    row = out["scenarios"]["mug-on-table"]
    assert out["n"] == 20 and sum(row["statuses"].values()) == 20
    assert row["success_rate"] == row["statuses"]["success"] / 20
    assert row["stay_put"] is None or is_share(row["stay_put"])


@smoke("support_collision.py")
def test_support_collision(tmp_path: Path) -> None:
    out = run_benchmark(
        "support_collision.py",
        *("--n", "10", "--scenarios", "mug-on-table", "hanging-mug"),
        cwd=tmp_path,
    )
    # The table is convex (one shape either way): only the rack is compared.
    assert set(out["scenarios"]) == {"hanging-mug"}
    row = out["scenarios"]["hanging-mug"]
    assert row["support_parts"] > 1
    assert all(is_share(row[k]) for k in ("trimesh_success", "hulls_success", "agreement"))


@smoke("checkpoints.py")
def test_checkpoints(tmp_path: Path) -> None:
    out = run_benchmark(
        "checkpoints.py",
        *("--method", "rand_sample", "--budget", "1000", "--every", "500"),
        *("--dir", str(tmp_path)),
        cwd=tmp_path,
    )
    assert (out["method"], out["budget"], out["checkpoint_every"]) == ("rand_sample", 1000, 500)
    for kind in ("incremental", "full_state"):
        assert out[kind]["bytes_written"] >= out[kind]["last_checkpoint_bytes"] > 0
    assert list(tmp_path.iterdir()) == []  # its files went into a temporary folder, now gone


@smoke("long_horizon.py")
def test_long_horizon(tmp_path: Path) -> None:
    curves = tmp_path / "curves.csv"
    curves.write_text(
        "scenario,method,seed,budget,evaluations,filled\n"
        + "".join(
            f"stack-bowl,{method},{seed},{budget},{e},{cells * e // budget}\n"
            for method, budget, cells in (("rand_sample", 100_000, 300), ("me_scs", 20_000, 400))
            for seed in (0, 1)
            for e in range(20_000, budget + 1, 20_000)
        )
    )
    out = run_benchmark("long_horizon.py", "--curves", str(curves), cwd=tmp_path)
    assert out["benchmark"] == "long_horizon"
    row = out["comparisons"]["stack-bowl me_scs"]
    assert row["qd_cells_at_20k"] == [400, 400]
    assert row["rand_cells_at_100k"] == {"0": 300, "1": 300}
    assert row["rand_below_qd_at_100k_on_every_seed"] is True


# -- searches and DR on small budgets -----------------------------------------------------


@pytest.mark.slow
@smoke("definitions.py")
def test_definitions(tmp_path: Path) -> None:
    out = run_benchmark(
        "definitions.py", "--scenarios", "mug-on-table", "--budget", "100", cwd=tmp_path
    )
    variants = {
        "contact_window": ("last", "all"),
        "contact_orientation": ("free", "cone"),
        "perturbation": ("kick", "paper"),
    }
    for switch, kinds in variants.items():
        row = out[switch]["mug-on-table"]
        assert set(kinds) <= set(row)
    window = out["contact_window"]["mug-on-table"]
    assert all(is_share(window[k]["success_rate"]) for k in ("last", "all"))
    dr = out["perturbation"]["mug-on-table"]
    assert dr["kick"]["placements"] == dr["paper"]["placements"]  # the same placements


@pytest.mark.slow
@smoke("dr.py")
def test_dr(tmp_path: Path) -> None:
    out = run_benchmark(
        "dr.py",
        *("--scenarios", "mug-on-table", "--optimizer", "random", "--budget", "200"),
        *("--max-placements", "3", "--headline-budget", "100"),
        cwd=tmp_path,
    )
    keys = ("speedup", "agreement", "dr_seconds", "search_seconds", "dr_over_search")
    assert set(keys) <= set(out)
    row = out["scenarios"]["mug-on-table"]
    assert 0 < row["placements"] <= 3 and is_share(row["agreement"])
    # The fast test never simulates more than the full-length one.
    assert row["fast_steps_per_placement"] <= row["full_steps_per_placement"]
    assert out["headline"]["method"] == "random"


@pytest.mark.slow
@smoke("methods.py")
def test_methods_writes_its_cache_and_results_where_it_is_told(tmp_path: Path) -> None:
    cache, results = tmp_path / "cache", tmp_path / "results"
    out = run_benchmark(
        "methods.py",
        *("--scenarios", "mug-on-table", "--methods", "rand_sample", "--seeds", "0"),
        *("--budget", "500", "--jobs", "1", "--dr-max", "2"),
        *("--cache", str(cache), "--results", str(results)),
        cwd=tmp_path,
    )
    assert out["failed_runs"] == []
    coverage = out["budgets"]["500"]["mug-on-table"]["coverage_at_budget"]["rand_sample"]
    assert out["reachable_set"]["mug-on-table"]["of_total"] == coverage
    assert len(list(cache.glob("*.json"))) == 1
    assert {"curves.csv", "runs.csv", "summary.md"} <= {p.name for p in results.iterdir()}

    # The same run in MuJoCo is a run of its own: its own record, column and label.
    out = run_benchmark(
        "methods.py",
        *("--scenarios", "mug-on-table", "--methods", "rand_sample", "--seeds", "0"),
        *("--budget", "500", "--jobs", "1", "--dr-max", "0", "--engine", "mujoco"),
        *("--cache", str(cache), "--results", str(results)),
        cwd=tmp_path,
    )
    records = [json.loads(p.read_text()) for p in cache.glob("*.json")]
    assert sorted(r["config"]["sim"]["engine"] for r in records) == ["bullet", "mujoco"]
    summary = out["budgets"]["500"]
    assert set(summary) == {"mug-on-table", "mug-on-table (MuJoCo)"}
    # One reachable-set estimate per engine: the Bullet one is still the Bullet run's.
    assert set(out["reachable_set"]) == set(summary)
    assert out["reachable_set"]["mug-on-table"]["of_total"] == coverage
    assert summary["mug-on-table"]["coverage_at_budget"]["rand_sample"] == coverage
    assert summary["mug-on-table (MuJoCo)"]["coverage_at_budget"]["rand_sample"] > 0
    runs_csv = (results / "runs.csv").read_text()
    assert "rand_sample@engine=mujoco" in runs_csv


@pytest.mark.slow
@smoke("resolution.py")
def test_resolution_rebins_the_runs_that_stored_their_measures(tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    run_benchmark(
        "methods.py",
        *("--scenarios", "mug-on-table", "--methods", "rand_sample", "--seeds", "0"),
        *("--budget", "500", "--jobs", "1", "--dr-max", "0", "--store-measures"),
        *("--cache", str(cache), "--results", str(tmp_path / "results")),
        cwd=tmp_path,
    )
    (record,) = [json.loads(p.read_text()) for p in cache.glob("*.json")]
    out = run_benchmark(
        "resolution.py", *("--cache", str(cache), "--resolutions", "6", "4", "3"), cwd=tmp_path
    )
    row = out["scenarios"]["mug-on-table"]["500"]["rand_sample"]
    # At the run's own resolution the re-binned cells are the run's own.
    assert row["6"]["native_matches"] is True
    assert row["6"]["filled"] == [record["filled"][-1]]
    # A coarser grid never has more filled cells; every row is its own reference.
    assert row["6"]["filled"][0] >= row["4"]["filled"][0] >= row["3"]["filled"][0] > 0
    assert {row[r]["ratio_to_reference"] for r in ("6", "4", "3")} == {1.0}


@pytest.mark.slow
@smoke("engines.py")
def test_engines(tmp_path: Path) -> None:
    out = run_benchmark(
        "engines.py",
        *("--n", "10", "--budget", "100", "--quick-budget", "100", "--scenarios", "mug-on-table"),
        *("--optimizer", "random", "--warm-up-budget", "0", "--parts", "1", "2", "3", "4"),
        cwd=tmp_path,
    )
    assert is_share(out["agreement"])
    assert {"bullet_evals_per_s", "mujoco_evals_per_s", "coverage_20k"} <= set(out)
    row = out["crosscheck"]["mug-on-table"]
    assert 0 <= row["robust"] <= row["placements"]
    reverse = out["bullet_checks_mujoco"]["rows"]["mug-on-table"]
    assert 0 <= reverse["mujoco_robust"] <= reverse["placements"]
    assert reverse["early_exit_equal_stays"] is None or is_share(reverse["early_exit_equal_stays"])


@smoke("step_cost.py")
def test_step_cost_compares_cheaper_physics_with_the_default_on_the_same_genomes(
    tmp_path: Path,
) -> None:
    args = ("--scenarios", "mug-on-table", "--n", "40", "--solver-iterations", "10")
    out = run_benchmark("step_cost.py", *args, "--hull-vertices", "16", cwd=tmp_path)
    assert out["benchmark"] == "step_cost"
    rows = out["scenarios"]["mug-on-table"]
    assert set(rows) == {"default", "solver_iterations=10", "hull_vertices=16"}
    assert rows["default"]["success_agreement"] == 1.0
    assert rows["default"]["cpu_vs_default"] == 1.0
    for row in rows.values():
        assert is_share(row["success_agreement"]) and row["steps"] > 0 and row["cpu_s"] > 0
        assert 0 <= row["successes"] <= 40


@smoke("grasp_step_cost.py")
def test_grasp_step_cost_compares_cheaper_grasp_tests_with_the_default_on_the_same_poses(
    tmp_path: Path,
) -> None:
    args = ("--scenarios", "mug-on-table", "--n", "6", "--grasp-budget", "40")
    variants = ("--solver-iterations", "5", "--residuals", "1e-4", "--palm-vertices", "32")
    out = run_benchmark("grasp_step_cost.py", *args, *variants, cwd=tmp_path)
    assert out["benchmark"] == "grasp_step_cost"
    row = out["scenarios"]["mug-on-table"]
    assert 0 < row["poses"] <= 6
    rows = row["variants"]
    assert set(rows) == {
        "default",
        "solver_iterations=5",
        "residual=0.0001",
        "pyramid_friction",
        "palm_vertices=32",
    }
    assert rows["default"]["status_agreement"] == rows["default"]["test_agreement"] == 1.0
    assert rows["default"]["cpu_vs_default"] == 1.0
    for variant in rows.values():
        assert is_share(variant["status_agreement"]) and is_share(variant["test_agreement"])
        assert variant["steps"] > 0 and variant["cpu_s"] > 0
        assert 0 <= variant["successes"] <= row["poses"]


@smoke("decompositions.py")
def test_decompositions_rechecks_each_engines_robust_placements_with_other_hulls(
    tmp_path: Path,
) -> None:
    args = ("--objects", "cracker_box", "--budget", "100", "--processes", "1")
    out = run_benchmark("decompositions.py", *args, cwd=tmp_path)
    assert out["benchmark"] == "decompositions"
    (row,) = out["objects"]
    assert row["object"] == "cracker_box" and row["alt_hulls"] >= 1
    for engine in ("bullet", "mujoco"):
        run = row[engine]
        assert 0 < run["robust"] <= run["placements"]
        for check in ("bullet", "mujoco"):
            assert is_share(run[f"alt_{check}_stays"])
            # the moved count and the share describe the same robust placements
            moved = run[f"alt_{check}_moved"]
            assert moved == round((1.0 - run[f"alt_{check}_stays"]) * run["robust"])
        assert out["by_engine"][engine]["robust"] == run["robust"]


@pytest.mark.slow
@smoke("qdgp.py")
def test_qdgp(tmp_path: Path) -> None:
    out = run_benchmark(
        "qdgp.py",
        *("--objects", "peg", "--methods", "random", "--grasp-budget", "50"),
        *("--place-method", "random", "--place-budget", "100", "--max-placements", "3"),
        *("--dr-trials", "1", "--pairs-per-placement", "2"),
        cwd=tmp_path,
    )
    assert out["benchmark"] == "qdgp"
    peg = out["objects"]["peg"]
    assert peg["pairing_grasps_from"] == "random"
    assert peg["grasps"]["random"]["filled_cells"] <= peg["grasps"]["random"]["successes"]
    assert peg["pairs"]["peg-in-hole"]["placements"] <= 3


@pytest.mark.slow
@smoke("pairing.py")
def test_pairing_replays_a_qdgp_dataset(tmp_path: Path) -> None:
    dataset = tmp_path / "qdgp"
    made = subprocess.run(
        [
            str(PLACEIT),
            *("run", "mug-on-table", "--method", "rand_sample", "--budget", "200"),
            *("--seed", "0", "--dr-trials", "1", "--workers", "1"),
            *("--qdgp", "--grasp-budget", "100", "--pairs-per-placement", "2"),
            *("--pair-placements", "3", "--no-report", "--out", str(dataset)),
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        check=False,
    )
    assert made.returncode == 0, made.stderr[-4000:]
    out = run_benchmark("pairing.py", str(dataset), "--placements", "3", cwd=tmp_path)
    assert out["benchmark"] == "pairing"
    row = out["datasets"][str(dataset)]
    # A replay of the job's own results: the same flags as the dataset stored.
    assert row["agreement_with_stored"] == 1.0


@pytest.mark.slow
@smoke("deploy.py")
def test_deploy(tmp_path: Path) -> None:
    out = run_benchmark(
        "deploy.py",
        *("--scenarios", "mug-on-table", "--worlds", "bullet-dr", "--episodes", "1"),
        *("--budget", "300", "--dr-trials", "3", "--grasp-budget", "400"),
        *("--pairs-per-placement", "3", "--pair-placements", "10", "--pick-budget", "300"),
        *("--selects", "random", "robust"),
        cwd=tmp_path,
    )
    assert out["benchmark"] == "deploy"
    mug = out["scenarios"]["mug-on-table"]
    for select in ("random", "robust"):  # --selects random robust: the paper's two
        world = mug[select]["worlds"]["bullet-dr"]
        assert world["episodes"] == 1 and sum(world["outcomes"].values()) == 1
        assert world["executed"] in (0, 1) and world["success_interval"] is not None
    shares = mug["qdgp"]  # per release simulated and per candidate pair (rejects included)
    assert shares["valid_pairs"] <= shares["releases_simulated"] <= shares["candidate_pairs"]
    assert set(out["pooled"]) == {"random", "robust"}
    assert (
        tmp_path / "deploy-bench" / "datasets" / "mug-on-table" / "deployments.parquet"
    ).is_file()


@smoke("throughput.py")
def test_throughput_runs_a_whole_job_in_each_engine(tmp_path: Path) -> None:
    args = ("--budget", "200", "--processes", "1", "--raw-sample", "40")
    out = run_benchmark("throughput.py", *args, cwd=tmp_path)
    assert out["benchmark"] == "throughput"
    bullet, mujoco = out["runs"]
    assert (bullet["engine"], mujoco["engine"]) == ("bullet", "mujoco")
    for run in (bullet, mujoco):
        assert run["evaluations"] == 200 and run["cpu_s"] > 0
        # Each engine's job is cross-checked in the other (MuJoCo's in Bullet).
        assert {"search", "dr", "crosscheck", "labels", "dataset"} <= set(run["stage_cpu_s"])
        assert set(run["stage_wall_s"]) <= set(run["stage_cpu_s"])
        assert sum(run["stage_cpu_s"].values()) <= run["cpu_s"] + 0.05
        # robust (robust in both engines, the default) never exceeds the search's own
        assert run["robust"] <= run["robust_search_engine"]
        # The raw replay: a sample of the job's own simulated evaluations, in its engine.
        raw = run["raw"]
        assert raw["engine"] == run["engine"] and 0 < raw["evaluations"] <= 40
        assert raw["steps"] > 0 and raw["search_over_raw"] > 0
    assert set(out["mujoco_over_bullet"]) >= {"cpu_s", "robust_per_cpu_minute"}


@smoke("heatmap_weights.py")
def test_heatmap_weights_compares_the_three_maps(tmp_path: Path) -> None:
    dataset = tmp_path / "mug"
    made = subprocess.run(
        [
            str(PLACEIT),
            *("run", "mug-on-table", "--method", "rand_sample", "--budget", "100"),
            *("--seed", "0", "--dr-trials", "1", "--workers", "1", "--no-report"),
            *("--out", str(dataset)),
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        check=False,
    )
    assert made.returncode == 0, made.stderr[-4000:]
    out = run_benchmark("heatmap_weights.py", str(dataset), cwd=tmp_path)
    assert out["benchmark"] == "heatmap_weights" and out["placements"] > 0
    assert set(out["pairs"]) == {"robustness~paper", "robustness~frequency", "paper~frequency"}
    # f_min = −10⁴: the paper's weight is the contact frequency.
    assert out["pairs"]["paper~frequency"]["max_abs_difference"] < 1e-9


# -- services and Ray --------------------------------------------------------------------


@pytest.mark.slow
@smoke("api_load.py")
def test_api_load(tmp_path: Path) -> None:
    out = run_benchmark(
        "api_load.py",
        *("--target", "serve", "--idle", "--clients", "4", "--duration", "2"),
        *("--warmup", "0.5", "--settle", "0", "--data-dir", str(tmp_path / "data")),
        cwd=tmp_path,
    )
    assert {"p50_ms", "p99_ms", "rps"} <= set(out)  # docs/design.md §6c
    assert out["errors"] == 0
    assert out["p50_ms"] <= out["p99_ms"]


@pytest.mark.slow
@pytest.mark.ray
@smoke("scaling.py")
def test_scaling(tmp_path: Path) -> None:
    out = run_benchmark(
        "scaling.py",
        *("--methods", "rand_sample", "--budget", "600", "--tell-budget", "200"),
        *("--repeats", "1", "--warm-budget", "20", "--num-cpus", "2"),
        cwd=tmp_path,
    )
    keys = ("evals_per_s_1", "evals_per_s_2", "speedup_2_vs_1", "ray_overhead")
    assert set(keys) | {"archive_tells_per_s"} <= set(out)  # docs/design.md §6c
    row = out["by_method"]["rand_sample"]
    assert row["same_genomes"] is True  # Ray evaluates exactly the plain loop's genomes
    assert len(row["rounds"]) == 1


@pytest.mark.slow
@pytest.mark.ray
@smoke("ray_ceiling.py")
def test_ray_ceiling(tmp_path: Path) -> None:
    out = run_benchmark(
        "ray_ceiling.py",
        *("--method", "rand_sample", "--evaluators", "2", "4", "--jobs", "2", "--batches", "2"),
        *("--sleep-ms", "0.5", "--max-processes", "2", "--bank", "8"),
        *("--alone-batch-sizes", "1", "10", "--alone-batches", "3", "--no-alone-cma-mae"),
        *("--num-cpus", "2"),
        cwd=tmp_path,
    )
    assert out["benchmark"] == "ray_ceiling" and out["bank"]["evaluations"] == 8
    pool = out["pool"]
    assert [(r["mode"], r["evaluators"], r["processes"]) for r in pool] == [
        ("zero", 2, 2), ("sleep", 2, 2), ("zero", 4, 2), ("sleep", 4, 2)
    ]  # fmt: skip
    for row in pool:
        # Every genome asked went to an evaluator once and its result to the archive.
        assert row["evaluations"] == row["budget"] == row["evaluated_by_evaluators"] == 1000
        assert row["evals_per_s"] > 0 and row["tells_per_s"] > 0
        assert all(is_share(v) for v in row["busy"].values())
    # A result depends on its genome only: the same archive whatever the evaluators.
    assert len({json.dumps(r["archive"], sort_keys=True) for r in pool}) == 1
    assert pool[0]["archive"]["successes"] > 0
    assert all(r["efficiency"] > 0 for r in pool if r["mode"] == "sleep")
    assert set(out["saturation"]) == {"saturates_at", "linear_up_to", "max_evals_per_s"}
    (jobs,) = out["jobs"]  # two jobs at once on the 4 evaluators, 2 each
    assert jobs["jobs"] == 2 and len(jobs["per_job_evals_per_s"]) == 2
    assert jobs["evaluations"] == jobs["budget"] == jobs["evaluated_by_evaluators"] == 2000
    assert jobs["same_archives"] is True
    assert set(out["alone"]) == {"random@1", "random@10"}
    assert all(row["tells_per_s"] > 0 for row in out["alone"].values())


@pytest.mark.slow
@pytest.mark.ray
@pytest.mark.postgres
@smoke("batch_cluster.py")
def test_batch_cluster_runs_placeit_batch_on_two_nodes_and_claims_every_job_once(
    tmp_path: Path,
) -> None:
    out = run_benchmark(
        "batch_cluster.py",
        *("--jobs", "2", "--budget", "60", "--shapes", "many-ray-task"),
        *("--claim-jobs", "12", "--threads", "1", "3"),
        cwd=tmp_path,
    )
    assert out["benchmark"] == "batch_cluster"
    (row,) = out["batch"]["rows"]
    # Two real nodes; both jobs ran to their budget and wrote their datasets.
    assert (row["cluster_nodes"], row["cluster_cpus"], row["jobs"]) == (2, 2, 2)
    assert row["ok"] and row["evaluations"] == 120 and row["placements"] >= row["robust"] > 0
    assert row["cpu_s"] > 0 and len(row["claimed_after_s"]) == 2
    for database in ("sqlite", "postgresql"):
        rows = out["claims"][database]
        assert [r["threads"] for r in rows] == [1, 3]
        assert all(r["each_claimed_once"] and r["claims_per_s"] > 0 for r in rows)
        assert all(sum(r["per_thread"]) == 12 for r in rows)


@pytest.mark.slow
@pytest.mark.ray
@smoke("warm_start.py")
def test_warm_start(tmp_path: Path) -> None:
    out = run_benchmark(
        "warm_start.py",
        *("--repeats", "1", "--method", "rand_sample", "--budget", "500", "--num-cpus", "2"),
        cwd=tmp_path,
    )
    assert {"cold_first_batch_s", "prepared_first_batch_s", "prepare_s"} <= set(out)
    assert len(out["runs"]["cold"]) == len(out["runs"]["prepared"]) == 1
    assert out["runs"]["cold"][0]["prepare_s"] == 0.0


def test_api_load_reads_an_empty_or_absent_proc_file_as_no_word(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """CI's kernel leaves ``/proc/<pid>/autogroup`` empty; the sampler must not fail on it."""
    import importlib.util

    monkeypatch.syspath_prepend(str(BENCHMARKS))  # its sibling host.py, as when run

    spec = importlib.util.spec_from_file_location("api_load", ROOT / "benchmarks" / "api_load.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    empty = tmp_path / "autogroup"
    empty.write_text("")
    assert module._first_word(empty) == ""
    assert module._first_word(tmp_path / "absent") == ""
    empty.write_text("/autogroup-12 nice 0\n")
    assert module._first_word(empty) == "/autogroup-12"
    assert module.proc_sample(os.getpid()) is not None
