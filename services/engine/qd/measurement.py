"""The measurement archive: the fixed yardstick every method is scored on.

docs/design.md §5: coverage ``cvg(Φ^s)`` is the number of cells of a fixed measurement grid
that hold at least one *successful* evaluation, divided by the number of cells. Every
method in one comparison inserts every successful evaluation it makes into its own
:class:`MeasurementArchive` of the same resolution, and :class:`MeasurementCurve`
records the scores after each batch so that methods are compared at the same numbers
of evaluations.

The grid covers ``[-1, 1]`` in every measure dimension and assigns cells exactly as
pyribs' ``GridArchive.index_of`` does (same epsilon, same clipping of out-of-range
measures into the edge cells), so a cell number means the same thing here and in the
optimisers' archives of the same resolution.

The archive is two dense arrays indexed by cell (best fitness, float64, and a filled
flag): 9 bytes per cell, and a batch insert costs O(batch), independent of the number
of cells.
"""

from __future__ import annotations

import io
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Self

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "DEFAULT_EPSILON",
    "DEFAULT_F_MIN",
    "CurvePoint",
    "MeasureGrid",
    "MeasurementArchive",
    "MeasurementCurve",
    "resolve_resolution",
]

DEFAULT_F_MIN = -10_000.0
"""QD-score offset and lowest admissible fitness (paper appendix A, f_min)."""

DEFAULT_EPSILON = 1e-6
"""Added before flooring a measure to a cell index, as pyribs' GridArchive does."""

_MAX_CELLS = 2**31 - 1  # pyribs stores cell indices as int32.
_STATE_FORMAT = "placeit.qd.measurement/1"


def resolve_resolution(resolution: Sequence[int] | int, measure_dim: int) -> tuple[int, ...]:
    """Validates a grid resolution against the number of measure dimensions.

    Args:
        resolution: Cells per measure dimension, either one entry per dimension
            (``[10, 10, 10, 8, 8, 8]``) or a single entry used for every dimension
            (``[10]`` or ``10``).
        measure_dim: Number of measure dimensions ``m``.

    Returns:
        A tuple of ``m`` positive ints.

    Raises:
        ValueError: ``measure_dim`` is not a positive int, the length of ``resolution``
            is neither 1 nor ``measure_dim``, an entry is not a positive int, or the grid
            has more than 2**31 - 1 cells.
    """
    if isinstance(measure_dim, bool) or not isinstance(measure_dim, int | np.integer):
        raise ValueError(f"measure_dim must be a positive int, got {measure_dim!r}")
    if measure_dim < 1:
        raise ValueError(f"measure_dim must be a positive int, got {measure_dim}")
    entries = [resolution] if isinstance(resolution, int | np.integer) else list(resolution)
    if len(entries) == 1:
        entries = entries * int(measure_dim)
    if len(entries) != measure_dim:
        raise ValueError(
            f"resolution has {len(entries)} entries for {measure_dim} measure dimensions; "
            "give one entry per dimension or a single entry for all of them"
        )
    dims: list[int] = []
    for entry in entries:
        if isinstance(entry, bool) or not isinstance(entry, int | np.integer) or entry < 1:
            raise ValueError(f"every resolution entry must be a positive int, got {entry!r}")
        dims.append(int(entry))
    if math.prod(dims) > _MAX_CELLS:
        raise ValueError(
            f"a grid of resolution {tuple(dims)} has {math.prod(dims)} cells, more than "
            f"{_MAX_CELLS} (pyribs' int32 cell index); use a coarser resolution"
        )
    return tuple(dims)


def _as_float_matrix(name: str, value: ArrayLike, n: int | None, cols: int) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != cols or (n is not None and arr.shape[0] != n):
        rows = "n" if n is None else str(n)
        raise ValueError(f"{name} must have shape ({rows}, {cols}), got {arr.shape}")
    return arr


def _as_vector(name: str, value: ArrayLike, n: int, dtype: type) -> np.ndarray:
    arr = np.asarray(value)
    if arr.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {arr.shape}")
    if dtype is bool:
        if arr.dtype != np.bool_:
            raise ValueError(
                f"{name} must be a boolean array, got dtype {arr.dtype}; "
                "pass e.g. `status == 'success'`"
            )
        return arr
    return arr.astype(np.float64, copy=False)


@dataclass(frozen=True)
class MeasureGrid:
    """A uniform grid over ``[-1, 1]^m`` with pyribs' cell numbering.

    Attributes:
        dims: Cells per measure dimension, ``(m,)`` ints.
        epsilon: Added before flooring, as in pyribs (a measure within ``epsilon``
            cell widths below a boundary counts in the upper cell).
    """

    dims: tuple[int, ...]
    epsilon: float = DEFAULT_EPSILON

    @property
    def measure_dim(self) -> int:
        """Number of measure dimensions ``m``."""
        return len(self.dims)

    @property
    def cells(self) -> int:
        """Total number of cells, ``prod(dims)``."""
        return math.prod(self.dims)

    def cell_of(self, measures: ArrayLike) -> np.ndarray:
        """Maps measures to flat cell indices.

        Measures outside ``[-1, 1]`` are counted in the nearest edge cell, as in pyribs.

        Args:
            measures: ``(n, m)`` finite measures.

        Returns:
            ``(n,)`` int64 cell indices in ``[0, cells)``, identical to
            ``GridArchive(dims=dims, ranges=[(-1, 1)] * m).index_of(measures)``.

        Raises:
            ValueError: Wrong shape or non-finite values.
        """
        arr = _as_float_matrix("measures", measures, None, self.measure_dim)
        if not np.all(np.isfinite(arr)):
            raise ValueError("measures must be finite to be placed in a cell")
        dims = np.asarray(self.dims, dtype=np.float64)
        # pyribs: ((dims * (x - lower) + eps) / interval).astype(int32), then clipped to
        # [0, dims - 1]. Clipping the float first gives the same cells and cannot overflow.
        scaled = (dims * (arr + 1.0) + self.epsilon) / 2.0
        grid = np.clip(scaled, 0.0, dims - 1.0).astype(np.int64)
        if len(arr) == 0:
            return np.zeros(0, dtype=np.int64)
        return np.ravel_multi_index(tuple(grid.T), self.dims).astype(np.int64, copy=False)


class MeasurementArchive:
    """Best successful fitness per cell of a fixed grid over the measures.

    Only successful evaluations enter; failures are counted as evaluations (every
    evaluation costs one unit of budget) but never fill a cell.

    Args:
        resolution: Cells per measure dimension (one entry per dimension, or one entry
            for all of them).
        measure_dim: Number of measure dimensions ``m`` (6 for the placement descriptor).
        f_min: QD-score offset: ``qd_score = Σ_filled (best fitness − f_min)``, as
            pyribs' ``qd_score_offset``. Successful fitness must be above it.
        epsilon: Cell-boundary epsilon (pyribs' default).

    Raises:
        ValueError: Invalid resolution, measure_dim or f_min.
    """

    def __init__(
        self,
        resolution: Sequence[int] | int,
        measure_dim: int,
        *,
        f_min: float = DEFAULT_F_MIN,
        epsilon: float = DEFAULT_EPSILON,
    ) -> None:
        if not math.isfinite(f_min):
            raise ValueError(f"f_min must be finite, got {f_min}")
        self._grid = MeasureGrid(resolve_resolution(resolution, measure_dim), float(epsilon))
        self._f_min = float(f_min)
        self._best = np.full(self._grid.cells, -np.inf, dtype=np.float64)
        self._filled_mask = np.zeros(self._grid.cells, dtype=bool)
        self._filled = 0
        self._evaluations = 0
        self._successes = 0
        self._qd_score_cache: float | None = 0.0

    # -- description -----------------------------------------------------------------

    @property
    def grid(self) -> MeasureGrid:
        """The cell grid."""
        return self._grid

    @property
    def resolution(self) -> tuple[int, ...]:
        """Cells per measure dimension."""
        return self._grid.dims

    @property
    def measure_dim(self) -> int:
        """Number of measure dimensions ``m``."""
        return self._grid.measure_dim

    @property
    def cells(self) -> int:
        """Total number of cells."""
        return self._grid.cells

    @property
    def f_min(self) -> float:
        """QD-score offset."""
        return self._f_min

    # -- scores ----------------------------------------------------------------------

    @property
    def filled(self) -> int:
        """Number of cells holding at least one successful evaluation."""
        return self._filled

    @property
    def coverage(self) -> float:
        """``filled / cells``, in ``[0, 1]``: the paper's ``cvg(Φ^s)``."""
        return self._filled / self._grid.cells

    @property
    def qd_score(self) -> float:
        """``Σ over filled cells of (best fitness − f_min)``; 0 when empty."""
        if self._qd_score_cache is None:
            best = self._best[self._filled_mask]
            self._qd_score_cache = float(np.sum(best - self._f_min))
        return self._qd_score_cache

    @property
    def evaluations(self) -> int:
        """Number of evaluations added (successes and failures)."""
        return self._evaluations

    @property
    def successes(self) -> int:
        """Number of successful evaluations added."""
        return self._successes

    @property
    def success_rate(self) -> float:
        """``successes / evaluations`` over everything added; 0 before any evaluation."""
        return self._successes / self._evaluations if self._evaluations else 0.0

    # -- writing ---------------------------------------------------------------------

    def cell_of(self, measures: ArrayLike) -> np.ndarray:
        """Flat cell index of each row of ``measures``; see :meth:`MeasureGrid.cell_of`.

        Args:
            measures: ``(n, m)`` finite measures.

        Returns:
            ``(n,)`` int64 cell indices.
        """
        return self._grid.cell_of(measures)

    def add(self, measures: ArrayLike, fitness: ArrayLike, success: ArrayLike) -> int:
        """Adds a batch of evaluations; only the successful ones can fill cells.

        The measures and fitness of failures are not read (they may be NaN).

        Args:
            measures: ``(n, m)`` measures; finite for successes.
            fitness: ``(n,)`` fitness (−σ); finite and above ``f_min`` for successes.
            success: ``(n,)`` bool, whether each evaluation succeeded.

        Returns:
            Number of cells that were empty before this batch and are filled now.

        Raises:
            ValueError: Shapes do not match, ``success`` is not boolean, or a successful
                evaluation has non-finite measures or a fitness not above ``f_min``.
                Nothing is added when this is raised.
        """
        success_arr = np.asarray(success)
        n = success_arr.shape[0] if success_arr.ndim == 1 else -1
        if n < 0:
            raise ValueError(f"success must have shape (n,), got {success_arr.shape}")
        success_arr = _as_vector("success", success_arr, n, bool)
        measures_arr = _as_float_matrix("measures", measures, n, self.measure_dim)
        fitness_arr = _as_vector("fitness", fitness, n, float)

        ok_measures = measures_arr[success_arr]
        ok_fitness = fitness_arr[success_arr]
        if not np.all(np.isfinite(ok_measures)):
            raise ValueError("successful evaluations must have finite measures")
        if not np.all(np.isfinite(ok_fitness)) or np.any(ok_fitness <= self._f_min):
            raise ValueError(
                f"successful evaluations must have finite fitness above f_min={self._f_min}; "
                "lower f_min if your fitness can go that low"
            )
        cells = self._grid.cell_of(ok_measures)

        self._evaluations += n
        self._successes += len(cells)
        if len(cells) == 0:
            return 0
        new_cells = np.unique(cells[~self._filled_mask[cells]])
        np.maximum.at(self._best, cells, ok_fitness)
        self._filled_mask[new_cells] = True
        self._filled += len(new_cells)
        self._qd_score_cache = None
        return len(new_cells)

    # -- reading ---------------------------------------------------------------------

    def data(self) -> dict[str, np.ndarray]:
        """The filled cells and their best fitness, ordered by cell.

        Returns:
            ``{"cell": (k,) int64, "fitness": (k,) float64}``.
        """
        cells = np.flatnonzero(self._filled_mask).astype(np.int64)
        return {"cell": cells, "fitness": self._best[cells].copy()}

    # -- checkpoints -----------------------------------------------------------------

    def state(self) -> bytes:
        """Serialises the archive (filled cells only; no pickle, safe to load).

        Returns:
            Bytes for :meth:`from_state`.
        """
        meta = {
            "format": _STATE_FORMAT,
            "resolution": list(self.resolution),
            "f_min": self._f_min,
            "epsilon": self._grid.epsilon,
            "evaluations": self._evaluations,
            "successes": self._successes,
        }
        data = self.data()
        buffer = io.BytesIO()
        np.savez(
            buffer,
            meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8),
            cell=data["cell"],
            fitness=data["fitness"],
        )
        return buffer.getvalue()

    @classmethod
    def from_state(cls, blob: bytes) -> Self:
        """Restores an archive written by :meth:`state`.

        Args:
            blob: Bytes from :meth:`state`.

        Returns:
            An archive equal to the one that was saved.

        Raises:
            ValueError: ``blob`` is not a measurement-archive state.
        """
        try:
            with np.load(io.BytesIO(blob), allow_pickle=False) as npz:
                meta = json.loads(npz["meta"].tobytes().decode())
                cells = npz["cell"].astype(np.int64)
                fitness = npz["fitness"].astype(np.float64)
        except (OSError, ValueError, KeyError) as exc:
            raise ValueError(f"not a MeasurementArchive state: {exc}") from exc
        if not isinstance(meta, dict) or meta.get("format") != _STATE_FORMAT:
            raise ValueError(f"not a MeasurementArchive state (expected {_STATE_FORMAT!r})")
        archive = cls(
            meta["resolution"],
            len(meta["resolution"]),
            f_min=meta["f_min"],
            epsilon=meta["epsilon"],
        )
        archive._best[cells] = fitness
        archive._filled_mask[cells] = True
        archive._filled = len(cells)
        archive._evaluations = int(meta["evaluations"])
        archive._successes = int(meta["successes"])
        archive._qd_score_cache = None
        return archive


@dataclass(frozen=True)
class CurvePoint:
    """Scores of a measurement archive after some number of evaluations.

    Attributes:
        evaluations: Evaluations added so far (the x axis of the paper's Fig. 5).
        coverage: ``filled / cells``.
        filled: Filled cells.
        qd_score: ``Σ (best fitness − f_min)`` over filled cells.
        success_rate: Successful / all evaluations so far (cumulative).
    """

    evaluations: int
    coverage: float
    filled: int
    qd_score: float
    success_rate: float


_CURVE_FIELDS = ("evaluations", "coverage", "filled", "qd_score", "success_rate")
_CURVE_DTYPES: Mapping[str, type] = {
    "evaluations": np.int64,
    "coverage": np.float64,
    "filled": np.int64,
    "qd_score": np.float64,
    "success_rate": np.float64,
}


class MeasurementCurve:
    """Scores of one run over the number of evaluations.

    Call :meth:`record` after every batch added to the run's
    :class:`MeasurementArchive`; each call appends one :class:`CurvePoint`. Recording
    twice at the same evaluation count replaces the last point, so the curve is a
    function of the evaluation count.
    """

    FIELDS: tuple[str, ...] = _CURVE_FIELDS

    def __init__(self) -> None:
        self._points: list[CurvePoint] = []

    def __len__(self) -> int:
        return len(self._points)

    @property
    def points(self) -> tuple[CurvePoint, ...]:
        """The recorded points, in order of evaluations."""
        return tuple(self._points)

    def record(self, archive: MeasurementArchive) -> CurvePoint:
        """Appends the current scores of ``archive``.

        Args:
            archive: The run's measurement archive.

        Returns:
            The recorded point.

        Raises:
            ValueError: ``archive`` has fewer evaluations than the last point (a curve
                follows one archive).
        """
        point = CurvePoint(
            evaluations=archive.evaluations,
            coverage=archive.coverage,
            filled=archive.filled,
            qd_score=archive.qd_score,
            success_rate=archive.success_rate,
        )
        if self._points and point.evaluations < self._points[-1].evaluations:
            raise ValueError(
                f"archive has {point.evaluations} evaluations, fewer than the last point "
                f"({self._points[-1].evaluations}); record one archive per curve"
            )
        if self._points and point.evaluations == self._points[-1].evaluations:
            self._points[-1] = point
        else:
            self._points.append(point)
        return point

    def to_numpy(self) -> dict[str, np.ndarray]:
        """The curve as arrays.

        Returns:
            ``{field: (n_points,) array}`` for the fields of :class:`CurvePoint`
            (``evaluations`` and ``filled`` int64, the others float64).
        """
        return {
            name: np.array([getattr(p, name) for p in self._points], dtype=_CURVE_DTYPES[name])
            for name in _CURVE_FIELDS
        }

    def to_dict(self) -> dict[str, list[Any]]:
        """The curve as JSON-compatible lists, one per field of :class:`CurvePoint`."""
        return {name: [getattr(p, name) for p in self._points] for name in _CURVE_FIELDS}

    @classmethod
    def from_dict(cls, data: Mapping[str, Sequence[Any]]) -> Self:
        """Rebuilds a curve from :meth:`to_dict` (or :meth:`to_numpy`) output.

        Args:
            data: One equally long sequence per field of :class:`CurvePoint`.

        Returns:
            The curve.

        Raises:
            ValueError: Missing fields, unequal lengths, or decreasing evaluations.
        """
        missing = [name for name in _CURVE_FIELDS if name not in data]
        if missing:
            raise ValueError(f"curve data lacks fields {missing}")
        lengths = {len(data[name]) for name in _CURVE_FIELDS}
        if len(lengths) != 1:
            raise ValueError("every curve field must have the same length")
        curve = cls()
        for row in zip(*(data[name] for name in _CURVE_FIELDS), strict=True):
            point = CurvePoint(
                evaluations=int(row[0]),
                coverage=float(row[1]),
                filled=int(row[2]),
                qd_score=float(row[3]),
                success_rate=float(row[4]),
            )
            if curve._points and point.evaluations <= curve._points[-1].evaluations:
                raise ValueError("curve evaluations must be strictly increasing")
            curve._points.append(point)
        return curve

    def at(self, evaluations: ArrayLike) -> dict[str, np.ndarray]:
        """Scores at given evaluation counts (step function, as a run is observed).

        The value at ``e`` is the last point recorded at ``evaluations ≤ e``; before the
        first point every score is 0. Use it to compare runs whose batches differ in
        size at the same evaluation counts.

        Args:
            evaluations: ``(k,)`` evaluation counts.

        Returns:
            ``{field: (k,) array}``; ``evaluations`` echoes the query.
        """
        query = np.asarray(evaluations, dtype=np.int64).reshape(-1)
        arrays = self.to_numpy()
        position = np.searchsorted(arrays["evaluations"], query, side="right") - 1
        out: dict[str, np.ndarray] = {"evaluations": query}
        for name in _CURVE_FIELDS[1:]:
            column = arrays[name]
            values = np.zeros(len(query), dtype=column.dtype)
            seen = position >= 0
            values[seen] = column[position[seen]]
            out[name] = values
        return out
