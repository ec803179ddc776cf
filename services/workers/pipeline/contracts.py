"""The pipeline's contracts: what a job is asked with, what it reports, and its seams.

* :class:`JobContext` — one job as its caller asks for it (spec, folders, hooks): the
  one argument of :meth:`Executor.run` and :func:`~placeit.workers.pipeline.run.run_job`.
* :class:`JobProgress` (per batch and chunk) and :class:`JobSummary` (at the end).
* The seams an executor gives the pipeline (:class:`Seams`): a :class:`SearchHandle`
  (ask / tell / checkpoint, in this process or an archive actor) and an
  :class:`EvaluationBackend` (the simulations, in this process, a pool or Ray actors).
* :class:`Executor` — what every executor implements (``local``, ``ray``, ``ray-task``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from contextlib import AbstractContextManager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from placeit.datasets.files import WrittenFile
from placeit.datasets.publish import SceneFacts
from placeit.engine.drops import DropResults
from placeit.engine.library import MeshEventFn
from placeit.engine.scene import ResolvedScenario
from placeit.engine.search import SearchOutcome, SearchProgress
from placeit.engine.stability import Perturbations, StabilityResults
from placeit.schemas.jobs import JobSpec
from placeit.schemas.search import SearchParams, SearchSpaceName

if TYPE_CHECKING:
    from placeit.engine.crosscheck import CrossCheckResults
    from placeit.engine.deploy.episode import EpisodeResults
    from placeit.engine.grasping import GraspResults
    from placeit.workers.checkpoints import SearchSetup
    from placeit.workers.deploy import DeployTask, EpisodeInputs
    from placeit.workers.qdgp import GraspTask, PairTask, PlacementPairs

ProgressFn = Callable[["JobProgress"], None]
CancelFn = Callable[[], bool]


class JobCancelled(Exception):  # noqa: N818 - a state, not an error; the public name
    """The job was asked to stop (cancel or graceful stop): its dataset was not written."""


@dataclass(frozen=True)
class JobContext:
    """One job as its caller asks for it: the one argument every executor's ``run`` takes.

    Attributes:
        spec: a resolved job spec (scenario embedded).
        out_dir: the dataset folder (created when the files are written, not before).
        work_dir: the job's working folder for its stage checkpoints; resumed from
            when it holds them (None: no checkpoints). Keep it out of ``out_dir``; it
            is left in place when the job ends, for the caller to delete once the
            dataset is safe.
        mesh_dir: store of uploaded meshes (``mesh_id`` references).
        grasp_dir: the grasp cache (``DataLayout.grasps``): a QDGP job's grasp search
            lives in ``<grasp_dir>/<key>/`` and is shared by every job with the same
            object, hand, grasp parameters and seed. None: the grasp search is
            checkpointed in ``work_dir`` (``grasps.ckpt``) and not shared.
        on_progress: called with a :class:`JobProgress` after every batch and chunk.
        should_cancel: polled between batches and between the chunks of a batch; True →
            the job stops as soon as it can (a batch in flight is abandoned; the search
            keeps its last periodic checkpoint) and :class:`JobCancelled` is raised.
        should_stop: a graceful stop (a worker shutting down), polled between batches
            and chunks; True → the batch in flight is finished and told, a final
            checkpoint is written, and :class:`JobCancelled` is raised, so a later
            attempt recomputes nothing.
        on_mesh_event: told of the prepare stage's mesh work (a convex decomposition
            starting and ending, validation warnings); they are logged either way.
        dataset_id: the catalogue's id of the dataset, written on its card (None: a
            dataset outside a catalogue).
    """

    spec: JobSpec
    out_dir: Path
    work_dir: Path | None = None
    mesh_dir: Path | None = None
    grasp_dir: Path | None = None
    dataset_id: str | None = None
    on_progress: ProgressFn | None = field(default=None, compare=False)
    should_cancel: CancelFn | None = field(default=None, compare=False)
    should_stop: CancelFn | None = field(default=None, compare=False)
    on_mesh_event: MeshEventFn | None = field(default=None, compare=False)

    def without_hooks(self) -> JobContext:
        """The same job without its callbacks (to send it to another process)."""
        return dataclasses.replace(
            self, on_progress=None, should_cancel=None, should_stop=None, on_mesh_event=None
        )


@dataclass(frozen=True)
class JobProgress:
    """Where a running job stands (the ``on_progress`` callback; heartbeats; the API).

    Attributes:
        stage: the current stage (a registered stage's name, ``prepare`` or
            ``dataset``).
        evaluations: search evaluations so far.
        budget: the search's budget.
        coverage: coverage of the measurement archive.
        filled: filled cells.
        successes: successful evaluations.
        stage_done: units of the current stage done (evaluations for ``search``,
            placements for ``dr``).
        stage_total: units of the current stage in all.
        eta_seconds: seconds left in the current stage at its rate so far (None until
            it can be estimated).
    """

    stage: str
    evaluations: int = 0
    budget: int = 0
    coverage: float = 0.0
    filled: int = 0
    successes: int = 0
    stage_done: int = 0
    stage_total: int = 0
    eta_seconds: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return asdict(self)


@dataclass(frozen=True)
class JobSummary:
    """What a finished job reports (``placeit run`` prints it; the catalogue keeps it).

    The fields after ``evals_per_s`` that a stage provides (``robust``, ``dr_seconds``,
    ``qdgp``, …) come from the stages' own ``summary`` (see
    :class:`~placeit.workers.pipeline.stage.Stage`); what a stage reports beyond
    these fields is in ``stages``.

    Attributes:
        scenario: scenario name.
        method: search method.
        budget: evaluations asked for.
        seed: job seed.
        evaluations: evaluations made.
        statuses: evaluations per status.
        success_rate: share of successful evaluations.
        coverage: measurement-archive coverage at the end (the paper's measure).
        resting_poses: distinct resting poses of the placements (the ``labels``
            stage; docs/design.md §6e): how many different ways the object rests, the
            position on a flat top and the yaw not counted (None: not computed).
        filled_cells: filled cells at the end.
        placements: placements in the dataset.
        robust: robust placements (None when DR did not run).
        search_seconds: wall time of this attempt's search stage.
        evals_per_s: this attempt's evaluations per second of search (None when this
            attempt evaluated nothing: it resumed a finished search).
        dr_seconds: wall time of this attempt's DR stage.
        resumed_from: search evaluations restored from a checkpoint (0: a fresh start).
        stage_seconds: wall time of every stage this attempt ran.
        executor: what the executor reports (evaluators, restarts, …).
        files: the dataset files, complete on disk.
        qdgp: the QDGP stages' figures (None when QDGP did not run): grasp
            evaluations made and cached, grasp cells, pairs checked, valid pairs and
            their shares at robust and non-robust placements.
        stages: what other stages report, by stage name.
    """

    scenario: str
    method: str
    budget: int
    seed: int
    evaluations: int
    statuses: dict[str, int]
    success_rate: float
    coverage: float
    filled_cells: int
    placements: int
    robust: int | None = None
    resting_poses: int | None = None
    search_seconds: float = 0.0
    evals_per_s: float | None = None
    dr_seconds: float = 0.0
    resumed_from: int = 0
    stage_seconds: dict[str, float] = field(default_factory=dict)
    executor: dict[str, Any] = field(default_factory=dict)
    files: list[WrittenFile] = field(default_factory=list)
    qdgp: dict[str, Any] | None = None
    stages: dict[str, dict[str, Any]] = field(default_factory=dict)

    def to_dict(self) -> dict[str, object]:
        """JSON-ready summary."""
        out = {k: v for k, v in self.__dict__.items() if k != "files"}
        out["files"] = [{"name": f.name, "path": str(f.path), "rows": f.rows} for f in self.files]
        return out


class SearchHandle(Protocol):
    """A job's search, wherever it lives (in this process or an archive actor)."""

    def progress(self) -> SearchProgress:
        """Where the search stands."""
        ...

    def ask(self) -> np.ndarray:
        """The next genomes (n, d)."""
        ...

    def tell(self, results: DropResults) -> SearchProgress:
        """Record the outcomes of the last ask; the progress (it may go back on a restart)."""
        ...

    def outcome(self) -> SearchOutcome:
        """The result, once the budget is spent."""
        ...

    def checkpoint(self) -> int:
        """Write a checkpoint now; the evaluations it holds."""
        ...

    def stats(self) -> dict[str, Any]:
        """What the handle wants the summary to say (restarts, …)."""
        ...


class EvaluationBackend(Protocol):
    """Where a job's simulations run.

    Every method returns results in input order, bit-identical to evaluating the same
    rows in one :class:`~placeit.engine.evaluator.Evaluator`. A stage that simulates
    adds one method here, which every backend implements by calling the engine.

    Attributes:
        parallelism: how many evaluations run at once (sizes the chunks).
    """

    parallelism: int

    def scene(self) -> SceneFacts:
        """Measure box and object COM of the scene."""
        ...

    def evaluate(self, genomes: np.ndarray) -> DropResults:
        """Drop evaluations of genomes (n, d) of the backend's search space."""
        ...

    def stability(
        self, position: np.ndarray, quat: np.ndarray, perturbations: Perturbations
    ) -> StabilityResults:
        """DR tests of poses (n, 3), (n, 4) with their perturbations (n, M)."""
        ...

    def crosscheck(
        self, position: np.ndarray, quat: np.ndarray, perturbations: Perturbations | None
    ) -> CrossCheckResults:
        """The second engine (MuJoCo) on poses (n, 3), (n, 4): stays, drift, DR label."""
        ...

    def evaluate_grasps(self, task: GraspTask, genomes: np.ndarray) -> GraspResults:
        """Grasp evaluations of genomes (n, d) of ``task``'s grasp space (QDGP)."""
        ...

    def validate_pairs(
        self, task: PairTask, place_row: np.ndarray, place_pos: np.ndarray, place_quat: np.ndarray
    ) -> PlacementPairs:
        """The grasp–place pairs of placements: rows (k,), poses (k, 3), (k, 4) (QDGP)."""
        ...

    def deploy_episodes(self, task: DeployTask, episodes: EpisodeInputs) -> EpisodeResults:
        """Pick-and-place episodes (n rows): planned, executed in their worlds, classified."""
        ...

    def stats(self) -> dict[str, Any]:
        """What the backend wants the summary to say (workers, restarts, …)."""
        ...


class Seams(Protocol):
    """The two seams a job pipeline is run with.

    Attributes:
        name: ``local``, ``ray``, … (recorded with the dataset).
        checkpoint_every: evaluations between search checkpoints (≥ 1).
        dr_chunk: placements per chunk of a chunked stage, at least (≥ 1; no effect on
            results).
    """

    name: str
    checkpoint_every: int
    dr_chunk: int

    def open_backend(
        self, resolved: ResolvedScenario, space: SearchSpaceName, params: SearchParams
    ) -> AbstractContextManager[EvaluationBackend]:
        """The evaluation backend of one job (closed when the job ends)."""
        ...

    def open_search(self, setup: SearchSetup) -> AbstractContextManager[SearchHandle]:
        """The search of one job, fresh or resumed from ``setup.checkpoint_path``."""
        ...


@runtime_checkable
class Executor(Protocol):
    """Runs one job: every executor (``local``, ``ray``, ``ray-task``) implements this.

    Attributes:
        name: the executor's name (recorded with the dataset).
    """

    name: str

    def run(self, job: JobContext) -> JobSummary:
        """Run ``job``; its dataset goes to ``job.out_dir``, its checkpoints to ``work_dir``.

        Raises:
            JobCancelled: ``should_cancel()`` or ``should_stop()`` returned True.
            MeshError: a mesh of the scenario cannot be used (do not retry).
            ValueError: the spec is not resolved, or a parameter is out of range.
            OSError: a file could not be written (no partial file is visible).
        """
        ...
