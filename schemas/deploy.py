"""Deployment contracts: the ``deploy:`` options of a job (docs/design.md §10).

A job with QDGP pairs can end with simulated pick-and-place episodes: a Franka Panda
picks the object from a pick table beside the support and puts it at a target
placement with one of the placement's valid grasps, in worlds that differ from the
data's (MuJoCo, or Bullet with randomised physics). A job asks for it with
``deploy: true`` (all defaults) or::

    deploy:
      episodes: 20          # episodes per world (or n: 20)
      select: robust        # robust | random | non_robust | all: which targets
      worlds: [mujoco, bullet-dr]   # (or world: mujoco)
      pick_budget: 1000     # the pick-side table-top search (cached per object)

Every quantity is SI; the outcome classes are fixed
(``success``, ``ik_failed``, ``plan_failed``, ``grasp_slipped``, ``collision``,
``placement_failed``).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, PlainSerializer

from placeit.schemas.limits import (
    MAX_DEPLOY_EPISODES,
    MAX_DEPLOY_GRASP_TRIES,
    MAX_DEPLOY_PICK_BUDGET,
    MAX_DEPLOY_PICK_PLACEMENTS,
)
from placeit.schemas.numbers import JsonFloat, JsonInt
from placeit.schemas.search import MethodName

__all__ = ["DEPLOY_WORLDS", "DeployChoice", "DeployOptions", "DeploySelect", "DeployWorld"]

DeployWorld = Literal["mujoco", "bullet-dr"]
"""A world an episode is executed in: MuJoCo (the same arm compiled by MuJoCo, the
second-engine scene), or Bullet with randomised physics (friction ±30 %, mass ±20 %,
pick-pose noise 5 mm / 3°, a controller tracking error)."""

DEPLOY_WORLDS: tuple[DeployWorld, ...] = ("mujoco", "bullet-dr")
"""Every world, in the order episodes are run and reported."""

DeploySelect = Literal["robust", "random", "non_robust", "all"]
"""Which target placements get episodes, among those with a usable pair: ``robust``
(DR-robust ones, drawn at random), ``random`` (any, drawn at random, whatever their DR
label: the paper's random placements), ``non_robust`` (those the DR test did not pass,
drawn at random: the contrast that tests the label), ``all`` (every one, in eval_index
order)."""


class DeployOptions(BaseModel):
    """``deploy:`` of a job: simulated pick-and-place of the QDGP pairs."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    episodes: JsonInt = Field(
        default=20,
        ge=1,
        le=MAX_DEPLOY_EPISODES,
        description="Episodes per world at most (select: all runs every usable target, "
        "up to this many).",
    )
    select: DeploySelect = Field(
        default="robust",
        description="Target placements: robust (DR-robust ones at random), random (any at "
        "random, whatever their DR label), non_robust (those DR did not pass, at random) or "
        "all (every usable one, eval_index order).",
    )
    worlds: tuple[DeployWorld, ...] = Field(
        default=DEPLOY_WORLDS,
        min_length=1,
        max_length=len(DEPLOY_WORLDS),
        description="The worlds each episode is executed in, each reported on its own.",
    )
    grasp_tries: JsonInt = Field(
        default=8,
        ge=1,
        le=MAX_DEPLOY_GRASP_TRIES,
        description="(grasp, pick pose) alternatives an episode tries in order until one is "
        "reachable and planned, as a cell would choose a reachable grasp: the target's usable "
        "grasps approaching from above first, each with a robust pick pose where it is "
        "valid. The episode is ik_failed or plan_failed only when every alternative failed "
        "so (the last one's class); grasps_tried in deployments.parquet says how many were "
        "tried. 1: only the first.",
    )
    pick_method: MethodName = Field(
        default=MethodName.CMA_MAE,
        description="Method of the pick-side search (the object on the built-in table).",
    )
    pick_budget: JsonInt = Field(
        default=1000,
        ge=1,
        le=MAX_DEPLOY_PICK_BUDGET,
        description="Evaluations of the pick-side table-top search (once per object; cached).",
    )
    pick_dr_trials: JsonInt = Field(
        default=5,
        ge=1,
        le=100,
        description="DR trials of the pick-side placements (pick poses are robust ones).",
    )
    pick_placements: JsonInt = Field(
        default=20,
        ge=1,
        le=MAX_DEPLOY_PICK_PLACEMENTS,
        description="Pick-side placements paired with the grasps, robust ones first.",
    )
    planning_timeout: JsonFloat = Field(
        default=1.5,
        gt=0.0,
        le=60.0,
        description="s of RRTConnect per planned segment at most (a failure is plan_failed).",
    )
    position_tolerance: JsonFloat = Field(
        default=0.01, gt=0.0, le=1.0, description="m: success when the object rests this close."
    )
    rotation_tolerance_deg: JsonFloat = Field(
        default=10.0, gt=0.0, le=180.0, description="degrees: success's rotation tolerance."
    )


SHORT_NAMES: dict[str, str] = {"n": "episodes", "world": "worlds"}
"""``deploy:`` keys accepted as the CLI names them (``--n``, ``--world``): each is read as
its field (``world`` may be one name or a list)."""


def _deploy_options(value: Any) -> Any:
    """``false`` / null → no deployment; ``true`` → every default; a mapping → its options.

    The short names of :data:`SHORT_NAMES` are accepted for their fields; giving both
    names of one field is an error.
    """
    if value is None or value is False:
        return None
    if value is True:
        return {}
    if isinstance(value, int | float | str):
        raise ValueError(f"deploy must be true, false or a mapping of options, got {value!r}")
    if isinstance(value, dict):
        value = dict(value)
        for short, name in SHORT_NAMES.items():
            if short in value:
                if name in value:
                    raise ValueError(f"deploy: give {short!r} or {name!r}, not both")
                given = value.pop(short)
                value[name] = [given] if short == "world" and isinstance(given, str) else given
    return value


def _deploy_dump(value: DeployOptions | None) -> Any:
    """No deployment is stored as ``false`` (job identities of older specs keep)."""
    return False if value is None else value.model_dump(mode="json")


DeployChoice = Annotated[
    DeployOptions | None, BeforeValidator(_deploy_options), PlainSerializer(_deploy_dump)
]
"""The ``deploy`` field: ``false`` (none), ``true`` (defaults) or deployment options."""
