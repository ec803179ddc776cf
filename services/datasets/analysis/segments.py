"""What the pose modes and the σ histogram share: 1-D density segmentation, mode summaries."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.signal import find_peaks
from scipy.spatial.transform import Rotation

from placeit.datasets.analysis.placements import PlacementSet, floats


@dataclass(frozen=True)
class Segments:
    """The segments :func:`segment_1d` splits values into, with the density it cut."""

    labels: np.ndarray  # (n,) segment of each value
    bounds: list[tuple[float, float]]  # per segment, in grid units
    peaks: list[float]
    grid: np.ndarray
    density: np.ndarray


def segment_1d(
    values: np.ndarray,
    lo: float,
    hi: float,
    bandwidth: float,
    *,
    circular: bool = False,
    prominence: float = 0.05,
    min_share: float = 0.02,
    min_count: int = 5,
) -> Segments:
    """Split values at the minima between the peaks of their Gaussian kernel density.

    The density is a fine histogram smoothed with a Gaussian of ``bandwidth`` (reflected
    at the ends, or wrapped when ``circular``). Peaks need a prominence of at least
    ``prominence`` × the highest density; a segment with fewer than ``max(min_count,
    min_share · n)`` values is merged into the neighbour across the shallower minimum.
    """
    n_bins = 720
    width = (hi - lo) / n_bins
    grid = lo + width * (np.arange(n_bins) + 0.5)
    counts, _ = np.histogram(np.clip(values, lo, hi), bins=n_bins, range=(lo, hi))
    density = gaussian_filter1d(
        counts.astype(np.float64), bandwidth / width, mode="wrap" if circular else "reflect"
    )
    if len(values) == 0 or density.max() <= 0:
        return Segments(np.zeros(len(values), dtype=np.int64), [(lo, hi)], [], grid, density)
    if circular:
        # Roll so the lowest density is at the ends: peaks are then never split by the seam.
        shift = int(np.argmin(density))
        d = np.roll(density, -shift)
    else:
        shift = 0
        d = density
    padded = np.concatenate([[0.0], d, [0.0]])
    peaks, _ = find_peaks(padded, prominence=prominence * float(d.max()))
    peaks = sorted(int(p) - 1 for p in peaks)
    if not peaks:
        peaks = [int(np.argmax(d))]
    cuts = [
        peaks[i] + int(np.argmin(d[peaks[i] : peaks[i + 1] + 1])) for i in range(len(peaks) - 1)
    ]
    need = max(min_count, math.ceil(min_share * len(values)))
    idx = (np.floor((np.clip(values, lo, hi) - lo) / width).astype(int)).clip(0, n_bins - 1)
    idx = (idx - shift) % n_bins
    while cuts:
        edges = [0, *cuts, n_bins]
        sizes = [
            int(np.sum((idx >= edges[k]) & (idx < edges[k + 1]))) for k in range(len(edges) - 1)
        ]
        small = int(np.argmin(sizes))
        if sizes[small] >= need:
            break
        # Remove the cut next to the small segment with the higher density (shallower valley).
        options = [c for c in (small - 1, small) if 0 <= c < len(cuts)]
        drop = max(options, key=lambda c: d[cuts[c]])
        cuts.pop(drop)
        # Keep the higher of the two merged peaks.
        lower_peak = min((drop, drop + 1), key=lambda p: d[peaks[p]])
        peaks.pop(lower_peak)
    edges = [0, *cuts, n_bins]
    labels = np.searchsorted(np.asarray(cuts, dtype=int), idx, side="right").astype(np.int64)
    bounds = [
        (
            lo + width * ((edges[k] + shift) % n_bins),
            lo + width * ((edges[k + 1] + shift - 1) % n_bins + 1),
        )
        for k in range(len(edges) - 1)
    ]
    peak_values = [float(grid[(p + shift) % n_bins]) for p in peaks]
    return Segments(labels, bounds, peak_values, grid, density)


#: A mode holds at least this many placements (fewer are merged into a neighbour).
MIN_MODE_COUNT = 8
#: Kernel bandwidths are given for this many values and widened for fewer.
_REFERENCE_COUNT = 500


def small_sample_factor(n: int) -> float:
    """Bandwidth factor for ``n`` values: (500 / n)^(1/5) below 500 (Silverman's rate), else 1."""
    return max(1.0, (_REFERENCE_COUNT / max(n, 1)) ** 0.2)


def segment_modes(
    values: np.ndarray, lo: float, hi: float, bandwidth: float, **options: Any
) -> Segments:
    """:func:`segment_1d` into modes: the bandwidth widened for few values, big enough modes.

    The bandwidth is multiplied by :func:`small_sample_factor` of ``len(values)``; a mode
    holds at least :data:`MIN_MODE_COUNT` values.

    Args:
        values: (n,) the values.
        lo: the low end of the range the density is computed over.
        hi: its high end.
        bandwidth: the kernel bandwidth for 500 values or more (see
            :func:`small_sample_factor`).
        **options: ``circular``, ``prominence``, ``min_share`` of :func:`segment_1d`.
    """
    widened = bandwidth * small_sample_factor(len(values))
    return segment_1d(values, lo, hi, widened, min_count=MIN_MODE_COUNT, **options)


def mean_pose_of(placements: PlacementSet, rows: np.ndarray) -> dict[str, Any]:
    """``{"position", "quat"}``: the mean pose of some rows (None each when there are none)."""
    if len(rows) == 0:
        return {"position": None, "quat": None}
    quat = Rotation.from_quat(placements.quat[rows]).mean().as_quat()
    quat = quat if quat[3] >= 0 else -quat
    return {"position": floats(placements.position[rows].mean(axis=0)), "quat": floats(quat)}


def sample_rows(rows: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """At most ``k`` of ``rows``, drawn without replacement by ``rng``, sorted."""
    if len(rows) <= k:
        return np.sort(rows)
    return np.sort(rng.choice(rows, size=k, replace=False))


def with_samples(
    out: dict[str, Any], samples: np.ndarray, placements: PlacementSet | None
) -> dict[str, Any]:
    """A mode's JSON with its sample rows, and their poses when ``placements`` is given."""
    out["sample_rows"] = samples.tolist()
    if placements is not None:
        out["samples"] = placements.pose_dicts(samples)
    return out
