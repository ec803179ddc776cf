"""``/v1/datasets``: list, describe, download files (optionally row-filtered) and bundles.

Files are streamed from the catalogued path (never a path built from the request): an
unfiltered download is the file itself (range requests work, the ETag is its sha256);
a filtered one (``?robust=true``, ``?status=success``, ``?columns=pos_x,pos_y``) is
computed by a pyarrow dataset scan, batch by batch, into a temporary Parquet file
that keeps the ``placeit`` metadata, streamed and deleted.
"""

from __future__ import annotations

import functools
import json
import shutil
import uuid
import zipfile
from pathlib import Path as FsPath
from typing import Annotated, Any

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.dataset as pads
import pyarrow.parquet as pq
from fastapi import APIRouter, Path, Query
from fastapi.responses import FileResponse
from starlette.background import BackgroundTask
from starlette.concurrency import run_in_threadpool

from placeit.api.context import ApiContext
from placeit.api.deps import Ctx, Owner
from placeit.api.errors import ApiError, responses
from placeit.api.views import dataset_fields, dataset_public, scrub_paths
from placeit.catalog import Dataset, DatasetFileRecord, JobNotFound
from placeit.schemas.api import (
    ColumnPublic,
    DatasetCounts,
    DatasetDetail,
    DatasetList,
)
from placeit.schemas.datasets import EVALUATIONS_FILE, PLACEMENTS_FILE
from placeit.schemas.enums import Status

router = APIRouter(prefix="/v1/datasets", tags=["datasets"])

MAX_PAGE = 200
PARQUET_MEDIA_TYPE = "application/vnd.apache.parquet"
ZIP_MEDIA_TYPE = "application/zip"
SCAN_BATCH_ROWS = 128 * 1024
FILTER_METADATA_KEY = b"placeit_filter"


class ParquetFileResponse(FileResponse):
    """A Parquet file, sent in 1 MiB chunks."""

    chunk_size = 1 << 20
    media_type = PARQUET_MEDIA_TYPE  # for the OpenAPI page; instances pass it explicitly


class ZipFileResponse(FileResponse):
    """A zip file, sent in 1 MiB chunks."""

    chunk_size = 1 << 20
    media_type = ZIP_MEDIA_TYPE  # for the OpenAPI page; instances pass it explicitly


DatasetId = Annotated[str, Path(max_length=64, description="The dataset id.")]


def _binary(media_type: str, description: str) -> dict[int | str, dict[str, Any]]:
    return {
        200: {
            "description": description,
            "content": {media_type: {"schema": {"type": "string", "format": "binary"}}},
        }
    }


@router.get(
    "",
    response_model=DatasetList,
    summary="List your datasets",
    description="Datasets of this key's succeeded jobs, newest first.",
    responses=responses(401, 422),
)
async def list_datasets(
    ctx: Ctx,
    owner: Owner,
    limit: Annotated[int, Query(ge=1, le=MAX_PAGE)] = 50,
    offset: Annotated[int, Query(ge=0, le=10_000_000)] = 0,
) -> DatasetList:
    """A page of this key's datasets."""
    rows = await ctx.db(ctx.repo.list_datasets, owner, limit=limit + 1, offset=offset)
    more = len(rows) > limit
    return DatasetList(
        items=[dataset_public(d) for d in rows[:limit]],
        limit=limit,
        offset=offset,
        next_offset=offset + limit if more else None,
    )


def _columns(schema: pa.Schema) -> list[ColumnPublic]:
    out = []
    for f in schema:
        doc = (f.metadata or {}).get(b"doc", b"").decode("utf-8", errors="replace")
        out.append(ColumnPublic(name=f.name, type=str(f.type), nullable=f.nullable, doc=doc))
    return out


def _detail(ctx: ApiContext, dataset: Dataset) -> DatasetDetail:
    schemas: dict[str, list[ColumnPublic]] = {}
    placements: int | None = None
    robust: int | None = None
    statuses: dict[str, int] | None = None
    for f in dataset.files:
        if not f.name.endswith(".parquet") or not FsPath(f.path).is_file():
            continue  # a missing file shows up in `placeit verify`, not as a 500 here
        schema = pq.read_schema(f.path)
        schemas[f.name] = _columns(schema)
        if f.name == PLACEMENTS_FILE:
            placements = f.rows
            if "robust" in schema.names:
                column = pq.read_table(f.path, columns=["robust"])["robust"]
                robust = int(pc.sum(pc.fill_null(column, False)).as_py() or 0)
        elif f.name == EVALUATIONS_FILE and "status" in schema.names:
            counts = pc.value_counts(pq.read_table(f.path, columns=["status"])["status"])
            statuses = {str(item["values"].as_py()): int(item["counts"].as_py()) for item in counts}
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
        ),
        summary=scrub_paths(meta.get("summary") or {}, roots),
        parameters=scrub_paths(meta.get("placeit") or {}, roots),
    )


@router.get(
    "/{dataset_id}",
    response_model=DatasetDetail,
    summary="Get a dataset",
    description="The catalogue row, the columns of each file, and counts (rows per file, "
    "robust placements, evaluations per status).",
    responses=responses(401, 404, 422),
)
async def get_dataset(ctx: Ctx, owner: Owner, dataset_id: DatasetId) -> DatasetDetail:
    """One of this key's datasets, with its schema and counts."""
    dataset = await ctx.db(ctx.repo.get_dataset, dataset_id, owner)
    return await run_in_threadpool(_detail, ctx, dataset)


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
) -> pc.Expression | None:
    expression: pc.Expression | None = None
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
    return expression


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
    source: FsPath,
    dest: FsPath,
    *,
    name: str,
    robust: bool | None,
    status: Status | None,
    columns: str | None,
) -> int:
    """Scans ``source`` with a pyarrow filter/projection into the Parquet file ``dest``.

    Memory stays bounded: the scan yields record batches that are written as they come.

    Returns:
        Rows written.

    Raises:
        ApiError: 422 ``invalid_filter`` for a column the file lacks.
    """
    dataset = pads.dataset(str(source), format="parquet")
    schema = pq.read_schema(source)
    expression = _filter_expression(schema, name, robust, status)
    projection = _projection(schema, name, columns)
    out_schema = pa.schema([schema.field(c) for c in projection]) if projection else schema
    filters = {"robust": robust, "status": None if status is None else str(status)}
    meta = dict(schema.metadata or {})
    meta[FILTER_METADATA_KEY] = json.dumps(
        {"filters": {k: v for k, v in filters.items() if v is not None}, "columns": projection}
    ).encode()
    out_schema = out_schema.with_metadata(meta)
    scanner = dataset.scanner(columns=projection, filter=expression, batch_size=SCAN_BATCH_ROWS)
    rows = 0
    with pq.ParquetWriter(str(dest), out_schema, compression="zstd") as writer:
        for batch in scanner.to_batches():
            if batch.num_rows == 0:
                continue
            writer.write_table(pa.Table.from_batches([batch]).cast(out_schema))
            rows += batch.num_rows
    return rows


@router.get(
    "/{dataset_id}/files/{name}",
    response_class=ParquetFileResponse,
    summary="Download a dataset file",
    description=(
        "Streams `placements.parquet`, `evaluations.parquet`… Without filters the stored "
        "file is sent as is (`ETag` is its sha256; range requests work). With filters the "
        "rows are selected by pyarrow (`robust=true` keeps DR-robust placements, `status` "
        "keeps evaluations of one status, `columns` keeps some columns) and sent as a new "
        "Parquet file with the same metadata. `X-Placeit-Rows` gives the row count."
    ),
    responses=_binary(PARQUET_MEDIA_TYPE, "The Parquet file.")
    | responses(401, 404, 422, json_route=False),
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
) -> FileResponse:
    """Streams a dataset file, optionally filtered."""
    dataset = await ctx.db(ctx.repo.get_dataset, dataset_id, owner)
    record = _file_record(dataset, name)
    source = FsPath(record.path)
    if not source.is_file():
        raise ApiError(
            404, "file_missing", f"{name} is catalogued but missing on disk; run placeit verify"
        )
    if robust is None and status is None and columns is None:
        return ParquetFileResponse(
            source,
            media_type=PARQUET_MEDIA_TYPE,
            filename=f"{dataset.id}-{name}",
            headers={"ETag": f'"{record.sha256}"', "X-Placeit-Rows": str(record.rows)},
        )
    if not name.endswith(".parquet"):
        raise ApiError(422, "invalid_filter", f"{name} is not a Parquet file", field="name")
    folder = ctx.scratch_dir / uuid.uuid4().hex
    folder.mkdir(parents=True)
    dest = folder / name
    try:
        rows = await run_in_threadpool(
            functools.partial(
                write_filtered,
                source,
                dest,
                name=name,
                robust=robust,
                status=status,
                columns=columns,
            )
        )
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise
    return ParquetFileResponse(
        dest,
        media_type=PARQUET_MEDIA_TYPE,
        filename=f"{dataset.id}-{name}",
        headers={"X-Placeit-Rows": str(rows)},
        background=BackgroundTask(shutil.rmtree, folder, ignore_errors=True),
    )


def _bundle(ctx: ApiContext, dataset: Dataset, owner: str) -> tuple[FsPath, FsPath]:
    """Exports the dataset with its card and zips it; returns ``(zip, scratch folder)``."""
    from placeit.datasets.catalogue import export_dataset

    try:
        job = ctx.queue.get(dataset.job_id, owner)
    except JobNotFound:
        job = None
    folder = ctx.scratch_dir / uuid.uuid4().hex
    folder.mkdir(parents=True)
    try:
        try:
            export = export_dataset(dataset, job, folder / "bundle")
        except ValueError as exc:
            raise ApiError(
                409, "dataset_inconsistent", f"{exc}; the operator should run placeit verify"
            ) from None
        roots = (str(ctx.layout.root),)
        for text_name in ("meta/info.json", "README.md"):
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
    description="A zip of the data files, `meta/info.json` (catalogue rows, schema, "
    "parameters) and a `README.md` dataset card (conventions, parameters, mesh sources "
    "and licences).",
    responses=_binary(ZIP_MEDIA_TYPE, "The zip bundle.")
    | responses(401, 404, 409, 422, json_route=False),
)
async def download_bundle(ctx: Ctx, owner: Owner, dataset_id: DatasetId) -> FileResponse:
    """Streams the dataset's bundle."""
    dataset = await ctx.db(ctx.repo.get_dataset, dataset_id, owner)
    archive, folder = await run_in_threadpool(_bundle, ctx, dataset, owner)
    return ZipFileResponse(
        archive,
        media_type=ZIP_MEDIA_TYPE,
        filename=archive.name,
        background=BackgroundTask(shutil.rmtree, folder, ignore_errors=True),
    )
