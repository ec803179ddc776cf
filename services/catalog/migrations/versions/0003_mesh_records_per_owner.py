"""Each owner of a mesh gets its own record: id, file name, file, report, upload time.

Before, ``meshes`` held one record per sha256 (the first uploader's name, report and
time) and ``mesh_owners`` only who may see it, so a second tenant uploading the same
bytes was shown the first tenant's file name and upload time. Now ``meshes`` keeps only
the stored bytes (``id`` = sha256, ``stored_path``, ``format``, ``bytes``, first
``created_at``) and ``mesh_owners`` becomes each owner's record, with ``upload_id`` (the
id the owner sees: random for new uploads, unique per owner), ``filename``,
``stored_path`` and ``report``.

Existing rows: every owner keeps the sha256 as its ``upload_id`` (its scenarios, jobs
and datasets name the mesh so, and its file ``<sha256>.<ext>`` stays where it is). The
first uploader (``meshes.owner``) keeps its file name and report; any other owner's
name was never stored, so it gets ``mesh.<format>`` rather than the first tenant's, and
the report without what the first tenant chose: its lengths are given back at scale 1
(``scale``, ``extents``, ``bounds``, ``volume`` unscaled; ``warnings`` dropped). Its
upload time (``mesh_owners.created_at``) was always its own. A mesh row without any
owner (none is made through the API) keeps its bytes and no record.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-24
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import sqlalchemy as sa
from alembic import op

revision: str = "0003"
down_revision: str | None = "0002"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def _record_columns() -> list[sa.ColumnClause[Any]]:
    """The columns of a mesh record both tables have, made anew: a column has one table."""
    return [
        sa.column("owner", sa.String()),
        sa.column("filename", sa.String()),
        sa.column("stored_path", sa.String()),
        sa.column("report", sa.JSON()),
        sa.column("created_at", sa.DateTime(timezone=True)),
    ]


_meshes = sa.table(
    "meshes", sa.column("id", sa.String()), sa.column("format", sa.String()), *_record_columns()
)
_mesh_owners = sa.table(
    "mesh_owners",
    sa.column("mesh_id", sa.String()),
    sa.column("upload_id", sa.String()),
    *_record_columns(),
)
_OWNER_COLUMNS = ("upload_id", "filename", "stored_path", "report")


def unscaled_report(report: Mapping[str, Any]) -> dict[str, Any]:
    """A mesh report without the uploader's choices: lengths at scale 1, no warnings.

    Args:
        report: A report computed at ``report["scale"]`` (1 when absent).

    Returns:
        The same facts of the bytes at scale 1 (lengths in file units, volume cubed).
    """
    scale = float(report.get("scale") or 1.0)
    out = {k: v for k, v in report.items() if k != "warnings"}
    if scale > 0:
        if isinstance(report.get("extents"), list):
            out["extents"] = [float(e) / scale for e in report["extents"]]
        if isinstance(report.get("bounds"), list):
            out["bounds"] = [[float(v) / scale for v in corner] for corner in report["bounds"]]
        if isinstance(report.get("volume"), int | float):
            out["volume"] = float(report["volume"]) / scale**3
    out["scale"] = 1.0
    out["warnings"] = []
    return out


def upgrade() -> None:
    """Moves the per-owner fields into ``mesh_owners`` and drops them from ``meshes``."""
    with op.batch_alter_table("mesh_owners") as batch:
        batch.add_column(sa.Column("upload_id", sa.String(64), nullable=True))
        batch.add_column(sa.Column("filename", sa.String(255), nullable=True))
        batch.add_column(sa.Column("stored_path", sa.String(1024), nullable=True))
        batch.add_column(sa.Column("report", sa.JSON(), nullable=True))
    conn = op.get_bind()
    rows = conn.execute(
        sa.select(
            _mesh_owners.c.mesh_id,
            _mesh_owners.c.owner,
            _meshes.c.owner.label("first_owner"),
            _meshes.c.filename,
            _meshes.c.stored_path,
            _meshes.c.format,
            _meshes.c.report,
        ).join(_meshes, _meshes.c.id == _mesh_owners.c.mesh_id)
    ).all()
    for row in rows:
        first = row.owner == row.first_owner
        report = dict(row.report or {})
        conn.execute(
            sa.update(_mesh_owners)
            .where(_mesh_owners.c.mesh_id == row.mesh_id, _mesh_owners.c.owner == row.owner)
            .values(
                upload_id=row.mesh_id,
                filename=row.filename if first else f"mesh.{row.format}",
                stored_path=row.stored_path,
                report=report if first else unscaled_report(report),
            )
        )
    with op.batch_alter_table("mesh_owners") as batch:
        for name in _OWNER_COLUMNS:
            batch.alter_column(name, nullable=False)
        batch.create_index("uq_mesh_owners_owner_upload_id", ["owner", "upload_id"], unique=True)
    op.drop_index("ix_meshes_owner", table_name="meshes")
    for name in ("owner", "filename", "report"):
        op.drop_column("meshes", name)


def downgrade() -> None:
    """Gives ``meshes`` back its first owner's fields; drops the per-owner ones.

    The first record of each mesh (by upload time) becomes the shared one again, so the
    other owners' names and reports are lost, and a record made after 0003 (a random
    id) no longer resolves by its id. On SQLite the columns are added ``NOT NULL`` with
    a default in place: a batch (table-copy) migration of ``meshes`` would drop a table
    ``mesh_owners`` references, deleting its rows by cascade.
    """
    sqlite = op.get_bind().dialect.name == "sqlite"
    if sqlite:
        op.execute("ALTER TABLE meshes ADD COLUMN owner VARCHAR(64)")
        op.execute("ALTER TABLE meshes ADD COLUMN filename VARCHAR(255) NOT NULL DEFAULT 'mesh'")
        op.execute("ALTER TABLE meshes ADD COLUMN report JSON NOT NULL DEFAULT '{}'")
    else:
        op.add_column("meshes", sa.Column("owner", sa.String(64), nullable=True))
        op.add_column(
            "meshes",
            sa.Column("filename", sa.String(255), nullable=False, server_default="mesh"),
        )
        op.add_column("meshes", sa.Column("report", sa.JSON(), nullable=False, server_default="{}"))
        op.alter_column("meshes", "filename", server_default=None)
        op.alter_column("meshes", "report", server_default=None)
    conn = op.get_bind()
    rows = conn.execute(
        sa.select(
            _mesh_owners.c.mesh_id,
            _mesh_owners.c.owner,
            _mesh_owners.c.filename,
            _mesh_owners.c.report,
        ).order_by(_mesh_owners.c.mesh_id, _mesh_owners.c.created_at, _mesh_owners.c.owner)
    ).all()
    seen: set[str] = set()
    for row in rows:
        if row.mesh_id in seen:
            continue
        seen.add(row.mesh_id)
        conn.execute(
            sa.update(_meshes)
            .where(_meshes.c.id == row.mesh_id)
            .values(owner=row.owner, filename=row.filename, report=row.report)
        )
    op.create_index("ix_meshes_owner", "meshes", ["owner"])
    with op.batch_alter_table("mesh_owners") as batch:
        batch.drop_index("uq_mesh_owners_owner_upload_id")
        for name in reversed(_OWNER_COLUMNS):
            batch.drop_column(name)
