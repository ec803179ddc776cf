"""Tests of the REST API (services/api)."""
