"""``/v1/jobs``: submit (idempotent), list, follow (JSON and server-sent events), cancel.

``POST /v1/jobs`` only writes the job to the catalogue queue — committed before the
202 is sent — and a worker (``placeit worker``) runs it. The stored spec embeds the
resolved scenario, so the job does not depend on the scenario row afterwards.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import AsyncIterator
from typing import Annotated

import anyio
from fastapi import APIRouter, Body, Depends, Header, Path, Query, Request, Response
from fastapi.responses import StreamingResponse
from fastapi.security import HTTPAuthorizationCredentials
from pydantic import ValidationError

from placeit.api.context import ApiContext
from placeit.api.deps import Ctx, JsonBody, Owner, bearer_scheme
from placeit.api.errors import ApiError, mesh_not_found, responses, scenario_not_found
from placeit.api.paging import Paging
from placeit.api.views import job_public
from placeit.catalog import InvalidApiKey, Job, JobStatus, MeshNotFound, ScenarioNotFound
from placeit.schemas.api import JobCreate, JobList, JobPublic, JobStatusName
from placeit.schemas.jobs import JobSpec
from placeit.schemas.limits import evaluations_asked
from placeit.schemas.scenario import ScenarioSpec
from placeit.workers.jobs import submit_job

logger = logging.getLogger(__name__)

router = APIRouter(prefix="/v1/jobs", tags=["jobs"])

IDEMPOTENCY_PATTERN = r"^[\x21-\x7e]{1,255}$"

_EXAMPLES = {
    "stored-scenario": {
        "summary": "A scenario created with POST /v1/scenarios",
        "value": {
            "scenario_id": "a1b2c3d4e5f64a7b8c9d0e1f2a3b4c5d",
            "method": "cma_mae",
            "budget": 20000,
            "seed": 0,
            "dr": {"trials": 10},
        },
    },
    "builtin-small": {
        "summary": "A built-in scenario, a small random-sampling run",
        "value": {
            "scenario": "mug-on-table",
            "method": "rand_sample",
            "budget": 2000,
            "seed": 1,
            "search": {"batch_size": 200},
        },
    },
}


class EventStreamResponse(StreamingResponse):
    """A ``text/event-stream`` response."""

    media_type = "text/event-stream"


def _resolve(ctx: ApiContext, owner: str, body: JobCreate) -> JobSpec:
    """The resolved job spec (scenario embedded) of a request."""
    settings = ctx.settings
    grasp_budget = None if body.qdgp is None else body.qdgp.grasp_budget
    pick_budget = None if body.deploy is None else body.deploy.pick_budget
    asked = evaluations_asked(body.budget, grasp_budget, pick_budget)
    if asked > settings.max_budget:
        parts = [
            f"the {value} of {name}"
            for name, value in (
                ("qdgp.grasp_budget", grasp_budget),
                ("deploy.pick_budget", pick_budget),
            )
            if value is not None
        ]
        with_parts = f" (with {' and '.join(parts)})" if parts else ""
        raise ApiError(
            422,
            "budget_too_large",
            f"{asked} evaluations{with_parts} are above this server's limit of "
            f"{settings.max_budget}; split the work into several jobs",
            field="budget",
        )
    _check_uploaded_meshes(ctx, owner, body)
    if body.scenario_id is not None:
        try:
            stored = ctx.repo.get_scenario(body.scenario_id, owner)
        except ScenarioNotFound:
            raise scenario_not_found(body.scenario_id) from None
        scenario = ScenarioSpec.model_validate(stored.spec)
        ref = f"scenario_id:{stored.id}"
    else:
        from placeit.engine.scenarios import builtin_scenario, builtin_scenario_names

        name = str(body.scenario)
        if name not in builtin_scenario_names():
            raise ApiError(
                422,
                "unknown_scenario",
                f"unknown built-in scenario {name[:80]!r}; use one of "
                f"{', '.join(builtin_scenario_names())}, or a 'scenario_id'",
                field="scenario",
            )
        scenario = builtin_scenario(name)
        ref = name
    try:
        return JobSpec(
            scenario=scenario, scenario_id=body.scenario_id, scenario_ref=ref, **body.options()
        )
    except ValidationError as exc:
        err = exc.errors()[0]
        field = ".".join(str(p) for p in err.get("loc", ())) or None
        raise ApiError(422, "validation_error", f"{field}: {err['msg']}", field=field) from None


def _check_uploaded_meshes(ctx: ApiContext, owner: str, body: JobCreate) -> None:
    """Every mesh the job names by upload id (a QDGP hand's) was uploaded with this key.

    Raises:
        ApiError: 404 ``mesh_not_found`` naming the field, as for a scenario's mesh.
    """
    if body.qdgp is None:
        return
    for field, mesh_id in body.qdgp.uploaded_meshes().items():
        try:
            ctx.repo.get_mesh(mesh_id, owner)
        except MeshNotFound:
            raise mesh_not_found(mesh_id, f"qdgp.{field}") from None


def _submit(ctx: ApiContext, owner: str, body: JobCreate, key: str | None) -> Job:
    return submit_job(ctx.queue, _resolve(ctx, owner, body), owner=owner, idempotency_key=key)


@router.post(
    "",
    status_code=202,
    summary="Submit a job",
    description=(
        "Queues a search job (scenario, method, budget, seed, DR and QDGP options). The job "
        "is committed to the catalogue before the 202 is sent; a worker runs it. With an "
        "`Idempotency-Key` header a retried POST returns the same job (409 if the key was "
        "used for a different job)."
    ),
    responses=responses(400, 401, 404, 409, 415, 422),
    dependencies=[JsonBody],
)
async def submit(
    ctx: Ctx,
    owner: Owner,
    response: Response,
    body: Annotated[JobCreate, Body(openapi_examples=_EXAMPLES)],
    idempotency_key: Annotated[
        str | None,
        Header(
            alias="Idempotency-Key",
            pattern=IDEMPOTENCY_PATTERN,
            description="Any unique string (e.g. a UUID); a retry with the same key and "
            "body returns the same job.",
            openapi_examples={"uuid": {"value": "5f0c6a8e-3f4b-4d1a-9c2e-7b8a9d0e1f2a"}},
        ),
    ] = None,
) -> JobPublic:
    """Queues a job for this API key."""
    job = await ctx.db(_submit, ctx, owner, body, idempotency_key)
    response.headers["Location"] = f"/v1/jobs/{job.id}"
    return job_public(job)


@router.get(
    "",
    summary="List your jobs",
    description="This key's jobs, newest first, optionally with one status.",
    responses=responses(401, 422),
)
async def list_jobs(
    ctx: Ctx,
    owner: Owner,
    status: Annotated[
        JobStatusName | None, Query(description="Only jobs with this status.")
    ] = None,
    *,
    paging: Paging,
) -> JobList:
    """A page of this key's jobs."""
    page = await paging.read(ctx, ctx.queue.list_jobs, owner, status)
    return page.answer(JobList, [job_public(j) for j in page.rows])


JobId = Annotated[str, Path(max_length=64, description="The job id.")]


@router.get(
    "/{job_id}",
    summary="Get a job",
    description="Status, evaluations done / budget, coverage so far, ETA and the last error.",
    responses=responses(401, 404, 422),
)
async def get_job(ctx: Ctx, owner: Owner, job_id: JobId) -> JobPublic:
    """One of this key's jobs."""
    job = await ctx.db(ctx.queue.get, job_id, owner)
    return job_public(job)


@router.post(
    "/{job_id}/cancel",
    status_code=202,
    summary="Cancel a job",
    description=(
        "A queued job is cancelled at once; a running one stops at its worker's next "
        "heartbeat (`cancel_requested` is true until then). Cancelling a cancelled job "
        "answers 200; a job that already succeeded or failed answers 409."
    ),
    responses={200: {"model": JobPublic, "description": "Already cancelled."}}
    | responses(401, 404, 409, 422),
)
async def cancel(ctx: Ctx, owner: Owner, job_id: JobId, response: Response) -> JobPublic:
    """Requests that a job stop."""
    job = await ctx.db(ctx.queue.get, job_id, owner)
    if job.status == JobStatus.CANCELLED:
        response.status_code = 200
        return job_public(job)
    if job.status.is_terminal:
        raise ApiError(
            409,
            "job_finished",
            f"job {job_id} already {job.status.value}; there is nothing to cancel",
            field="job_id",
        )
    job = await ctx.db(ctx.queue.request_cancel, job_id, owner)
    return job_public(job)


def _event(kind: str, data: str, event_id: int | None = None) -> str:
    head = f"id: {event_id}\n" if event_id is not None else ""
    return f"{head}event: {kind}\ndata: {data}\n\n"


SHUTDOWN_EVENT = "shutdown"
"""The last event of every open stream when the server stops (data: id, reconnect)."""


async def _key_still_valid(ctx: ApiContext, key: str) -> bool:
    """Re-checks an open stream's API key against the catalogue (revoked: False).

    A key found revoked is also dropped from the key cache, so that no request is let
    in by a verification older than the revocation the stream just saw.
    """
    try:
        await ctx.db(ctx.repo.verify_api_key, key)
    except InvalidApiKey:
        ctx.keys.forget(key)
        return False
    return True


async def _events(
    ctx: ApiContext, request: Request, job_id: str, owner: str, key: str, first: Job
) -> AsyncIterator[str]:
    settings = ctx.settings
    started = time.monotonic()
    last_write = started
    # The key is checked again before its verification is older than the key cache's
    # lifetime (minus one poll), so a revoked key's stream is cut within
    # PLACEIT_AUTH_CACHE_SECONDS, as its requests are.
    recheck_after = max(settings.auth_cache_seconds - settings.sse_poll_interval_s, 0.0)
    verified_at = started
    seq = 0
    last_key: tuple[object, ...] | None = None
    job = first
    yield f"retry: {int(settings.sse_poll_interval_s * 4000)}\n\n"
    while True:
        key_state = (job.updated_at, job.status, job.evaluations)
        if key_state != last_key:
            seq += 1
            last_key = key_state
            last_write = time.monotonic()
            yield _event("progress", job_public(job).model_dump_json(), seq)
        if job.status.is_terminal:
            yield _event("end", json.dumps({"id": job.id, "status": job.status.value}), seq + 1)
            return
        now = time.monotonic()
        if now - started > settings.sse_max_seconds:
            yield _event("timeout", json.dumps({"id": job.id, "reconnect": True}))
            return
        if now - last_write > settings.sse_keepalive_s:
            last_write = now
            yield ": keep-alive\n\n"
        if ctx.stopping is not None:
            with anyio.move_on_after(settings.sse_poll_interval_s):
                await ctx.stopping.wait()
        else:
            await anyio.sleep(settings.sse_poll_interval_s)
        if ctx.shutting_down:
            yield _event(
                SHUTDOWN_EVENT,
                json.dumps({"id": job_id, "reconnect": True, "reason": "server shutting down"}),
            )
            return
        if await request.is_disconnected():
            return
        try:
            if time.monotonic() - verified_at >= recheck_after:
                if not await _key_still_valid(ctx, key):
                    yield _event(
                        "error",
                        json.dumps(
                            {
                                "id": job_id,
                                "code": "invalid_api_key",
                                "reconnect": False,
                                "message": "this API key was revoked; the stream is closed",
                            }
                        ),
                    )
                    return
                verified_at = time.monotonic()
            job = await ctx.db(ctx.queue.get, job_id, owner)
        except Exception as exc:  # the stream has started: say so, then let the client retry
            logger.warning(
                "event stream read failed",
                extra={"action": "sse_error", "job_id": job_id, "error": type(exc).__name__},
            )
            yield _event("error", json.dumps({"id": job_id, "reconnect": True}))
            return


@router.get(
    "/{job_id}/events",
    response_class=EventStreamResponse,
    summary="Follow a job (server-sent events)",
    description=(
        "A `text/event-stream` of the job: an `event: progress` with the job (the JSON of "
        "GET /v1/jobs/{id}) whenever it changes, then `event: end` when it reaches a final "
        "status, after which the stream closes. Idle streams get a keep-alive comment. A "
        "stream also ends with `event: timeout` after the server's maximum duration, "
        '`event: shutdown` when the server stops (data `{"id", "reconnect": true, '
        '"reason"}`), or `event: error` if the catalogue cannot be read (reconnect in '
        "these three cases: `reconnect` is true) or the API key was revoked (data has "
        '`"code": "invalid_api_key", "reconnect": false`).'
    ),
    responses={
        200: {
            "description": "The event stream.",
            "content": {
                "text/event-stream": {
                    "schema": {"type": "string"},
                    "example": 'id: 1\nevent: progress\ndata: {"id": "3b5e…", "status": '
                    '"running", "evaluations": 500, "budget": 20000}\n\n',
                }
            },
        }
    }
    | responses(401, 404, 422, json_route=False),
)
async def events(
    ctx: Ctx,
    owner: Owner,
    job_id: JobId,
    request: Request,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer_scheme)],
) -> EventStreamResponse:
    """Streams the job's progress until it finishes."""
    first = await ctx.db(ctx.queue.get, job_id, owner)
    key = credentials.credentials if credentials is not None else ""
    return EventStreamResponse(
        _events(ctx, request, job_id, owner, key, first),
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )
