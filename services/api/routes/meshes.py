"""``/v1/meshes``: upload a mesh (multipart, size-limited while streaming) and read it.

Tenancy: every API key that uploads a mesh gets its own record — an id of its own
(random, not the sha256 of the bytes), its file name, report, file and upload time —
even when another key uploaded the same bytes. The bytes are stored once (each key's
file ``meshes/<id>.<ext>`` is a hard link of the first copy), which no answer reveals:
an upload answers alike whether or not anyone else holds the file, and an id names a
mesh only for the key it was given to. Content-hash ids shared across keys would let
anyone holding a file confirm, from any id they see, which file it is.
"""

from __future__ import annotations

import contextlib
import functools
import os
from pathlib import Path as FsPath
from typing import Annotated, Any

import anyio
from fastapi import APIRouter, Path, Query, Request

from placeit.api.context import ApiContext
from placeit.api.deps import Ctx, Owner
from placeit.api.errors import is_disk_full, responses, storage_full
from placeit.api.mesh_check import MESH_FORMATS, precheck_header, sniff_format
from placeit.api.uploads import FILE_FIELD, StagedUpload, receive_upload
from placeit.api.views import mesh_public
from placeit.catalog import Mesh, MeshNotFound
from placeit.schemas.api import MeshPublic

router = APIRouter(prefix="/v1/meshes", tags=["meshes"])

_UPLOAD_BODY: dict[str, Any] = {
    "requestBody": {
        "required": True,
        "description": (
            "multipart/form-data with one part, `file`: the mesh file. Its name's extension "
            f"gives the type ({', '.join(MESH_FORMATS)}). Archives are refused."
        ),
        "content": {
            "multipart/form-data": {
                "schema": {
                    "type": "object",
                    "properties": {
                        FILE_FIELD: {
                            "type": "string",
                            "format": "binary",
                            "description": "The mesh file, e.g. apple.obj.",
                        }
                    },
                    "required": [FILE_FIELD],
                    "additionalProperties": False,
                },
                "encoding": {FILE_FIELD: {"contentType": "application/octet-stream"}},
            }
        },
    }
}


def _place(staged: StagedUpload, target: FsPath, copy: str | None) -> None:
    """Puts the owner's file at ``target``: a hard link of the stored ``copy`` if any.

    Without a stored copy (or where it cannot be linked: gone, another file system) the
    staged file itself is synced and renamed into place.
    """
    if copy is not None:
        try:
            os.link(copy, target)
            return
        except OSError as exc:
            if is_disk_full(exc):
                raise
    with open(staged.path, "rb") as fh:
        os.fsync(fh.fileno())
    os.replace(staged.path, target)


def _store(
    ctx: ApiContext, staged: StagedUpload, fmt: str, report: dict[str, Any], owner: str
) -> Mesh:
    """Records the owner's upload, its file ``<id>.<ext>`` in the mesh store.

    The owner's record is its own (id, name, report, time); the bytes are stored once,
    each owner's file a hard link of the first copy. An owner uploading bytes it already
    uploaded gets its existing record back.
    """
    repo = ctx.repo
    with contextlib.suppress(MeshNotFound):
        return repo.find_mesh(staged.sha256, owner)
    try:
        copy: str | None = repo.stored_mesh_copy(staged.sha256)
    except MeshNotFound:
        copy = None
    store = ctx.layout.meshes
    store.mkdir(parents=True, exist_ok=True)
    mesh_id = repo.new_mesh_id()
    target = store / f"{mesh_id}.{fmt}"
    _place(staged, target, copy)
    try:
        mesh = repo.add_mesh(
            staged.sha256,
            mesh_id=mesh_id,
            filename=staged.filename,
            stored_path=str(target),
            format=fmt,
            bytes=staged.size,
            report=report,
            owner=owner,
        )
    except BaseException:
        with contextlib.suppress(OSError):
            target.unlink()
        raise
    if mesh.stored_path != str(target):  # a concurrent upload of this owner won
        with contextlib.suppress(OSError):
            target.unlink()
    return mesh


@router.post(
    "",
    status_code=201,
    summary="Upload a mesh",
    description=(
        "Uploads one mesh file as multipart/form-data in the field `file`. The body is "
        "counted while it streams and the upload is aborted with 413 past the size limit "
        "(with or without Content-Length). The file is parsed from bytes with no file "
        "resolver (an OBJ `mtllib` or a glTF `uri` never reads the server's disk) in a "
        "time- and memory-limited child process, validated (finite, not flat, at most 5 m "
        "across after `scale`…) and stored. Its id is this API key's own: random, not "
        "derived from the bytes, so it says nothing about them, and the record (file "
        "name, time, report) is this key's alone even if another key uploaded the same "
        "bytes. Uploading the same bytes again with this key returns the same record."
    ),
    responses=responses(400, 401, 413, 415, 422, 507),
    openapi_extra=_UPLOAD_BODY,
)
async def upload_mesh(
    request: Request,
    ctx: Ctx,
    owner: Owner,
    scale: Annotated[
        float,
        Query(
            gt=0.0,
            le=100.0,
            description="Scale the mesh is validated at (e.g. 0.001 for a file in mm); use "
            "the same scale in the scenario.",
            openapi_examples={"metres": {"value": 1.0}, "millimetres": {"value": 0.001}},
        ),
    ] = 1.0,
) -> MeshPublic:
    """Receives, checks and stores one mesh."""
    settings = ctx.settings
    staged = await receive_upload(
        request, staging_dir=ctx.staging_dir, max_file_bytes=settings.max_upload_bytes
    )
    try:
        fmt = sniff_format(staged.filename, staged.head)
        precheck_header(
            fmt,
            staged.head,
            staged.size,
            max_vertices=settings.mesh_max_vertices,
            max_faces=settings.mesh_max_faces,
        )
        report = await anyio.to_thread.run_sync(
            functools.partial(
                ctx.meshes.check,
                staged.path,
                fmt,
                staged.sha256,
                scale=scale,
                max_vertices=settings.mesh_max_vertices,
                max_faces=settings.mesh_max_faces,
            )
        )
        mesh = await ctx.db(_store, ctx, staged, fmt, report, owner)
    except OSError as exc:
        if is_disk_full(exc):
            raise storage_full("the uploaded mesh") from None
        raise
    finally:
        with contextlib.suppress(OSError):
            staged.path.unlink()
    return mesh_public(mesh, report)


@router.get(
    "/{mesh_id}",
    summary="Get a mesh",
    description="The mesh's record and validation report. 404 unless this API key uploaded it.",
    responses=responses(401, 404, 422),
)
async def get_mesh(
    ctx: Ctx,
    owner: Owner,
    mesh_id: Annotated[
        str,
        Path(
            max_length=64,
            description="The mesh id, as its upload answered.",
            openapi_examples={"mesh": {"value": "9f2c4e1b" + "0" * 56}},
        ),
    ],
) -> MeshPublic:
    """Returns one of the caller's meshes."""
    mesh = await ctx.db(ctx.repo.get_mesh, mesh_id, owner)
    return mesh_public(mesh)
