"""What the engine benches of a backend share (QDGP and deployment workers).

A bench holds the engine objects of one job's scenario in one backend (one per process
or actor), built on first use. Its inputs may come from Ray's object store, whose
arrays are read-only: :func:`writable` copies them for the engine (scipy's rotations,
PyBullet's resets need writable arrays).
"""

from __future__ import annotations

import numpy as np

from placeit.engine.scene import ResolvedScenario

__all__ = ["Bench", "writable"]


class Bench:
    """The engine objects of one backend (one per process or actor), built on use.

    Args:
        resolved: the job's scenario, meshes loaded.

    Attributes:
        resolved: the job's scenario.
    """

    def __init__(self, resolved: ResolvedScenario) -> None:
        self.resolved = resolved


def writable(values: np.ndarray) -> np.ndarray:
    """A float64 copy of ``values`` (same shape): arrays from Ray's object store are read-only."""
    return np.array(values, dtype=np.float64, copy=True)
