"""Placeit."""
