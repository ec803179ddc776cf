"""Placeit: diverse, physically validated robot object placements by quality-diversity search."""

from __future__ import annotations

__version__ = "0.1.0"
