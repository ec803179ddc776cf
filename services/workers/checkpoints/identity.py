"""A job's identity: what determines its result, so what its checkpoints belong to."""

from __future__ import annotations

import hashlib
import json

from placeit.schemas.jobs import JobSpec

__all__ = ["job_identity"]


def job_identity(spec: JobSpec) -> str:
    """A sha256 over everything that determines a job's result (not where it runs).

    Args:
        spec: A resolved job spec.

    Raises:
        ValueError: The spec is not resolved.
    """
    payload = spec.to_catalogue()
    for display_only in ("scenario_ref", "scenario_id", "max_attempts"):
        payload.pop(display_only, None)
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()
