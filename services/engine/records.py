"""Mixins shared across the engine: row-wise result records, and objects closed after use.

A result record (:class:`~placeit.engine.drops.DropResults`,
:class:`~placeit.engine.grasping.GraspResults`, :class:`~placeit.engine.grasping.PairResults`)
is a frozen dataclass whose fields are numpy arrays with one row per evaluated item,
all of the same length ``n`` (shapes ``(n,)`` or ``(n, k)``). Selecting rows and joining
batches is the same for all of them; :class:`RowRecords` gives it once, and
:class:`StatusRecords` the names of their status codes and which rows succeeded.

An object holding a resource (a PyBullet client, a MuJoCo batch) releases it in
``close()``; :class:`Closing` makes it a context manager that calls it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from enum import StrEnum
from typing import ClassVar, Self

import numpy as np

__all__ = ["Closing", "RowRecords", "StatusRecords"]


class RowRecords:
    """Mixin for frozen dataclasses of equal-length numpy arrays (row ``i`` = item ``i``)."""

    def __len__(self) -> int:
        """Rows (items) in the record."""
        first = dataclasses.fields(self)[0].name  # type: ignore[arg-type]
        return len(getattr(self, first))

    def rows(self, index: slice | np.ndarray) -> Self:
        """The rows at ``index`` (a slice or integer/boolean array), in that order."""
        names = [f.name for f in dataclasses.fields(self)]  # type: ignore[arg-type]
        return type(self)(**{k: getattr(self, k)[index] for k in names})

    @classmethod
    def concatenate(cls, parts: Sequence[Self]) -> Self:
        """Join batches in order (at least one)."""
        if not parts:
            raise ValueError(f"{cls.__name__}.concatenate needs at least one part")
        names = [f.name for f in dataclasses.fields(cls)]  # type: ignore[arg-type]
        return cls(**{k: np.concatenate([getattr(p, k) for p in parts]) for k in names})


class StatusRecords(RowRecords):
    """A :class:`RowRecords` with ``status``, the (n,) int8 code of each row's outcome.

    A subclass sets ``status_codes`` (the statuses, indexed by code) and
    ``success_code`` (the code of the outcome that counts as a success) as plain class
    attributes, without annotations: an annotated one would be listed in the
    dataclass's ``__dataclass_fields__``, which the dataset writers read as columns.
    """

    status_codes: ClassVar[Sequence[StrEnum]]
    success_code: ClassVar[int]
    status: np.ndarray

    @property
    def success(self) -> np.ndarray:
        """(n,) bool: the row's status is ``success_code``."""
        return self.status == self.success_code

    def status_names(self) -> list[str]:
        """Status values as strings."""
        return [self.status_codes[int(s)].value for s in self.status]


class Closing:
    """Mixin: ``with obj:`` calls ``obj.close()`` at the end (a subclass defines it)."""

    def close(self) -> None:
        """Release what the object holds (idempotent); nothing by default."""

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
