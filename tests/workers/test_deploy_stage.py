"""The deploy stage: pick-side job, episode selection, deployments.parquet, resume, Ray.

One tiny QDGP job of the mug on the table (300 placement and 400 grasp evaluations:
the smallest that gives the mug several valid pairs) with ``deploy:`` — two episodes
per world in the randomised Bullet world — shares its grasp cache (and so its
pick-side job) with the resumed and the Ray runs, which must give the same episodes.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest

from placeit.datasets.files import read_metadata
from placeit.engine.deploy.cell import PICK_TABLE_IN_SUPPORT
from placeit.engine.deploy.contracts import KEYFRAMES, OUTCOMES
from placeit.engine.scenarios import builtin_scenario
from placeit.schemas.datasets import DEPLOYMENTS_FILE, DEPLOYMENTS_SCHEMA, PLACEMENTS_FILE
from placeit.schemas.deploy import DeployOptions
from placeit.schemas.jobs import JobSpec
from placeit.workers.deploy_selection import NoUsablePairsError, PairSource, select_episodes
from placeit.workers.executors import LocalExecutor, RayExecutor
from placeit.workers.pipeline import JobCancelled, JobContext, JobProgress
from tests.workers.jobs_testing import TINY_SEARCH

DEPLOY: dict[str, Any] = {
    "episodes": 3, "worlds": ["bullet-dr"], "select": "all", "pick_budget": 300,
    "pick_dr_trials": 3, "pick_placements": 10,
}  # fmt: skip
#: What differs between two runs of the same episodes: wall times.
TIMES = ("ik_seconds", "planning_seconds", "execution_seconds")


def deploy_spec(**overrides: Any) -> JobSpec:
    data: dict[str, Any] = {
        "scenario": builtin_scenario("mug-on-table"), "method": "cma_mae", "budget": 300,
        "seed": 0, "dr": {"trials": 3}, "search": dict(TINY_SEARCH),
        "qdgp": {"grasp_budget": 400, "pairs_per_placement": 3, "max_placements": 10},
        "deploy": dict(DEPLOY), "crosscheck": False, "report": False,
    }  # fmt: skip
    data.update(overrides)
    return JobSpec.model_validate(data)


@pytest.fixture(scope="module")
def job(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    root = tmp_path_factory.mktemp("deploy")
    spec = deploy_spec()
    summary = LocalExecutor().run(JobContext(spec, root / "out", grasp_dir=root / "grasps"))
    return {"spec": spec, "out": root / "out", "grasps": root / "grasps", "summary": summary}


def _episodes(folder: Path) -> Any:
    return pq.read_table(folder / DEPLOYMENTS_FILE).drop_columns(list(TIMES))


def test_a_deploying_job_writes_one_row_per_episode(job: dict[str, Any]) -> None:
    table = pq.read_table(job["out"] / DEPLOYMENTS_FILE)
    assert table.schema.names == DEPLOYMENTS_SCHEMA.names
    assert len(table) == DEPLOY["episodes"] * len(DEPLOY["worlds"])
    assert set(table["outcome"].to_pylist()) <= set(OUTCOMES)
    assert table["world"].to_pylist() == ["bullet-dr"] * len(table)
    tried = table["grasps_tried"].to_numpy()
    assert ((tried >= 1) & (tried <= DeployOptions().grasp_tries)).all()
    placements = pq.read_table(job["out"] / PLACEMENTS_FILE)
    pairs = pq.read_table(job["out"] / "grasp_place_pairs.parquet")
    valid = {
        (e, g)
        for e, g, v in zip(
            *(pairs[c].to_pylist() for c in ("eval_index", "grasp_id", "valid")), strict=True
        )
        if v
    }
    for e, g in zip(table["eval_index"].to_pylist(), table["grasp_id"].to_pylist(), strict=True):
        assert (e, g) in valid  # a valid pair of the target placement
        assert e in placements["eval_index"].to_pylist()
    meta = read_metadata(job["out"] / DEPLOYMENTS_FILE)
    assert meta["deploy"]["options"]["episodes"] == DEPLOY["episodes"]
    assert meta["stage_seed_keys"]["deploy"] == 6
    executed = [o not in ("ik_failed", "plan_failed") for o in table["outcome"].to_pylist()]
    errors = table["position_error"].to_pylist()
    assert [e is not None for e in errors] == executed  # errors exactly where executed
    k = len(KEYFRAMES)
    for name in ("keyframes_q", "keyframes_object"):
        values = table[name].to_pylist()
        assert [v is not None for v in values] == executed  # keyframes exactly there too
        for v in (v for v in values if v is not None):
            assert len(v) == k * 7 and np.isfinite(v).all()  # every instant reported
    for row, done in enumerate(executed):
        if done:  # the start keyframe: the object at its pick pose on the pick table
            start = np.asarray(table["keyframes_object"][row].as_py()[:3])
            pick = np.array([table[f"pick_pos_{a}"][row].as_py() for a in "xyz"])
            assert np.linalg.norm(start - (PICK_TABLE_IN_SUPPORT + pick)) < 0.01
    outcomes = job["summary"].stages["deploy"]["outcomes"]["bullet-dr"]
    assert outcomes["episodes"] == len(table)
    card = (job["out"] / "README.md").read_text(encoding="utf-8")
    assert DEPLOYMENTS_FILE in card


def test_the_pick_side_is_cached_with_the_same_grasp_archive(job: dict[str, Any]) -> None:
    (pick,) = list(job["grasps"].glob("pick-*/dataset"))
    key = read_metadata(job["out"] / PLACEMENTS_FILE)["qdgp"]["grasp_cache_key"]
    assert read_metadata(pick / PLACEMENTS_FILE)["qdgp"]["grasp_cache_key"] == key
    target, side = PairSource.from_folder(job["out"]), PairSource.from_folder(pick)
    assert side.robust is not None and side.robust.any()
    table = pq.read_table(job["out"] / DEPLOYMENTS_FILE)
    picks = table["pick_eval_index"].to_pylist()
    for g, p in zip(table["grasp_id"].to_pylist(), picks, strict=True):
        assert g in side.valid_grasps(p) and side.is_robust(p)  # valid at a robust pick pose
    # the same grasps on both sides: ids and poses agree
    common = np.intersect1d(target.grasp_id, side.grasp_id)
    assert len(common) == len(target.grasp_id)
    for g in common:
        a, b = np.flatnonzero(target.grasp_id == g)[0], np.flatnonzero(side.grasp_id == g)[0]
        np.testing.assert_array_equal(target.grasp_position[a], side.grasp_position[b])


def robust_labels(source: PairSource) -> np.ndarray:
    assert source.robust is not None
    return source.robust


def test_selection_is_seeded_and_follows_select(job: dict[str, Any]) -> None:
    (pick,) = list(job["grasps"].glob("pick-*/dataset"))
    target, side = PairSource.from_folder(job["out"]), PairSource.from_folder(pick)

    def draw(select: str, seed: int, n: int = 6, tries: int = 1) -> Any:
        return select_episodes(
            target,
            side,
            select=select,
            episodes=n,
            rng=np.random.default_rng(seed),
            grasp_tries=tries,
        )

    a, b = draw("random", 1), draw("random", 1)
    for name in ("eval_index", "grasp_id", "pick_eval_index", "seed"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    robust = draw("robust", 1)
    assert robust.robust is not None and robust.robust.all()
    # non_robust draws among the others: with every label flipped, it draws robust's pool
    flipped = PairSource(**{**target.__dict__, "robust": ~robust_labels(target)})
    fragile = select_episodes(
        flipped, side, select="non_robust", episodes=6, rng=np.random.default_rng(1)
    )
    assert fragile.robust is not None and not fragile.robust.any()
    assert set(fragile.eval_index) <= set(target.eval_index[robust_labels(target)])
    everything = draw("all", 0, n=1000)
    assert np.all(np.diff(everything.eval_index) > 0)  # every usable target once, in order
    assert set(a.eval_index) <= set(everything.eval_index)
    several = draw("random", 1, tries=4)
    assert several.grasp_id.shape == (6, 4) and several.pick_quat.shape == (6, 4, 4)
    for i, e in enumerate(several.eval_index.tolist()):
        k = int(several.alternatives[i])
        real = several.grasp_id[i, :k].tolist()
        assert 1 <= k <= 4 and len(set(real)) == k  # distinct grasps, as many as there are
        assert set(real) <= set(target.valid_grasps(e).tolist())
        for g, p in zip(real, several.pick_eval_index[i, :k].tolist(), strict=True):
            assert g in side.valid_grasps(p) and side.is_robust(p)
        assert (several.grasp_id[i, k:] == real[-1]).all()  # padding repeats the last
    with pytest.raises(ValueError, match="grasp_tries"):
        draw("random", 1, tries=0)
    nothing = PairSource(**{**target.__dict__, "pair_valid": np.zeros_like(target.pair_valid)})
    with pytest.raises(NoUsablePairsError):
        select_episodes(nothing, side, select="all", episodes=1, rng=np.random.default_rng(0))


def test_the_deploy_stage_resumes_from_its_checkpoint(job: dict[str, Any], tmp_path: Path) -> None:
    work = tmp_path / "work"
    seen: list[JobProgress] = []

    def should_cancel() -> bool:  # stop after the first chunk of episodes
        last = seen[-1] if seen else None
        return last is not None and last.stage == "deploy" and last.stage_done > 0

    spec = job["spec"]
    with pytest.raises(JobCancelled):
        LocalExecutor(dr_chunk=1).run(
            JobContext(
                spec, tmp_path / "a", work_dir=work, grasp_dir=job["grasps"],
                on_progress=seen.append, should_cancel=should_cancel,
            )
        )  # fmt: skip
    assert (work / "deploy.ckpt").is_file()
    done = max(p.stage_done for p in seen if p.stage == "deploy")
    assert 0 < done < DEPLOY["episodes"]
    resumed: list[JobProgress] = []
    LocalExecutor().run(
        JobContext(
            spec, tmp_path / "b", work_dir=work, grasp_dir=job["grasps"],
            on_progress=resumed.append,
        )
    )  # fmt: skip
    first = next(p for p in resumed if p.stage == "deploy" and p.stage_total > 0)
    assert first.stage_done == done  # the episodes done are not run again
    assert _episodes(tmp_path / "b").equals(_episodes(job["out"]))  # as if never stopped


def test_the_report_section_has_the_rates_and_a_strip_row_per_outcome(
    job: dict[str, Any],
) -> None:
    import io

    from PIL import Image

    from placeit.datasets.deployment_report import (
        STRIP_LABEL,
        STRIP_TILE,
        deployment_sections,
        outcome_examples,
    )

    (section,) = deployment_sections(job["out"])
    table = pq.read_table(job["out"] / DEPLOYMENTS_FILE)
    classes = [o for o in OUTCOMES if o in set(table["outcome"].to_pylist())]
    image = np.asarray(Image.open(io.BytesIO(section.figures["deployment_outcomes"])))
    row_height = STRIP_LABEL + STRIP_TILE
    # one row per class present (a label band above a row of keyframe tiles)
    assert image.shape == (row_height * len(classes), len(KEYFRAMES) * STRIP_TILE, 3)
    for i, row in enumerate(outcome_examples(table)):
        top = i * row_height
        band = image[top : top + STRIP_LABEL].reshape(-1, 3)
        assert band.std(axis=0).sum() > 10  # the label's text on the band
        tiles = image[top + STRIP_LABEL : top + row_height]
        first, second = tiles[:, :STRIP_TILE], tiles[:, STRIP_TILE : 2 * STRIP_TILE]
        assert first.std() > 10  # a rendered cell, not a blank tile
        if table["outcome"][row].as_py() not in ("ik_failed", "plan_failed"):
            # the arm moved between the start and the grasp: the tiles differ
            assert np.mean(np.any(first != second, axis=-1)) > 0.01
    for name in classes:
        assert name in section.html
    rates = section.numbers["worlds"]["bullet-dr"]
    assert sum(rates["outcomes"].values()) == len(table)
    assert deployment_sections(job["out"] / "nothing-here") == []


def test_placeit_deploy_of_the_folder_runs_the_stage_s_episodes(
    job: dict[str, Any], tmp_path: Path
) -> None:
    import shutil

    from typer.testing import CliRunner

    from placeit.cli import app

    folder = tmp_path / "mug"
    shutil.copytree(job["out"], folder)
    (folder / DEPLOYMENTS_FILE).unlink()
    args = [
        "deploy", str(folder), "--n", str(DEPLOY["episodes"]), "--select", DEPLOY["select"],
        "--world", "bullet-dr", "--pick-budget", str(DEPLOY["pick_budget"]),
        "--pick-dr-trials", str(DEPLOY["pick_dr_trials"]),
        "--pick-placements", str(DEPLOY["pick_placements"]),
        "--grasp-cache", str(job["grasps"]), "--json",
    ]  # fmt: skip
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert _episodes(folder).equals(_episodes(job["out"]))  # the same episodes, same outcomes
    assert DEPLOYMENTS_FILE in (folder / "README.md").read_text(encoding="utf-8")
    bad = CliRunner().invoke(app, ["deploy", str(folder), "--select", "best"])
    assert bad.exit_code == 2


@pytest.fixture(scope="module")
def ray_session() -> Iterator[None]:
    ray = pytest.importorskip("ray")
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def test_the_ray_executor_gives_the_same_episodes(
    job: dict[str, Any], ray_session: None, tmp_path: Path
) -> None:
    RayExecutor(num_evaluators=2).run(
        JobContext(job["spec"], tmp_path / "ray", grasp_dir=job["grasps"])
    )
    assert _episodes(tmp_path / "ray").equals(_episodes(job["out"]))


def test_deploy_needs_qdgp_and_a_job_without_it_keeps_its_identity() -> None:
    from placeit.workers.checkpoints import job_identity

    with pytest.raises(ValueError, match="qdgp"):
        deploy_spec(qdgp=False)
    from placeit.schemas.identity import canonical_sha256

    plain = deploy_spec(deploy=False)
    payload = plain.to_catalogue()
    assert payload.pop("deploy") is False
    for display_only in ("scenario_ref", "scenario_id", "max_attempts"):
        payload.pop(display_only, None)
    assert job_identity(plain) == canonical_sha256(payload)  # as before the field existed
    assert job_identity(plain) != job_identity(deploy_spec())
    assert DeployOptions.model_validate({}).worlds == ("mujoco", "bullet-dr")


def test_deploy_takes_the_cli_s_short_names() -> None:
    short = deploy_spec(deploy={"n": 7, "select": "random", "world": "mujoco"}).deploy
    assert short is not None and (short.episodes, short.worlds) == (7, ("mujoco",))
    listed = deploy_spec(deploy={"world": ["bullet-dr", "mujoco"]}).deploy
    assert listed is not None and listed.worlds == ("bullet-dr", "mujoco")
    long = deploy_spec(deploy={"episodes": 7, "select": "random", "worlds": ["mujoco"]})
    assert deploy_spec(deploy={"n": 7, "select": "random", "world": "mujoco"}) == long
    with pytest.raises(ValueError, match="not both"):
        deploy_spec(deploy={"n": 3, "episodes": 4})
    with pytest.raises(ValueError, match="worlds"):
        deploy_spec(deploy={"world": "moon"})
