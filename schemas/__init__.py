"""Contracts only: pydantic models, enums and Arrow schemas."""
