"""QDGP in the job pipeline: the grasps and pairs stages, their files, cache and resume.

Tiny jobs of a 5 cm cube on a plate (its grasps succeed often, so a small grasp budget
gives several), and the independent check: the release of stored pairs replayed from
the Parquet files and the meshes alone.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest
import trimesh

from placeit.engine.grasping import replay_pairs
from placeit.engine.scene import resolve_scenario
from placeit.schemas.datasets import (
    GRASP_PLACE_PAIRS_FILE,
    GRASP_PLACE_PAIRS_SCHEMA,
    GRASPS_FILE,
    GRASPS_SCHEMA,
    METADATA_KEY,
    PLACEMENTS_FILE,
)
from placeit.schemas.grasping import HandSpec, PairParams
from placeit.schemas.jobs import JobSpec
from placeit.schemas.scenario import ScenarioSpec
from placeit.workers.executors import LocalExecutor
from placeit.workers.pipeline import JobContext, JobProgress, pairing_order
from tests.conftest import analytic_spec
from tests.workers.jobs_testing import TINY_SEARCH

#: The columns the issue asks for, in order.
GRASP_COLUMNS = [
    "grasp_id",
    *[f"hand_pos_{a}" for a in "xyz"],
    *[f"hand_quat_{a}" for a in "xyzw"],
    "finger_width",
    "fitness",
    "robustness",
    *[f"m{k}" for k in range(5)],
    "method",
    "seed",
]
PAIR_COLUMNS = [
    "eval_index",
    "grasp_id",
    *[f"hand_pos_{a}" for a in "xyz"],
    *[f"hand_quat_{a}" for a in "xyzw"],
    *[f"preplace_pos_{a}" for a in "xyz"],
    *[f"preplace_quat_{a}" for a in "xyzw"],
    "finger_width",
    "collision_free",
    "approach_free",
    "release_ok",
    "release_pos_error",
    "release_rot_error",
    "valid",
    "robust",
]
QDGP = {"grasp_budget": 200, "pairs_per_placement": 3, "max_placements": 10}


def qdgp_spec(scenario: ScenarioSpec, **overrides: Any) -> JobSpec:
    """A tiny resolved QDGP job: 200 placement and 200 grasp evaluations, no cross-check."""
    data: dict[str, Any] = {
        "scenario": scenario,
        "method": "me_rand",
        "budget": 200,
        "seed": 0,
        "dr": {"trials": 2},
        "search": dict(TINY_SEARCH),
        "qdgp": dict(QDGP),
        "crosscheck": False,
        "report": False,
    }
    data.update(overrides)
    return JobSpec.model_validate(data)


@pytest.fixture(scope="module")
def cube(primitive_dir: Path) -> ScenarioSpec:
    return analytic_spec(primitive_dir, "cube.stl", name="cube-on-plate")


@pytest.fixture(scope="module")
def job(cube: ScenarioSpec, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """One QDGP job with a grasp cache; its dataset folder, cache and summary."""
    root = tmp_path_factory.mktemp("qdgp")
    spec = qdgp_spec(cube)
    summary = LocalExecutor().run(JobContext(spec, root / "out", grasp_dir=root / "grasps"))
    return {"spec": spec, "out": root / "out", "grasps": root / "grasps", "summary": summary}


def _meta(path: Path) -> dict[str, Any]:
    return json.loads(pq.read_schema(path).metadata[METADATA_KEY])


def test_a_qdgp_job_writes_grasps_pairs_and_valid_grasps(job: dict[str, Any]) -> None:
    out = job["out"]
    grasps = pq.read_table(out / GRASPS_FILE)
    pairs = pq.read_table(out / GRASP_PLACE_PAIRS_FILE)
    placements = pq.read_table(out / PLACEMENTS_FILE)
    assert grasps.column_names == GRASP_COLUMNS == GRASPS_SCHEMA.names
    assert pairs.column_names == PAIR_COLUMNS == GRASP_PLACE_PAIRS_SCHEMA.names
    assert grasps.num_rows > 0 and pairs.num_rows > 0
    g = grasps.to_pydict()
    assert set(g["method"]) == {"me_scs"} and set(g["seed"]) == {0}
    assert all(0.0 < r <= 1.0 for r in g["robustness"])
    p = pairs.to_pydict()
    assert set(p["grasp_id"]) <= set(g["grasp_id"])
    eval_index = placements.column("eval_index").to_pylist()
    assert set(p["eval_index"]) <= set(eval_index)
    for row in range(pairs.num_rows):  # valid = the three checks; a release only after both
        assert p["valid"][row] == (
            p["collision_free"][row] and p["approach_free"][row] and p["release_ok"][row]
        )
        simulated = p["release_pos_error"][row] is not None
        assert simulated == (p["collision_free"][row] and p["approach_free"][row])
    hand = np.column_stack([p[f"hand_quat_{a}"] for a in "xyzw"])
    assert np.allclose(np.linalg.norm(hand, axis=1), 1.0)
    # valid_grasps: valid pairs per placement; null where the placement was not paired.
    valid_grasps = placements.column("valid_grasps").to_pylist()
    paired = set(p["eval_index"])
    robust = placements.column("robust").to_pylist()
    n_paired = sum(v is not None for v in valid_grasps)
    assert n_paired == min(QDGP["max_placements"], placements.num_rows)
    for e, count in zip(eval_index, valid_grasps, strict=True):
        valid = sum(1 for i, v in zip(p["eval_index"], p["valid"], strict=True) if i == e and v)
        assert count is None or count == valid
        if e in paired:
            assert count is not None
    # robust placements first: if a non-robust placement was paired, every robust one was.
    paired_robust = [r for r, c in zip(robust, valid_grasps, strict=True) if c is not None]
    if not all(paired_robust):
        assert sum(robust) == sum(paired_robust)
    pair_robust = dict(zip(eval_index, robust, strict=True))
    assert p["robust"] == [pair_robust[e] for e in p["eval_index"]]
    meta = _meta(out / GRASP_PLACE_PAIRS_FILE)
    assert meta["qdgp"]["hand_frame"]["spec"]["name"] == "panda"
    assert "approach axis" in meta["qdgp"]["hand_frame"]["frame"]
    assert meta["qdgp"]["options"]["grasp_budget"] == QDGP["grasp_budget"]
    assert meta["qdgp"]["grasp_search"]["evaluations"] == QDGP["grasp_budget"]
    summary = job["summary"].qdgp
    assert summary["grasps"] == grasps.num_rows
    assert summary["pairs_checked"] == pairs.num_rows
    assert summary["valid_pairs"] == sum(p["valid"])
    assert summary["grasp_evaluations_by_this_attempt"] == QDGP["grasp_budget"]
    assert {"grasps", "pairs"} <= set(job["summary"].stage_seconds)


def test_without_qdgp_the_files_are_absent_and_valid_grasps_is_null(
    cube: ScenarioSpec, tmp_path: Path
) -> None:
    summary = LocalExecutor().run(JobContext(qdgp_spec(cube, qdgp=False), tmp_path / "out"))
    assert summary.qdgp is None
    assert not (tmp_path / "out" / GRASPS_FILE).exists()
    assert not (tmp_path / "out" / GRASP_PLACE_PAIRS_FILE).exists()
    placements = pq.read_table(tmp_path / "out" / PLACEMENTS_FILE)
    assert placements.column("valid_grasps").null_count == placements.num_rows


def test_the_grasp_cache_is_reused_by_another_scenario_with_the_same_object(
    job: dict[str, Any], primitive_dir: Path, tmp_path: Path
) -> None:
    board = trimesh.creation.box((0.6, 0.4, 0.03))
    board.apply_translation((0.0, 0.0, -0.015))
    board.export(tmp_path / "board.stl")
    data = analytic_spec(primitive_dir, "cube.stl", name="cube-on-board").model_dump(mode="json")
    data["support"]["mesh"] = str(tmp_path / "board.stl")  # another support, the same object
    other = ScenarioSpec.model_validate(data)
    spec = qdgp_spec(other, budget=150)  # another scenario and job
    summary = LocalExecutor().run(JobContext(spec, tmp_path / "out", grasp_dir=job["grasps"]))
    assert summary.qdgp is not None
    assert summary.qdgp["grasp_evaluations_by_this_attempt"] == 0
    assert summary.qdgp["grasps_from_cache"]
    assert len(list(job["grasps"].iterdir())) == 1  # one cache folder: one object and hand
    a = pq.read_table(job["out"] / GRASPS_FILE)
    b = pq.read_table(tmp_path / "out" / GRASPS_FILE)
    assert a.equals(b)
    # Another grasp budget is another grasp search (another cache entry).
    changed = qdgp_spec(other, budget=150, qdgp={**QDGP, "grasp_budget": 120})
    again = LocalExecutor().run(JobContext(changed, tmp_path / "out2", grasp_dir=job["grasps"]))
    assert again.qdgp is not None and again.qdgp["grasp_evaluations_by_this_attempt"] == 120
    assert len(list(job["grasps"].iterdir())) == 2


def test_the_pairs_stage_resumes_from_its_checkpoint(
    job: dict[str, Any], tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    work = tmp_path / "work"
    seen: list[JobProgress] = []

    def on_progress(progress: JobProgress) -> None:
        seen.append(progress)

    def should_cancel() -> bool:  # stop after the first chunk of pairs
        last = seen[-1] if seen else None
        return last is not None and last.stage == "pairs" and last.stage_done > 0

    from placeit.workers.pipeline import JobCancelled

    with pytest.raises(JobCancelled):
        LocalExecutor().run(
            JobContext(
                job["spec"],
                tmp_path / "a",
                work_dir=work,
                on_progress=on_progress,
                should_cancel=should_cancel,
            ),
        )
    assert (work / "pairs.ckpt").is_file() and (work / "grasps.ckpt").is_file()
    done = max(p.stage_done for p in seen if p.stage == "pairs")
    assert 0 < done < QDGP["max_placements"]
    caplog.set_level(logging.INFO, logger="placeit.workers.pipeline")
    summary = LocalExecutor().run(JobContext(job["spec"], tmp_path / "b", work_dir=work))
    assert summary.qdgp is not None
    assert summary.qdgp["grasp_evaluations_by_this_attempt"] == 0  # the finished grasp search
    resumed = [r for r in caplog.records if getattr(r, "stage", None) == "pairs"]
    assert any(getattr(r, "placements", None) == done for r in resumed)
    for name in (GRASPS_FILE, GRASP_PLACE_PAIRS_FILE, PLACEMENTS_FILE):
        assert pq.read_table(tmp_path / "b" / name).equals(pq.read_table(job["out"] / name)), name


def test_stored_pairs_replay_from_the_files_and_meshes_alone(job: dict[str, Any]) -> None:
    """The independent check: nothing of the job's engine state, only files and meshes."""
    out = job["out"]
    meta = _meta(out / PLACEMENTS_FILE)
    scenario = resolve_scenario(ScenarioSpec.model_validate(meta["scenario_spec"]))
    hand = HandSpec.model_validate(meta["qdgp"]["hand_frame"]["spec"])
    params = PairParams.model_validate(meta["qdgp"]["options"]["pairing"])
    placements = pq.read_table(out / PLACEMENTS_FILE).to_pydict()
    pairs = pq.read_table(out / GRASP_PLACE_PAIRS_FILE).to_pydict()
    row_of = {e: i for i, e in enumerate(placements["eval_index"])}
    rng = np.random.default_rng(0)
    valid = np.flatnonzero(pairs["valid"])
    invalid = np.flatnonzero(~np.asarray(pairs["valid"]))
    sample = np.concatenate([rng.permutation(valid)[:20], rng.permutation(invalid)[:10]]).astype(
        int
    )
    assert len(valid) > 0
    rows = [row_of[pairs["eval_index"][k]] for k in sample]
    place_pos = np.array([[placements[f"pos_{a}"][r] for a in "xyz"] for r in rows])
    place_quat = np.array([[placements[f"quat_{a}"][r] for a in "xyzw"] for r in rows])
    hand_pos = np.array([[pairs[f"hand_pos_{a}"][k] for a in "xyz"] for k in sample])
    hand_quat = np.array([[pairs[f"hand_quat_{a}"][k] for a in "xyzw"] for k in sample])
    width = np.array([pairs["finger_width"][k] for k in sample])
    replayed = replay_pairs(
        scenario, hand, params, place_pos, place_quat, hand_pos, hand_quat, width
    )
    stored = np.array([pairs["valid"][k] for k in sample])
    agreement = float(np.mean(replayed.valid == stored))
    assert agreement >= 0.95, f"replay agrees with the stored valid on {agreement:.1%}"


def test_pairing_order_puts_robust_placements_first() -> None:
    robust = np.array([False, True, False, True, True])

    assert pairing_order(None, 3, None).tolist() == [0, 1, 2]
    assert pairing_order(robust, 5, None).tolist() == [1, 3, 4, 0, 2]
    assert pairing_order(robust, 5, 2).tolist() == [1, 3]


def test_uniform_pairing_order_is_a_seeded_sample_of_every_placement() -> None:
    robust = np.arange(1000) % 4 != 0  # a quarter not robust

    def sample(seed: int) -> np.ndarray:
        rng = np.random.default_rng(seed)
        return pairing_order(robust, 1000, 200, order="uniform", rng=rng)

    first = sample(3)
    assert len(first) == 200 and len(set(first.tolist())) == 200
    assert np.array_equal(first, sample(3)) and not np.array_equal(first, sample(4))
    # Robust first would keep 200 robust placements; a uniform sample keeps the mix.
    share = float(np.mean(robust[first]))
    assert 0.65 < share < 0.85, share
    assert robust[pairing_order(robust, 1000, 200)].all()
    with pytest.raises(ValueError, match="generator"):
        pairing_order(robust, 5, 2, order="uniform")
    with pytest.raises(ValueError, match="unknown pair_order"):
        pairing_order(robust, 5, 2, order="sideways", rng=np.random.default_rng(0))


def test_no_successful_grasp_gives_empty_pairs_and_zero_valid_grasps(tmp_path: Path) -> None:
    from placeit.engine.scenarios import builtin_scenario

    # 3 uniform approach grasps of the mug: about 1 % of them hold, so almost surely none.
    spec = qdgp_spec(builtin_scenario("mug-on-table"), dr=False, qdgp={**QDGP, "grasp_budget": 3})
    summary = LocalExecutor().run(JobContext(spec, tmp_path / "out"))
    assert summary.qdgp is not None
    if summary.qdgp["grasps"]:  # pragma: no cover - a lucky draw; nothing to check then
        pytest.skip("a uniform grasp held")
    pairs = pq.read_table(tmp_path / "out" / GRASP_PLACE_PAIRS_FILE)
    assert pairs.num_rows == 0 and pairs.column_names == PAIR_COLUMNS
    assert pq.read_table(tmp_path / "out" / GRASPS_FILE).num_rows == 0
    valid_grasps = pq.read_table(tmp_path / "out" / PLACEMENTS_FILE).column("valid_grasps")
    assert [v for v in valid_grasps.to_pylist() if v is not None] == [0] * min(
        QDGP["max_placements"], len(valid_grasps)
    )
    assert summary.qdgp["valid_share"] is None
