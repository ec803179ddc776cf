"""Every limit of a job's parameters, in one table.

The schemas validate against these, the server's own budget cap (``PLACEIT_MAX_BUDGET``)
may only be lower than :data:`MAX_BUDGET`, and the CLI and the docs quote them. A job's
evaluations against that cap are its search budget plus its QDGP grasp budget plus its
deployment's pick-side search budget (:func:`evaluations_asked`).
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType

__all__ = [
    "LIMITS",
    "MAX_ATTEMPTS",
    "MAX_BUDGET",
    "MAX_DEPLOY_EPISODES",
    "MAX_DEPLOY_PICK_BUDGET",
    "MAX_DEPLOY_PICK_PLACEMENTS",
    "MAX_DR_TRIALS",
    "MAX_GRASP_BUDGET",
    "MAX_PAIRS_PER_PLACEMENT",
    "MAX_PAIR_PLACEMENTS",
    "MAX_SEED",
    "evaluations_asked",
]

MAX_BUDGET = 10_000_000
"""The largest evaluation budget one job may ask for (a server may set a lower limit)."""

MAX_SEED = 2**63 - 1
"""Seeds are stored in int64 Parquet columns."""

MAX_ATTEMPTS = 10
"""The most claims a job may be given before it fails (crashes, lost leases, errors)."""

MAX_DR_TRIALS = 1000
"""The most DR perturbations per placement."""

MAX_GRASP_BUDGET = 1_000_000
"""The most grasp evaluations of a QDGP grasp search."""

MAX_PAIRS_PER_PLACEMENT = 10_000
"""The most grasps tried per placement (QDGP ``pairs_per_placement``)."""

MAX_PAIR_PLACEMENTS = 10_000_000
"""The most placements one job pairs (QDGP ``max_placements``)."""

MAX_DEPLOY_EPISODES = 10_000
"""The most pick-and-place episodes per world of one job (``deploy.episodes``)."""

MAX_DEPLOY_PICK_BUDGET = 1_000_000
"""The most evaluations of a deployment's pick-side table-top search."""

MAX_DEPLOY_PICK_PLACEMENTS = 10_000
"""The most pick-side placements paired with the grasps."""

MAX_DEPLOY_GRASP_TRIES = 32
"""The most (grasp, pick pose) alternatives one episode tries (``deploy.grasp_tries``)."""

LIMITS: Mapping[str, int] = MappingProxyType(
    {
        "budget": MAX_BUDGET,
        "seed": MAX_SEED,
        "max_attempts": MAX_ATTEMPTS,
        "dr.trials": MAX_DR_TRIALS,
        "qdgp.grasp_budget": MAX_GRASP_BUDGET,
        "qdgp.pairs_per_placement": MAX_PAIRS_PER_PLACEMENT,
        "qdgp.max_placements": MAX_PAIR_PLACEMENTS,
        "deploy.episodes": MAX_DEPLOY_EPISODES,
        "deploy.pick_budget": MAX_DEPLOY_PICK_BUDGET,
        "deploy.pick_placements": MAX_DEPLOY_PICK_PLACEMENTS,
        "deploy.grasp_tries": MAX_DEPLOY_GRASP_TRIES,
    }
)
"""Each limited job field (dotted path) → its largest value."""


def evaluations_asked(budget: int, grasp_budget: int | None, pick_budget: int | None = None) -> int:
    """What a job counts against a server's budget cap: every evaluation it may run.

    The pick-side search of a deployment is counted in full although its result is
    cached per object: a job is refused for what it asks, not for what a cache may save.

    Args:
        budget: the job's search budget.
        grasp_budget: its QDGP grasp budget (None: no QDGP).
        pick_budget: its deployment's pick-side search budget (None: no deployment).
    """
    return budget + (grasp_budget or 0) + (pick_budget or 0)
