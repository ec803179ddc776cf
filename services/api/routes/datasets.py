"""``/v1/datasets``: list, describe, download files (optionally row-filtered) and bundles.

Files are streamed from the catalogued path (never a path built from the request) and
only after they were checked against the catalogue (:mod:`placeit.api.integrity`): an
unfiltered download is the very file that was checked (range requests work, the ETag
is its sha256); a filtered one (``?robust=true``, ``?status=success``,
``?columns=pos_x,pos_y``) is computed batch by batch from the checked file into a
temporary Parquet file that keeps the ``placeit`` metadata, streamed and deleted.

A dataset whose files are damaged is never served as if it were fine: a missing file
(deleted, replaced by a folder) answers 410 ``file_missing``, a file whose bytes differ
from the catalogue's (or that cannot be read) 409 ``dataset_corrupt`` — on the file,
bundle and detail routes — each with the fix; the list flags such datasets (``state``
per dataset and per file) without reading them. A filtered file or bundle that the
server's disk has no room to build answers 507 ``storage_full``: the dataset is intact.
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
import shutil
import uuid
import zipfile
from collections.abc import Awaitable, Callable, Iterator
from pathlib import Path as FsPath
from typing import Annotated, Any, BinaryIO

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
from fastapi import APIRouter, Path, Query
from starlette.background import BackgroundTask
from starlette.concurrency import run_in_threadpool
from starlette.responses import Response

from placeit.api.context import ApiContext
from placeit.api.deps import Ctx, Owner
from placeit.api.downloads import OpenFileResponse
from placeit.api.errors import ApiError, is_disk_full, responses, storage_full
from placeit.api.integrity import FileProblem, VerifiedFile
from placeit.api.paging import Paging
from placeit.api.views import (
    DatasetChecked,
    DatasetCheckedList,
    dataset_checked,
    dataset_fields,
    scrub_paths,
)
from placeit.catalog import Dataset, DatasetFileRecord, JobNotFound
from placeit.datasets.catalogue import FileHealth, FileState
from placeit.schemas.api import ColumnPublic, DatasetCounts, DatasetDetail
from placeit.schemas.datasets import EVALUATIONS_FILE, GRASP_PLACE_PAIRS_FILE, PLACEMENTS_FILE
from placeit.schemas.enums import Status
from placeit.schemas.layout import REPORT_FOLDER, REPORT_HTML, REPORT_JSON

router = APIRouter(prefix="/v1/datasets", tags=["datasets"])

PARQUET_MEDIA_TYPE = "application/vnd.apache.parquet"
ZIP_MEDIA_TYPE = "application/zip"
SCAN_BATCH_ROWS = 128 * 1024
FILTER_METADATA_KEY = b"placeit_filter"

PARQUET_ERRORS: tuple[type[BaseException], ...] = (pa.ArrowException, OSError, ValueError)
"""What pyarrow raises for a file that is not (valid) Parquet."""


class ParquetFileResponse(OpenFileResponse):
    """A verified Parquet file (for the OpenAPI page; instances pass the media type)."""

    media_type = PARQUET_MEDIA_TYPE


class ZipFileResponse(OpenFileResponse):
    """A zip bundle (for the OpenAPI page; instances pass the media type)."""

    media_type = ZIP_MEDIA_TYPE


DatasetId = Annotated[str, Path(max_length=64, description="The dataset id.")]


def _head_route(path: str, endpoint: Callable[..., Awaitable[Response]]) -> None:
    """Answers ``HEAD`` on a download route: the ``GET``'s status and headers, no body.

    The ``GET`` handler runs as is (same checks, same ``Content-Length``, ``ETag`` and
    ``Content-Disposition``); the response classes send only the headers for ``HEAD``.
    Kept out of the OpenAPI page, whose ``GET`` operation documents the answer.
    """
    router.add_api_route(
        path,
        endpoint,
        methods=["HEAD"],
        name=f"{endpoint.__name__}_head",
        include_in_schema=False,
    )


def _binary(media_type: str, description: str) -> dict[int | str, dict[str, Any]]:
    return {
        200: {
            "description": description,
            "content": {media_type: {"schema": {"type": "string", "format": "binary"}}},
        }
    }


def problem_error(dataset: Dataset, problem: FileProblem) -> ApiError:
    """The 410 ``file_missing`` / 409 ``dataset_corrupt`` answer for damaged files."""
    missing = problem.state is FileState.MISSING
    code = "file_missing" if missing else "dataset_corrupt"
    what = "; ".join(h.problem or h.state.value for h in problem.health)
    message = (
        f"dataset {dataset.id} cannot be served: {what}. Its files on the server no longer "
        f"match the catalogue. An operator can run `placeit verify {dataset.id}` to see "
        f"what is damaged; re-running job {dataset.job_id} (POST /v1/jobs with the same "
        "body) makes a new dataset."
    )
    details = [
        {
            "code": "file_missing" if h.state is FileState.MISSING else "dataset_corrupt",
            "field": h.name,
            "location": "file",
            "message": h.problem or h.state.value,
        }
        for h in problem.health
    ]
    return ApiError(410 if missing else 409, code, message, field="name", details=details)


def _parquet_damaged(record: DatasetFileRecord, exc: BaseException) -> FileProblem:
    problem = f"{record.name} is not readable as Parquet ({type(exc).__name__})"
    return FileProblem((FileHealth(record.name, FileState.CORRUPT, problem),))


# ---------------------------------------------------------------------------- list


def _checked_page(ctx: ApiContext, rows: list[Dataset]) -> list[DatasetChecked]:
    return [dataset_checked(d, [ctx.verifier.health(f) for f in d.files]) for d in rows]


@router.get(
    "",
    summary="List your datasets",
    description=(
        "Datasets of this key's succeeded jobs, newest first. Each carries a `state` "
        "(`ok`, `unverified`, `corrupt`, `missing`, the worst of its files', each of which "
        "has its own `state`) and the `problems` found, from a quick look at the files "
        "(no file is read): `unverified` files changed since they were hashed and are "
        "being checked; a `corrupt` or `missing` dataset answers 409/410 on download."
    ),
    responses=responses(401, 422),
)
async def list_datasets(ctx: Ctx, owner: Owner, paging: Paging) -> DatasetCheckedList:
    """A page of this key's datasets, with the state of their files."""
    page = await paging.read(ctx, ctx.repo.list_datasets, owner)
    return page.answer(DatasetCheckedList, await run_in_threadpool(_checked_page, ctx, page.rows))


# ---------------------------------------------------------------------------- detail


def _columns(schema: pa.Schema) -> list[ColumnPublic]:
    out = []
    for f in schema:
        doc = (f.metadata or {}).get(b"doc", b"").decode("utf-8", errors="replace")
        out.append(ColumnPublic(name=f.name, type=str(f.type), nullable=f.nullable, doc=doc))
    return out


@contextlib.contextmanager
def _opened(ctx: ApiContext, dataset: Dataset) -> Iterator[dict[str, VerifiedFile]]:
    """Every file of the dataset, open and verified, closed afterwards.

    Raises:
        FileProblem: Some file is missing or corrupt.
    """
    files = ctx.verifier.open_dataset(dataset)
    try:
        yield {f.record.name: f for f in files}
    finally:
        for f in files:
            f.close()


def _detail(ctx: ApiContext, dataset: Dataset) -> DatasetDetail:
    schemas: dict[str, list[ColumnPublic]] = {}
    placements: int | None = None
    robust: int | None = None
    statuses: dict[str, int] | None = None
    valid_pairs: int | None = None
    with _opened(ctx, dataset) as opened:
        for f in dataset.files:
            if not f.name.endswith(".parquet"):
                continue
            try:
                parquet = pq.ParquetFile(opened[f.name].handle)
                schema = parquet.schema_arrow
                schemas[f.name] = _columns(schema)
                if f.name == PLACEMENTS_FILE:
                    placements = f.rows
                    if "robust" in schema.names:
                        column = parquet.read(columns=["robust"])["robust"]
                        robust = int(pc.sum(pc.fill_null(column, False)).as_py() or 0)
                elif f.name == GRASP_PLACE_PAIRS_FILE and "valid" in schema.names:
                    column = parquet.read(columns=["valid"])["valid"]
                    valid_pairs = int(pc.sum(pc.fill_null(column, False)).as_py() or 0)
                elif f.name == EVALUATIONS_FILE and "status" in schema.names:
                    counts = pc.value_counts(parquet.read(columns=["status"])["status"])
                    statuses = {
                        str(item["values"].as_py()): int(item["counts"].as_py()) for item in counts
                    }
            except PARQUET_ERRORS as exc:
                raise _parquet_damaged(f, exc) from None
    roots = (str(ctx.layout.root),)
    meta = dataset.meta if isinstance(dataset.meta, dict) else {}
    return DatasetDetail(
        **dataset_fields(dataset),
        table_schema=schemas,
        counts=DatasetCounts(
            rows={f.name: f.rows for f in dataset.files},
            placements=placements,
            robust=robust,
            statuses=statuses,
            valid_pairs=valid_pairs,
        ),
        summary=scrub_paths(meta.get("summary") or {}, roots),
        parameters=scrub_paths(meta.get("placeit") or {}, roots),
    )


@router.get(
    "/{dataset_id}",
    summary="Get a dataset",
    description="The catalogue row, the columns of each file, and counts (rows per file, "
    "robust placements, evaluations per status). The files are checked against the "
    "catalogue first: 410 `file_missing` or 409 `dataset_corrupt` if one is damaged.",
    responses=responses(401, 404, 409, 410, 422),
)
async def get_dataset(ctx: Ctx, owner: Owner, dataset_id: DatasetId) -> DatasetDetail:
    """One of this key's datasets, with its schema and counts."""
    dataset = await ctx.db(ctx.repo.get_dataset, dataset_id, owner)
    try:
        return await run_in_threadpool(_detail, ctx, dataset)
    except FileProblem as exc:
        raise problem_error(dataset, exc) from None


# ---------------------------------------------------------------------------- files


@contextlib.contextmanager
def _served(dataset: Dataset, what: str) -> Iterator[None]:
    """Translates what can go wrong while serving a dataset's file into API errors.

    A damaged catalogued file is its problem's error; a full disk while writing ``what``
    is 507 ``storage_full`` (the dataset itself is intact).
    """
    try:
        yield
    except FileProblem as exc:
        raise problem_error(dataset, exc) from None
    except OSError as exc:
        if is_disk_full(exc):
            raise storage_full(what) from None
        raise


def _file_record(dataset: Dataset, name: str) -> DatasetFileRecord:
    for f in dataset.files:
        if f.name == name:
            return f
    raise ApiError(
        404,
        "file_not_found",
        f"dataset {dataset.id} has no file {name[:80]!r}; it has {', '.join(dataset.file_names())}",
        field="name",
    )


def _filter_expression(
    schema: pa.Schema, name: str, robust: bool | None, status: Status | None
) -> tuple[pc.Expression | None, list[str]]:
    """The row filter and the columns it reads."""
    expression: pc.Expression | None = None
    used: list[str] = []
    for field, value in (("robust", robust), ("status", None if status is None else str(status))):
        if value is None:
            continue
        if field not in schema.names:
            raise ApiError(
                422,
                "invalid_filter",
                f"{name} has no column {field!r} to filter on",
                field=field,
            )
        term = pc.field(field) == value
        expression = term if expression is None else expression & term
        used.append(field)
    return expression, used


def _projection(schema: pa.Schema, name: str, columns: str | None) -> list[str] | None:
    if columns is None:
        return None
    wanted = [c.strip() for c in columns.split(",") if c.strip()]
    unknown = [c for c in wanted if c not in schema.names]
    if not wanted or unknown:
        raise ApiError(
            422,
            "invalid_filter",
            f"unknown column(s) {unknown[:5] or ['(none given)']} in {name}; columns are "
            f"{', '.join(schema.names)}",
            field="columns",
        )
    return list(dict.fromkeys(wanted))


def write_filtered(
    source: BinaryIO,
    dest: FsPath,
    *,
    name: str,
    robust: bool | None,
    status: Status | None,
    columns: str | None,
) -> int:
    """Filters/projects the open Parquet file ``source`` into the Parquet file ``dest``.

    Memory stays bounded: row groups are read batch by batch (only the columns kept or
    filtered on), filtered by pyarrow and written as they come.

    Returns:
        Rows written.

    Raises:
        ApiError: 422 ``invalid_filter`` for a column the file lacks.
        pyarrow.ArrowException, OSError, ValueError: ``source`` is not valid Parquet.
    """
    parquet = pq.ParquetFile(source)
    schema = parquet.schema_arrow
    expression, filtered_on = _filter_expression(schema, name, robust, status)
    projection = _projection(schema, name, columns)
    read = None if projection is None else list(dict.fromkeys(projection + filtered_on))
    out_schema = pa.schema([schema.field(c) for c in projection]) if projection else schema
    filters = {"robust": robust, "status": None if status is None else str(status)}
    meta = dict(schema.metadata or {})
    meta[FILTER_METADATA_KEY] = json.dumps(
        {"filters": {k: v for k, v in filters.items() if v is not None}, "columns": projection}
    ).encode()
    out_schema = out_schema.with_metadata(meta)
    rows = 0
    with pq.ParquetWriter(str(dest), out_schema, compression="zstd") as writer:
        for batch in parquet.iter_batches(batch_size=SCAN_BATCH_ROWS, columns=read):
            table = pa.Table.from_batches([batch])
            if expression is not None:
                table = table.filter(expression)
            if projection is not None:
                table = table.select(projection)
            if table.num_rows == 0:
                continue
            writer.write_table(table.cast(out_schema))
            rows += table.num_rows
    return rows


def _filtered_file(
    ctx: ApiContext,
    verified: VerifiedFile,
    *,
    robust: bool | None,
    status: Status | None,
    columns: str | None,
) -> tuple[VerifiedFile, int, FsPath]:
    """Writes the filtered file into a scratch folder; returns it open, its rows, the folder."""
    name = verified.record.name
    folder = ctx.scratch_dir / uuid.uuid4().hex
    folder.mkdir(parents=True)
    dest = folder / name
    try:
        try:
            rows = write_filtered(
                verified.handle, dest, name=name, robust=robust, status=status, columns=columns
            )
        except ApiError:
            raise
        except PARQUET_ERRORS as exc:
            if is_disk_full(exc):  # the scratch file had no room: the dataset is intact
                raise storage_full(f"the filtered copy of {name}") from None
            raise _parquet_damaged(verified.record, exc) from None
        handle = dest.open("rb")
        return VerifiedFile(verified.record, handle, os.fstat(handle.fileno())), rows, folder
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise
    finally:
        verified.close()


@router.get(
    "/{dataset_id}/files/{name}",
    response_class=ParquetFileResponse,
    summary="Download a dataset file",
    description=(
        "Streams `placements.parquet`, `evaluations.parquet`… Without filters the stored "
        "file is sent as is (`ETag` is its sha256; range requests work, 416 "
        "`range_not_satisfiable` past its end). With filters the rows are selected by "
        "pyarrow (`robust=true` keeps DR-robust placements, `status` keeps evaluations of "
        "one status, `columns` keeps some columns) and sent as a new Parquet file with the "
        "same metadata. `X-Placeit-Rows` gives the row count; `HEAD` answers the same "
        "headers without the body. The file is checked against "
        "the catalogue before it is sent: 410 `file_missing`, 409 `dataset_corrupt`."
    ),
    responses=_binary(PARQUET_MEDIA_TYPE, "The Parquet file.")
    | responses(400, 401, 404, 409, 410, 416, 422, 507, json_route=False),
)
async def download_file(
    ctx: Ctx,
    owner: Owner,
    dataset_id: DatasetId,
    name: Annotated[
        str,
        Path(
            max_length=255,
            description="File name, as listed in the dataset.",
            openapi_examples={"placements": {"value": PLACEMENTS_FILE}},
        ),
    ],
    robust: Annotated[
        bool | None, Query(description="Keep rows whose `robust` column equals this.")
    ] = None,
    status: Annotated[
        Status | None, Query(description="Keep evaluations with this status.")
    ] = None,
    columns: Annotated[
        str | None,
        Query(
            max_length=4000,
            description="Comma-separated columns to keep.",
            openapi_examples={"poses": {"value": "pos_x,pos_y,pos_z,quat_x,quat_y,quat_z,quat_w"}},
        ),
    ] = None,
) -> Response:
    """Streams a dataset file, optionally filtered."""
    dataset = await ctx.db(ctx.repo.get_dataset, dataset_id, owner)
    record = _file_record(dataset, name)
    filtered = robust is not None or status is not None or columns is not None
    if filtered and not name.endswith(".parquet"):
        raise ApiError(422, "invalid_filter", f"{name} is not a Parquet file", field="name")
    with _served(dataset, f"the filtered copy of {name}"):
        verified = await run_in_threadpool(ctx.verifier.open_verified, record)
        if not filtered:
            return ParquetFileResponse(
                verified.handle,
                verified.stat,
                media_type=PARQUET_MEDIA_TYPE,
                filename=f"{dataset.id}-{name}",
                headers={"ETag": f'"{record.sha256}"', "X-Placeit-Rows": str(record.rows)},
            )
        out, rows, folder = await run_in_threadpool(
            functools.partial(
                _filtered_file, ctx, verified, robust=robust, status=status, columns=columns
            )
        )
    return ParquetFileResponse(
        out.handle,
        out.stat,
        media_type=PARQUET_MEDIA_TYPE,
        filename=f"{dataset.id}-{name}",
        headers={"X-Placeit-Rows": str(rows)},
        background=BackgroundTask(shutil.rmtree, folder, ignore_errors=True),
    )


_head_route("/{dataset_id}/files/{name}", download_file)


# ---------------------------------------------------------------------------- bundle


_REPORT_TEXT_FILES = (f"{REPORT_FOLDER}/{REPORT_HTML}", f"{REPORT_FOLDER}/{REPORT_JSON}")
"""The bundle's report files that may name server folders (scrubbed like the card)."""


def _bundle(ctx: ApiContext, dataset: Dataset, owner: str) -> tuple[FsPath, FsPath]:
    """Exports the dataset as ``placeit export ID`` does and zips it; ``(zip, scratch)``.

    The zip holds the same files as the bundle folder ``placeit export`` writes (data,
    card, ``meta/info.json``, ``scenario.yaml``, meshes, report) under one top folder,
    with the server's data folder replaced in the card, ``info.json`` and the report.

    Raises:
        FileProblem: A file is missing or corrupt (checked before anything is copied).
        ApiError: 409 ``dataset_inconsistent`` when the export refuses the dataset
            otherwise (e.g. a file without its ``placeit`` metadata).
    """
    from placeit.datasets.catalogue import export_dataset

    with _opened(ctx, dataset):
        pass  # every file is there and intact (or FileProblem): now export it
    try:
        job = ctx.queue.get(dataset.job_id, owner)
    except JobNotFound:
        job = None
    folder = ctx.scratch_dir / uuid.uuid4().hex
    folder.mkdir(parents=True)
    try:
        try:
            # As `placeit export ID`: the uploaded meshes are in the bundle too.
            export = export_dataset(dataset, job, folder / "bundle", mesh_dir=ctx.layout.meshes)
        except (FileNotFoundError, IsADirectoryError, NotADirectoryError):
            with _opened(ctx, dataset):  # it went away meanwhile: say which file
                pass
            raise
        except ValueError as exc:
            raise ApiError(
                409, "dataset_inconsistent", f"{exc}; the operator should run placeit verify"
            ) from None
        roots = (str(ctx.layout.root),)
        for text_name in ("meta/info.json", "README.md", *_REPORT_TEXT_FILES):
            path = export.folder / text_name
            if path.is_file():
                path.write_text(
                    scrub_paths(path.read_text(encoding="utf-8"), roots), encoding="utf-8"
                )
        archive = folder / f"{dataset.id}.zip"
        prefix = f"placeit-{dataset.id}"
        with zipfile.ZipFile(archive, "w") as zf:
            for rel in export.files:
                compress = zipfile.ZIP_STORED if rel.endswith(".parquet") else zipfile.ZIP_DEFLATED
                zf.write(export.folder / rel, f"{prefix}/{rel}", compress_type=compress)
        shutil.rmtree(export.folder, ignore_errors=True)
        return archive, folder
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise


@router.get(
    "/{dataset_id}/bundle.zip",
    response_class=ZipFileResponse,
    summary="Download a dataset bundle",
    description="The bundle `placeit export` writes, zipped: the data files, "
    "`meta/info.json` (catalogue rows, schema, parameters), a `README.md` dataset card "
    "(conventions, parameters, mesh sources and licences), `scenario.yaml` with the "
    "object's and support's meshes, and the report (`report/report.html`) when the job "
    "wrote one. 410 `file_missing` or 409 `dataset_corrupt` if a file is damaged. "
    "`HEAD` answers the same headers without the body.",
    responses=_binary(ZIP_MEDIA_TYPE, "The zip bundle.")
    | responses(401, 404, 409, 410, 422, 507, json_route=False),
)
async def download_bundle(ctx: Ctx, owner: Owner, dataset_id: DatasetId) -> Response:
    """Streams the dataset's bundle."""
    dataset = await ctx.db(ctx.repo.get_dataset, dataset_id, owner)
    with _served(dataset, f"the bundle of dataset {dataset.id}"):
        archive, folder = await run_in_threadpool(_bundle, ctx, dataset, owner)
    handle = archive.open("rb")
    return ZipFileResponse(
        handle,
        os.fstat(handle.fileno()),
        media_type=ZIP_MEDIA_TYPE,
        filename=archive.name,
        background=BackgroundTask(shutil.rmtree, folder, ignore_errors=True),
    )


_head_route("/{dataset_id}/bundle.zip", download_bundle)
