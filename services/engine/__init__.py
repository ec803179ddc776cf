"""The placement engine: meshes, scenes, evaluation, stability, search. No Ray, HTTP or SQL."""
