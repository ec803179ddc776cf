"""A section a job stage adds to the report, beside the report's own."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

__all__ = ["ReportSection"]


@dataclass(frozen=True)
class ReportSection:
    """A section of ``report/report.html`` and ``report.json`` that a stage adds.

    Attributes:
        title: the section's heading.
        html: its body, HTML (the stage escapes what it quotes of the data).
        facts: what ``report.json`` records of it under ``sections`` (JSON-ready).
    """

    title: str
    html: str
    facts: Mapping[str, Any] = field(default_factory=dict)
