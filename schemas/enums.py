"""Enumerations shared by every layer."""

from __future__ import annotations

from enum import StrEnum


class Status(StrEnum):
    """Outcome of one drop evaluation (docs/design.md §4). Every status costs one evaluation."""

    SUCCESS = "success"
    """At rest over the window (σ < σ_st) and touching the support."""
    UNSTABLE = "unstable"
    """Touching the support but still moving at the end (σ ≥ σ_st)."""
    NO_CONTACT = "no_contact"
    """Not touching the support at the end and not fallen (e.g. still in the air)."""
    FELL = "fell"
    """Fell below the support: it can never come back."""
    OVERLAP = "overlap"
    """The initial pose penetrates the support; not simulated."""
    ERROR = "error"
    """The simulation produced a non-finite state."""


#: Stable integer codes for the statuses (array storage); never reorder, only append.
STATUS_CODES: tuple[Status, ...] = tuple(Status)


def status_code(status: Status) -> int:
    """The integer code of ``status``."""
    return STATUS_CODES.index(status)
