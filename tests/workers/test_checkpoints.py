"""Search checkpoints: head file + append-only log segments, crash-safe, incremental."""

from __future__ import annotations

import logging
import pickle
from pathlib import Path

import numpy as np
import pytest

from placeit.engine.drops import MEASURE_DIM, DropResults
from placeit.engine.qd import MeasurementArchive, make_optimizer
from placeit.engine.search import Search
from placeit.schemas.search import SearchParams
from placeit.workers.checkpoints import (
    CHECKPOINT_FORMAT,
    CheckpointError,
    LocalCheckpoint,
    checkpoint_evaluations,
    log_folder,
    prepare_checkpoint,
    read_checkpoint,
    remove_checkpoint,
)

RESOLUTION = (6,) * MEASURE_DIM


def _search(budget: int = 5000) -> Search:
    optimizer = make_optimizer(
        "me_rand",
        6,
        MEASURE_DIM,
        RESOLUTION,
        SearchParams(mu=100, lambda_=100),  # batches of 100
        np.random.SeedSequence(3),
    )
    return Search(optimizer, MeasurementArchive(RESOLUTION, MEASURE_DIM), budget)


def _outcomes(genomes: np.ndarray, rng: np.random.Generator) -> DropResults:
    """Made-up but well-formed outcomes (a success when the first gene is positive)."""
    n = len(genomes)
    quat = rng.normal(size=(n, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    variance = rng.uniform(0, 2e-6, n)
    return DropResults(
        init_pos=rng.normal(size=(n, 3)),
        init_quat=quat,
        final_pos=rng.normal(size=(n, 3)),
        final_quat=quat,
        status=np.where(genomes[:, 0] > 0, 0, 3).astype(np.int8),
        variance=variance,
        fitness=-variance,
        measures=np.clip(genomes, -1, 1),
        steps=np.full(n, 120),
    )


def _step(search: Search, rng: np.random.Generator, batches: int) -> None:
    for _ in range(batches):
        search.tell(_outcomes(search.ask(), rng))


def _same(a: Search, b: Search) -> None:
    la, lb = a.log(), b.log()
    np.testing.assert_array_equal(la.genomes, lb.genomes)
    np.testing.assert_array_equal(la.drops.final_pos, lb.drops.final_pos)
    np.testing.assert_array_equal(la.cells, lb.cells)
    assert a.evaluations == b.evaluations and a.archive.coverage == b.archive.coverage
    next_a, next_b = (Search.from_state(x.state()).ask() for x in (a, b))
    np.testing.assert_array_equal(next_a, next_b)  # the optimiser continues alike


def test_each_checkpoint_writes_only_the_rows_since_the_last(tmp_path: Path) -> None:
    path = tmp_path / "job" / "checkpoint.pkl"
    search, rng = _search(), np.random.default_rng(0)
    store = LocalCheckpoint(path, "fp")
    written = []
    for _ in range(5):
        _step(search, rng, 4)
        written.append(store.save(search))
    segments = sorted(p.name for p in log_folder(path).iterdir())
    assert segments == [f"{a:012d}-{a + 400:012d}.pkl" for a in range(0, 2000, 400)]
    # Same rows per checkpoint → segments of about the same size, whatever the log's
    # length; the last checkpoint wrote far less than the whole state.
    sizes = [p.stat().st_size for p in log_folder(path).iterdir()]
    assert max(sizes) < 1.1 * min(sizes)
    assert written[-1] < 0.5 * len(search.state())
    assert checkpoint_evaluations(path) == 2000
    restored = LocalCheckpoint(path, "fp").load()
    assert restored is not None
    _same(search, restored)


def test_a_resumed_checkpoint_appends_to_the_log_it_was_read_from(tmp_path: Path) -> None:
    path = tmp_path / "checkpoint.pkl"
    search, rng = _search(), np.random.default_rng(1)
    _step(search, rng, 3)
    LocalCheckpoint(path, "fp").save(search)
    store = LocalCheckpoint(path, "fp")
    resumed = store.load()
    assert resumed is not None
    _step(resumed, np.random.default_rng(2), 2)
    store.save(resumed)
    assert len(list(log_folder(path).iterdir())) == 2
    again = LocalCheckpoint(path, "fp").load()
    assert again is not None and again.evaluations == 500
    _same(resumed, again)


def test_a_write_cut_short_leaves_the_previous_checkpoint(tmp_path: Path) -> None:
    """A killed process may have written a segment but not the head that lists it."""
    path = tmp_path / "checkpoint.pkl"
    search, rng = _search(), np.random.default_rng(4)
    _step(search, rng, 2)
    store = LocalCheckpoint(path, "fp")
    store.save(search)
    _step(search, rng, 2)
    orphan = prepare_checkpoint(search, {"format": "x"}, store._segments)
    (log_folder(path) / orphan.segments[-1].file).write_bytes(orphan.rows)  # no head
    restored = LocalCheckpoint(path, "fp").load()
    assert restored is not None and restored.evaluations == 200
    store.save(search)  # the next checkpoint replaces the orphan and lists it
    restored = LocalCheckpoint(path, "fp").load()
    assert restored is not None and restored.evaluations == 400


def test_a_damaged_log_is_refused_with_the_reason(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "checkpoint.pkl"
    search, rng = _search(), np.random.default_rng(5)
    _step(search, rng, 2)
    LocalCheckpoint(path, "fp").save(search)
    segment = next(log_folder(path).iterdir())
    segment.write_bytes(segment.read_bytes()[:-10])
    with pytest.raises(CheckpointError, match="does not match"):
        read_checkpoint(path)
    with caplog.at_level(logging.WARNING, logger="placeit.workers.checkpoints"):
        assert LocalCheckpoint(path, "fp").load() is None  # the job starts over
    assert any(getattr(r, "action", "") == "checkpoint_ignored" for r in caplog.records)
    path.write_bytes(path.read_bytes()[:-5])
    with pytest.raises(CheckpointError, match="truncated"):
        read_checkpoint(path)
    path.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a checkpoint"):
        read_checkpoint(path)


def test_another_requests_checkpoint_is_ignored(tmp_path: Path) -> None:
    path = tmp_path / "checkpoint.pkl"
    search, rng = _search(), np.random.default_rng(6)
    _step(search, rng, 1)
    LocalCheckpoint(path, "fp").save(search)
    assert LocalCheckpoint(path, "other").load() is None
    assert LocalCheckpoint(path, "fp").load() is not None


def test_a_checkpoint_of_the_earlier_one_file_format_is_read(tmp_path: Path) -> None:
    path = tmp_path / "checkpoint.pkl"
    search, rng = _search(), np.random.default_rng(7)
    _step(search, rng, 3)
    log = search.log()
    head = pickle.loads(search.head_state())
    v1_state = {
        **head,
        "version": 1,
        "genomes": [log.genomes],
        "drops": [log.drops],
        "cells": [log.cells],
    }
    path.write_bytes(
        pickle.dumps(
            {
                "format": CHECKPOINT_FORMAT,
                "fingerprint": "fp",
                "evaluations": 300,
                "search": pickle.dumps(v1_state),
            }
        )
    )
    store = LocalCheckpoint(path, "fp")
    restored = store.load()
    assert restored is not None
    _same(search, restored)
    _step(restored, rng, 1)
    store.save(restored)  # rewritten in the current format, the whole log at once
    assert checkpoint_evaluations(path) == 400
    assert len(list(log_folder(path).iterdir())) == 1


def test_remove_checkpoint_leaves_nothing(tmp_path: Path) -> None:
    path = tmp_path / "checkpoint.pkl"
    search, rng = _search(), np.random.default_rng(8)
    _step(search, rng, 2)
    LocalCheckpoint(path, "fp").save(search)
    (tmp_path / ".checkpoint.pkl.abc.tmp").write_bytes(b"x")
    remove_checkpoint(path)
    assert list(tmp_path.iterdir()) == []
