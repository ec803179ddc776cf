"""The Ray executor: the local pipeline's dataset, whatever the actors, faults and resumes.

One local Ray (2 CPUs, no dashboard) for the module. Real actors, real kills
(``ray.kill(no_restart=True)``), real checkpoint files; nothing of the runtime is
mocked. The reference for every comparison is the local executor on the same spec; a
job interrupted on one executor resumes on the other.
"""

from __future__ import annotations

import json
import os
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pyarrow.parquet as pq
import pytest
import ray

from placeit.engine.drops import MEASURE_DIM, DropResults
from placeit.engine.qd import MeasurementArchive, make_optimizer
from placeit.engine.scenarios import builtin_scenario
from placeit.engine.scene import ResolvedScenario, resolve_scenario
from placeit.engine.search import Search, drive
from placeit.schemas.datasets import EVALUATIONS_FILE, METADATA_KEY, PLACEMENTS_FILE
from placeit.schemas.enums import Status, status_code
from placeit.schemas.jobs import JobSpec
from placeit.schemas.search import OptimizerName, SearchParams, SearchSpaceName
from placeit.workers import ray_actors
from placeit.workers.checkpoints import SearchSetup, checkpoint_evaluations
from placeit.workers.executors import LocalExecutor, RayExecutor
from placeit.workers.pipeline import JobCancelled, JobContext, JobProgress
from placeit.workers.ray_actors import ArchiveActor, SceneHandle
from placeit.workers.ray_driver import (
    ActorStartError,
    BatchEvent,
    ChunkEvent,
    EvaluatorPool,
    RaySearch,
    connect,
)

pytestmark = pytest.mark.ray

PARAMS = SearchParams(batch_size=50, mu=50, lambda_=50, n_emitters=2, emitter_batch=20)
BUDGET = 300  # CMA-MAE batches of 40: 7 full batches and a truncated one
CHECKPOINT_EVERY = 100  # checkpoints at 120, 240 and 300 evaluations
SPEC = JobSpec(
    scenario=builtin_scenario("mug-on-table"),
    scenario_ref="mug-on-table",
    method="cma_mae",
    budget=BUDGET,
    seed=3,
    search=PARAMS,
    dr={"trials": 2},
    report=False,
)
NO_DR = JobSpec.model_validate({**SPEC.model_dump(mode="json"), "dr": {"trials": 0}})


@pytest.fixture(scope="module")
def local_ray() -> Iterator[None]:
    """One local Ray per module; never the dashboard, never a cluster started beside it."""
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        yield
    finally:
        ray.shutdown()


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The local executor's dataset for SPEC."""
    out = tmp_path_factory.mktemp("local") / "dataset"
    LocalExecutor().run(JobContext(SPEC, out))
    return out


@pytest.fixture(scope="module")
def reference_no_dr(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The local executor's dataset for NO_DR (the fault tests skip DR: faster)."""
    out = tmp_path_factory.mktemp("local-no-dr") / "dataset"
    LocalExecutor().run(JobContext(NO_DR, out))
    return out


def assert_same_dataset(a: Path, b: Path) -> None:
    for name in (EVALUATIONS_FILE, PLACEMENTS_FILE):
        ta, tb = pq.read_table(a / name), pq.read_table(b / name)
        assert ta.replace_schema_metadata(None).equals(tb.replace_schema_metadata(None)), name
        ma = json.loads(ta.schema.metadata[METADATA_KEY])
        mb = json.loads(tb.schema.metadata[METADATA_KEY])
        assert ma == mb, name


def assert_complete_log(out: Path, budget: int) -> None:
    index = pq.read_table(out / EVALUATIONS_FILE).column("eval_index").to_numpy()
    np.testing.assert_array_equal(index, np.arange(budget))


def wait_for_free_cpus(expected: float = 2.0, timeout: float = 20.0) -> float:
    deadline = time.monotonic() + timeout
    while True:
        free = ray.available_resources().get("CPU", 0.0)
        if free >= expected or time.monotonic() > deadline:
            return free
        time.sleep(0.2)


# ------------------------------------------------------------------ Ray == local


@pytest.mark.parametrize(
    ("evaluators", "chunk_size"), [(1, None), (2, 7)], ids=["1-evaluator", "2-evaluators-chunk7"]
)
def test_ray_dataset_equals_the_local_one(
    local_ray: None, reference: Path, tmp_path: Path, evaluators: int, chunk_size: int | None
) -> None:
    progress: list[JobProgress] = []
    executor = RayExecutor(
        num_evaluators=evaluators, chunk_size=chunk_size, checkpoint_every=CHECKPOINT_EVERY
    )
    summary = executor.run(
        JobContext(SPEC, tmp_path / "out", work_dir=tmp_path / "job", on_progress=progress.append)
    )
    assert_same_dataset(reference, tmp_path / "out")
    assert summary.evaluations == BUDGET
    stats = summary.executor
    assert stats["evaluators"] == evaluators and stats["name"] == "ray"
    assert (summary.resumed_from, stats["archive_restarts"], stats["evaluator_restarts"]) == (
        0,
        0,
        0,
    )
    searched = [p.evaluations for p in progress if p.stage == "search" and p.evaluations]
    assert searched == [*range(40, BUDGET, 40), BUDGET]
    dr = [p for p in progress if p.stage == "dr"]
    assert dr[-1].stage_done == dr[-1].stage_total == summary.placements
    assert (tmp_path / "job" / "search.ckpt").exists()
    assert not list((tmp_path / "job").glob(".*.tmp"))


def test_sampling_every_success_equals_the_local_one(local_ray: None, tmp_path: Path) -> None:
    """``placeit sample``'s placements (every success), random sampling, 3 batches."""
    spec = JobSpec.model_validate(
        {
            **SPEC.model_dump(mode="json"),
            **{"method": "rand_sample", "budget": 130, "placements": "successes"},
        }
    )
    LocalExecutor().run(JobContext(spec, tmp_path / "local"))
    summary = RayExecutor(num_evaluators=2).run(JobContext(spec, tmp_path / "ray"))
    assert summary.placements == summary.statuses["success"]
    assert_same_dataset(tmp_path / "local", tmp_path / "ray")


# ------------------------------------------------------------------ resume across executors


@pytest.mark.parametrize("first", ["local", "ray"])
def test_a_job_interrupted_during_the_search_resumes_on_the_other_executor(
    local_ray: None, reference: Path, tmp_path: Path, first: str
) -> None:
    work = tmp_path / "job"
    told: list[int] = []

    def on_progress(p: JobProgress) -> None:
        if p.stage == "search" and p.evaluations:
            told.append(p.evaluations)

    ray_executor = RayExecutor(num_evaluators=2, checkpoint_every=CHECKPOINT_EVERY)
    local_executor = LocalExecutor(checkpoint_every=CHECKPOINT_EVERY)
    one, other = (
        (local_executor, ray_executor) if first == "local" else (ray_executor, local_executor)
    )
    with pytest.raises(JobCancelled):
        one.run(
            JobContext(
                SPEC,
                tmp_path / "out",
                work_dir=work,
                on_progress=on_progress,
                should_cancel=lambda: len(told) >= 4,
            ),
        )
    assert told == [40, 80, 120, 160] and not (tmp_path / "out").exists()
    summary = other.run(JobContext(SPEC, tmp_path / "out", work_dir=work))
    assert summary.resumed_from == 160  # a last checkpoint was written on cancel
    assert_same_dataset(reference, tmp_path / "out")


@pytest.mark.parametrize("first", ["local", "ray"])
def test_a_job_interrupted_during_dr_resumes_on_the_other_executor(
    local_ray: None, reference: Path, tmp_path: Path, first: str
) -> None:
    work = tmp_path / "job"
    chunks: list[int] = []

    def on_progress(p: JobProgress) -> None:
        if p.stage == "dr" and p.stage_done:
            chunks.append(p.stage_done)

    ray_executor = RayExecutor(num_evaluators=2, dr_chunk=4)
    local_executor = LocalExecutor(dr_chunk=4)
    one, other = (
        (local_executor, ray_executor) if first == "local" else (ray_executor, local_executor)
    )
    with pytest.raises(JobCancelled, match="during dr"):
        one.run(
            JobContext(
                SPEC,
                tmp_path / "out",
                work_dir=work,
                on_progress=on_progress,
                should_cancel=lambda: len(chunks) >= 2,
            ),
        )
    done_before = chunks[-1]
    assert len(chunks) == 2 and done_before == 2 * chunks[0]
    resumed: list[int] = []
    summary = other.run(
        JobContext(
            SPEC,
            tmp_path / "out",
            work_dir=work,
            on_progress=lambda p: resumed.append(p.stage_done) if p.stage == "dr" else None,
        ),
    )
    assert resumed[0] == done_before  # no DR test was run twice
    assert summary.resumed_from == BUDGET
    assert_same_dataset(reference, tmp_path / "out")


# ------------------------------------------------------------------ faults


def test_killing_an_evaluator_mid_batch_loses_and_duplicates_nothing(
    local_ray: None, reference_no_dr: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    puts: list[object] = []
    real_put = ray.put

    def counting_put(value: object, **kwargs: object) -> ray.ObjectRef:
        puts.append(value)
        return real_put(value, **kwargs)

    monkeypatch.setattr(ray_actors.ray, "put", counting_put)
    killed: list[int] = []
    evaluators: set[ray.actor.ActorHandle] = set()

    def on_chunk(event: ChunkEvent) -> None:
        evaluators.update(event.evaluators)
        # In call 2, kill the other evaluator while it holds queued chunks.
        victim = 1 - event.slot
        if event.stage == "search" and event.batch == 2 and not killed and event.in_flight[victim]:
            killed.append(victim)
            ray.kill(event.evaluators[victim], no_restart=True)

    scene_refs: set[str] = set()

    def on_tell(event: BatchEvent) -> None:
        if event.progress.evaluations == BUDGET:  # every evaluator, the replacement included
            for actor in evaluators:
                try:
                    scene_refs.add(ray.get(actor.ping.remote()).scene_ref)
                except ray.exceptions.RayActorError:
                    continue  # the one that was killed

    executor = RayExecutor(num_evaluators=2, chunk_size=5, on_chunk=on_chunk, on_tell=on_tell)
    summary = executor.run(JobContext(NO_DR, tmp_path / "out", work_dir=tmp_path / "job"))
    assert killed, "the hook never saw the other evaluator busy"
    assert summary.executor["evaluator_restarts"] == 1
    assert summary.executor["resubmitted_evaluations"] > 0
    assert summary.evaluations == BUDGET
    assert_complete_log(tmp_path / "out", BUDGET)
    assert_same_dataset(reference_no_dr, tmp_path / "out")
    # The meshes went through the object store once, and every actor was built from it.
    assert len(puts) == 1 and isinstance(puts[0], ResolvedScenario)
    assert scene_refs == {summary.executor["scene_ref"]}


def kill_and_wait_until_dead(actor: ray.actor.ActorHandle, timeout: float = 60.0) -> None:
    """``ray.kill`` the actor and return once it is dead.

    ``ray.kill`` is asynchronous: a call made right after it can still be served by the
    old actor (5 of 20 on this machine), so a test that wants the next call to find the
    actor dead waits for it.
    """
    ray.kill(actor, no_restart=True)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            ray.get(actor.call.remote("progress"), timeout=timeout)
        except ray.exceptions.RayActorError:
            return
        time.sleep(0.05)
    raise AssertionError(f"the actor was still alive {timeout} s after ray.kill")


@pytest.mark.parametrize("moment", ["between-batches", "during-a-batch"])
def test_a_killed_archive_actor_resumes_from_its_checkpoint(
    local_ray: None, reference_no_dr: Path, tmp_path: Path, moment: str
) -> None:
    """A new archive actor resumes from the checkpoint on disk, whenever the old one died.

    The old one dies after the tell at 200 (the next ask finds it dead) or while the
    batch after it is evaluated (its tell finds it dead); either way the batches since
    the checkpoint are asked again and the dataset is the local executor's.
    """
    work = tmp_path / "job"
    seen: list[int] = []
    killed: list[int] = []
    on_disk: list[int] = []
    archives: list[ray.actor.ActorHandle] = []

    def kill_the_archive() -> None:
        # The checkpoint due at 120 is written by the actor's background thread; on a
        # loaded machine it may still be running: the one on disk is what a restart
        # resumes from (a write ends with a rename: never half a checkpoint).
        on_disk.append(checkpoint_evaluations(work / "search.ckpt"))
        killed.append(seen[-1])
        kill_and_wait_until_dead(archives[-1])

    def on_tell(event: BatchEvent) -> None:
        seen.append(event.progress.evaluations)
        archives.append(event.archive)
        if moment == "between-batches" and seen[-1] == 200 and not killed:
            kill_the_archive()

    def on_chunk(event: ChunkEvent) -> None:
        due = moment == "during-a-batch" and event.stage == "search" and seen[-1:] == [200]
        if due and not killed:
            kill_the_archive()

    executor = RayExecutor(
        num_evaluators=2,
        checkpoint_every=CHECKPOINT_EVERY,
        on_tell=on_tell,
        on_chunk=on_chunk,
    )
    summary = executor.run(JobContext(NO_DR, tmp_path / "out", work_dir=work))
    assert killed == [200]
    assert summary.executor["archive_restarts"] == 1
    # The new actor resumed at the checkpoint on disk (120, unless its write was still
    # running): the batches after it were asked again. A tell that found the actor dead
    # reports the new actor's progress, the evaluations it resumed from.
    resumed = on_disk[0]
    assert 0 < resumed <= 120
    lost_tell = [resumed] if moment == "during-a-batch" else []
    assert seen == [40, 80, 120, 160, 200, *lost_tell, *range(resumed + 40, 300, 40), 300]
    assert summary.evaluations == BUDGET
    assert_complete_log(tmp_path / "out", BUDGET)
    assert_same_dataset(reference_no_dr, tmp_path / "out")


def test_cancel_frees_the_actors_and_writes_nothing(local_ray: None, tmp_path: Path) -> None:
    told: list[int] = []
    with pytest.raises(JobCancelled):
        RayExecutor(num_evaluators=2).run(
            JobContext(
                NO_DR,
                tmp_path / "out",
                work_dir=tmp_path / "job",
                on_progress=lambda p: told.append(p.evaluations) if p.stage == "search" else None,
                should_cancel=lambda: len(told) >= 3,
            ),
        )
    assert not (tmp_path / "out").exists()
    assert wait_for_free_cpus() == 2.0, "the cancelled job's actors are still alive"


def test_an_evaluator_that_cannot_start_fails_the_job_without_retrying(local_ray: None) -> None:
    resolved = resolve_scenario(SPEC.scenario_spec)
    pool = EvaluatorPool(1)
    try:
        pool.load(resolved, "naive", PARAMS)  # type: ignore[arg-type]  # not a SceneHandle
        with pytest.raises(ActorStartError, match="SceneHandle"):
            pool.wait_ready(timeout=60)
        assert pool.restarts == 0
    finally:
        pool.close()


def test_a_prepared_executor_reuses_its_started_actors_job_after_job(
    local_ray: None, reference_no_dr: Path, tmp_path: Path
) -> None:
    seen: list[set[str]] = []
    calls: set[str] = set()

    def on_chunk(event: ChunkEvent) -> None:
        calls.update(a._actor_id.hex() for a in event.evaluators)

    executor = RayExecutor(num_evaluators=2, on_chunk=on_chunk)
    assert executor.prepare() > 0  # Ray, two evaluators and an archive actor, started
    try:
        for i in range(2):
            calls.clear()
            executor.run(JobContext(NO_DR, tmp_path / f"out{i}"))
            seen.append(set(calls))
            assert_same_dataset(reference_no_dr, tmp_path / f"out{i}")
        assert seen[0] == seen[1] and len(seen[0]) == 2  # the same two actors both times
    finally:
        executor.close()
    assert wait_for_free_cpus() == 2.0


def test_cancel_during_dr_writes_nothing(local_ray: None, tmp_path: Path) -> None:
    flag = threading.Event()  # set from the DR progress callback, as a daemon would
    stages: list[tuple[int, int]] = []

    def on_progress(p: JobProgress) -> None:
        if p.stage == "dr" and p.stage_done:
            stages.append((p.stage_done, p.stage_total))
            flag.set()

    spec = JobSpec.model_validate({**SPEC.model_dump(mode="json"), "budget": 120})
    with pytest.raises(JobCancelled):
        RayExecutor(num_evaluators=2, dr_chunk=2).run(
            JobContext(spec, tmp_path / "out", on_progress=on_progress, should_cancel=flag.is_set)
        )
    assert len(stages) == 1 and stages[0][0] < stages[0][1]  # stopped after one chunk
    assert not (tmp_path / "out").exists()


def test_connect_is_idempotent(local_ray: None) -> None:
    assert connect() is False
    assert connect("ray://nowhere:1") is False  # already attached: nothing changes
    assert ray.is_initialized()


# ------------------------------------------------------------------ QDGP on the actors


def test_qdgp_on_the_evaluator_actors_equals_the_local_one(local_ray: None, tmp_path: Path) -> None:
    """Grasp evaluations and pair validations on the actors: the local QDGP files."""
    from placeit.schemas.datasets import GRASP_PLACE_PAIRS_FILE, GRASPS_FILE

    spec = JobSpec.model_validate(
        {
            **SPEC.model_dump(mode="json"),
            "budget": 120,
            "crosscheck": False,
            "qdgp": {"grasp_budget": 300, "pairs_per_placement": 2, "max_placements": 4},
        }
    )
    local = LocalExecutor().run(
        JobContext(spec, tmp_path / "local", grasp_dir=tmp_path / "grasps-local")
    )
    summary = RayExecutor(num_evaluators=2).run(
        JobContext(spec, tmp_path / "ray", grasp_dir=tmp_path / "grasps-ray")
    )
    assert summary.qdgp is not None and local.qdgp is not None
    assert summary.qdgp["grasp_evaluations_by_this_attempt"] == 300
    assert_same_dataset(tmp_path / "local", tmp_path / "ray")
    for name in (GRASPS_FILE, GRASP_PLACE_PAIRS_FILE):
        ta, tb = pq.read_table(tmp_path / "local" / name), pq.read_table(tmp_path / "ray" / name)
        assert ta.equals(tb, check_metadata=True), name


# ------------------------------------------------------------------ many evaluators


def _answering(
    count: int, threads: int
) -> tuple[list[ray.actor.ActorHandle], Callable[[np.ndarray], DropResults]]:
    """``count`` processes, each standing for ``threads`` evaluators that answer at once,
    and their answer: outcomes of genomes (n, 6) that depend on the genomes only (~70 %
    successes, measures = the genomes).

    Both are defined in here so that Ray ships them by value (the workers cannot import
    the test module).
    """

    def answer(genomes: np.ndarray) -> DropResults:
        n = len(genomes)
        success = genomes[:, 0] > -0.4
        variance = np.where(success, 1e-6 * (1.0 + genomes[:, 1] ** 2), np.nan)
        pos, quat = 0.1 * genomes[:, :3], np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
        codes = np.where(success, status_code(Status.SUCCESS), status_code(Status.FELL))
        return DropResults(
            init_pos=pos,
            init_quat=quat,
            final_pos=pos.copy(),
            final_quat=quat.copy(),
            status=codes.astype(np.int8),
            variance=variance,
            fitness=-variance,
            measures=genomes[:, :6].copy(),
            steps=np.full(n, 100, dtype=np.int32),
        )

    @ray.remote(num_cpus=0, max_restarts=0)
    class Answering:
        def load(self, scene: object, space: str, params: SearchParams) -> SimpleNamespace:
            return self.ping()

        def unload(self) -> None:
            return None

        def ping(self) -> SimpleNamespace:
            return SimpleNamespace(pid=os.getpid(), scene_ref="answering", scene=None)

        def call(self, method: str, genomes: np.ndarray) -> DropResults:
            return answer(genomes)

    return [Answering.options(max_concurrency=threads).remote() for _ in range(count)], answer


def test_a_batch_keeps_as_many_evaluators_busy_as_it_has_chunks_and_the_archive_unchanged(
    local_ray: None, tmp_path: Path
) -> None:
    """150 evaluators, 540 genomes a batch in guided chunks of 4 (135 of them): every chunk
    goes to its own evaluator, where filling each evaluator's 2 places in turn kept 68 busy
    and 82 idle; and the real archive actor, fed through the pool, ends exactly as a
    search in this process that evaluated the same genomes."""
    params = SearchParams(batch_size=540)
    res, budget = (6,) * 6, 3 * 540
    local = Search(  # (a SeedSequence each: spawning children changes one)
        make_optimizer(
            OptimizerName.RANDOM, 6, MEASURE_DIM, res, params, np.random.SeedSequence(7)
        ),
        MeasurementArchive(res, MEASURE_DIM),
        budget,
    )
    hosts, answer = _answering(2, 75)
    drive(local, answer)

    busy: dict[int, set[int]] = {}
    pool = EvaluatorPool(150, new_actor=lambda slot: hosts[slot % 2])
    setup = SearchSetup(
        stage="search",
        identity="many-evaluators",
        optimizer=OptimizerName.RANDOM,
        genome_dim=6,
        measure_resolution=res,
        params=params,
        budget=budget,
        seed=np.random.SeedSequence(7),
        checkpoint_path=tmp_path / "search.ckpt",
    )
    search = RaySearch(setup, host=ArchiveActor.remote())
    try:
        scene = SceneHandle(ref=ray.put("no scene"), name="answering", nbytes=0)
        pool.load(
            scene,
            SearchSpaceName.NAIVE,
            params,
            on_chunk=lambda e: busy.setdefault(e.batch, set()).add(e.slot),
        )
        pool.wait_ready(timeout=120)
        drive(search, lambda genomes: pool.map("evaluate", len(genomes), genomes))
        remote = search.outcome()
    finally:
        pool.close()
        ray.kill(search.actor, no_restart=True)
    assert pool.calls == 3 and [len(busy[b]) for b in range(3)] == [135, 135, 135]
    expected = local.outcome()
    np.testing.assert_array_equal(remote.log.genomes, expected.log.genomes)
    np.testing.assert_array_equal(remote.log.cells, expected.log.cells)
    for key in ("cell", "fitness"):
        np.testing.assert_array_equal(remote.archive.data()[key], expected.archive.data()[key])
    assert remote.archive.qd_score == expected.archive.qd_score
    assert remote.archive.successes == expected.archive.successes > 0
