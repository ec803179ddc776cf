"""The dashboard's HTML pages: login, jobs, a job, the new-job form, datasets, a dataset.

Every page reads through the REST API's own route functions (``list_jobs``,
``get_job``, ``get_dataset``…) with the caller's verified key id, so it shows exactly
what the API would answer that key: another key's job or dataset is the API's 404.
What changes while a job runs is pushed to the page by the job's event stream (the
API's generator, mirrored under ``/ui/api`` by :mod:`placeit.api.ui.mirror`).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Annotated, Any

from fastapi import APIRouter, Query, Request, Response
from fastapi import Path as PathParam
from fastapi.responses import RedirectResponse
from fastapi.security import HTTPAuthorizationCredentials
from starlette.concurrency import run_in_threadpool

from placeit.api.context import ApiContext
from placeit.api.deps import Ctx, current_owner
from placeit.api.errors import ApiError
from placeit.api.mesh_check import MESH_FORMATS
from placeit.api.middleware import BodyLimitMiddleware
from placeit.api.paging import MAX_PAGE, Offset, PageQuery
from placeit.api.routes import datasets as api_datasets
from placeit.api.routes import jobs as api_jobs
from placeit.api.routes import scenarios as api_scenarios
from placeit.api.ui.auth import (
    HOME,
    UI_PREFIX,
    PageCaller,
    SameOrigin,
    UiCaller,
    clear_key_cookie,
    safe_next,
    set_key_cookie,
)
from placeit.api.ui.reports import (
    HTML_PLACEHOLDER,
    JSON_PLACEHOLDER,
    REPORT_CSP,
    REPORT_HTML,
    REPORT_JSON,
    ReportFile,
    ReportFileMissingError,
    list_report,
    open_report_file,
    read_report_file,
    read_report_numbers,
    scrub_text,
)
from placeit.api.ui.templating import PageRoute, render, static_files
from placeit.api.uploads import MULTIPART_OVERHEAD
from placeit.api.views import dataset_public
from placeit.catalog import ApiKeyNotFound, Dataset
from placeit.schemas.api import JobPublic, JobStatusName
from placeit.schemas.search import MethodName

logger = logging.getLogger(__name__)

router = APIRouter(prefix=UI_PREFIX, route_class=PageRoute, include_in_schema=False)

API_PREFIX = f"{UI_PREFIX}/api"
"""Where the API's routes are mirrored with the dashboard's auth."""
UPLOAD_PATH = f"{API_PREFIX}/meshes"
"""The dashboard's mesh upload route: it needs the upload body limit of ``/v1/meshes``
(``BodyLimitMiddleware(upload_paths=[...])`` in :func:`placeit.api.main.create_app`)."""
PAGE_SIZE = 50
MAX_FORM_FIELDS = 8
LIVE_STATUSES = frozenset({"queued", "running"})

LOGIN_NOTICES = {
    "invalid_api_key": "That API key is unknown or was revoked: log in with a valid key.",
    "missing_api_key": "Log in with an API key to see this page.",
    "logged_out": "You are logged out.",
}
"""What the login page says for the ``reason`` it was sent with (known codes only)."""

FIGURE_CAPTIONS = {
    "coverage": "Coverage of the measurement archive against evaluations.",
    "heatmap": "Contact heatmap: where the object touches the support (appendix A).",
    "histogram": "Perturbation-variance histogram with its modes (log scale).",
    "modes": "Placement modes in pose space.",
    "examples": "Example solutions: random (top) and robust (bottom) placements.",
    "qdgp": "Grasp–place pairs (QDGP).",
    "cross_check": (
        "Cross-check in the other simulator (MuJoCo for a Bullet job, Bullet for a MuJoCo one)."
    ),
}

JobId = Annotated[str, PathParam(max_length=64, description="The job id.")]
DatasetId = Annotated[str, PathParam(max_length=64, description="The dataset id.")]


def _roots(ctx: ApiContext) -> tuple[str, ...]:
    root = ctx.layout.root
    return (str(root), str(root.resolve()))


async def _caller_name(ctx: ApiContext, caller: UiCaller) -> str:
    """The name of the caller's key, for the header."""
    try:
        key = await ctx.db(ctx.repo.get_api_key, caller.owner)
    except ApiKeyNotFound:
        return caller.owner[:8]
    return key.name


async def _page(
    request: Request, ctx: ApiContext, caller: UiCaller, template: str, **context: Any
) -> Response:
    return render(request, template, caller_name=await _caller_name(ctx, caller), **context)


# ------------------------------------------------------------------- login


@router.get("", response_model=None)
@router.get("/", response_model=None)
async def home() -> Response:
    """The dashboard's home is the jobs list."""
    return RedirectResponse(HOME, status_code=303)


@router.get("/login", response_model=None)
async def login_form(
    request: Request,
    next: Annotated[str | None, Query(max_length=512)] = None,
    reason: Annotated[str | None, Query(max_length=40)] = None,
) -> Response:
    """The login form (an API key)."""
    return render(
        request,
        "login.html.j2",
        next=safe_next(next),
        notice=LOGIN_NOTICES.get(reason or ""),
        error=None,
    )


@router.post("/login", response_model=None, dependencies=[SameOrigin])
async def login(request: Request, ctx: Ctx) -> Response:
    """Checks the key as the API does; stores it in the HttpOnly cookie on success."""
    form = await request.form(max_files=0, max_fields=MAX_FORM_FIELDS)
    raw_key, raw_next = form.get("key"), form.get("next")
    key = raw_key.strip() if isinstance(raw_key, str) else ""
    target = safe_next(raw_next if isinstance(raw_next, str) else None)
    credentials = HTTPAuthorizationCredentials(scheme="Bearer", credentials=key) if key else None
    try:
        owner = await current_owner(ctx, credentials)
    except ApiError as exc:
        if exc.status_code != 401:
            raise
        logger.info("dashboard login refused", extra={"action": "ui_login", "code": exc.code})
        error = {"code": exc.code, "message": exc.message}
        return render(
            request, "login.html.j2", status_code=401, next=target, notice=None, error=error
        )
    logger.info("dashboard login", extra={"action": "ui_login", "code": "ok", "owner": owner})
    response = RedirectResponse(target, status_code=303)
    set_key_cookie(response, request, key)
    return response


@router.post("/logout", response_model=None, dependencies=[SameOrigin])
async def logout(request: Request) -> Response:
    """Deletes the cookie."""
    response = RedirectResponse(f"{UI_PREFIX}/login?reason=logged_out", status_code=303)
    clear_key_cookie(response, request)
    return response


# -------------------------------------------------------------------- jobs


def _job_data(job: JobPublic) -> dict[str, Any]:
    return job.model_dump(mode="json")


@router.get("/jobs", response_model=None)
async def jobs_page(
    request: Request,
    ctx: Ctx,
    caller: PageCaller,
    status: Annotated[JobStatusName | None, Query()] = None,
    offset: Offset = 0,
) -> Response:
    """This key's jobs with their status and progress."""
    page = await api_jobs.list_jobs(
        ctx=ctx, owner=caller.owner, status=status, paging=PageQuery(PAGE_SIZE, offset)
    )
    live = [j.id for j in page.items if j.status in LIVE_STATUSES]
    query = {"limit": PAGE_SIZE, "offset": offset, **({"status": status} if status else {})}
    return await _page(
        request,
        ctx,
        caller,
        "jobs.html.j2",
        jobs=page.items,
        status=status,
        statuses=["queued", "running", "succeeded", "failed", "cancelled"],
        offset=offset,
        page_size=PAGE_SIZE,
        next_offset=page.next_offset,
        data={"list": f"{API_PREFIX}/jobs", "query": query, "live": live},
    )


def upload_limit(request: Request, ctx: ApiContext) -> int:
    """The largest mesh the dashboard's upload route accepts, in bytes.

    The server's upload limit, if the app's body-limit middleware gives
    :data:`UPLOAD_PATH` the upload limit; otherwise the JSON body limit caps it.
    """
    settings = ctx.settings
    for middleware in getattr(request.app, "user_middleware", ()):
        if middleware.cls is BodyLimitMiddleware:
            paths = middleware.kwargs.get("upload_paths") or ()
            if UPLOAD_PATH in paths:
                return settings.max_upload_bytes
    return max(min(settings.max_upload_bytes, settings.max_body_bytes - MULTIPART_OVERHEAD), 0)


@router.get("/jobs/new", response_model=None)
async def new_job_page(request: Request, ctx: Ctx, caller: PageCaller) -> Response:
    """The form: a built-in scenario, a saved one, or an uploaded mesh; then a job."""
    builtins = await api_scenarios.list_builtin(owner=caller.owner)
    mine = await api_scenarios.list_scenarios(
        ctx=ctx, owner=caller.owner, paging=PageQuery(MAX_PAGE, 0)
    )
    settings = ctx.settings
    return await _page(
        request,
        ctx,
        caller,
        "new_job.html.j2",
        builtins=builtins.items,
        scenarios=mine.items,
        support_meshes=builtins.meshes,
        methods=[m.value for m in MethodName],
        max_budget=settings.max_budget,
        max_upload=upload_limit(request, ctx),
        accept=",".join(f".{f}" for f in MESH_FORMATS),
        data={
            "meshes": UPLOAD_PATH,
            "scenarios": f"{API_PREFIX}/scenarios",
            "jobs": f"{API_PREFIX}/jobs",
            "job_page": f"{UI_PREFIX}/jobs/",
            "max_upload": upload_limit(request, ctx),
        },
    )


def _report_curve(ctx: ApiContext, dataset: Dataset) -> dict[str, Any] | None:
    """The coverage curve of a finished job, from its report (``None`` without one)."""
    files = list_report(dataset.path)
    if REPORT_JSON not in files:
        return None
    try:
        numbers = read_report_numbers(files[REPORT_JSON], _roots(ctx))
    except ReportFileMissingError:
        return None
    curve = numbers.get("coverage")
    if not isinstance(curve, dict):
        return None
    return {
        "evaluations": curve.get("evaluations") or [],
        "coverage": curve.get("coverage") or [],
        "cells": curve.get("cells"),
    }


@router.get("/jobs/{job_id}", response_model=None)
async def job_page(request: Request, ctx: Ctx, caller: PageCaller, job_id: JobId) -> Response:
    """One job: counters and coverage curve, updated live from its event stream."""
    job = await api_jobs.get_job(ctx=ctx, owner=caller.owner, job_id=job_id)
    curve = None
    if job.dataset_id is not None:
        dataset = await ctx.db(ctx.repo.get_dataset, job.dataset_id, caller.owner)
        curve = await run_in_threadpool(_report_curve, ctx, dataset)
    return await _page(
        request,
        ctx,
        caller,
        "job.html.j2",
        job=job,
        live=job.status in LIVE_STATUSES,
        data={
            "job": _job_data(job),
            "events": f"{API_PREFIX}/jobs/{job.id}/events",
            "state": f"{API_PREFIX}/jobs/{job.id}",
            "cancel": f"{API_PREFIX}/jobs/{job.id}/cancel",
            "report_curve": curve,
        },
    )


# ---------------------------------------------------------------- datasets


@router.get("/datasets", response_model=None)
async def datasets_page(
    request: Request,
    ctx: Ctx,
    caller: PageCaller,
    offset: Offset = 0,
) -> Response:
    """This key's datasets."""
    page = await api_datasets.list_datasets(
        ctx=ctx, owner=caller.owner, paging=PageQuery(PAGE_SIZE, offset)
    )
    return await _page(
        request,
        ctx,
        caller,
        "datasets.html.j2",
        datasets=page.items,
        offset=offset,
        page_size=PAGE_SIZE,
        next_offset=page.next_offset,
    )


def _figure_order(name: str) -> tuple[int, str]:
    stem = Path(name).stem
    order = list(FIGURE_CAPTIONS)
    if stem in order:
        return order.index(stem), stem
    return len(order), stem


def _caption(stem: str, pose_modes: list[Any]) -> str:
    """The caption of a report figure (renders of a mode are named after the mode)."""
    if stem in FIGURE_CAPTIONS:
        return FIGURE_CAPTIONS[stem]
    for prefix, what in (("pose_mode_", "pose mode"), ("variance_mode_", "perturbation mode")):
        if stem.startswith(prefix) and stem[len(prefix) :].isdigit():
            index = int(stem[len(prefix) :])
            names = {m.get("index"): m.get("name") for m in pose_modes if isinstance(m, dict)}
            name = names.get(index) if what == "pose mode" else None
            return f"Renders of {what} {index}" + (f": {name}." if name else ".")
    return stem


def _report_view(ctx: ApiContext, dataset: Dataset) -> dict[str, Any] | None:
    """What the dataset page shows of the report (``None`` without one)."""
    files = list_report(dataset.path)
    if REPORT_HTML not in files and REPORT_JSON not in files:
        return None
    numbers: dict[str, Any] = {}
    if REPORT_JSON in files:
        try:
            numbers = read_report_numbers(files[REPORT_JSON], _roots(ctx))
        except ReportFileMissingError:
            numbers = {}
    figures = sorted(
        (f for f in files.values() if f.name.startswith("figures/")),
        key=lambda f: _figure_order(f.name),
    )
    pose = numbers.get("pose_modes")
    variance = numbers.get("variance_histogram")
    pose_modes = pose.get("modes", []) if isinstance(pose, dict) else []
    variance_modes = variance.get("modes", []) if isinstance(variance, dict) else []
    return {
        "html": REPORT_HTML in files,
        "files": files,
        "downloads": [f for f in files.values() if not f.name.startswith("figures/")],
        "figures": [
            {
                "name": f.name,
                "stem": Path(f.name).stem,
                "caption": _caption(Path(f.name).stem, pose_modes),
            }
            for f in figures
        ],
        "statistics": numbers.get("statistics"),
        "pose_modes": pose_modes,
        "variance_modes": variance_modes,
        "coverage": numbers.get("coverage"),
    }


@router.get("/datasets/{dataset_id}", response_model=None)
async def dataset_page(
    request: Request, ctx: Ctx, caller: PageCaller, dataset_id: DatasetId
) -> Response:
    """One dataset: counts, the report's figures and renders, downloads."""
    dataset = await ctx.db(ctx.repo.get_dataset, dataset_id, caller.owner)
    problem = None
    try:
        detail = await api_datasets.get_dataset(ctx=ctx, owner=caller.owner, dataset_id=dataset_id)
    except ApiError as exc:
        if exc.status_code not in (409, 410):
            raise
        detail, problem = None, {"code": exc.code, "message": exc.message}
    report = await run_in_threadpool(_report_view, ctx, dataset)
    public = detail if detail is not None else dataset_public(dataset)
    return await _page(
        request,
        ctx,
        caller,
        "dataset.html.j2",
        dataset=public,
        detail=detail,
        problem=problem,
        report=report,
        api=f"{API_PREFIX}/datasets/{dataset.id}",
    )


async def _report_file(ctx: ApiContext, caller: UiCaller, dataset_id: str, name: str) -> ReportFile:
    dataset = await ctx.db(ctx.repo.get_dataset, dataset_id, caller.owner)
    files = await run_in_threadpool(list_report, dataset.path)
    found = files.get(name)
    if found is None:
        raise ApiError(
            404,
            "file_not_found",
            f"dataset {dataset.id} has no report file {name[:80]!r}"
            + (f"; its report has {', '.join(files)}" if files else "; it has no report"),
            field="name",
        )
    return found


def _report_response(ctx: ApiContext, file: ReportFile, dataset_id: str) -> Response:
    """A report file's response (HTML and JSON scrubbed; the HTML sandboxed)."""
    from placeit.api.downloads import OpenFileResponse

    if file.name in (REPORT_HTML, REPORT_JSON):
        placeholder = HTML_PLACEHOLDER if file.name == REPORT_HTML else JSON_PLACEHOLDER
        raw = read_report_file(file).decode("utf-8", errors="replace")
        text = scrub_text(raw, _roots(ctx), placeholder)
        headers = {"Cache-Control": "no-store"}
        if file.name == REPORT_HTML:
            headers["Content-Security-Policy"] = REPORT_CSP
        return Response(text.encode("utf-8"), media_type=file.media_type, headers=headers)
    if file.media_type == "image/png":
        return Response(
            read_report_file(file),
            media_type=file.media_type,
            headers={"Cache-Control": "private, max-age=300"},
        )
    handle, st = open_report_file(file)
    return OpenFileResponse(
        handle,
        st,
        media_type=file.media_type,
        filename=f"{dataset_id}-{Path(file.name).name}",
        headers={"Cache-Control": "private, no-cache"},
    )


async def _serve_report_file(
    ctx: ApiContext, caller: UiCaller, dataset_id: str, name: str
) -> Response:
    file = await _report_file(ctx, caller, dataset_id, name)
    try:
        return await run_in_threadpool(_report_response, ctx, file, dataset_id)
    except ReportFileMissingError as exc:
        raise ApiError(410, "file_missing", f"{exc}; re-run the report", field="name") from None


@router.get("/datasets/{dataset_id}/report", response_model=None)
async def report_page(
    request: Request, ctx: Ctx, caller: PageCaller, dataset_id: DatasetId
) -> Response:
    """The dataset's ``report.html`` in the dashboard (a sandboxed frame)."""
    file = await _report_file(ctx, caller, dataset_id, REPORT_HTML)
    dataset = await ctx.db(ctx.repo.get_dataset, dataset_id, caller.owner)
    return await _page(
        request,
        ctx,
        caller,
        "report.html.j2",
        dataset=dataset,
        src=f"{UI_PREFIX}/datasets/{dataset.id}/report/{file.name}",
    )


@router.get("/datasets/{dataset_id}/report/{name:path}", response_model=None)
async def report_file(
    ctx: Ctx,
    caller: PageCaller,
    dataset_id: DatasetId,
    name: Annotated[str, PathParam(max_length=255, description="A file of the report.")],
) -> Response:
    """A file of the dataset's report, by its name in the server's listing of it."""
    return await _serve_report_file(ctx, caller, dataset_id, name)


# ------------------------------------------------------------------ static


@router.get("/static/{name}", response_model=None)
async def static(name: Annotated[str, PathParam(max_length=80)]) -> Response:
    """A packaged script or style sheet (needs no key: the login page uses them)."""
    found = static_files().get(name)
    if found is None:
        raise ApiError(404, "not_found", f"no static file {name[:80]!r}", field="name")
    data, media_type, _ = found
    return Response(data, media_type=media_type, headers={"Cache-Control": "public, max-age=86400"})
