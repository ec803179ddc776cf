"""Distributed execution on Ray: the public entry points of the Ray runtime.

``connect()`` attaches the process to Ray (embedded local default, or ``RAY_ADDRESS``);
``run_job_on_ray()`` runs a job on evaluator actors and one archive actor and writes
its dataset, identical to :func:`placeit.workers.local.run_job_locally`'s. The actors
live in :mod:`placeit.workers.ray_actors`, the driver in :mod:`placeit.workers.ray_driver`.

Example:
    >>> from placeit.workers.ray_runtime import connect, run_job_on_ray
    >>> connect()                                   # or connect("ray://head:10001")
    >>> summary = run_job_on_ray(request, Path("out"), checkpoint_path=Path("job.ckpt"))
"""

from __future__ import annotations

from placeit.workers.ray_actors import (
    DEFAULT_CHECKPOINT_EVERY,
    DEFAULT_CHECKPOINT_MIN_INTERVAL_S,
    ArchiveActor,
    ArchiveSpec,
    ArchiveStatus,
    CheckpointedSearch,
    CheckpointMismatchError,
    EvaluatorActor,
    EvaluatorInfo,
    SceneHandle,
    job_seeds,
    put_scene,
)
from placeit.workers.ray_driver import (
    ActorStartError,
    BatchEvent,
    ChunkEvent,
    EvaluatorPool,
    JobCancelled,
    RayJobSummary,
    TooManyFailuresError,
    chunk_stop,
    connect,
    run_job_on_ray,
)

__all__ = [
    "DEFAULT_CHECKPOINT_EVERY",
    "DEFAULT_CHECKPOINT_MIN_INTERVAL_S",
    "ActorStartError",
    "ArchiveActor",
    "ArchiveSpec",
    "ArchiveStatus",
    "BatchEvent",
    "CheckpointMismatchError",
    "CheckpointedSearch",
    "ChunkEvent",
    "EvaluatorActor",
    "EvaluatorInfo",
    "EvaluatorPool",
    "JobCancelled",
    "RayJobSummary",
    "SceneHandle",
    "TooManyFailuresError",
    "chunk_stop",
    "connect",
    "job_seeds",
    "put_scene",
    "run_job_on_ray",
]
