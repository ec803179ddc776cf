"""The two loops every stage is built from: a checkpointed search, and rows in chunks.

* :func:`run_search` — the ask / evaluate / tell loop of a search stage (the placement
  search and QDGP's grasp search), with progress per batch, a batch sent to the backend
  in chunks, cancel between chunks, a graceful stop between batches (after a final
  checkpoint), and resumption from the search's checkpoint.
* :func:`run_chunked` — rows ``[0, n)`` of a stage computed in chunks (DR, pairs, the
  cross-check), with progress per chunk, cancel between chunks, and the stage's
  results checkpoint.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from placeit.engine.search import SearchOutcome, SearchProgress, drive
from placeit.workers.checkpoints import CheckpointError, StageCheckpoint
from placeit.workers.pipeline.contracts import SearchHandle
from placeit.workers.pipeline.stage import StageContext

__all__ = ["CHECKPOINT_INTERVAL_S", "SEARCH_CHUNK", "run_chunked", "run_search"]

logger = logging.getLogger(__name__)

SEARCH_CHUNK = 64
"""Genomes per evaluation call and per unit of parallelism: a batch is sent in chunks of
this × the backend's parallelism, and a cancel is seen between two chunks (no effect on
results: evaluation is bit-identical for any split)."""

CHECKPOINT_INTERVAL_S = 5.0
"""Seconds between two checkpoints of a chunked stage, at least (and one when stopped)."""


class _BatchAbandoned(Exception):  # noqa: N818 - internal signal of a search loop
    """A cancel was asked for between two chunks of a batch."""


def run_search(
    ctx: StageContext,
    search: SearchHandle,
    evaluate: Callable[[np.ndarray], Any],
    *,
    what: str,
    figures: bool,
    resume_action: str,
) -> tuple[SearchOutcome, int, int]:
    """Drive ``search`` until its budget is spent; (outcome, resumed from, evaluated here).

    The caller has entered the stage on ``ctx.clock``.

    Args:
        ctx: the running stage's context.
        search: the stage's search handle (fresh or resumed).
        evaluate: genomes (n, d) → their results (a value with a static
            ``concatenate``), on the backend.
        what: what one evaluation is called in messages ("evaluations").
        figures: whether the progress carries this search's figures (the job's
            placement search does; the grasp search does not).
        resume_action: the ``action`` of the log record of a resumed search.

    Raises:
        JobCancelled: a cancel (the batch in flight is abandoned; the last periodic
            checkpoint is kept) or a graceful stop (the batch is finished and a last
            checkpoint written).
    """
    clock = ctx.clock
    start = search.progress()
    if start.evaluations:
        logger.info(
            "%s resumed at %d of %d %s",
            ctx.stage.name if ctx.stage else "search",
            start.evaluations,
            start.budget,
            what,
            extra={"action": resume_action, "evaluations": start.evaluations, **clock.log},
        )
    clock.report(search=start if figures else None, done=start.evaluations, total=start.budget)
    evaluated = 0

    def on_batch(progress: SearchProgress) -> None:
        nonlocal evaluated
        evaluated = max(evaluated, progress.evaluations - start.evaluations)
        clock.report(
            search=progress if figures else None, done=progress.evaluations, total=progress.budget
        )
        if progress.evaluations < progress.budget and clock.cancel_requested():
            search.checkpoint()  # keep what was done for a later attempt
            raise clock.cancelled(f"after {progress.evaluations} {what}")

    chunk = ctx.chunk(SEARCH_CHUNK)

    def evaluate_batch(genomes: np.ndarray) -> Any:
        """A batch in chunks, so that a cancel does not wait for the whole batch."""
        parts = []
        for a in range(0, len(genomes), chunk):
            if a and clock.abandon_requested():
                raise _BatchAbandoned
            parts.append(evaluate(genomes[a : a + chunk]))
        return parts[0] if len(parts) == 1 else type(parts[0]).concatenate(parts)

    if start.evaluations < start.budget and clock.cancel_requested():
        search.checkpoint()
        raise clock.cancelled(f"after {start.evaluations} {what}")
    try:
        drive(search, evaluate_batch, on_batch=on_batch)
    except _BatchAbandoned:
        # No checkpoint now: the search has asked a batch it was not told, and the
        # optimiser's state after an ask is not the one to resume from. The last
        # checkpoint (at most checkpoint_every evaluations back) is; the batches since
        # come again, the same ones.
        raise clock.cancelled(
            f"during a batch of {what}, after {clock.last.stage_done} {what}"
        ) from None
    return search.outcome(), start.evaluations, evaluated


def run_chunked(
    ctx: StageContext,
    n: int,
    compute: Callable[[int, int], Any],
    store: StageCheckpoint | None,
    chunk: int,
) -> Any:
    """Rows ``[0, n)`` of the running stage computed in chunks, resumed from ``store``.

    Args:
        ctx: the running stage's context (its name: progress, logs).
        n: rows (placements).
        compute: ``(start, stop)`` → the results of those rows (a value with
            ``__len__`` and a static ``concatenate``).
        store: the stage's checkpoint (None: none).
        chunk: rows per chunk (progress, cancel and checkpoint granularity).

    Raises:
        JobCancelled: a cancel or a graceful stop (the rows done are checkpointed).
    """
    clock = ctx.clock
    stage = ctx.stage.name if ctx.stage else clock.stage
    parts = list(_restored(store, stage, n))
    done = sum(len(p) for p in parts)
    clock.enter(stage, done=done, total=n)
    saved_at, saved_done = time.monotonic(), done
    for start in range(done, n, chunk):
        if clock.cancel_requested():
            _save_parts(store, parts, saved_done)
            raise clock.cancelled(f"during {stage} ({start}/{n})")
        stop = min(start + chunk, n)
        parts.append(compute(start, stop))
        clock.report(done=stop, total=n)
        if store is not None and time.monotonic() - saved_at >= CHECKPOINT_INTERVAL_S:
            saved_done = _save_parts(store, parts, saved_done)
            saved_at = time.monotonic()
    if not parts:  # no placement: the engine's own empty result
        parts.append(compute(0, 0))
    results = type(parts[0]).concatenate(parts)
    _save_parts(store, [results], -1)
    return results


def _restored(store: StageCheckpoint | None, stage: str, n: int) -> Iterator[Any]:
    if store is None:
        return
    try:
        payload = store.load()
    except CheckpointError as exc:
        logger.warning(
            "checkpoint discarded",
            extra={"action": "checkpoint_discarded", "path": str(store.path), "reason": str(exc)},
        )
        return
    if payload is None:
        return
    results = payload["results"]
    if len(results) > n:  # pragma: no cover - the job identity makes this impossible
        raise CheckpointError(f"{store.path} holds {len(results)} of {n} placements")
    logger.info(
        "%s resumed at %d of %d placements",
        stage,
        len(results),
        n,
        extra={"action": "resume", "stage": stage, "placements": len(results)},
    )
    yield results


def _save_parts(store: StageCheckpoint | None, parts: list[Any], saved: int) -> int:
    """Checkpoint a stage's results so far (if there are new ones); rows saved."""
    done = sum(len(p) for p in parts)
    if store is None or not parts or done == saved:
        return saved
    store.save({"results": type(parts[0]).concatenate(parts)})
    return done
