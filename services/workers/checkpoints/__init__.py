"""A job's stage checkpoints: one format, one identity, whichever executor wrote them.

A job (:mod:`placeit.workers.pipeline`) checkpoints each stage into its working folder
(``jobs/<job_id>/`` in the data folder):

* ``search.ckpt`` (+ ``search.ckpt.log/``) — the search stage, written by
  :class:`CheckpointedSearch`: a **head file** (``MAGIC``, the header's length as 8
  little-endian bytes, the header — a pickled dict: format, version, stage, job
  identity, ``evaluations``, ``head_bytes``, the list of log segments — then
  :meth:`Search.head_state`: optimiser, archives, curve) and a **log folder** with one
  file per checkpoint holding the evaluation-log rows told since the previous one. A
  checkpoint therefore writes O(rows since the last one), not O(all rows).
* ``<stage>.ckpt`` — every other stage (DR, …): a :class:`StageCheckpoint`, the same
  header followed by a pickled payload (the stage's results so far).

Every file is written to a temporary name, fsynced and renamed (a log segment before
the head that lists it, with its size and sha256), so a process killed at any moment
leaves the previous checkpoint intact. The header's ``job`` is :func:`job_identity` of
the job spec — what determines the job's result, not where it runs — so a job
checkpointed by the local executor resumes on Ray and the other way round, and a
checkpoint of another job is refused (:class:`CheckpointMismatchError`). Only read
checkpoints from the job's own data folder (pickle).

The package's modules, one role each: :mod:`~placeit.workers.checkpoints.format` (the
files), :mod:`~placeit.workers.checkpoints.identity` (whose checkpoint a file is) and
:mod:`~placeit.workers.checkpoints.search` (the checkpointed search). Every name is
importable from here.
"""

from __future__ import annotations

from placeit.engine.atomic_files import write_atomic
from placeit.workers.checkpoints.format import (
    CHECKPOINT_FORMAT,
    CHECKPOINT_VERSION,
    MAGIC,
    CheckpointError,
    CheckpointMismatchError,
    LogSegment,
    PreparedCheckpoint,
    StageCheckpoint,
    checkpoint_evaluations,
    log_folder,
    prepare_checkpoint,
    read_checkpoint,
    read_checkpoint_header,
    remove_checkpoint,
    verify_checkpoint,
)
from placeit.workers.checkpoints.identity import job_identity
from placeit.workers.checkpoints.search import (
    DEFAULT_CHECKPOINT_EVERY,
    DEFAULT_CHECKPOINT_MIN_INTERVAL_S,
    CheckpointedSearch,
    SearchSetup,
    warm_up_optimizers,
)

__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_VERSION",
    "DEFAULT_CHECKPOINT_EVERY",
    "DEFAULT_CHECKPOINT_MIN_INTERVAL_S",
    "MAGIC",
    "CheckpointError",
    "CheckpointMismatchError",
    "CheckpointedSearch",
    "LogSegment",
    "PreparedCheckpoint",
    "SearchSetup",
    "StageCheckpoint",
    "checkpoint_evaluations",
    "job_identity",
    "log_folder",
    "prepare_checkpoint",
    "read_checkpoint",
    "read_checkpoint_header",
    "remove_checkpoint",
    "verify_checkpoint",
    "warm_up_optimizers",
    "write_atomic",
]
