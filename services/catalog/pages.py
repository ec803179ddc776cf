"""One page of a list: one owner's rows (or everyone's), newest first."""

from __future__ import annotations

from sqlalchemy import ColumnElement, Select, Table, select, true

__all__ = ["MAX_LIST_LIMIT", "newest_first"]

MAX_LIST_LIMIT = 1000
"""The most rows one list call returns."""


def newest_first(
    table: Table,
    owner: str | None,
    *,
    limit: int,
    offset: int,
    where: tuple[ColumnElement[bool], ...] = (),
    ids_descending: bool = False,
) -> Select:
    """The query of one page of ``table``: newest first, ties in id order.

    Args:
        table: the table (with ``owner``, ``created_at`` and ``id`` columns).
        owner: only this owner's rows (None: everyone's).
        limit: rows at most (1..:data:`MAX_LIST_LIMIT`).
        offset: rows skipped (≥ 0).
        where: more conditions.
        ids_descending: ties (same creation time) by descending id.

    Raises:
        ValueError: ``limit`` or ``offset`` is out of range.
    """
    if not 1 <= limit <= MAX_LIST_LIMIT:
        raise ValueError(f"limit must be in 1..{MAX_LIST_LIMIT}, got {limit}")
    if offset < 0:
        raise ValueError(f"offset must be >= 0, got {offset}")
    owned = true() if owner is None else table.c.owner == owner
    tie = table.c.id.desc() if ids_descending else table.c.id
    return (
        select(table)
        .where(owned, *where)
        .order_by(table.c.created_at.desc(), tie)
        .limit(limit)
        .offset(offset)
    )
