"""The perturbation-variance (σ_DR) histogram and its modes (paper Fig. 7)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from placeit.datasets.analysis.modes import PoseModes
from placeit.datasets.analysis.placements import PlacementSet, float_or_none, floats
from placeit.datasets.analysis.segments import (
    MIN_MODE_COUNT,
    mean_pose_of,
    sample_rows,
    segment_1d,
    small_sample_factor,
    with_samples,
)

#: Bandwidth of the DR-variance density, in decades of σ_DR.
DEFAULT_SIGMA_BANDWIDTH = 0.25


@dataclass(frozen=True)
class VarianceMode:
    """A peak of the log σ_DR density.

    Attributes:
        index: 0 = lowest σ_DR.
        lo, hi: log10 σ_DR bounds of the mode (cut at the density minima).
        peak: log10 σ_DR of the density peak.
        count: placements in the mode.
        robust_share: share of them labelled robust.
        mean_log_sigma: mean log10 σ_DR.
        mean_pose: {"position", "quat"} mean pose in the support frame.
        pose_modes: pose-mode name → placements of this variance mode in it.
        samples: rows of some placements of the mode.
    """

    index: int
    lo: float
    hi: float
    peak: float
    count: int
    robust_share: float
    mean_log_sigma: float
    mean_pose: dict[str, Any]
    pose_modes: dict[str, int]
    samples: np.ndarray

    def to_dict(self, placements: PlacementSet | None = None) -> dict[str, Any]:
        """JSON-ready (with the sample poses when ``placements`` is given)."""
        out = {
            "index": self.index,
            "log10_sigma_range": [self.lo, self.hi],
            "peak_log10_sigma": self.peak,
            "count": self.count,
            "robust_share": self.robust_share,
            "mean_log10_sigma": self.mean_log_sigma,
            "mean_pose": self.mean_pose,
            "pose_modes": self.pose_modes,
        }
        return with_samples(out, self.samples, placements)


@dataclass(frozen=True)
class VarianceHistogram:
    """Distribution of the mean DR variance σ_DR over placements, with its modes.

    Attributes:
        edges: (B + 1,) log10 σ_DR bin edges.
        counts: (B,) placements per bin.
        robust_counts: (B,) robust placements per bin.
        grid: (G,) log10 σ_DR where the density is given.
        density: (G,) kernel density, scaled to placements per bin width.
        bandwidth: kernel standard deviation, decades.
        sigma_robust: σ^DR threshold of the robust label (m² + rad²), or NaN.
        modes: the modes, by increasing σ_DR.
        labels: (n,) variance mode of each placement (-1: no DR).
        placements: placements with a DR result.
        method: how the modes were found.
    """

    edges: np.ndarray
    counts: np.ndarray
    robust_counts: np.ndarray
    grid: np.ndarray
    density: np.ndarray
    bandwidth: float
    sigma_robust: float
    modes: tuple[VarianceMode, ...]
    labels: np.ndarray
    placements: int
    method: str = "kde-peaks"

    def to_dict(self, placements: PlacementSet | None = None) -> dict[str, Any]:
        """JSON-ready."""
        return {
            "method": self.method,
            "bandwidth_decades": self.bandwidth,
            "placements": self.placements,
            "sigma_robust": float_or_none(self.sigma_robust),
            "log10_sigma_edges": floats(self.edges),
            "counts": self.counts.tolist(),
            "robust_counts": self.robust_counts.tolist(),
            "density_grid": floats(self.grid),
            "density": floats(self.density),
            "modes": [m.to_dict(placements) for m in self.modes],
        }


def variance_histogram(
    placements: PlacementSet,
    *,
    pose_modes: PoseModes | None = None,
    bins: int = 60,
    bandwidth: float = DEFAULT_SIGMA_BANDWIDTH,
    prominence: float = 0.05,
    min_share: float = 0.02,
    sigma_robust: float = math.nan,
    samples: int = 6,
    rng: np.random.Generator | None = None,
) -> VarianceHistogram:
    """Histogram of log10 σ_DR and its modes: the peaks of a kernel density.

    Modes are the peaks of a Gaussian kernel density of log10 σ_DR (``bandwidth``
    decades) with a prominence of at least ``prominence`` × the highest peak, cut at
    the density minima between them; a mode holding less than ``min_share`` of the
    placements is merged into its neighbour. Kernel-density peaks rather than a
    Gaussian mixture chosen by BIC: the modes of σ_DR are skewed (a long tail of
    placements that DR barely moves), which a mixture fits with extra components, so
    BIC over-counts them; peaks of a density are what a reader sees on the histogram,
    and they need no assumption about the modes' shape.

    Args:
        placements: the placements (pooled over seeds with :func:`load_placements`).
        pose_modes: to report which pose modes each variance mode holds.
        bins: histogram bins over the data's range (whole decades).
        bandwidth: kernel standard deviation, decades, for 500 placements or more
            (widened by (500 / n)^(1/5) for fewer).
        prominence: smallest peak prominence, share of the highest density.
        min_share: smallest mode, share of the placements (and at least 8).
        sigma_robust: the σ^DR threshold to report.
        samples: sample placements per mode.
        rng: draws the samples (default: ``np.random.default_rng(0)``).
    """
    rng = rng if rng is not None else np.random.default_rng(0)
    sigma = placements.dr_variance_mean
    ok = placements.dr_ran & np.isfinite(sigma) & (sigma > 0)
    rows_ok = np.flatnonzero(ok)
    labels = np.full(len(placements), -1, dtype=np.int64)
    if len(rows_ok) == 0:
        empty = np.zeros(0)
        return VarianceHistogram(
            np.zeros(1),
            empty.astype(int),
            empty.astype(int),
            empty,
            empty,
            bandwidth,
            sigma_robust,
            (),
            labels,
            0,
        )
    logs = np.log10(sigma[rows_ok])
    lo, hi = math.floor(logs.min()), math.ceil(logs.max())
    hi = max(hi, lo + 1)
    edges = np.linspace(lo, hi, bins + 1)
    counts, _ = np.histogram(logs, bins=edges)
    robust_counts, _ = np.histogram(logs[placements.robust[rows_ok]], bins=edges)
    bandwidth = bandwidth * small_sample_factor(len(logs))
    pad = 3 * bandwidth
    seg = segment_1d(
        logs,
        lo - pad,
        hi + pad,
        bandwidth,
        prominence=prominence,
        min_share=min_share,
        min_count=MIN_MODE_COUNT,
    )
    labels[rows_ok] = seg.labels
    scale = (edges[1] - edges[0]) / (seg.grid[1] - seg.grid[0])
    modes: list[VarianceMode] = []
    for k, (a, b) in enumerate(seg.bounds):
        rows = rows_ok[seg.labels == k]
        if len(rows) == 0:
            continue
        names: dict[str, int] = {}
        if pose_modes is not None:
            for lab in pose_modes.labels[rows]:
                key = pose_modes.modes[lab].name if lab >= 0 else "unassigned"
                names[key] = names.get(key, 0) + 1
        modes.append(
            VarianceMode(
                index=len(modes),
                lo=float(a) if k > 0 else float(lo),
                hi=float(b) if k < len(seg.bounds) - 1 else float(hi),
                peak=seg.peaks[k]
                if k < len(seg.peaks)
                else float(np.median(np.log10(sigma[rows]))),
                count=len(rows),
                robust_share=float(np.mean(placements.robust[rows])),
                mean_log_sigma=float(np.mean(np.log10(sigma[rows]))),
                mean_pose=mean_pose_of(placements, rows),
                pose_modes=dict(sorted(names.items(), key=lambda kv: -kv[1])),
                samples=sample_rows(rows, samples, rng),
            )
        )
    return VarianceHistogram(
        edges=edges,
        counts=counts,
        robust_counts=robust_counts,
        grid=seg.grid,
        density=seg.density * scale,
        bandwidth=bandwidth,
        sigma_robust=sigma_robust,
        modes=tuple(modes),
        labels=labels,
        placements=len(rows_ok),
    )
