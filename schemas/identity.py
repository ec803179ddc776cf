"""Identities: the sha256 of a value's canonical JSON.

A job's identity (its checkpoints belong to it), a grasp search's cache key and a batch
grid point's idempotency key are each the sha256 of one canonical JSON text: keys
sorted, no white space, UTF-8. Two values that serialise to the same JSON have the same
identity, whatever the order their keys were built in.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any

__all__ = ["canonical_json", "canonical_sha256"]


def canonical_json(value: Any) -> bytes:
    """The canonical JSON of ``value`` (sorted keys, compact, UTF-8).

    Raises:
        TypeError: ``value`` holds something JSON cannot represent.
        ValueError: it holds NaN or an infinity (they have no JSON form).
    """
    text = json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return text.encode("utf-8")


def canonical_sha256(value: Any) -> str:
    """The hex sha256 of :func:`canonical_json` of ``value``."""
    return hashlib.sha256(canonical_json(value)).hexdigest()
