"""Pages of the list answers: the ``limit`` and ``offset`` queries and the next offset.

A list route takes :data:`Paging` (the two queries, as a :class:`PageQuery`) and reads
``limit + 1`` rows with :meth:`PageQuery.read`: the one more tells whether a next page
exists without counting the rows. :func:`page_of` splits what was read into this page's
rows and the next page's offset; :meth:`Page.answer` builds the answer (``items``,
``limit``, ``offset``, ``next_offset``, the fields every ``…List`` schema has).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Annotated, Any, Generic, TypeVar

from fastapi import Depends, Query
from pydantic import BaseModel

if TYPE_CHECKING:
    from placeit.api.context import ApiContext

__all__ = [
    "MAX_OFFSET",
    "MAX_PAGE",
    "Limit",
    "Offset",
    "Page",
    "PageQuery",
    "Paging",
    "page_of",
    "page_query",
]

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


@dataclass(frozen=True)
class PageQuery:
    """The page a list route was asked for.

    Attributes:
        limit: Items per page, 1 to :data:`MAX_PAGE`.
        offset: Items skipped, 0 to :data:`MAX_OFFSET`.
    """

    limit: int = 50
    offset: int = 0

    async def read(self, ctx: ApiContext, read: Callable[..., Sequence[T]], *args: Any) -> Page[T]:
        """This page: ``read(*args, limit=limit + 1, offset=offset)`` in a database thread.

        Args:
            ctx: The API context (its database threads).
            read: A catalogue listing, e.g. ``ctx.repo.list_scenarios``.
            *args: Its arguments before ``limit`` and ``offset`` (the owner, …).
        """
        rows = await ctx.db(read, *args, limit=self.limit + 1, offset=self.offset)
        return page_of(rows, self.limit, self.offset)


def page_query(limit: Limit = 50, offset: Offset = 0) -> PageQuery:
    """The ``limit`` and ``offset`` queries (the dependency :data:`Paging` declares)."""
    return PageQuery(limit, offset)


Paging = Annotated[PageQuery, Depends(page_query)]
"""A list route's ``limit`` and ``offset`` queries, as a :class:`PageQuery`."""
