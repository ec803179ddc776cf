"""REST API contracts (docs/design.md §6c): request (``*Create``) and response (``*Public``) models.

Request models are strict at every depth: an unknown field is a 422 naming it
(``extra="forbid"``), and a number, boolean or float field takes only a JSON number,
boolean or finite number (:mod:`placeit.schemas.numbers`; ``"100"``, ``1`` for
``true`` and ``Infinity`` are refused, never converted). They accept only what a
client may choose: a mesh is named by the id of a mesh the caller uploaded or by a
built-in name — never by a server file path (:mod:`placeit.schemas.references`): a
scenario's bodies by ``mesh_id`` or ``builtin``, a QDGP hand's meshes
(:class:`~placeit.schemas.grasping.HandRequest`) by ``mesh_id:<id>`` or a built-in
hand mesh. A job names its scenario by ``scenario_id`` or a built-in scenario name.
Response models never carry server paths or other tenants' data. Every model has an
example for the OpenAPI page.
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, model_validator

from placeit.schemas.jobs import MAX_BUDGET, JobOptions, QdgpRequestChoice
from placeit.schemas.numbers import JsonBool, JsonFloat, JsonInt
from placeit.schemas.references import SHA256_PATTERN, MeshReference
from placeit.schemas.scenario import DRParams, Friction, Pose, SimParams

__all__ = [
    "BuiltinScenarioList",
    "BuiltinScenarioPublic",
    "ColumnPublic",
    "DatasetCounts",
    "DatasetDetail",
    "DatasetFilePublic",
    "DatasetList",
    "DatasetPublic",
    "ErrorBody",
    "ErrorResponse",
    "FieldError",
    "Health",
    "JobCreate",
    "JobList",
    "JobPublic",
    "JobStatusName",
    "MeshPublic",
    "MeshReportPublic",
    "ObjectCreate",
    "Readiness",
    "ReadinessCheck",
    "ScenarioCreate",
    "ScenarioList",
    "ScenarioPublic",
    "SupportCreate",
]

ID_PATTERN = r"^[0-9a-f]{32}$"
NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.\-]*$"

JobStatusName = Literal["queued", "running", "succeeded", "failed", "cancelled"]
"""The statuses of a job (docs/design.md §6c)."""

_EXAMPLE_MESH_ID = "9f2c4e1b7a3d5f60818293a4b5c6d7e8f90112233445566778899aabbccddeef"
_EXAMPLE_JOB_ID = "3b5e0c1f2a4d4e6f8a9b0c1d2e3f4a5b"
_EXAMPLE_DATASET_ID = "7c1d2e3f4a5b4c6d8e9f0a1b2c3d4e5f"
_EXAMPLE_SCENARIO_ID = "a1b2c3d4e5f64a7b8c9d0e1f2a3b4c5d"
_EXAMPLE_TIME = "2030-01-01T12:00:00Z"


class _Strict(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class _Public(BaseModel):
    model_config = ConfigDict(frozen=True)


# ----------------------------------------------------------------------- errors


class FieldError(_Public):
    """One problem of a request."""

    code: str = Field(description="Stable code, e.g. `unknown_field`, `missing_field`.")
    field: str | None = Field(default=None, description="Dotted path of the field.")
    location: str | None = Field(default=None, description="`body`, `query`, `path` or `header`.")
    message: str


class ErrorBody(_Public):
    """An error: a stable code, a message a person can act on, and the field."""

    code: str = Field(description="Stable machine-readable code, e.g. `job_not_found`.")
    message: str = Field(description="What went wrong and how to fix it.")
    field: str | None = Field(default=None, description="The offending field, if any.")
    details: list[FieldError] | None = Field(
        default=None, description="Every problem, for validation errors."
    )


class ErrorResponse(_Public):
    """The envelope of every error response (docs/design.md §6c)."""

    model_config = ConfigDict(
        frozen=True,
        json_schema_extra={
            "examples": [
                {
                    "error": {
                        "code": "validation_error",
                        "message": "budget: Input should be less than or equal to 1000000",
                        "field": "budget",
                    }
                }
            ]
        },
    )

    error: ErrorBody


# ----------------------------------------------------------------------- health


class Health(_Public):
    """Liveness: the process answers."""

    model_config = ConfigDict(frozen=True, json_schema_extra={"examples": [{"status": "ok"}]})

    status: Literal["ok"] = "ok"


class ReadinessCheck(_Public):
    """One dependency's state."""

    ok: bool
    detail: str = ""


class Readiness(_Public):
    """Readiness: the database (and Ray, when configured) is reachable."""

    model_config = ConfigDict(
        frozen=True,
        json_schema_extra={
            "examples": [
                {
                    "status": "ready",
                    "checks": {
                        "database": {"ok": True, "detail": "sqlite"},
                        "ray": {"ok": True, "detail": "not configured"},
                    },
                }
            ]
        },
    )

    status: Literal["ready", "not_ready"]
    checks: dict[str, ReadinessCheck]


# ----------------------------------------------------------------------- meshes


class MeshReportPublic(_Public):
    """What validation found about an uploaded mesh (lengths in m, volume in m³)."""

    sha256: str
    vertices: int
    faces: int
    watertight: bool
    volume: float | None = Field(description="Enclosed volume (m³) when watertight, else null.")
    bounds: list[list[float]] = Field(description="[[xmin, ymin, zmin], [xmax, ymax, zmax]] (m).")
    extents: list[float] = Field(description="Size along x, y, z (m), after `scale`.")
    warnings: list[str] = Field(default_factory=list)
    scale: float = Field(default=1.0, description="The scale the report was computed at.")


class MeshPublic(_Public):
    """An uploaded mesh, as the key that uploaded it sees it.

    Its id is this key's own (64 random hex characters, not derived from the bytes);
    ``report.sha256`` is the bytes' hash.
    """

    model_config = ConfigDict(
        frozen=True,
        json_schema_extra={
            "examples": [
                {
                    "id": _EXAMPLE_MESH_ID,
                    "filename": "apple.obj",
                    "format": "obj",
                    "bytes": 48213,
                    "created_at": _EXAMPLE_TIME,
                    "report": {
                        "sha256": _EXAMPLE_MESH_ID,
                        "vertices": 1024,
                        "faces": 2044,
                        "watertight": True,
                        "volume": 0.00021,
                        "bounds": [[-0.04, -0.04, -0.04], [0.04, 0.04, 0.045]],
                        "extents": [0.08, 0.08, 0.085],
                        "warnings": [],
                        "scale": 1.0,
                    },
                }
            ]
        },
    )

    id: str = Field(
        pattern=SHA256_PATTERN,
        description="This key's id of the upload (64 hex characters; not the bytes' sha256).",
    )
    filename: str = Field(description="The name it was uploaded with (display only).")
    format: str = Field(description="File type: obj, stl, ply, off, glb or gltf.")
    bytes: int
    created_at: datetime
    report: MeshReportPublic


# -------------------------------------------------------------------- scenarios


_UploadedMeshId = Annotated[str, MeshReference(accepts_paths=False)]
_BuiltinMeshName = Annotated[str, MeshReference(accepts_paths=False)]


class _BodyRefCreate(_Strict):
    mesh_id: _UploadedMeshId | None = Field(
        default=None,
        pattern=SHA256_PATTERN,
        description="Id of a mesh uploaded with POST /v1/meshes.",
    )
    builtin: _BuiltinMeshName | None = Field(
        default=None,
        min_length=1,
        max_length=64,
        pattern=NAME_PATTERN,
        description="Name of a built-in mesh (see GET /v1/scenarios/builtin).",
    )
    scale: JsonFloat = Field(default=1.0, gt=0.0, le=100.0, description="Uniform scale factor.")
    repair: JsonBool = Field(
        default=False,
        description="Repair the mesh before use (fill holes, fix winding and normals, merge "
        "vertices): for an uploaded mesh that is not watertight.",
    )

    @model_validator(mode="after")
    def _one_source(self) -> Self:
        given = [k for k in ("mesh_id", "builtin") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(
                "give exactly one of 'mesh_id' (an uploaded mesh) or 'builtin' (a built-in "
                f"mesh name); got {given or 'neither'}"
            )
        return self


class ObjectCreate(_BodyRefCreate):
    """The object that is placed: an uploaded or built-in mesh with its physics."""

    mass: JsonFloat | None = Field(
        default=None,
        gt=0.0,
        le=1000.0,
        description="Mass (kg). Required for an uploaded mesh; a built-in has its own.",
    )
    friction: Friction | None = Field(
        default=None,
        description="[lateral, spinning, rolling] or an object; default 1, 0.01, 0.001.",
    )


class SupportCreate(_BodyRefCreate):
    """The static support: an uploaded or built-in mesh."""

    friction: Friction | None = Field(
        default=None,
        description="[lateral, spinning, rolling] or an object; default: the built-in's, "
        "else 1, 0.01, 0.001.",
    )
    pose: Pose | None = Field(
        default=None, description="Pose of the support frame in the world (default identity)."
    )


class ScenarioCreate(_Strict):
    """A scenario: which object goes on which support (docs/design.md §6b/§6c)."""

    model_config = ConfigDict(
        frozen=True,
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "name": "apple-on-table",
                    "object": {
                        "mesh_id": _EXAMPLE_MESH_ID,
                        "scale": 1.0,
                        "mass": 0.1,
                        "friction": [1.0, 0.01, 0.001],
                    },
                    "support": {"builtin": "table", "scale": 1.0},
                }
            ]
        },
    )

    name: str = Field(min_length=1, max_length=200, pattern=NAME_PATTERN)
    description: str = Field(default="", max_length=2000)
    object: ObjectCreate
    support: SupportCreate
    sim: SimParams | None = Field(default=None, description="Simulation overrides.")
    dr: DRParams | None = Field(default=None, description="Domain-randomisation overrides.")
    release_height: JsonFloat | None = Field(default=None, ge=0.0, le=20.0)
    measure_resolution: tuple[JsonInt, JsonInt, JsonInt, JsonInt, JsonInt, JsonInt] | None = Field(
        default=None,
        description="Cells per measure dimension; at most 100 000 cells in all through the API.",
    )

    @model_validator(mode="after")
    def _bounded_resolution(self) -> Self:
        if self.measure_resolution is not None:
            total = 1
            for n in self.measure_resolution:
                if not 1 <= n <= 100:
                    raise ValueError("measure_resolution: each entry must be in 1..100")
                total *= n
            if total > 100_000:
                raise ValueError(
                    f"measure_resolution has {total} cells; at most 100000 through the API"
                )
        return self


class ScenarioPublic(_Public):
    """A stored scenario: its id and the full scenario it resolves to."""

    model_config = ConfigDict(
        frozen=True,
        json_schema_extra={
            "examples": [
                {
                    "id": _EXAMPLE_SCENARIO_ID,
                    "name": "apple-on-table",
                    "created_at": _EXAMPLE_TIME,
                    "spec": {
                        "name": "apple-on-table",
                        "object": {"mesh": {"mesh_id": _EXAMPLE_MESH_ID}, "mass": 0.1},
                        "support": {"mesh": {"builtin": "table"}},
                    },
                }
            ]
        },
    )

    id: str
    name: str
    created_at: datetime
    spec: dict[str, Any] = Field(description="The scenario (ScenarioSpec) with all defaults.")


class ScenarioList(_Public):
    """A page of scenarios, newest first."""

    model_config = ConfigDict(
        frozen=True,
        json_schema_extra={
            "examples": [
                {
                    "items": [
                        {
                            "id": _EXAMPLE_SCENARIO_ID,
                            "name": "apple-on-table",
                            "created_at": _EXAMPLE_TIME,
                            "spec": {"name": "apple-on-table"},
                        }
                    ],
                    "limit": 50,
                    "offset": 0,
                    "next_offset": None,
                }
            ]
        },
    )

    items: list[ScenarioPublic]
    limit: int
    offset: int
    next_offset: int | None = Field(description="Offset of the next page, or null at the end.")


class BuiltinScenarioPublic(_Public):
    """A built-in scenario."""

    name: str
    kind: str = Field(description="table-top, stacking, insertion or hanging.")
    description: str
    object: str
    support: str
    spec: dict[str, Any]


class BuiltinScenarioList(_Public):
    """The built-in scenarios and meshes."""

    model_config = ConfigDict(
        frozen=True,
        json_schema_extra={
            "examples": [
                {
                    "items": [
                        {
                            "name": "mug-on-table",
                            "kind": "table-top",
                            "description": "The YCB mug on a table.",
                            "object": "builtin:mug",
                            "support": "builtin:table",
                            "spec": {"name": "mug-on-table"},
                        }
                    ],
                    "meshes": ["mug", "table"],
                }
            ]
        },
    )

    items: list[BuiltinScenarioPublic]
    meshes: list[str] = Field(description="Built-in mesh names usable as `builtin`.")


# ------------------------------------------------------------------------- jobs


class JobCreate(JobOptions):
    """A job (docs/design.md §6c): every job's options, the scenario by id or built-in name.

    The fields are :class:`~placeit.schemas.jobs.JobOptions`, with ``qdgp`` a
    :class:`~placeit.schemas.grasping.QdgpRequest` (no hand mesh is a file path; the
    route checks that each uploaded one is the caller's); the scenario is named by
    ``scenario_id`` or a built-in name, never a server path. The budget's upper limit
    is the server's (``PLACEIT_MAX_BUDGET``, at most
    :data:`~placeit.schemas.jobs.MAX_BUDGET`), checked by the route with one message.
    """

    model_config = ConfigDict(
        frozen=True,
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "scenario_id": _EXAMPLE_SCENARIO_ID,
                    "method": "cma_mae",
                    "budget": 20000,
                    "seed": 0,
                    "dr": {"trials": 10},
                    "qdgp": False,
                }
            ]
        },
    )

    scenario_id: str | None = Field(
        default=None,
        min_length=1,
        max_length=64,
        description="Id of a scenario created with POST /v1/scenarios.",
    )
    scenario: str | None = Field(
        default=None,
        min_length=1,
        max_length=200,
        description="Alternatively, a built-in scenario's name (GET /v1/scenarios/builtin).",
    )
    qdgp: QdgpRequestChoice = Field(
        default=None,
        description="Grasp–place pairs (QDGP): false (default), true (all defaults), or "
        "QDGP options; a hand's meshes are uploaded mesh ids or built-in hand meshes.",
    )
    budget: JsonInt = Field(
        ge=1,
        description="Evaluations (every status costs one), at most this server's limit "
        f"(PLACEIT_MAX_BUDGET: default 1 000 000, never above {MAX_BUDGET}).",
    )

    @model_validator(mode="after")
    def _one_scenario(self) -> Self:
        if (self.scenario_id is None) == (self.scenario is None):
            raise ValueError(
                "give exactly one of 'scenario_id' (from POST /v1/scenarios) or 'scenario' "
                "(a built-in scenario name)"
            )
        return self


class JobPublic(_Public):
    """A job: its status and progress (docs/design.md §6c)."""

    model_config = ConfigDict(
        frozen=True,
        json_schema_extra={
            "examples": [
                {
                    "id": _EXAMPLE_JOB_ID,
                    "status": "running",
                    "evaluations": 8500,
                    "budget": 20000,
                    "dataset_id": None,
                    "scenario": "apple-on-table",
                    "scenario_id": _EXAMPLE_SCENARIO_ID,
                    "method": "cma_mae",
                    "seed": 0,
                    "coverage": 0.031,
                    "eta_seconds": 41.5,
                    "stage": "search",
                    "last_error": None,
                    "cancel_requested": False,
                    "attempts": 1,
                    "max_attempts": 3,
                    "created_at": _EXAMPLE_TIME,
                    "started_at": _EXAMPLE_TIME,
                    "finished_at": None,
                    "updated_at": _EXAMPLE_TIME,
                }
            ]
        },
    )

    id: str
    status: JobStatusName
    evaluations: int = Field(description="Evaluations done so far.")
    budget: int
    dataset_id: str | None = Field(description="The dataset, once succeeded.")
    scenario: str | None = Field(default=None, description="Scenario name.")
    scenario_id: str | None = None
    method: str | None = None
    seed: int | None = None
    coverage: float | None = Field(
        default=None, description="Share of measurement cells holding a success, so far."
    )
    eta_seconds: float | None = Field(
        default=None, description="Estimated seconds until the search finishes (running jobs)."
    )
    stage: str | None = Field(default=None, description="Worker stage: search, dr, done…")
    last_error: str | None = None
    cancel_requested: bool = False
    attempts: int
    max_attempts: int
    created_at: datetime
    started_at: datetime | None = None
    finished_at: datetime | None = None
    updated_at: datetime


class JobList(_Public):
    """A page of jobs, newest first."""

    model_config = ConfigDict(
        frozen=True,
        json_schema_extra={
            "examples": [
                {
                    "items": [
                        {
                            "id": _EXAMPLE_JOB_ID,
                            "status": "succeeded",
                            "evaluations": 20000,
                            "budget": 20000,
                            "dataset_id": _EXAMPLE_DATASET_ID,
                            "scenario": "apple-on-table",
                            "method": "cma_mae",
                            "seed": 0,
                            "coverage": 0.074,
                            "attempts": 1,
                            "max_attempts": 3,
                            "created_at": _EXAMPLE_TIME,
                            "updated_at": _EXAMPLE_TIME,
                        }
                    ],
                    "limit": 50,
                    "offset": 0,
                    "next_offset": None,
                }
            ]
        },
    )

    items: list[JobPublic]
    limit: int
    offset: int
    next_offset: int | None = Field(description="Offset of the next page, or null at the end.")


# --------------------------------------------------------------------- datasets


class DatasetFilePublic(_Public):
    """One file of a dataset."""

    name: str
    rows: int
    bytes: int
    sha256: str
    url: str = Field(description="Where to download it (relative to the API root).")


class DatasetPublic(_Public):
    """A dataset (one per succeeded job)."""

    model_config = ConfigDict(
        frozen=True,
        json_schema_extra={
            "examples": [
                {
                    "id": _EXAMPLE_DATASET_ID,
                    "job_id": _EXAMPLE_JOB_ID,
                    "created_at": _EXAMPLE_TIME,
                    "scenario": "apple-on-table",
                    "method": "cma_mae",
                    "seed": 0,
                    "files": [
                        {
                            "name": "placements.parquet",
                            "rows": 412,
                            "bytes": 80211,
                            "sha256": "0" * 64,
                            "url": f"/v1/datasets/{_EXAMPLE_DATASET_ID}/files/placements.parquet",
                        }
                    ],
                    "bundle_url": f"/v1/datasets/{_EXAMPLE_DATASET_ID}/bundle.zip",
                }
            ]
        },
    )

    id: str
    job_id: str
    created_at: datetime
    scenario: str | None = None
    method: str | None = None
    seed: int | None = None
    files: list[DatasetFilePublic]
    bundle_url: str


class ColumnPublic(_Public):
    """A column of a dataset file."""

    name: str
    type: str
    nullable: bool
    doc: str = ""


class DatasetCounts(_Public):
    """Row counts of a dataset."""

    rows: dict[str, int] = Field(description="Rows per file.")
    placements: int | None = None
    robust: int | None = Field(default=None, description="Placements with robust = true.")
    statuses: dict[str, int] | None = Field(
        default=None, description="Evaluations per status (success, unstable, …)."
    )
    valid_pairs: int | None = Field(
        default=None,
        description="QDGP: valid grasp–place pairs (grasp_place_pairs.parquet rows with "
        "valid = true); null when QDGP did not run.",
    )


class DatasetDetail(DatasetPublic):
    """A dataset with its schema and counts."""

    model_config = ConfigDict(
        frozen=True,
        populate_by_name=True,
        json_schema_extra={
            "examples": [
                {
                    "id": _EXAMPLE_DATASET_ID,
                    "job_id": _EXAMPLE_JOB_ID,
                    "created_at": _EXAMPLE_TIME,
                    "scenario": "apple-on-table",
                    "method": "cma_mae",
                    "seed": 0,
                    "files": [],
                    "bundle_url": f"/v1/datasets/{_EXAMPLE_DATASET_ID}/bundle.zip",
                    "schema": {
                        "placements.parquet": [
                            {"name": "pos_x", "type": "double", "nullable": False, "doc": "m"}
                        ]
                    },
                    "counts": {
                        "rows": {"placements.parquet": 412, "evaluations.parquet": 20000},
                        "placements": 412,
                        "robust": 301,
                        "statuses": {"success": 5120, "fell": 9000, "overlap": 5880},
                    },
                    "summary": {"coverage": 0.074},
                    "parameters": {"method": "cma_mae", "seed": 0},
                }
            ]
        },
    )

    table_schema: dict[str, list[ColumnPublic]] = Field(
        alias="schema", description="Columns of each Parquet file."
    )
    counts: DatasetCounts
    summary: dict[str, Any] = Field(
        default_factory=dict, description="What the worker reported (coverage, timings…)."
    )
    parameters: dict[str, Any] = Field(
        default_factory=dict, description="The Parquet `placeit` metadata (scenario, search…)."
    )


class DatasetList(_Public):
    """A page of datasets, newest first."""

    model_config = ConfigDict(
        frozen=True,
        json_schema_extra={
            "examples": [
                {
                    "items": [
                        {
                            "id": _EXAMPLE_DATASET_ID,
                            "job_id": _EXAMPLE_JOB_ID,
                            "created_at": _EXAMPLE_TIME,
                            "scenario": "apple-on-table",
                            "method": "cma_mae",
                            "seed": 0,
                            "files": [],
                            "bundle_url": f"/v1/datasets/{_EXAMPLE_DATASET_ID}/bundle.zip",
                        }
                    ],
                    "limit": 50,
                    "offset": 0,
                    "next_offset": None,
                }
            ]
        },
    )

    items: list[DatasetPublic]
    limit: int
    offset: int
    next_offset: int | None
