"""The job pipeline: one loop over an ordered registry of stages, whichever executor runs it.

A job is ``prepare → search → dr → grasps → pairs → crosscheck → dataset → report``
(``grasps`` and ``pairs`` only with ``qdgp``): ``prepare`` and ``dataset`` are the
loop's own steps (:mod:`.run`); every other step is a stage, one module of
:mod:`.stages` declaring one :class:`~.stage.Stage` — its name and seed key, when it is
enabled, its progress label, the options it reads, its checkpoint, its work, and what
it adds to the dataset, the summary and the report. The registry (:mod:`.registry`)
orders them and derives the seed keys, the CLI's labels and the summary from them.

What must not differ between executors lives here: the seed split (one
:class:`numpy.random.SeedSequence` child of the job seed per stage, by its fixed seed
key — adding a stage never changes another stage's draws), which evaluations become
placements (:func:`choose_placements`), progress (:class:`JobProgress`), cancel and
graceful stop, the one :class:`JobSummary`, and the checkpoints per stage in the job's
working folder, so a job resumes at the stage it reached, on any executor.

Executors vary in two seams only (:class:`Seams`): ``open_search(setup)`` → a
:class:`SearchHandle` (in this process or an archive actor on Ray) and
``open_backend(resolved, space, params)`` → an :class:`EvaluationBackend` (in this
process, a process pool, or Ray actors). See ARCHITECTURE.md, "Adding a stage".
"""

from __future__ import annotations

from placeit.schemas.layout import REPORT_FOLDER
from placeit.workers.pipeline.contracts import (
    CancelFn,
    EvaluationBackend,
    Executor,
    JobCancelled,
    JobContext,
    JobProgress,
    JobSummary,
    ProgressFn,
    Seams,
    SearchHandle,
)
from placeit.workers.pipeline.loops import SEARCH_CHUNK
from placeit.workers.pipeline.registry import StageRegistry, default_registry, discover
from placeit.workers.pipeline.run import run_job
from placeit.workers.pipeline.stage import (
    DatasetPart,
    ReportSection,
    SearchStageResult,
    Stage,
    StageContext,
)
from placeit.workers.pipeline.stages.dr import DR_CHUNK
from placeit.workers.pipeline.stages.pairs import PAIRS_CHUNK, pairing_order
from placeit.workers.pipeline.stages.search import choose_placements

__all__ = [
    "DR_CHUNK",
    "PAIRS_CHUNK",
    "REPORT_FOLDER",
    "SEARCH_CHUNK",
    "CancelFn",
    "DatasetPart",
    "EvaluationBackend",
    "Executor",
    "JobCancelled",
    "JobContext",
    "JobProgress",
    "JobSummary",
    "ProgressFn",
    "ReportSection",
    "Seams",
    "SearchHandle",
    "SearchStageResult",
    "Stage",
    "StageContext",
    "StageRegistry",
    "choose_placements",
    "default_registry",
    "discover",
    "pairing_order",
    "run_job",
]
