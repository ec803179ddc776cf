"""A job's identity: what determines its result, so what its checkpoints belong to."""

from __future__ import annotations

from placeit.schemas.identity import canonical_sha256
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
    if payload.get("deploy") is False:  # no deployment: the identity of a job before it
        payload.pop("deploy")
    return canonical_sha256(payload)
