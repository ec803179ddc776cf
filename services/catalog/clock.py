"""Time for the catalogue: timezone-aware UTC only, and an injectable clock.

Every timestamp the catalogue writes comes from a ``Clock`` so that tests drive lease
expiry with a fake clock instead of sleeping.
"""

from __future__ import annotations

from collections.abc import Callable
from datetime import UTC, datetime

Clock = Callable[[], datetime]
"""A zero-argument callable returning the current time as an aware ``datetime``."""


def utcnow() -> datetime:
    """Returns the current time as a timezone-aware UTC ``datetime``."""
    return datetime.now(UTC)


def as_utc(value: datetime, *, what: str = "timestamp") -> datetime:
    """Converts an aware ``datetime`` to UTC.

    Args:
        value: An aware datetime.
        what: What the value is, for the error message.

    Returns:
        The same instant with ``tzinfo=UTC``.

    Raises:
        ValueError: If ``value`` is naive (no tzinfo); the catalogue never guesses a zone.
    """
    if value.tzinfo is None or value.utcoffset() is None:
        raise ValueError(
            f"{what} {value!r} is naive; pass an aware datetime, e.g. datetime.now(UTC) "
            "or a clock returning such values"
        )
    return value.astimezone(UTC)
