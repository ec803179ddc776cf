"""The Ray runtime: same dataset as the local pipeline, whatever the actors and faults.

One local Ray (2 CPUs, no dashboard) for the module. Real actors, real kills
(``ray.kill(no_restart=True)``), real checkpoint files; nothing of the runtime is mocked.
The reference for every comparison is ``run_job_locally`` on the same request.
"""

from __future__ import annotations

import dataclasses
import json
import pickle
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import ray

from placeit.engine.evaluator import Evaluator
from placeit.engine.scenarios import builtin_scenario
from placeit.engine.scene import ResolvedScenario, resolve_scenario
from placeit.schemas.datasets import EVALUATIONS_FILE, METADATA_KEY, PLACEMENTS_FILE
from placeit.schemas.search import MethodName, OptimizerName, SearchParams
from placeit.workers import ray_actors, ray_driver
from placeit.workers.checkpoints import log_folder
from placeit.workers.local import JobRequest, run_job_locally
from placeit.workers.ray_runtime import (
    ActorStartError,
    ArchiveSpec,
    BatchEvent,
    CheckpointedSearch,
    CheckpointMismatchError,
    ChunkEvent,
    EvaluatorPool,
    JobCancelled,
    chunk_stop,
    connect,
    run_job_on_ray,
)

PARAMS = SearchParams(batch_size=50, mu=50, lambda_=50, n_emitters=2, emitter_batch=20)
BUDGET = 300  # CMA-MAE batches of 40: 7 full batches and a truncated one
CHECKPOINT_EVERY = 100  # checkpoints at 120, 240 and 300 evaluations
REQUEST = JobRequest(
    scenario=builtin_scenario("mug-on-table"),
    method=MethodName.CMA_MAE,
    budget=BUDGET,
    seed=3,
    search=PARAMS,
)
FAULT_REQUEST = dataclasses.replace(REQUEST, dr=False)


@pytest.fixture(scope="module")
def local_ray() -> Iterator[None]:
    """One local Ray per module; never the dashboard."""
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        yield
    finally:
        ray.shutdown()


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The local pipeline's dataset for REQUEST."""
    out = tmp_path_factory.mktemp("local") / "dataset"
    run_job_locally(REQUEST, out)
    return out


@pytest.fixture(scope="module")
def reference_no_dr(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The local pipeline's dataset for FAULT_REQUEST (the fault tests skip DR: faster)."""
    out = tmp_path_factory.mktemp("local-no-dr") / "dataset"
    run_job_locally(FAULT_REQUEST, out)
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


@pytest.mark.ray
@pytest.mark.parametrize(
    ("evaluators", "chunk_size"), [(1, None), (2, 7)], ids=["1-evaluator", "2-evaluators-chunk7"]
)
def test_ray_dataset_equals_the_local_one(
    local_ray: None, reference: Path, tmp_path: Path, evaluators: int, chunk_size: int | None
) -> None:
    progress = []
    stages = []
    summary = run_job_on_ray(
        REQUEST,
        tmp_path / "out",
        checkpoint_path=tmp_path / "ckpt" / "job.ckpt",
        num_evaluators=evaluators,
        chunk_size=chunk_size,
        checkpoint_every=CHECKPOINT_EVERY,
        on_progress=progress.append,
        on_stage=lambda stage, done, total: stages.append((stage, done, total)),
    )
    assert_same_dataset(reference, tmp_path / "out")
    assert summary.evaluations == BUDGET
    assert summary.evaluators == evaluators
    assert (summary.resumed_from, summary.archive_restarts, summary.evaluator_restarts) == (0, 0, 0)
    assert [p.evaluations for p in progress] == [*range(40, BUDGET, 40), BUDGET]
    assert stages[-1] == ("dr", summary.placements, summary.placements)
    assert (tmp_path / "ckpt" / "job.ckpt").exists()
    assert not list((tmp_path / "ckpt").glob(".*.tmp"))


@pytest.mark.ray
def test_sampling_every_success_equals_the_local_one(local_ray: None, tmp_path: Path) -> None:
    """``placeit sample``'s placements (every success), random sampling, 3 batches."""
    if "all_successes" not in JobRequest.__dataclass_fields__:
        pytest.skip("this JobRequest has no all_successes")
    request = dataclasses.replace(
        REQUEST,
        method=MethodName.RAND_SAMPLE,
        budget=130,
        all_successes=True,  # type: ignore[call-arg]
    )
    run_job_locally(request, tmp_path / "local")
    summary = run_job_on_ray(
        request, tmp_path / "ray", checkpoint_path=tmp_path / "job.ckpt", num_evaluators=2
    )
    assert summary.placements == summary.statuses["success"]
    assert_same_dataset(tmp_path / "local", tmp_path / "ray")


# ------------------------------------------------------------------ faults


@pytest.mark.ray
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

    def on_chunk(event: ChunkEvent) -> None:
        # In batch 2, kill the other evaluator while it holds queued chunks.
        victim = 1 - event.slot
        if event.stage == "search" and event.batch == 2 and not killed and event.in_flight[victim]:
            killed.append(victim)
            ray.kill(event.evaluators[victim], no_restart=True)

    scene_refs: set[str] = set()

    def on_batch(event: BatchEvent) -> None:
        if event.progress.evaluations == BUDGET:  # every evaluator, the replacement included
            infos = ray.get([a.ping.remote() for a in event.evaluators])
            scene_refs.update(info.scene_ref for info in infos)

    summary = run_job_on_ray(
        FAULT_REQUEST,
        tmp_path / "out",
        checkpoint_path=tmp_path / "job.ckpt",
        num_evaluators=2,
        chunk_size=5,
        on_chunk=on_chunk,
        on_batch=on_batch,
    )
    assert killed, "the hook never saw the other evaluator busy"
    assert summary.evaluator_restarts == 1
    assert summary.resubmitted_evaluations > 0
    assert summary.evaluations == BUDGET
    assert_complete_log(tmp_path / "out", BUDGET)
    assert_same_dataset(reference_no_dr, tmp_path / "out")
    # The meshes went through the object store once, and every actor was built from it.
    assert len(puts) == 1 and isinstance(puts[0], ResolvedScenario)
    assert scene_refs == {summary.scene_ref}


@pytest.mark.ray
def test_a_killed_archive_actor_resumes_from_its_checkpoint(
    local_ray: None, reference_no_dr: Path, tmp_path: Path
) -> None:
    checkpoint = tmp_path / "job.ckpt"
    seen: list[int] = []
    killed: list[int] = []

    def on_batch(event: BatchEvent) -> None:
        seen.append(event.progress.evaluations)
        if event.progress.evaluations == 200 and not killed:
            assert checkpoint.exists()  # written at 120 evaluations
            killed.append(event.progress.evaluations)
            ray.kill(event.archive, no_restart=True)

    summary = run_job_on_ray(
        FAULT_REQUEST,
        tmp_path / "out",
        checkpoint_path=checkpoint,
        num_evaluators=2,
        checkpoint_every=CHECKPOINT_EVERY,
        on_batch=on_batch,
    )
    assert killed == [200]
    assert summary.archive_restarts == 1
    assert summary.resumed_from == 120
    # Batches after the checkpoint were asked again: 160 and 200 appear twice.
    assert seen == [40, 80, 120, 160, 200, 160, 200, 240, 280, 300]
    assert summary.evaluations == BUDGET
    assert_complete_log(tmp_path / "out", BUDGET)
    assert_same_dataset(reference_no_dr, tmp_path / "out")


@pytest.mark.ray
def test_cancel_writes_nothing_and_a_new_attempt_resumes(
    local_ray: None, reference_no_dr: Path, tmp_path: Path
) -> None:
    out, checkpoint = tmp_path / "out", tmp_path / "job.ckpt"
    told: list[int] = []
    with pytest.raises(JobCancelled):
        run_job_on_ray(
            FAULT_REQUEST,
            out,
            checkpoint_path=checkpoint,
            num_evaluators=2,
            checkpoint_every=CHECKPOINT_EVERY,
            on_progress=lambda p: told.append(p.evaluations),
            should_cancel=lambda: len(told) >= 4,
        )
    assert told == [40, 80, 120, 160]
    assert not out.exists()
    assert wait_for_free_cpus() == 2.0, "the cancelled job's actors are still alive"

    # A last checkpoint was written on cancel: the next attempt picks up at 160.
    summary = run_job_on_ray(
        FAULT_REQUEST, out, checkpoint_path=checkpoint, num_evaluators=1, checkpoint_every=100
    )
    assert summary.resumed_from == 160
    assert_same_dataset(reference_no_dr, out)


@pytest.mark.ray
def test_an_evaluator_that_cannot_start_fails_the_job_without_retrying(
    local_ray: None, tmp_path: Path
) -> None:
    resolved = resolve_scenario(REQUEST.scenario)
    pool = EvaluatorPool(resolved, "naive", 1)  # type: ignore[arg-type]
    try:
        with pytest.raises(ActorStartError, match="SceneHandle"):
            pool.wait_ready(timeout=60)
        assert pool.restarts == 0
    finally:
        pool.close()


@pytest.mark.ray
def test_cancel_during_dr_writes_nothing(
    local_ray: None, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(ray_driver, "_CANCEL_POLL_S", 0.0)  # poll at every DR chunk
    flag = threading.Event()  # set from the DR progress callback, as a daemon would
    stages: list[tuple[int, int]] = []

    def on_stage(stage: str, done: int, total: int) -> None:
        stages.append((done, total))
        flag.set()

    request = dataclasses.replace(REQUEST, budget=120)
    with pytest.raises(JobCancelled):
        run_job_on_ray(
            request,
            tmp_path / "out",
            checkpoint_path=tmp_path / "job.ckpt",
            num_evaluators=2,
            on_stage=on_stage,
            should_cancel=flag.is_set,
        )
    assert len(stages) == 1 and stages[0][0] < stages[0][1]  # stopped after one chunk
    assert not (tmp_path / "out").exists()


@pytest.mark.ray
def test_connect_is_idempotent(local_ray: None) -> None:
    assert connect() is False
    assert connect("ray://nowhere:1") is False  # already attached: nothing changes
    assert ray.is_initialized()


# ------------------------------------------------------------------ the archive's checkpoints


def _archive_spec(path: Path, **changes: object) -> ArchiveSpec:
    fields = {
        "optimizer": OptimizerName.CMA_MAE,
        "genome_dim": 6,
        "measure_resolution": tuple(REQUEST.scenario.measure_resolution),
        "params": PARAMS,
        "budget": 200,
        "seed": 5,
        "checkpoint_path": path,
        "checkpoint_every": 50,
    }
    fields.update(changes)
    return ArchiveSpec(**fields)  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def evaluator() -> Iterator[Evaluator]:
    with Evaluator.from_spec(REQUEST.scenario) as ev:
        yield ev


def test_checkpointed_search_resumes_identically(evaluator: Evaluator, tmp_path: Path) -> None:
    straight = CheckpointedSearch(_archive_spec(tmp_path / "a.ckpt", checkpoint_every=10_000))
    while not straight.status().done:
        straight.tell(evaluator.evaluate(straight.ask()))

    path = tmp_path / "b.ckpt"
    first = CheckpointedSearch(_archive_spec(path))
    for _ in range(3):  # 120 evaluations: checkpointed at 80
        first.tell(evaluator.evaluate(first.ask()))
    first._join_writer()  # the background write of the 80-evaluation checkpoint
    assert first.status().checkpointed_at == 80
    resumed = CheckpointedSearch(_archive_spec(path))  # the first one "died"
    assert resumed.resumed_from == 80 and resumed.status().progress.evaluations == 80
    while not resumed.status().done:
        resumed.tell(evaluator.evaluate(resumed.ask()))
    assert resumed.status().checkpointed_at == 200  # always at the end

    a, b = straight.outcome(), resumed.outcome()
    np.testing.assert_array_equal(a.log.genomes, b.log.genomes)
    np.testing.assert_array_equal(a.log.drops.status, b.log.drops.status)
    np.testing.assert_array_equal(a.optimizer_elites, b.optimizer_elites)
    assert len(b.log) == 200
    assert not list(tmp_path.glob(".*.tmp"))


@pytest.mark.parametrize("change", [{"seed": 6}, {"budget": 300}, {"optimizer": "me_scs"}])
def test_a_foreign_checkpoint_is_refused(
    evaluator: Evaluator, tmp_path: Path, change: dict[str, object]
) -> None:
    path = tmp_path / "job.ckpt"
    search = CheckpointedSearch(_archive_spec(path))
    search.tell(evaluator.evaluate(search.ask()))
    search.checkpoint()
    with pytest.raises(CheckpointMismatchError, match="another job"):
        CheckpointedSearch(_archive_spec(path, **change))


def test_an_unwritable_checkpoint_fails_loudly(evaluator: Evaluator, tmp_path: Path) -> None:
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("")
    search = CheckpointedSearch(_archive_spec(blocker / "job.ckpt"))
    search.tell(evaluator.evaluate(search.ask()))  # 40 evaluations: not due yet
    search.tell(evaluator.evaluate(search.ask()))  # 80 ≥ 50: written in the background…
    drops = evaluator.evaluate(search.ask())
    with pytest.raises(OSError):
        search.tell(drops)  # …and its failure raised here, before anything is recorded
    assert search.tell(drops).evaluations == 120  # the caller may go on…
    with pytest.raises(OSError):
        search.checkpoint()  # …but no checkpoint gets written
    assert sorted(p.name for p in tmp_path.iterdir()) == ["not-a-folder"]


def test_archive_checkpoints_append_their_log(evaluator: Evaluator, tmp_path: Path) -> None:
    """Each checkpoint writes the rows since the last one; a damaged log is refused."""
    path = tmp_path / "job.ckpt"
    spec = _archive_spec(path, checkpoint_every=40, checkpoint_min_interval_s=0.0)
    search = CheckpointedSearch(spec)
    for _ in range(3):
        search.tell(evaluator.evaluate(search.ask()))
        search._join_writer()
    segments = sorted(p.name for p in log_folder(path).iterdir())
    assert segments == [f"{a:012d}-{a + 40:012d}.pkl" for a in (0, 40, 80)]
    segment = log_folder(path) / segments[1]
    segment.write_bytes(segment.read_bytes()[:-1])
    with pytest.raises(CheckpointMismatchError, match="does not match"):
        CheckpointedSearch(spec)


def test_a_version_1_archive_checkpoint_is_resumed(evaluator: Evaluator, tmp_path: Path) -> None:
    """The one-file format written before 2026-12-12 (a job requeued across an upgrade)."""
    straight = CheckpointedSearch(_archive_spec(tmp_path / "a.ckpt", checkpoint_every=10_000))
    while not straight.status().done:
        straight.tell(evaluator.evaluate(straight.ask()))

    first = CheckpointedSearch(_archive_spec(tmp_path / "b.ckpt", checkpoint_every=10_000))
    first.tell(evaluator.evaluate(first.ask()))
    log = first._search.log()
    state = pickle.dumps(
        {
            **pickle.loads(first._search.head_state()),
            "version": 1,
            "genomes": [log.genomes],
            "drops": [log.drops],
            "cells": [log.cells],
        }
    )
    spec = _archive_spec(tmp_path / "v1.ckpt")
    header = pickle.dumps(
        {
            "format": ray_actors.CHECKPOINT_FORMAT,
            "version": 1,
            "job": spec.identity(),
            "evaluations": 40,
            "state_bytes": len(state),
        }
    )
    (tmp_path / "v1.ckpt").write_bytes(
        b"PLACEIT-CKPT\n" + len(header).to_bytes(8, "little") + header + state
    )
    resumed = CheckpointedSearch(spec)
    assert resumed.resumed_from == 40
    while not resumed.status().done:
        resumed.tell(evaluator.evaluate(resumed.ask()))
    a, b = straight.outcome(), resumed.outcome()
    np.testing.assert_array_equal(a.log.genomes, b.log.genomes)
    np.testing.assert_array_equal(a.optimizer_elites, b.optimizer_elites)
    assert CheckpointedSearch(spec).resumed_from == 200  # rewritten in version 2


@pytest.mark.parametrize(("min_interval", "written"), [(0.0, [40, 80, 120]), (3600.0, [40])])
def test_checkpoints_are_rate_limited(
    evaluator: Evaluator, tmp_path: Path, min_interval: float, written: list[int]
) -> None:
    spec = _archive_spec(
        tmp_path / "job.ckpt",
        budget=160,
        checkpoint_every=40,
        checkpoint_min_interval_s=min_interval,
    )
    search = CheckpointedSearch(spec)
    seen = []
    for _ in range(3):
        search.tell(evaluator.evaluate(search.ask()))
        search._join_writer()
        seen.append(search.status().checkpointed_at)
    assert sorted(set(seen)) == written
    search.tell(evaluator.evaluate(search.ask()))
    assert search.status().checkpointed_at == 160  # the last one is always written


def test_warm_up_does_not_change_the_search(tmp_path: Path) -> None:
    cold = CheckpointedSearch(_archive_spec(tmp_path / "a.ckpt"))
    warm = CheckpointedSearch(_archive_spec(tmp_path / "b.ckpt"))
    warm.warm_up()
    np.testing.assert_array_equal(cold.ask(), warm.ask())


# ------------------------------------------------------------------ chunk planning


def _plan(n: int, sizes: list[int], alone: frozenset[int] = frozenset()) -> list[tuple[int, int]]:
    chunks, start, i = [], 0, 0
    while start < n:
        stop = chunk_stop(start, sizes[i % len(sizes)], n, alone)
        chunks.append((start, stop))
        start, i = stop, i + 1
    return chunks


@pytest.mark.parametrize("n", [1, 2, 3, 40, 65, 129])
@pytest.mark.parametrize("sizes", [[1], [2], [3], [64, 20, 4], [7]])
def test_chunks_cover_the_batch_and_are_never_one_row_unless_asked(
    n: int, sizes: list[int]
) -> None:
    alone = frozenset({n - 1}) if n > 1 and n % 64 == 1 else frozenset()
    chunks = _plan(n, sizes, alone)
    assert [a for a, _ in chunks] == [0] + [b for _, b in chunks[:-1]]
    assert chunks[-1][1] == n
    singles = {a for a, b in chunks if b - a == 1}
    assert singles == (set(alone) if n > 1 else {0})
