"""JSON-strict scalars: every number and boolean field of every request model uses these.

A client that sends ``"budget": "100"``, ``"crosscheck": 1`` or ``"report": "no"`` has a
bug worth hearing about; pydantic's lax mode would convert the value silently (``"no"``
became ``false`` and turned the report off). Pydantic's own strict mode is not used: it
also refuses what JSON cannot spell otherwise (a list for a tuple field, a string for an
enum field), because FastAPI validates the parsed body as Python objects.

- :data:`JsonInt` — an integer; an integral float such as JSON's ``1e6`` is one too.
- :data:`JsonFloat` — a finite number; an integer is one too (JSON has one number type).
  ``Infinity``, ``NaN`` and ``1e999`` (which Python's JSON reader makes infinite) are
  refused: no quantity of a job is infinite, and JSON cannot store them back.
- :data:`JsonBool` — ``true`` or ``false`` only.

Each refuses strings and booleans (and a float field refuses booleans as well) with a
message that names the type received; pydantic names the field.
"""

from __future__ import annotations

import math
from typing import Annotated, Any

from pydantic import BeforeValidator, StrictBool
from pydantic.types import AllowInfNan

__all__ = ["JsonBool", "JsonFloat", "JsonInt"]


def _not_text_or_bool(value: Any, what: str) -> None:
    if isinstance(value, bool | str | bytes):
        raise ValueError(f"must be {what}, not {type(value).__name__} {value!r}")


def _json_integer(value: Any) -> Any:
    """An integer as JSON and YAML write one: ``100`` or ``1e6``, never ``"100"`` or ``true``."""
    _not_text_or_bool(value, "a number")
    if isinstance(value, float):
        if not value.is_integer():
            raise ValueError(f"must be a whole number, got {value!r}")
        return int(value)
    return value


def _json_number(value: Any) -> Any:
    """A finite number: ``0.01``, ``1`` or ``1e-6``; never ``"0.01"``, ``true`` or ``Infinity``."""
    _not_text_or_bool(value, "a number")
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError(f"must be a finite number, got {value!r}")
    return value


JsonInt = Annotated[int, BeforeValidator(_json_integer)]
"""An ``int`` field that refuses strings, booleans and fractional numbers."""

JsonFloat = Annotated[float, BeforeValidator(_json_number), AllowInfNan(False)]
"""A ``float`` field that refuses strings, booleans, infinities and NaN."""

JsonBool = StrictBool
"""A ``bool`` field that refuses numbers and strings (``1``, ``"true"``, ``"no"``)."""
