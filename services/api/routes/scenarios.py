"""``/v1/scenarios``: create and read scenarios; list the built-in ones."""

from __future__ import annotations

from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, Body, Path
from pydantic import ValidationError
from starlette.concurrency import run_in_threadpool

from placeit.api.context import ApiContext
from placeit.api.deps import Ctx, JsonBody, Owner
from placeit.api.errors import ApiError, mesh_not_found, responses
from placeit.api.paging import Paging
from placeit.api.views import scenario_public
from placeit.catalog import MeshNotFound
from placeit.schemas.api import (
    BuiltinScenarioList,
    BuiltinScenarioPublic,
    ScenarioCreate,
    ScenarioList,
    ScenarioPublic,
)
from placeit.schemas.scenario import ScenarioSpec

router = APIRouter(prefix="/v1/scenarios", tags=["scenarios"])

_EXAMPLES = {
    "uploaded-on-builtin": {
        "summary": "An uploaded object on the built-in table",
        "value": {
            "name": "apple-on-table",
            "object": {
                "mesh_id": "9f2c4e1b7a3d5f60818293a4b5c6d7e8f90112233445566778899aabbccddeef",
                "scale": 1.0,
                "mass": 0.1,
                "friction": [1.0, 0.01, 0.001],
            },
            "support": {"builtin": "table", "scale": 1.0},
        },
    },
    "builtin-only": {
        "summary": "Built-in meshes only",
        "value": {
            "name": "mug-on-plate",
            "object": {"builtin": "mug"},
            "support": {"builtin": "plate"},
        },
    },
}


def _builtin_extents(name: str) -> tuple[float, float, float]:
    from placeit.engine.library import load_builtin

    mesh = load_builtin(name).mesh  # load_builtin caches the parsed mesh
    return tuple(float(e) for e in mesh.extents)  # type: ignore[return-value]


def _check_extents(extents: np.ndarray, role: str) -> None:
    """Refuses a scale that makes a body implausibly large or degenerate."""
    from placeit.engine.meshes import MAX_EXTENT_M, MIN_EXTENT_M, MIN_THICKNESS_M

    size = np.sort(extents)
    if size[-1] > MAX_EXTENT_M:
        raise ApiError(
            422,
            "mesh_out_of_scale",
            f"{role} is {size[-1]:.3g} m across at this scale (limit {MAX_EXTENT_M} m); if the "
            "mesh is in millimetres, use scale 0.001",
            field=f"{role}.scale",
        )
    if size[0] < MIN_THICKNESS_M or size[1] < MIN_EXTENT_M:
        raise ApiError(
            422,
            "mesh_degenerate",
            f"{role} would be {np.round(size, 6).tolist()} m at this scale: too small to "
            "simulate; use a larger scale",
            field=f"{role}.scale",
        )


def _mesh_ref(ctx: ApiContext, owner: str, role: str, body: Any) -> dict[str, Any]:
    """Checks that a body's mesh exists for this owner; returns its ``MeshRef`` dict."""
    from placeit.engine.library import builtin_mesh_names

    if body.mesh_id is not None:
        try:
            mesh = ctx.repo.get_mesh(body.mesh_id, owner)
        except MeshNotFound:
            raise mesh_not_found(body.mesh_id, f"{role}.mesh_id") from None
        report = mesh.report
        extents = np.asarray(report.get("extents") or [], dtype=float)
        upload_scale = float(report.get("scale") or 1.0)
        if extents.shape == (3,) and upload_scale > 0:
            _check_extents(extents / upload_scale * body.scale, role)
        return {"mesh_id": body.mesh_id, **({"repair": True} if body.repair else {})}
    names = builtin_mesh_names()
    if body.builtin not in names:
        raise ApiError(
            422,
            "unknown_builtin",
            f"unknown built-in mesh {body.builtin!r}; use one of {', '.join(names)}",
            field=f"{role}.builtin",
        )
    _check_extents(np.asarray(_builtin_extents(body.builtin)) * body.scale, role)
    return {"builtin": body.builtin, **({"repair": True} if body.repair else {})}


def build_scenario(ctx: ApiContext, owner: str, body: ScenarioCreate) -> ScenarioSpec:
    """Turns a request into a full :class:`ScenarioSpec` (checking meshes and scales).

    Raises:
        ApiError: 404 for a mesh this key did not upload, 422 for an invalid scenario.
    """
    obj = body.object
    sup = body.support
    if obj.mesh_id is not None and obj.mass is None:
        raise ApiError(
            422,
            "missing_field",
            "an uploaded object needs its mass in kg ('object.mass')",
            field="object.mass",
        )
    data: dict[str, Any] = {
        "name": body.name,
        "description": body.description,
        "object": {
            "mesh": _mesh_ref(ctx, owner, "object", obj),
            "scale": obj.scale,
            "mass": obj.mass,
            "friction": obj.friction,
        },
        "support": {
            "mesh": _mesh_ref(ctx, owner, "support", sup),
            "scale": sup.scale,
            "friction": sup.friction,
        },
    }
    if sup.pose is not None:
        data["support"]["pose"] = sup.pose
    for key in ("sim", "dr", "release_height", "measure_resolution"):
        value = getattr(body, key)
        if value is not None:
            data[key] = value
    try:
        return ScenarioSpec.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        field = ".".join(str(p) for p in err.get("loc", ()) if p != "mesh") or None
        raise ApiError(422, "validation_error", f"{field}: {err['msg']}", field=field) from None


def _create(ctx: ApiContext, owner: str, body: ScenarioCreate) -> ScenarioPublic:
    spec = build_scenario(ctx, owner, body)
    stored = ctx.repo.add_scenario(spec.name, spec.model_dump(mode="json"), owner=owner)
    return scenario_public(stored)


@router.post(
    "",
    status_code=201,
    summary="Create a scenario",
    description=(
        "An object and a support, each an uploaded `mesh_id` (yours) or a `builtin` mesh, "
        "with scale, mass and friction. Server file paths cannot be given. The scale is "
        "checked against the mesh's size (at most 5 m across)."
    ),
    responses=responses(400, 401, 404, 415, 422),
    dependencies=[JsonBody],
)
async def create_scenario(
    ctx: Ctx,
    owner: Owner,
    body: Annotated[ScenarioCreate, Body(openapi_examples=_EXAMPLES)],
) -> ScenarioPublic:
    """Stores a scenario for this API key."""
    return await ctx.db(_create, ctx, owner, body)


def _builtins() -> BuiltinScenarioList:
    from placeit.engine.library import builtin_mesh_names
    from placeit.engine.scenarios import builtin_scenario, builtin_scenario_names, scenario_kind

    items = []
    for name in builtin_scenario_names():
        spec = builtin_scenario(name)
        items.append(
            BuiltinScenarioPublic(
                name=name,
                kind=scenario_kind(name),
                description=spec.description,
                object=spec.object.mesh.describe(),
                support=spec.support.mesh.describe(),
                spec=spec.model_dump(mode="json"),
            )
        )
    return BuiltinScenarioList(items=items, meshes=builtin_mesh_names())


@router.get(
    "/builtin",
    summary="List the built-in scenarios",
    description="The built-in scenarios (usable as `scenario` in POST /v1/jobs) and the "
    "built-in mesh names (usable as `builtin` in POST /v1/scenarios).",
    responses=responses(401),
)
async def list_builtin(owner: Owner) -> BuiltinScenarioList:
    """The built-in scenario library."""
    return await run_in_threadpool(_builtins)


@router.get(
    "",
    summary="List your scenarios",
    description="Scenarios created with this API key, newest first.",
    responses=responses(401, 422),
)
async def list_scenarios(ctx: Ctx, owner: Owner, paging: Paging) -> ScenarioList:
    """This key's scenarios."""
    page = await paging.read(ctx, ctx.repo.list_scenarios, owner)
    return page.answer(ScenarioList, [scenario_public(s) for s in page.rows])


@router.get(
    "/{scenario_id}",
    summary="Get a scenario",
    description="404 unless this API key created it.",
    responses=responses(401, 404, 422),
)
async def get_scenario(
    ctx: Ctx,
    owner: Owner,
    scenario_id: Annotated[str, Path(max_length=64, description="The scenario id.")],
) -> ScenarioPublic:
    """One of this key's scenarios."""
    scenario = await ctx.db(ctx.repo.get_scenario, scenario_id, owner)
    return scenario_public(scenario)
