"""The QDGP stages' plain data: what the backends are asked, what they answer, the cache.

The pipeline's two QDGP stages (:mod:`placeit.workers.pipeline`, ``grasps`` and
``pairs``) send their work to the job's evaluation backend — in this process, a
process pool, or the Ray evaluator actors — as plain, picklable values:

* :class:`GraspTask` — what a grasp evaluation depends on besides the genome (hand,
  test parameters, the K robustness perturbations, the grasp space), sent with every
  chunk of genomes;
* :class:`PairTask` — what validating the pairs of a placement depends on besides the
  placement (hand, pair parameters, the grasps to pair and ``pairs_per_placement``);
* :class:`PlacementPairs` — the answer for a run of placements: every pair checked,
  with the index of its placement and grasp. Its ``len`` is the number of placements
  it covers, so the pipeline chunks and checkpoints it like the DR results.

:class:`QdgpBench` is the engine side that every backend holds: a
:class:`~placeit.engine.grasping.GraspEvaluator` and a
:class:`~placeit.engine.grasping.PairValidator` built on first use (one PyBullet
client each) and kept while the task stays the same.

The **grasp cache**: a grasp search depends on the object and the hand only
(:func:`~placeit.engine.grasping.grasp_cache_identity`), so its checkpoint lives in
``<grasp_dir>/<key>/search.ckpt`` with ``key`` = :func:`grasp_cache_key`. A finished
checkpoint *is* the cached result: a job that opens it finds the budget spent and
evaluates nothing. The folder is locked while a job uses it (:func:`grasp_cache_lock`),
so two jobs of the same object never write one checkpoint at the same time.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import logging
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from placeit.engine.grasping import (
    GraspEvaluator,
    GraspResults,
    GraspSpace,
    HandGeometry,
    PairResults,
    PairValidator,
    make_grasp_space,
    validate_ranked,
)
from placeit.engine.scene import ResolvedScenario
from placeit.schemas.grasping import GraspEvalParams, GraspSpaceName, PairParams, QdgpOptions
from placeit.schemas.identity import canonical_sha256
from placeit.workers.bench import Bench, writable

if TYPE_CHECKING:
    from placeit.datasets.qdgp import GraspSet

__all__ = [
    "GRASP_CACHE_FILE",
    "GraspTask",
    "PairTask",
    "PlacementPairs",
    "QdgpBench",
    "grasp_cache_key",
    "grasp_cache_lock",
]

logger = logging.getLogger(__name__)

GRASP_CACHE_FILE = "search.ckpt"
"""The grasp search's checkpoint in its cache folder (``<grasp_dir>/<key>/``)."""

_IDENTITY_FILE = "identity.json"
_LOCK_FILE = ".lock"
_LOCK_POLL_S = 0.5


def grasp_cache_key(identity: dict[str, object]) -> str:
    """The cache folder name of a grasp search: sha256 of its identity (canonical JSON)."""
    return canonical_sha256(identity)


@contextlib.contextmanager
def grasp_cache_lock(
    folder: Path, identity: dict[str, object], should_cancel: Callable[[], bool]
) -> Iterator[Path]:
    """Hold the cache folder of one grasp search (created; ``identity.json`` written).

    Waits while another job holds it (the same object's grasp search running there),
    polling ``should_cancel`` every half second.

    Yields:
        The checkpoint path in the folder.

    Raises:
        InterruptedError: ``should_cancel()`` became True while waiting.
        OSError: the folder cannot be created or locked.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / _LOCK_FILE, "a+b") as handle:
        waited = False
        while True:
            try:
                fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except OSError as exc:
                if exc.errno not in (errno.EAGAIN, errno.EACCES):
                    raise
            if not waited:
                logger.info(
                    "grasp cache %s is in use; waiting",
                    folder,
                    extra={"action": "grasp_cache_wait", "path": str(folder)},
                )
                waited = True
            if should_cancel():
                raise InterruptedError(f"cancelled while waiting for the grasp cache {folder}")
            time.sleep(_LOCK_POLL_S)
        try:
            meta = folder / _IDENTITY_FILE
            if not meta.exists():
                tmp = folder / f".{_IDENTITY_FILE}.tmp"
                tmp.write_text(json.dumps(identity, indent=1, sort_keys=True), encoding="utf-8")
                tmp.replace(meta)
            yield folder / GRASP_CACHE_FILE
        finally:
            fcntl.flock(handle.fileno(), fcntl.LOCK_UN)


@dataclass(frozen=True)
class GraspTask:
    """What a grasp evaluation depends on besides the genome (sent with each chunk).

    Attributes:
        hand: the hand's geometry, loaded once by the job (so that no evaluator reads
            a mesh file, and an uploaded hand mesh needs no mesh store on a worker).
        params: the grasp test's parameters.
        perturbations: (K, 6) the robustness perturbations of the search.
        space: the grasp space of the genomes.
    """

    hand: HandGeometry
    params: GraspEvalParams
    perturbations: np.ndarray
    space: GraspSpaceName

    def key(self) -> tuple[object, ...]:
        """What identifies the evaluator this task needs (equal tasks share one)."""
        return (
            _hand_key(self.hand),
            self.params.model_dump_json(),
            np.ascontiguousarray(self.perturbations, dtype=np.float64).tobytes(),
            GraspSpaceName(self.space).value,
        )


@dataclass(frozen=True)
class PairTask:
    """What validating a placement's pairs depends on besides the placement.

    Attributes:
        hand: the hand's geometry (loaded once by the job, as for :class:`GraspTask`).
        params: pair validation parameters.
        grasp_pos: (g, 3) the grasps (hand frame in the object frame), m.
        grasp_quat: (g, 4) their orientations.
        finger_width: (g,) their openings, m.
        robustness: (g,) their robustness (the ranking).
        limit: release simulations per placement at most (``pairs_per_placement``).
    """

    hand: HandGeometry
    params: PairParams
    grasp_pos: np.ndarray
    grasp_quat: np.ndarray
    finger_width: np.ndarray
    robustness: np.ndarray
    limit: int

    def key(self) -> tuple[str, str]:
        """What identifies the validator this task needs."""
        return (_hand_key(self.hand), self.params.model_dump_json())

    @staticmethod
    def of(hand: HandGeometry, options: QdgpOptions, grasps: GraspSet) -> PairTask:
        """The task of pairing placements with ``grasps`` under a job's QDGP ``options``."""
        return PairTask(
            hand, options.pairing, grasps.hand_pos, grasps.hand_quat, grasps.finger_width,
            grasps.robustness, options.pairs_per_placement,
        )  # fmt: skip


@dataclass(frozen=True)
class PlacementPairs:
    """Every pair checked for a run of placements (the ``pairs`` stage's unit).

    Attributes:
        placements: how many placements this covers (``len``; the stage's rows).
        place_row: (m,) int64 row of each pair's placement in the stage's placement
            order (global, not within a chunk).
        grasp_index: (m,) int64 index of each pair's grasp in the job's :class:`GraspSet`.
        results: the m pairs' checks (geometric rejects included).
    """

    placements: int
    place_row: np.ndarray
    grasp_index: np.ndarray
    results: PairResults

    def __len__(self) -> int:
        return self.placements

    @staticmethod
    def empty(placements: int) -> PlacementPairs:
        """No pair for ``placements`` placements (no grasp to pair them with)."""
        return PlacementPairs(
            placements=placements,
            place_row=np.zeros(0, dtype=np.int64),
            grasp_index=np.zeros(0, dtype=np.int64),
            results=PairResults.empty(),
        )

    @staticmethod
    def concatenate(parts: list[PlacementPairs]) -> PlacementPairs:
        """Join runs of placements in order."""
        return PlacementPairs(
            placements=sum(p.placements for p in parts),
            place_row=np.concatenate([p.place_row for p in parts]).astype(np.int64),
            grasp_index=np.concatenate([p.grasp_index for p in parts]).astype(np.int64),
            results=PairResults.concatenate([p.results for p in parts]),
        )


def _hand_key(hand: HandGeometry) -> str:
    """What identifies a hand: its description and its meshes' bytes."""
    return f"{hand.spec.model_dump_json()}|{hand.palm_sha256}|{hand.finger_sha256}"


class QdgpBench(Bench):
    """The QDGP engine objects of one backend (see `Bench`), built on use."""

    def __init__(self, resolved: ResolvedScenario) -> None:
        super().__init__(resolved)
        self._grasp: tuple[tuple[object, ...], GraspEvaluator, GraspSpace] | None = None
        self._pairs: tuple[tuple[str, str], PairValidator] | None = None

    def _grasp_evaluator(self, task: GraspTask) -> tuple[GraspEvaluator, GraspSpace]:
        key = task.key()
        if self._grasp is None or self._grasp[0] != key:
            self.close_grasps()
            evaluator = GraspEvaluator.from_scenario(
                self.resolved, task.hand, task.params, writable(task.perturbations)
            )
            space = make_grasp_space(task.space, self.resolved.object.mesh, task.hand)
            self._grasp = (key, evaluator, space)
        return self._grasp[1], self._grasp[2]

    def evaluate_grasps(self, task: GraspTask, genomes: np.ndarray) -> GraspResults:
        """Grasp evaluations of genomes (n, d) of the task's grasp space."""
        evaluator, space = self._grasp_evaluator(task)
        return evaluator.evaluate(writable(genomes), space)

    def _validator(self, task: PairTask) -> PairValidator:
        key = task.key()
        if self._pairs is None or self._pairs[0] != key:
            self.close_pairs()
            self._pairs = (key, PairValidator(self.resolved, task.hand, task.params))
        return self._pairs[1]

    def validate_pairs(
        self, task: PairTask, place_row: np.ndarray, place_pos: np.ndarray, place_quat: np.ndarray
    ) -> PlacementPairs:
        """The pairs of placements (k,) rows, (k, 3), (k, 4): geometry first, then releases.

        Each placement's grasps are taken in ranking order (robustness, approach
        against gravity) and checked geometrically until ``task.limit`` pass, whose
        releases are then simulated (:func:`~placeit.engine.grasping.validate_ranked`);
        placements are independent, so any split of the rows gives the same pairs.
        """
        rows = np.asarray(place_row, dtype=np.int64)
        validator = self._validator(task)
        local, grasp_index, results = validate_ranked(
            validator,
            writable(place_pos).reshape(-1, 3),
            writable(place_quat).reshape(-1, 4),
            writable(task.grasp_pos),
            writable(task.grasp_quat),
            writable(task.finger_width),
            writable(task.robustness),
            task.limit,
        )
        return PlacementPairs(
            placements=len(rows),
            place_row=rows[local] if len(local) else np.zeros(0, dtype=np.int64),
            grasp_index=np.asarray(grasp_index, dtype=np.int64),
            results=results,
        )

    def close_grasps(self) -> None:
        """Release the grasp scene's PyBullet client."""
        if self._grasp is not None:
            self._grasp[1].close()
            self._grasp = None

    def close_pairs(self) -> None:
        """Release the placement scene with the hand."""
        if self._pairs is not None:
            self._pairs[1].close()
            self._pairs = None

    def close(self) -> None:
        """Release both scenes (idempotent)."""
        self.close_grasps()
        self.close_pairs()
