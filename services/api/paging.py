"""Pages of the list answers: the ``limit`` and ``offset`` queries and the next offset.

A list route reads ``limit + 1`` rows: the one more tells whether a next page exists
without counting the rows. :func:`page_of` splits what it read into this page's rows and
the next page's offset; :meth:`Page.answer` builds the answer (``items``, ``limit``,
``offset``, ``next_offset``, the fields every ``…List`` schema has).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Annotated, Any, Generic, TypeVar

from fastapi import Query
from pydantic import BaseModel

__all__ = ["MAX_OFFSET", "MAX_PAGE", "Limit", "Offset", "Page", "page_of"]

MAX_PAGE = 200
"""The most items one page holds (``limit``)."""
MAX_OFFSET = 10_000_000
"""The largest ``offset`` a list accepts."""

Limit = Annotated[int, Query(ge=1, le=MAX_PAGE)]
"""The ``limit`` query: items per page, 1 to :data:`MAX_PAGE`."""
Offset = Annotated[int, Query(ge=0, le=MAX_OFFSET)]
"""The ``offset`` query: items skipped, 0 to :data:`MAX_OFFSET`."""

T = TypeVar("T")
M = TypeVar("M", bound=BaseModel)


@dataclass(frozen=True)
class Page(Generic[T]):
    """One page of rows.

    Attributes:
        rows: This page's rows (at most ``limit``).
        limit: Items per page asked for.
        offset: Items skipped before this page.
        next_offset: The next page's offset, or ``None`` at the end.
    """

    rows: Sequence[T]
    limit: int
    offset: int
    next_offset: int | None

    def answer(self, model: type[M], items: list[Any]) -> M:
        """The list answer ``model`` of this page, with ``items`` made of :attr:`rows`."""
        return model(
            items=items, limit=self.limit, offset=self.offset, next_offset=self.next_offset
        )


def page_of(rows: Sequence[T], limit: int, offset: int) -> Page[T]:
    """The page of ``rows`` read with ``limit + 1`` from ``offset``.

    Args:
        rows: Up to ``limit + 1`` rows; one more than ``limit`` means a next page exists.
        limit: Items per page.
        offset: Items skipped before these rows.

    Returns:
        The first ``limit`` rows and the next page's offset.
    """
    more = len(rows) > limit
    return Page(rows[:limit], limit, offset, offset + limit if more else None)
