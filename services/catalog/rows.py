"""Frozen records from database rows: each field read from the column of its name."""

from __future__ import annotations

from dataclasses import fields
from typing import TYPE_CHECKING, Any, TypeVar

from sqlalchemy import Row

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

__all__ = ["record_of"]

R = TypeVar("R", bound="DataclassInstance")


def record_of(cls: type[R], row: Row[Any], **values: Any) -> R:
    """Builds the record ``cls`` (a dataclass) from ``row``, a field from each column.

    Args:
        cls: The record type, e.g. :class:`~placeit.catalog.records.Scenario`.
        row: A row with a column named like each field not given in ``values``.
        **values: The fields not stored as they are: a renamed column, a converted value
            (``spec=dict(row._mapping["spec"])``), something from another query.

    Returns:
        The record.

    Raises:
        KeyError: If the row has no column for a field that ``values`` does not give.
    """
    m = row._mapping
    return cls(**{f.name: values[f.name] if f.name in values else m[f.name] for f in fields(cls)})
