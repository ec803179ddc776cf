"""Optimisers that propose genomes and keep an archive of elites.

Every optimiser follows one strict ask/tell contract (:class:`Optimizer`), as pyribs'
``Scheduler`` does: :meth:`~Optimizer.ask` returns a batch of genomes in ``[-1, 1]^d``,
the caller evaluates all of them, and :meth:`~Optimizer.tell` receives exactly that
batch back, in the same order, with one result per genome. Misuse raises
``RuntimeError`` with the fix in the message.

Implementations (paper §IV "Compared methods", appendix A; docs/design.md §5):

- :class:`RandomSampler` — uniform genomes; keeps the best success per cell.
- :class:`MapElites` with ``selection="rand"`` — ME_rand (Mouret & Clune 2015).
- :class:`MapElites` with ``selection="scs"`` — ME_scs, success-greedy (Huber et al.
  2023): failures are archived too, successes always win over failures, and parents
  come from successful elites whenever there is one.
- :class:`CmaMae` — CMA-MAE (Fontaine & Nikolaidis 2023) with pyribs.

Randomness: each optimiser derives every generator it uses (its own sampling, the pyribs
archives, each emitter) from one ``numpy.random.SeedSequence``; the same seed gives the
same asks and archives, bit for bit. There is no global RNG.

Checkpoints: :meth:`~Optimizer.state` pickles the whole optimiser, RNG states and a
pending batch included. pyribs preallocates its archives densely (one row per cell);
the pickle stores only occupied cells, so a checkpoint grows with the number of elites,
not with the grid. Load only states you wrote: unpickling runs code.
"""

from __future__ import annotations

import io
import logging
import pickle
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Literal, NamedTuple, Protocol, Self, runtime_checkable

import numpy as np
import ribs
from numpy.typing import ArrayLike
from ribs.archives import GridArchive
from ribs.archives._array_store import ArrayStore
from ribs.emitters import EvolutionStrategyEmitter
from ribs.schedulers import Scheduler

from placeit.engine.qd.measurement import resolve_resolution
from placeit.schemas.search import OptimizerName, SearchParams

__all__ = [
    "CmaMae",
    "Elites",
    "MapElites",
    "Optimizer",
    "RandomSampler",
    "SeedLike",
    "make_optimizer",
    "optimizer_from_state",
]

logger = logging.getLogger(__name__)

SeedLike = int | np.random.SeedSequence | np.random.Generator
"""A seed: an int, a ``SeedSequence``, or a ``Generator`` to draw the seed from."""

_STATE_FORMAT = "placeit.qd.optimizer/1"

# ME_scs keeps failures below every success: a failure's archive objective is
# f_min - 1 + clip(fitness, -_FAILURE_SPAN, 0), NaN counting as -_FAILURE_SPAN.
_FAILURE_SPAN = 1e9

#: pyribs' CMA-ES numba kernels (ribs/emitters/opt/_cma_es.py), jitted without numba's
#: on-disk cache: every process compiled them again, ≈ 5 s of CPU (a third of a small
#: job, 2–3 % of a 100k MuJoCo one). :func:`_cache_cma_es_kernels` turns the cache on.
_CMA_ES_KERNELS = ("_transform_and_check_sol", "_calc_cov_update")


def _cache_cma_es_kernels() -> None:
    """Turn on numba's on-disk cache of pyribs' CMA-ES kernels (what ``cache=True`` does).

    The first process compiles and stores them; later ones load them in ≈ 0.3 s. The
    machine code is the same, so results are too. A pyribs without these kernels (a
    newer version) is left as it is; without a writable cache folder (numba looks
    beside pyribs' sources, then in the user's cache) a warning says so.
    """
    from ribs.emitters.opt._cma_es import CMAEvolutionStrategy

    for name in _CMA_ES_KERNELS:
        kernel = getattr(CMAEvolutionStrategy, name, None)
        enable = getattr(kernel, "enable_caching", None)
        if enable is None:
            logger.debug("pyribs has no numba kernel %s to cache", name)
            continue
        try:
            enable()
        except RuntimeError as exc:  # numba found no writable cache folder
            logger.warning(
                "numba cannot cache pyribs' %s (%s): it is compiled in every process; "
                "set NUMBA_CACHE_DIR to a writable folder",
                name,
                exc,
                extra={"action": "numba_cache"},
            )


_cache_cma_es_kernels()

_EMPTY_ARCHIVE_WARNING = r"`archive` was empty before adding solutions"
# pyribs' BOUNDS_WARNING (ribs/emitters/opt/_evolution_strategy_base.py) starts so.
_BOUNDS_WARNING_START = "During bounds handling, this ES resampled"


# ----------------------------------------------------------------------------------
# Values and protocol
# ----------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Elites:
    """The elites of an archive, one per occupied cell, ordered by cell.

    Attributes:
        genomes: ``(k, d)`` float64 genomes in ``[-1, 1]``.
        fitness: ``(k,)`` float64 fitness (−σ) as told; may be NaN for failures.
        measures: ``(k, m)`` float64 measures as told.
        success: ``(k,)`` bool; all True except for ME_scs, which archives failures.
        cell: ``(k,)`` int64 flat cell index (pyribs ``GridArchive`` numbering),
            strictly increasing.
    """

    genomes: np.ndarray
    fitness: np.ndarray
    measures: np.ndarray
    success: np.ndarray
    cell: np.ndarray

    def __post_init__(self) -> None:
        k = len(self.cell)
        if (
            self.genomes.ndim != 2
            or self.measures.ndim != 2
            or self.genomes.shape[0] != k
            or self.measures.shape[0] != k
            or self.fitness.shape != (k,)
            or self.success.shape != (k,)
        ):
            raise ValueError(
                "Elites arrays must share their first dimension: genomes (k, d), "
                "fitness (k,), measures (k, m), success (k,), cell (k,)"
            )
        for arr in (self.genomes, self.fitness, self.measures, self.success, self.cell):
            arr.flags.writeable = False

    def __len__(self) -> int:
        return len(self.cell)

    def successful(self) -> Elites:
        """The subset of elites that are successful placements."""
        keep = self.success
        return Elites(
            genomes=self.genomes[keep],
            fitness=self.fitness[keep],
            measures=self.measures[keep],
            success=self.success[keep],
            cell=self.cell[keep],
        )


@runtime_checkable
class Optimizer(Protocol):
    """The ask/tell contract shared by every optimiser."""

    genome_dim: int

    def ask(self) -> np.ndarray:
        """Returns the next batch, ``(batch, genome_dim)`` float64 in ``[-1, 1]``."""
        ...

    def tell(
        self,
        genomes: np.ndarray,
        fitness: np.ndarray,
        measures: np.ndarray,
        success: np.ndarray,
    ) -> None:
        """Reports the results of exactly the batch of the last :meth:`ask`."""
        ...

    def elites(self) -> Elites:
        """The current archive."""
        ...

    def state(self) -> bytes:
        """A checkpoint of everything, RNG states included."""
        ...

    @classmethod
    def from_state(cls, blob: bytes) -> Self:
        """Restores an optimiser from :meth:`state`."""
        ...


# ----------------------------------------------------------------------------------
# Helpers
# ----------------------------------------------------------------------------------


def _seed_sequence(seed: SeedLike) -> np.random.SeedSequence:
    """One SeedSequence from a seed; a Generator is consumed to draw the entropy."""
    if isinstance(seed, np.random.SeedSequence):
        return seed
    if isinstance(seed, np.random.Generator):
        entropy = seed.integers(0, 2**63 - 1, size=4, dtype=np.int64)
        return np.random.SeedSequence([int(x) for x in entropy])
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
        raise TypeError(
            f"seed must be an int, a numpy SeedSequence or a numpy Generator, "
            f"got {type(seed).__name__}"
        )
    if seed < 0:
        raise ValueError(f"seed must be non-negative, got {seed}")
    return np.random.SeedSequence(int(seed))


def _int_seed(seed: np.random.SeedSequence) -> int:
    """A 64-bit int seed drawn from ``seed`` (pyribs documents its seeds as ints)."""
    return int(seed.generate_state(1, dtype=np.uint64)[0])


def _positive_int(name: str, value: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ValueError(f"{name} must be a positive int, got {value!r}")
    return int(value)


def _grid_archive(
    genome_dim: int,
    dims: tuple[int, ...],
    seed: np.random.SeedSequence,
    **kwargs: Any,
) -> GridArchive:
    return GridArchive(
        solution_dim=genome_dim,
        dims=dims,
        ranges=[(-1.0, 1.0)] * len(dims),
        seed=_int_seed(seed),
        **kwargs,
    )


def _elites_of(
    archive: GridArchive, *, fitness_field: str = "objective", success_field: str | None = None
) -> Elites:
    data = archive.data()
    order = np.argsort(data["index"], kind="stable")
    success = (
        np.ones(len(order), dtype=bool)
        if success_field is None
        else np.asarray(data[success_field], dtype=bool)[order]
    )
    return Elites(
        genomes=np.asarray(data["solution"], dtype=np.float64)[order],
        fitness=np.asarray(data[fitness_field], dtype=np.float64)[order],
        measures=np.asarray(data["measures"], dtype=np.float64)[order],
        success=success,
        cell=np.asarray(data["index"], dtype=np.int64)[order],
    )


def _rebuild_array_store(
    field_desc: dict[str, Any],
    capacity: int,
    indices: np.ndarray,
    fields: dict[str, np.ndarray],
    updates: list[int],
) -> ArrayStore:
    """Unpickles an ArrayStore written by :func:`_reduce_array_store`."""
    store = ArrayStore(field_desc, capacity)
    props = store._props
    props["occupied"][indices] = True
    props["occupied_list"][: len(indices)] = indices
    props["n_occupied"] = len(indices)
    props["updates"] = list(updates)
    for name, arr in store._fields.items():
        arr[indices] = fields[name]
    return store


def _reduce_array_store(store: ArrayStore) -> Any:
    """Pickles only the occupied rows of a pyribs ArrayStore (pyribs 0.12 layout).

    Rows of unoccupied cells are never read by pyribs (thresholds of empty cells are
    reset to threshold_min, objectives to 0, before use), so dropping them keeps
    behaviour identical. Anything unexpected falls back to ordinary pickling.
    """
    props = getattr(store, "_props", None)
    fields = getattr(store, "_fields", None)
    xp_name = getattr(getattr(store, "_xp", None), "__name__", "")
    if (
        not isinstance(props, dict)
        or not isinstance(fields, dict)
        or not {"capacity", "occupied", "n_occupied", "occupied_list", "updates"} <= props.keys()
        or getattr(store, "_device", None) is not None
        or "numpy" not in xp_name
    ):
        return NotImplemented
    n = int(props["n_occupied"])
    indices = np.array(props["occupied_list"][:n], copy=True)
    rows = {name: np.array(arr[indices], copy=True) for name, arr in fields.items()}
    field_desc = {name: (arr.shape[1:], arr.dtype) for name, arr in fields.items()}
    return (
        _rebuild_array_store,
        (field_desc, int(props["capacity"]), indices, rows, list(props["updates"])),
    )


class _CompactPickler(pickle.Pickler):
    def reducer_override(self, obj: Any) -> Any:
        if type(obj) is ArrayStore:
            return _reduce_array_store(obj)
        return NotImplemented


def _dumps(obj: Any) -> bytes:
    buffer = io.BytesIO()
    _CompactPickler(buffer, protocol=pickle.HIGHEST_PROTOCOL).dump(obj)
    return buffer.getvalue()


def _load_state(blob: bytes) -> Any:
    try:
        payload = pickle.loads(blob)  # Checkpoints are written by us (see module doc).
    except Exception as exc:
        raise ValueError(f"not an optimizer state: {exc}") from exc
    if not isinstance(payload, dict) or payload.get("format") != _STATE_FORMAT:
        raise ValueError(f"not an optimizer state (expected format {_STATE_FORMAT!r})")
    if payload.get("ribs") != ribs.__version__:
        logger.warning(
            "optimizer state written with pyribs %s, loading with %s",
            payload.get("ribs"),
            ribs.__version__,
            extra={"action": "qd.state.version_mismatch"},
        )
    return payload["optimizer"]


def optimizer_from_state(blob: bytes) -> _BaseOptimizer:
    """Restores any optimiser from :meth:`~Optimizer.state`, whatever its class.

    Args:
        blob: Bytes written by ``state()``.

    Returns:
        The optimiser, ready to continue where it stopped.

    Raises:
        ValueError: ``blob`` is not an optimiser state.
    """
    optimizer = _load_state(blob)
    if not isinstance(optimizer, _BaseOptimizer):
        raise ValueError("the state does not hold a placeit optimizer")
    return optimizer


# ----------------------------------------------------------------------------------
# Base class: the ask/tell contract
# ----------------------------------------------------------------------------------


class _Told(NamedTuple):
    """A told batch, checked: genomes (n, d), fitness (n,), measures (n, m), success (n,)."""

    genomes: np.ndarray
    fitness: np.ndarray
    measures: np.ndarray
    success: np.ndarray


class _BaseOptimizer:
    """Shared ask/tell bookkeeping and validation.

    Subclasses implement ``_setup`` (called last by ``__init__``; it sets ``_archive``),
    ``_ask_batch``, ``_tell_batch`` and ``elites``.
    """

    _name: ClassVar[OptimizerName]
    _archive: GridArchive

    def __init__(
        self,
        genome_dim: int,
        measure_dim: int,
        archive_resolution: Sequence[int] | int,
        params: SearchParams,
        rng: SeedLike,
    ) -> None:
        if not isinstance(params, SearchParams):
            raise TypeError(
                f"params must be a placeit.schemas.search.SearchParams, got "
                f"{type(params).__name__}; build one with SearchParams(**values)"
            )
        self.genome_dim: int = _positive_int("genome_dim", genome_dim)
        self.measure_dim: int = _positive_int("measure_dim", measure_dim)
        self.archive_resolution: tuple[int, ...] = resolve_resolution(
            archive_resolution, self.measure_dim
        )
        self.params: SearchParams = params
        self._seed_seq = _seed_sequence(rng)
        self._pending: np.ndarray | None = None
        self._evaluations = 0
        self._iterations = 0
        self._setup()

    def _setup(self) -> None:
        """Build the archives and the sampler (after the shared fields are set)."""

    # -- description -----------------------------------------------------------------

    @property
    def name(self) -> OptimizerName:
        """Which optimiser this is."""
        return self._name

    @property
    def evaluations(self) -> int:
        """Number of genomes told so far."""
        return self._evaluations

    @property
    def iterations(self) -> int:
        """Number of completed ask/tell rounds."""
        return self._iterations

    @property
    def pending(self) -> bool:
        """True between :meth:`ask` and :meth:`tell`."""
        return self._pending is not None

    @property
    def archive(self) -> GridArchive:
        """The pyribs archive the optimiser searches with (read it; do not add to it).

        What it holds is the optimiser's own: successes (random sampling, ME_rand),
        successes and failures (ME_scs), or CMA-MAE's thresholds (its best successes
        are in :attr:`CmaMae.result_archive`).
        """
        return self._archive

    # -- the contract ----------------------------------------------------------------

    def ask(self) -> np.ndarray:
        """Proposes the next batch of genomes.

        Returns:
            ``(batch, genome_dim)`` float64 array, every value in ``[-1, 1]``. The array
            is a copy: changing it does not change what :meth:`tell` expects.

        Raises:
            RuntimeError: The previous batch has not been told yet.
        """
        if self._pending is not None:
            raise RuntimeError(
                f"ask() was called twice without tell(): call tell() with the results of "
                f"the pending batch of {len(self._pending)} genomes first"
            )
        genomes = np.array(self._ask_batch(), dtype=np.float64, copy=True, order="C")
        if genomes.ndim != 2 or genomes.shape[1] != self.genome_dim:
            raise RuntimeError(f"internal error: asked batch has shape {genomes.shape}")
        self._pending = genomes
        return genomes.copy()

    def tell(
        self,
        genomes: ArrayLike,
        fitness: ArrayLike,
        measures: ArrayLike,
        success: ArrayLike,
    ) -> None:
        """Reports the results of the batch from the last :meth:`ask`.

        Args:
            genomes: ``(batch, genome_dim)`` — exactly the array :meth:`ask` returned,
                same values, same order.
            fitness: ``(batch,)`` fitness (−σ). For successes it must be finite and above
                ``params.f_min``; for failures it may be anything, NaN included.
            measures: ``(batch, measure_dim)`` measures in ``[-1, 1]`` (values outside
                are counted in the edge cells, as in pyribs). Finite for successes;
                for failures NaN is allowed.
            success: ``(batch,)`` bool.

        Raises:
            RuntimeError: No batch is pending, the number of results differs from the
                batch size, or ``genomes`` is not the asked batch.
            ValueError: Wrong shapes or dtypes, or invalid values for a success. The
                batch stays pending, so you can call :meth:`tell` again with fixed data.
        """
        if self._pending is None:
            raise RuntimeError(
                "call ask() before tell(): tell() reports the results of the batch "
                "returned by the last ask()"
            )
        expected = len(self._pending)
        arrays = {
            "genomes": np.asarray(genomes),
            "fitness": np.asarray(fitness),
            "measures": np.asarray(measures),
            "success": np.asarray(success),
        }
        for name, arr in arrays.items():
            got = arr.shape[0] if arr.ndim >= 1 else 1
            if got != expected:
                raise RuntimeError(
                    f"tell() got {got} results for a batch of {expected} ({name} has {got} "
                    "rows); evaluate every genome of the last ask() and tell them all"
                )
        genomes_arr = arrays["genomes"]
        if genomes_arr.shape != self._pending.shape or not np.array_equal(
            genomes_arr, self._pending
        ):
            raise RuntimeError(
                "tell() must receive the genomes returned by the last ask(), unchanged and "
                "in the same order; keep the results aligned with that array"
            )
        fitness_arr = arrays["fitness"].astype(np.float64, copy=False)
        measures_arr = arrays["measures"].astype(np.float64, copy=False)
        success_arr = arrays["success"]
        if fitness_arr.shape != (expected,):
            raise ValueError(f"fitness must have shape ({expected},), got {fitness_arr.shape}")
        if measures_arr.shape != (expected, self.measure_dim):
            raise ValueError(
                f"measures must have shape ({expected}, {self.measure_dim}), "
                f"got {measures_arr.shape}"
            )
        if success_arr.shape != (expected,) or success_arr.dtype != np.bool_:
            raise ValueError(
                f"success must be a boolean array of shape ({expected},), got dtype "
                f"{success_arr.dtype} and shape {success_arr.shape}"
            )
        if not np.all(np.isfinite(measures_arr[success_arr])):
            raise ValueError("successful evaluations must have finite measures")
        ok_fitness = fitness_arr[success_arr]
        if not np.all(np.isfinite(ok_fitness)) or np.any(ok_fitness <= self.params.f_min):
            raise ValueError(
                f"successful evaluations must have finite fitness above "
                f"f_min={self.params.f_min}; lower SearchParams.f_min if fitness can go "
                "that low"
            )

        self._tell_batch(_Told(self._pending, fitness_arr, measures_arr, success_arr))
        self._pending = None
        self._evaluations += expected
        self._iterations += 1

    # -- checkpoints -----------------------------------------------------------------

    def state(self) -> bytes:
        """Checkpoints the optimiser: archives, RNG states and a pending batch.

        Returns:
            Bytes for :meth:`from_state` (a pickle; only load states you wrote).
        """
        return _dumps({"format": _STATE_FORMAT, "ribs": ribs.__version__, "optimizer": self})

    @classmethod
    def from_state(cls, blob: bytes) -> Self:
        """Restores an optimiser written by :meth:`state`.

        Args:
            blob: Bytes from :meth:`state`.

        Returns:
            The optimiser; its next :meth:`ask` is the one the saved optimiser would
            have made.

        Raises:
            ValueError: ``blob`` is not an optimiser state.
            TypeError: ``blob`` holds another class (use :func:`optimizer_from_state`).
        """
        optimizer = _load_state(blob)
        if not isinstance(optimizer, cls):
            raise TypeError(
                f"the state holds a {type(optimizer).__name__}, not a {cls.__name__}; "
                "use optimizer_from_state() to load any optimizer"
            )
        return optimizer

    # -- to implement ----------------------------------------------------------------

    def _ask_batch(self) -> np.ndarray:
        raise NotImplementedError

    def _tell_batch(self, told: _Told) -> None:
        raise NotImplementedError

    def elites(self) -> Elites:
        """The current archive, one elite per occupied cell, ordered by cell."""
        raise NotImplementedError


# ----------------------------------------------------------------------------------
# Random sampling
# ----------------------------------------------------------------------------------


class RandomSampler(_BaseOptimizer):
    """Uniform random genomes (rand_sample and the prior-based baselines).

    Batches hold ``params.batch_size`` genomes drawn uniformly in ``[-1, 1]^d``. Its
    archive keeps the best success per cell, so it streams elites like the QD methods.

    Args:
        genome_dim: Genome length ``d``.
        measure_dim: Number of measures ``m``.
        archive_resolution: Cells per measure dimension (or one entry for all).
        params: Hyper-parameters; uses ``batch_size``.
        rng: Seed (int, SeedSequence, or a Generator to draw it from).
    """

    _name = OptimizerName.RANDOM

    def _setup(self) -> None:
        sampling_seed, archive_seed = self._seed_seq.spawn(2)
        self._rng = np.random.default_rng(sampling_seed)
        self._archive = _grid_archive(self.genome_dim, self.archive_resolution, archive_seed)

    def _ask_batch(self) -> np.ndarray:
        return self._rng.uniform(-1.0, 1.0, size=(self.params.batch_size, self.genome_dim))

    def _tell_batch(self, told: _Told) -> None:
        genomes, fitness, measures, success = told
        if np.any(success):
            self._archive.add(genomes[success], fitness[success], measures[success])

    def elites(self) -> Elites:
        """Best success per cell; see :class:`Elites`."""
        return _elites_of(self._archive)


# ----------------------------------------------------------------------------------
# MAP-Elites: ME_rand and ME_scs
# ----------------------------------------------------------------------------------


class MapElites(_BaseOptimizer):
    """MAP-Elites with uniform (``"rand"``) or success-greedy (``"scs"``) selection.

    While the archive is empty, a batch is ``params.mu`` uniform random genomes. Then
    each batch is ``params.lambda_`` offspring: a parent drawn uniformly from the parent
    pool, each gene mutated with probability ``mutation_prob`` by adding
    ``N(0, mutation_sigma)``, clipped to ``[-1, 1]``.

    ``selection="rand"`` (ME_rand): the archive (pyribs ``GridArchive``) stores successes
    only; a success enters an empty cell or replaces a less fit elite; the pool is every
    elite.

    ``selection="scs"`` (ME_scs, Huber et al. 2023): the archive also stores failures
    that have finite measures (failures without measures cannot be placed and are
    dropped). The order of precedence in a cell is:

    - a success always replaces a failure; a failure never replaces a success;
    - between two successes the fitter wins;
    - between two failures the fitter wins (fitness clipped to ``[-1e9, 0]``, NaN counts
      as ``-1e9``); on a tie the incumbent stays (within a batch, the first).

    It is implemented in the pyribs archive by storing the objective ``fitness`` for
    successes and ``f_min - 1 + clip(fitness, -1e9, 0)`` for failures, which is below
    every success because successes must be above ``f_min``; the told fitness and the
    success flag are kept as extra fields. Parents are drawn among successful elites
    when there is at least one, else among all (failed) elites.

    Ties between two successes of equal fitness also keep the incumbent (pyribs'
    strict ``>``), for both selections.

    Args:
        genome_dim: Genome length ``d``.
        measure_dim: Number of measures ``m``.
        archive_resolution: Cells per measure dimension (or one entry for all).
        params: Hyper-parameters; uses ``mu``, ``lambda_``, ``mutation_prob``,
            ``mutation_sigma`` and ``f_min``.
        rng: Seed (int, SeedSequence, or a Generator to draw it from).
        selection: ``"rand"`` or ``"scs"``.
    """

    def __init__(
        self,
        genome_dim: int,
        measure_dim: int,
        archive_resolution: Sequence[int] | int,
        params: SearchParams,
        rng: SeedLike,
        *,
        selection: Literal["rand", "scs"] = "rand",
    ) -> None:
        if selection not in ("rand", "scs"):
            raise ValueError(f"selection must be 'rand' or 'scs', got {selection!r}")
        self._selection = selection
        super().__init__(genome_dim, measure_dim, archive_resolution, params, rng)

    def _setup(self) -> None:
        selection = self._selection
        sampling_seed, archive_seed = self._seed_seq.spawn(2)
        self._rng = np.random.default_rng(sampling_seed)
        extra = (
            {"fitness": ((), np.float64), "success": ((), np.bool_)} if selection == "scs" else None
        )
        self._archive = _grid_archive(
            self.genome_dim, self.archive_resolution, archive_seed, extra_fields=extra
        )
        self._last_parents: np.ndarray | None = None

    @property
    def name(self) -> OptimizerName:
        """``me_rand`` or ``me_scs``."""
        return OptimizerName.ME_SCS if self._selection == "scs" else OptimizerName.ME_RAND

    @property
    def selection(self) -> Literal["rand", "scs"]:
        """The parent-selection rule."""
        return self._selection

    @property
    def last_parents(self) -> np.ndarray | None:
        """``(batch, d)`` parent of each genome of the last ask; None for a random batch."""
        return None if self._last_parents is None else self._last_parents.copy()

    def parent_pool(self) -> np.ndarray:
        """``(p, d)`` genomes that parents are drawn from (uniformly), in archive order."""
        if self._selection == "rand":
            return np.asarray(self._archive.data("solution"), dtype=np.float64)
        data = self._archive.data(["solution", "success"])
        solutions = np.asarray(data["solution"], dtype=np.float64)
        successful = np.asarray(data["success"], dtype=bool)
        return solutions[successful] if np.any(successful) else solutions

    def _ask_batch(self) -> np.ndarray:
        d = self.genome_dim
        if self._archive.empty:
            self._last_parents = None
            return self._rng.uniform(-1.0, 1.0, size=(self.params.mu, d))
        pool = self.parent_pool()
        parents = pool[self._rng.integers(0, len(pool), size=self.params.lambda_)]
        mutate = self._rng.random(parents.shape) < self.params.mutation_prob
        noise = self._rng.normal(0.0, self.params.mutation_sigma, size=parents.shape)
        self._last_parents = parents
        return np.clip(parents + np.where(mutate, noise, 0.0), -1.0, 1.0)

    def _tell_batch(self, told: _Told) -> None:
        genomes, fitness, measures, success = told
        if self._selection == "rand":
            if np.any(success):
                self._archive.add(genomes[success], fitness[success], measures[success])
            return
        keep = success | np.all(np.isfinite(measures), axis=1)
        if not np.any(keep):
            return
        failure_objective = (
            self.params.f_min
            - 1.0
            + np.clip(np.nan_to_num(fitness, nan=-_FAILURE_SPAN), -_FAILURE_SPAN, 0.0)
        )
        objective = np.where(success, fitness, failure_objective)
        self._archive.add(
            genomes[keep],
            objective[keep],
            measures[keep],
            fitness=fitness[keep],
            success=success[keep],
        )

    def elites(self) -> Elites:
        """One elite per occupied cell; for ``"scs"`` it may be a failure."""
        if self._selection == "rand":
            return _elites_of(self._archive)
        return _elites_of(self._archive, fitness_field="fitness", success_field="success")


# ----------------------------------------------------------------------------------
# CMA-MAE
# ----------------------------------------------------------------------------------


class _EmptyArchiveSafeEmitter(EvolutionStrategyEmitter):
    """EvolutionStrategyEmitter that can restart while the archive is empty.

    pyribs 0.12 restarts an emitter at ``archive.sample_elites(1)``, which raises
    ``IndexError`` while the archive is empty — and a batch of only failures (all
    ranked 0 by "imp") is "too flat", which triggers a restart. That happens on the
    first batch whenever nothing succeeds. This subclass then restarts at a point drawn
    uniformly in the bounds; with a non-empty archive it is pyribs unchanged.
    """

    def __init__(
        self, archive: GridArchive, *, restart_seed: np.random.SeedSequence, **kwargs: Any
    ) -> None:
        super().__init__(archive, **kwargs)
        self._restart_rng = np.random.default_rng(restart_seed)

    def tell(
        self,
        solution: ArrayLike,
        objective: ArrayLike,
        measures: ArrayLike,
        add_info: dict[str, np.ndarray],
        **fields: ArrayLike,
    ) -> None:
        """See ``EvolutionStrategyEmitter.tell``."""
        try:
            super().tell(solution, objective, measures, add_info, **fields)
        except IndexError:
            if not self.archive.empty:
                raise
            # pyribs failed in archive.sample_elites(1) after updating the ES; finish the
            # restart it was doing, from a uniform point instead of an elite.
            x0 = self._restart_rng.uniform(self.lower_bounds, self.upper_bounds)
            self._opt.reset(x0)
            self._ranker.reset(self, self.archive)
            self._restarts += 1


class CmaMae(_BaseOptimizer):
    """CMA-MAE with pyribs, as in the pyribs CMA-MAE tutorial and docs/design.md §5.

    - optimisation archive: ``GridArchive(solution_dim=d, dims=resolution,
      ranges=[(-1, 1)] * m, learning_rate=alpha, threshold_min=f_min,
      qd_score_offset=f_min)``;
    - result archive: a plain ``GridArchive`` (no learning rate) holding the best
      success per cell — :meth:`elites` reads it;
    - ``n_emitters`` ``EvolutionStrategyEmitter(archive, x0, sigma0, ranker,
      selection_rule, restart_rule, bounds=[(-1, 1)] * d, batch_size=emitter_batch)``;
    - ``Scheduler(archive, emitters)``; a batch holds ``n_emitters × emitter_batch``
      genomes.

    Failed evaluations are told to the scheduler with objective ``f_min`` (never above
    the threshold, so they never enter, and "imp" ranks them at or below 0) and their
    measures; failures without finite measures are told at the centre of the measure
    space. Deviations from the tutorial, each to make it work with failures:

    - The result archive is filled by this class with successes only, instead of being
      passed to the Scheduler: the Scheduler would insert failures too (objective
      ``f_min`` beats the result archive's ``-inf`` threshold in an empty cell).
    - While the archive is empty, an emitter that restarts starts again from a uniform
      point in the box (pyribs would raise ``IndexError``).
    - pyribs' "archive was empty before adding solutions" warning is silenced (it fires
      on every batch until the first success); this uses ``warnings.catch_warnings``,
      which is not thread-safe — call :meth:`tell` from one thread.

    Asks are within ``[-1, 1]`` because the emitters have bounds and CMA-ES resamples
    out-of-bounds genomes (bounds inclusive). A final clip is a no-op kept as a guard; it
    logs a warning if it ever changes a value.

    pyribs warns "this ES resampled at least 100 times … bounds too tight" when an
    emitter's Gaussian lies mostly outside ``[-1, 1]^d``. The bounds are not too tight:
    the emitter's step size has grown to the size of the box (CMA-MAE's improvement
    ranking rewards the samples that reach new cells; when only large steps do — the
    final pose hardly depends on some genes, as for a torus that lands flat whatever
    its release orientation — the step size grows until the bounds clip the Gaussian).
    Every genome is still in the bounds and the results are unaffected; only that ask
    is slower. The warning is replaced by one log line (``action``
    ``qd.cma_mae.bounds_resampling``, WARNING the first time, DEBUG after) that names
    the emitter, its step size and the fraction of its Gaussian inside the bounds.

    Args:
        genome_dim: Genome length ``d``.
        measure_dim: Number of measures ``m``.
        archive_resolution: Cells per measure dimension (or one entry for all).
        params: Hyper-parameters; uses ``n_emitters``, ``emitter_batch``, ``sigma0``,
            ``alpha``, ``f_min``, ``ranker``, ``selection_rule``, ``restart_rule`` and
            ``cma_x0``.
        rng: Seed (int, SeedSequence, or a Generator to draw it from).
    """

    _name = OptimizerName.CMA_MAE

    def _setup(self) -> None:
        params = self.params
        n = params.n_emitters
        x0_seed, archive_seed, result_seed, *rest = self._seed_seq.spawn(3 + 2 * n)
        emitter_seeds, restart_seeds = rest[:n], rest[n:]
        d = self.genome_dim
        self._archive = _grid_archive(
            d,
            self.archive_resolution,
            archive_seed,
            learning_rate=params.alpha,
            threshold_min=params.f_min,
            qd_score_offset=params.f_min,
        )
        self._result_archive = _grid_archive(
            d, self.archive_resolution, result_seed, qd_score_offset=params.f_min
        )
        if params.cma_x0 == "zeros":
            x0 = np.zeros((n, d))
        else:
            x0 = np.random.default_rng(x0_seed).uniform(-1.0, 1.0, size=(n, d))
        emitters = [
            _EmptyArchiveSafeEmitter(
                self._archive,
                x0=x0[i],
                sigma0=params.sigma0,
                ranker=params.ranker,
                selection_rule=params.selection_rule,
                restart_rule=params.restart_rule,
                bounds=[(-1.0, 1.0)] * d,
                batch_size=params.emitter_batch,
                seed=_int_seed(emitter_seeds[i]),
                restart_seed=restart_seeds[i],
            )
            for i in range(n)
        ]
        self._scheduler = Scheduler(self._archive, emitters)

    @property
    def result_archive(self) -> GridArchive:
        """The result archive: best success per cell (read it; do not add)."""
        return self._result_archive

    @property
    def scheduler(self) -> Scheduler:
        """The pyribs scheduler (for inspection, e.g. emitter restarts)."""
        return self._scheduler

    def _ask_batch(self) -> np.ndarray:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            asked = self._scheduler.ask()
        resampled = False
        for w in caught:
            if str(w.message).startswith(_BOUNDS_WARNING_START):
                resampled = True
            else:  # anything else goes on as it came
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        if resampled:
            self._log_bounds_resampling()
        genomes = np.array(asked, dtype=np.float64, copy=True)
        clipped = np.clip(genomes, -1.0, 1.0)
        if not np.array_equal(clipped, genomes):
            logger.warning(
                "CMA-MAE asked genomes outside [-1, 1]; clipped",
                extra={"action": "qd.cma_mae.clip"},
            )
        return clipped

    def emitter_spread(self) -> list[dict[str, float]]:
        """Each emitter's step size and how much of its Gaussian lies in the bounds.

        Returns:
            One dict per emitter: ``sigma`` (CMA-ES step size, genome units),
            ``inside`` (estimated fraction of its samples within ``[-1, 1]^d``, from
            the marginal standard deviations), ``at_bounds`` (genes whose mean is
            within one standard deviation of a bound, as a count). Empty if pyribs'
            internals are not as expected (pyribs 0.12).
        """
        from scipy.special import ndtr

        out = []
        for emitter in self._scheduler.emitters:
            opt = getattr(emitter, "_opt", None)
            try:
                sigma = float(opt.sigma)  # type: ignore[union-attr]
                mean = np.asarray(opt.mean, dtype=np.float64)  # type: ignore[union-attr]
                cov = np.asarray(opt.cov.cov, dtype=np.float64)  # type: ignore[union-attr]
            except AttributeError:
                return []
            std = sigma * np.sqrt(np.clip(np.diag(cov), 0.0, None)) + 1e-300
            inside = np.prod(ndtr((1.0 - mean) / std) - ndtr((-1.0 - mean) / std))
            near = int(np.sum(1.0 - np.abs(mean) < std))
            out.append({"sigma": sigma, "inside": float(inside), "at_bounds": float(near)})
        return out

    def _log_bounds_resampling(self) -> None:
        count = getattr(self, "_bounds_resampled", 0) + 1
        self._bounds_resampled = count
        spread = self.emitter_spread()
        worst = min(range(len(spread)), key=lambda k: spread[k]["inside"]) if spread else None
        facts: dict[str, Any] = {"action": "qd.cma_mae.bounds_resampling", "asks": count}
        detail = ""
        if worst is not None:
            w = spread[worst]
            facts |= {"emitter": worst, "sigma": round(w["sigma"], 3)}
            facts |= {"inside": round(w["inside"], 4), "genes_at_bounds": int(w["at_bounds"])}
            detail = (
                f" (emitter {worst}: step size {w['sigma']:.2g} in genome units, about "
                f"{100 * w['inside']:.1f} % of its Gaussian inside the bounds)"
            )
        message = (
            f"CMA-MAE: an emitter's step size has grown to the size of the genome box "
            f"[-1, 1]^{self.genome_dim}{detail}, so pyribs resampled over 100 times to draw "
            "one batch inside the bounds. Harmless: every genome is in the bounds and the "
            "results are unaffected; only this ask was slower. It happens when new cells are "
            "reached only by large steps, e.g. when the final pose hardly depends on some "
            "genes (a torus lands flat whatever its release orientation)"
        )
        if count == 1:
            logger.warning(message, extra=facts)
        else:
            logger.debug(message, extra=facts)

    def _tell_batch(self, told: _Told) -> None:
        genomes, fitness, measures, success = told
        f_min = self.params.f_min
        objective = np.where(success, fitness, f_min)
        told_measures = measures.copy()
        unplaced = ~success & ~np.all(np.isfinite(measures), axis=1)
        told_measures[unplaced] = 0.0
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=_EMPTY_ARCHIVE_WARNING)
            self._scheduler.tell(objective, told_measures)
        if np.any(success):
            self._result_archive.add(genomes[success], fitness[success], measures[success])

    def elites(self) -> Elites:
        """Best success per cell, from the result archive."""
        return _elites_of(self._result_archive)


# ----------------------------------------------------------------------------------
# Factory
# ----------------------------------------------------------------------------------


def make_optimizer(
    name: OptimizerName | str,
    genome_dim: int,
    measure_dim: int,
    archive_resolution: Sequence[int] | int,
    params: SearchParams | None,
    seed: SeedLike,
) -> RandomSampler | MapElites | CmaMae:
    """Builds the optimiser called ``name``.

    Args:
        name: An :class:`~placeit.schemas.search.OptimizerName` or its value.
        genome_dim: Genome length ``d``.
        measure_dim: Number of measures ``m``.
        archive_resolution: Cells per measure dimension (or one entry for all).
        params: Hyper-parameters; None for the defaults.
        seed: Seed (int, SeedSequence, or a Generator to draw it from).

    Returns:
        The optimiser.

    Raises:
        ValueError: Unknown name or invalid sizes.
    """
    try:
        key = OptimizerName(name)
    except ValueError:
        valid = ", ".join(o.value for o in OptimizerName)
        raise ValueError(f"unknown optimizer {name!r}; use one of: {valid}") from None
    params = SearchParams() if params is None else params
    args = (genome_dim, measure_dim, archive_resolution, params, seed)
    if key is OptimizerName.RANDOM:
        return RandomSampler(*args)
    if key is OptimizerName.ME_RAND:
        return MapElites(*args, selection="rand")
    if key is OptimizerName.ME_SCS:
        return MapElites(*args, selection="scs")
    return CmaMae(*args)
