"""Search spaces: genome θ ∈ [-1, 1]^d → initial pose of the object (paper §IV).

This module holds the prior-less *naive* space of the QD methods; the prior-based
spaces (contact, face and PCA alignment) build on the same interface.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from scipy.spatial.transform import Rotation

from placeit.engine.simulation import canonical_quat


class SearchSpace(Protocol):
    """Maps genomes to initial poses (object frame in the support frame)."""

    name: str
    genome_dim: int

    def initial_poses(self, genomes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(n, genome_dim) genomes in [-1, 1] → positions (n, 3), m, and quats (n, 4)."""
        ...


def check_genomes(genomes: np.ndarray, genome_dim: int) -> np.ndarray:
    """Validate a genome batch: (n, genome_dim), finite, within [-1, 1] (tolerance 1e-9)."""
    g = np.atleast_2d(np.asarray(genomes, dtype=np.float64))
    if g.ndim != 2 or g.shape[1] != genome_dim:
        raise ValueError(f"genomes must have shape (n, {genome_dim}); got {g.shape}")
    if not np.all(np.isfinite(g)) or np.any(np.abs(g) > 1.0 + 1e-9):
        raise ValueError("genomes must be finite and within [-1, 1]")
    return np.clip(g, -1.0, 1.0)


class NaiveSpace:
    """DESIGN.md §4: position and orientation directly controlled by the genome.

    θ[0:3] places the object's centre of mass uniformly in ``box`` (the support's box
    grown by the object's radius); θ[3:6] · π is the object's orientation as a
    rotation vector.

    Args:
        box: (2, 3) lower/upper corners in the support frame, m.
        com: (3,) the object's centre of mass in its own frame, m.
    """

    name = "naive"
    genome_dim = 6

    def __init__(self, box: np.ndarray, com: np.ndarray) -> None:
        self.box = np.asarray(box, dtype=np.float64)
        self.com = np.asarray(com, dtype=np.float64)

    def initial_poses(self, genomes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """See :class:`SearchSpace`."""
        g = check_genomes(genomes, self.genome_dim)
        lo, hi = self.box
        com_pos = lo + (g[:, :3] + 1.0) * 0.5 * (hi - lo)
        rotation = Rotation.from_rotvec(g[:, 3:6] * np.pi)
        position = com_pos - rotation.apply(self.com)
        return position, canonical_quat(rotation.as_quat())
