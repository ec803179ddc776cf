"""Job and experiment contracts (docs/design.md §6c): the one request model of a job.

A *job spec* is what ``placeit submit SPEC.yaml`` reads, what ``placeit run`` /
``placeit sample`` build from their options, and what ``POST /v1/jobs`` turns its body
into (the API's ``JobCreate`` shares :class:`JobOptions` with it)::

    scenario: mug-on-table       # built-in name, scenario YAML path (CLI), or scenario_id (API)
    method: cma_mae
    budget: 20000                # evaluations
    seed: 0
    dr: {trials: 10}             # optional; `dr: false` or `trials: 0` skips the DR filter
    qdgp: false                  # optional; true (defaults) or a QdgpOptions mapping
    deploy: false                # optional (needs qdgp); true or a DeployOptions mapping
    search: {batch_size: 50}     # optional SearchParams overrides
    placements: elites           # optional: elites (one per archive cell) or successes
    crosscheck: true             # optional: every placement checked in the other engine
    robust_in: both_engines      # optional: `robust` needs both engines (search_engine: one)
    report: true                 # optional: the analysis stage (report/ beside the data)
    max_attempts: 3              # optional

The catalogue stores a *resolved* spec: ``scenario`` holds the full
:class:`~placeit.schemas.scenario.ScenarioSpec` (mesh paths absolute), so a queued job
does not depend on a YAML file that may change or disappear. ``scenario_ref`` keeps
what the submitter wrote (name or path) for display.

An *experiment* (``placeit batch EXPERIMENT.yaml``) is a grid of jobs: every
combination of its scenarios × methods × seeds × budgets, sharing the other fields.

The limits of a job's parameters are in :mod:`placeit.schemas.limits` (re-exported
here); a server may set a lower budget limit of its own (``PLACEIT_MAX_BUDGET``), never
a higher one.

This module holds contracts only; resolving a scenario name or path into a
``ScenarioSpec`` is done by ``placeit.workers.jobs`` (it needs the engine).
"""

from __future__ import annotations

import itertools
from typing import Annotated, Any, Literal, Self

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    PlainSerializer,
    field_validator,
    model_validator,
)

from placeit.schemas.deploy import DeployChoice
from placeit.schemas.grasping import QdgpOptions, QdgpRequest
from placeit.schemas.limits import MAX_ATTEMPTS, MAX_BUDGET, MAX_DR_TRIALS, MAX_SEED
from placeit.schemas.numbers import JsonBool, JsonInt
from placeit.schemas.scenario import ScenarioSpec
from placeit.schemas.search import MethodName, SearchParams

__all__ = [
    "MAX_ATTEMPTS",
    "MAX_BUDGET",
    "MAX_DR_TRIALS",
    "MAX_SEED",
    "DROptions",
    "ExperimentSpec",
    "JobOptions",
    "JobSettings",
    "JobSpec",
    "JsonInt",
    "PlacementChoice",
    "QdgpChoice",
    "QdgpRequestChoice",
    "RobustIn",
]

_QDGP_DESCRIPTION = (
    "Grasp–place pairs (QDGP): false (default), true (all defaults), or a mapping "
    "{grasp_method, grasp_budget, grasp_space, pairs_per_placement, hand, …} "
    "(placeit.schemas.grasping.QdgpOptions)."
)


def _qdgp_options(value: Any) -> Any:
    """``false`` / null → no QDGP; ``true`` → every default; a mapping → its options."""
    if value is None or value is False:
        return None
    if value is True:
        return {}
    if isinstance(value, int | float | str):
        raise ValueError(f"qdgp must be true, false or a mapping of QDGP options, got {value!r}")
    return value


def _qdgp_dump(value: QdgpOptions | None) -> Any:
    """No QDGP is stored as ``false`` (the spec's own spelling; job identities keep)."""
    return False if value is None else value.model_dump(mode="json")


QdgpChoice = Annotated[
    QdgpOptions | None, BeforeValidator(_qdgp_options), PlainSerializer(_qdgp_dump)
]
"""The ``qdgp`` field: ``false`` (none), ``true`` (defaults) or QDGP options."""

QdgpRequestChoice = Annotated[
    QdgpRequest | None, BeforeValidator(_qdgp_options), PlainSerializer(_qdgp_dump)
]
"""The API's ``qdgp`` field: as :data:`QdgpChoice`, with no hand mesh a file path."""

RobustIn = Literal["both_engines", "search_engine"]
"""What the dataset's ``robust`` label asks of a placement: robust by the DR test in both
engines (the search's and the cross-check's; the default when the cross-check runs) or
in the search's engine alone (the only choice without the cross-check)."""

PlacementChoice = Literal["elites", "successes"]
"""Which evaluations become the dataset's placements: the optimiser's final archive
elites (one per cell, ``placeit run``) or every successful evaluation (``placeit sample``)."""


class _Strict(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class DROptions(_Strict):
    """Domain-randomisation filter options of a job.

    ``dr: false`` (or ``dr: {trials: 0}``) disables the filter (placements get
    ``robust = null``); ``dr: {trials: 5}`` overrides the number of perturbations per
    placement; leaving ``dr`` out uses the scenario's
    :class:`~placeit.schemas.scenario.DRParams`.
    """

    enabled: JsonBool = Field(default=True, description="Run the DR filter on the placements.")
    trials: JsonInt | None = Field(
        default=None,
        ge=0,
        le=MAX_DR_TRIALS,
        description="M, perturbations per placement (0: no DR filter); default: the "
        "scenario's dr.trials.",
    )

    @model_validator(mode="before")
    @classmethod
    def _from_bool(cls, value: Any) -> Any:
        if isinstance(value, bool):
            return {"enabled": value}
        return value

    @property
    def active(self) -> bool:
        """Whether the DR filter runs."""
        return self.enabled and self.trials != 0


class JobSettings(_Strict):
    """What a job's options share with an experiment's: everything but the grid's axes.

    :class:`JobOptions` adds the method, the budget and the seed of one job;
    :class:`ExperimentSpec` adds the lists of them that make a grid.
    """

    dr: DROptions = Field(
        default_factory=DROptions, description="DR filter: false, or {trials: M}."
    )
    qdgp: QdgpChoice = Field(default=None, description=_QDGP_DESCRIPTION)
    deploy: DeployChoice = Field(
        default=None,
        description="Simulated pick-and-place of the QDGP pairs (needs qdgp): false "
        "(default), true (all defaults) or a mapping {episodes, select, worlds, …} "
        "(placeit.schemas.deploy.DeployOptions); deployments.parquet.",
    )
    search: SearchParams = Field(
        default_factory=SearchParams,
        description="Optimiser hyper-parameters; give only the fields to override.",
    )
    placements: PlacementChoice = Field(
        default="elites",
        description="Which evaluations become placements: the final archive's elites "
        "(one per cell) or every successful evaluation.",
    )
    crosscheck: JsonBool = Field(
        default=True,
        description="Check every placement in the other engine (MuJoCo for a Bullet "
        "search, Bullet for a MuJoCo one): at rest for 1 s, then the same DR "
        "perturbations; columns mj_* (or bt_*) and engines_agree.",
    )
    robust_in: RobustIn | None = Field(
        default=None,
        description="What `robust` asks of a placement: 'both_engines' (robust by the DR "
        "test in the search's engine and in the cross-check's; the default when the "
        "cross-check runs) or 'search_engine' (the search engine's DR test alone; the "
        "default and the only choice without the cross-check). Either way the search "
        "engine's own label is in robust_search_engine and the other's in mj_robust / "
        "bt_robust.",
    )
    report: JsonBool = Field(
        default=True,
        description="End with the analysis stage: report/report.html (heatmap, "
        "histogram and pose modes, renders) and report/report.json beside the data.",
    )
    max_attempts: JsonInt = Field(
        default=3,
        ge=1,
        le=MAX_ATTEMPTS,
        description="Claims the job gets (crashes, lost leases, errors) before it fails.",
    )

    @model_validator(mode="after")
    def _deploy_needs_qdgp(self) -> Self:
        if self.deploy is not None and self.qdgp is None:
            raise ValueError("deploy executes QDGP pairs: give qdgp too (qdgp: true)")
        return self

    @model_validator(mode="after")
    def _both_engines_needs_crosscheck(self) -> Self:
        if self.robust_in == "both_engines" and not self.crosscheck:
            raise ValueError(
                "robust_in: both_engines needs the other engine's check: set crosscheck: "
                "true, or robust_in: search_engine (robust by the search's engine alone)"
            )
        return self

    @property
    def robust_rule(self) -> RobustIn:
        """``robust_in`` resolved: both engines when the cross-check runs, else the search's."""
        if self.robust_in is not None:
            return self.robust_in
        return "both_engines" if self.crosscheck else "search_engine"


class JobOptions(JobSettings):
    """What every way of asking for a job shares: the method and its parameters.

    :class:`JobSpec` (CLI, catalogue) and the API's ``JobCreate`` add how the scenario
    is named.
    """

    method: MethodName = Field(description="One of the ten search methods.")
    budget: JsonInt = Field(
        ge=1, le=MAX_BUDGET, description="Evaluations (every status costs one)."
    )
    seed: JsonInt = Field(default=0, ge=0, le=MAX_SEED, description="The job seed.")

    def options(self) -> dict[str, Any]:
        """The :class:`JobOptions` fields of this model (to build another model from)."""
        return {name: getattr(self, name) for name in JobOptions.model_fields}


class JobSpec(JobOptions):
    """One job (docs/design.md §6c).

    Exactly one way of naming the scenario must be given: ``scenario`` (a built-in
    name, a YAML path, or an embedded scenario mapping) or ``scenario_id`` (a scenario
    stored through the REST API). A resolved spec — what the catalogue stores — has
    ``scenario`` as a :class:`ScenarioSpec`, and may keep ``scenario_id`` alongside
    for provenance.
    """

    scenario: ScenarioSpec | str | None = Field(
        default=None,
        description="Built-in scenario name, scenario YAML path (CLI), or the scenario "
        "itself (resolved specs).",
    )
    scenario_id: str | None = Field(
        default=None,
        min_length=1,
        max_length=64,
        description="Id of a scenario stored with POST /v1/scenarios (API).",
    )
    scenario_ref: str | None = Field(
        default=None,
        max_length=4096,
        description="What the submitter named the scenario by (set when resolving).",
    )

    @field_validator("scenario", mode="before")
    @classmethod
    def _non_empty_name(cls, value: Any) -> Any:
        if isinstance(value, str) and not value.strip():
            raise ValueError("scenario must be a built-in name or a YAML path, not empty")
        return value

    @model_validator(mode="after")
    def _one_scenario(self) -> Self:
        if self.scenario is None and self.scenario_id is None:
            raise ValueError(
                "give the scenario: 'scenario: <built-in name or YAML path>' (CLI) or "
                "'scenario_id: <id>' (REST API)"
            )
        if isinstance(self.scenario, str) and self.scenario_id is not None:
            raise ValueError("give either 'scenario' or 'scenario_id', not both")
        return self

    @property
    def is_resolved(self) -> bool:
        """Whether the scenario is embedded (what the catalogue stores)."""
        return isinstance(self.scenario, ScenarioSpec)

    @property
    def scenario_spec(self) -> ScenarioSpec:
        """The embedded scenario with the job's DR overrides applied.

        Raises:
            ValueError: The spec is not resolved (the scenario is only a name or id).
        """
        if not isinstance(self.scenario, ScenarioSpec):
            raise ValueError(
                "this job spec names its scenario but does not embed it; resolve it first "
                "(placeit.workers.jobs.resolve_job_spec)"
            )
        if not self.dr.trials:  # None: the scenario's; 0: no DR at all
            return self.scenario
        dr = self.scenario.dr.model_copy(update={"trials": self.dr.trials})
        return self.scenario.model_copy(update={"dr": dr})

    @property
    def scenario_name(self) -> str:
        """A display name: the embedded scenario's name, else the reference given."""
        if isinstance(self.scenario, ScenarioSpec):
            return self.scenario.name
        return str(self.scenario or self.scenario_id)

    def to_catalogue(self) -> dict[str, Any]:
        """The JSON object stored as the job's spec (requires a resolved spec).

        Raises:
            ValueError: The spec is not resolved.
        """
        if not self.is_resolved:
            raise ValueError("only resolved job specs (scenario embedded) are stored")
        return self.model_dump(mode="json")


class ExperimentSpec(JobSettings):
    """A batch experiment: the grid scenarios × methods × seeds × budgets.

    Every other field is a :class:`JobSettings` field, shared by every job of the grid.

    Example::

        name: tabletop-sweep
        scenarios: [mug-on-table, banana-on-table]
        methods: [cma_mae, me_rand]
        seeds: [0, 1, 2]
        budgets: [20000]
        dr: {trials: 10}
        qdgp: true              # optional: grasp–place pairs for every job
        search: {alpha: 0.01}
        concurrency: 4          # optional: jobs run at once (default: from the cluster)
    """

    name: str = Field(
        min_length=1,
        max_length=200,
        pattern=r"^[A-Za-z0-9][A-Za-z0-9_.\-]*$",
        description="Experiment name; re-running the same experiment reuses its jobs.",
    )
    scenarios: tuple[str, ...] = Field(min_length=1, description="Built-in names or YAML paths.")
    methods: tuple[MethodName, ...] = Field(min_length=1)
    seeds: tuple[JsonInt, ...] = Field(default=(0,), min_length=1)
    budgets: tuple[JsonInt, ...] = Field(min_length=1)
    concurrency: JsonInt | None = Field(
        default=None, ge=1, le=1024, description="Jobs run at once; default from the cluster."
    )

    @field_validator("seeds")
    @classmethod
    def _seeds_in_range(cls, value: tuple[int, ...]) -> tuple[int, ...]:
        bad = [s for s in value if not 0 <= s <= MAX_SEED]
        if bad:
            raise ValueError(f"seeds must be in 0..{MAX_SEED}; got {bad}")
        return value

    @field_validator("budgets")
    @classmethod
    def _budgets_in_range(cls, value: tuple[int, ...]) -> tuple[int, ...]:
        bad = [b for b in value if not 1 <= b <= MAX_BUDGET]
        if bad:
            raise ValueError(f"budgets must be in 1..{MAX_BUDGET}; got {bad}")
        return value

    @property
    def size(self) -> int:
        """How many jobs the grid holds."""
        return len(self.scenarios) * len(self.methods) * len(self.seeds) * len(self.budgets)

    def job_specs(self) -> list[JobSpec]:
        """The grid as unresolved job specs, in scenario, method, seed, budget order."""
        shared = {name: getattr(self, name) for name in JobSettings.model_fields}
        return [
            JobSpec(scenario=scenario, method=method, budget=budget, seed=seed, **shared)
            for scenario, method, seed, budget in itertools.product(
                self.scenarios, self.methods, self.seeds, self.budgets
            )
        ]
