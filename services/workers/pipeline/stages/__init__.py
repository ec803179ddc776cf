"""The job stages: one module each, with one ``STAGE = Stage(...)`` (found by the registry)."""
