"""Configuration of the REST service, from ``PLACEIT_*`` environment variables.

Nothing is read at import time: :class:`Settings` is instantiated by whoever builds
the app (``placeit.api.main.app_from_env`` reads the environment once, tests pass the
fields directly), and :func:`placeit.api.main.create_app` receives it.

Environment (all optional)::

    PLACEIT_DATA_DIR            data folder (default ./placeit-data)
    PLACEIT_DATABASE_URL        catalogue URL (default: SQLite in the data folder)
    RAY_ADDRESS                 Ray address checked by /readyz (or PLACEIT_RAY_ADDRESS)
    PLACEIT_MAX_UPLOAD_BYTES    largest mesh upload (default 64 MiB)
    PLACEIT_MAX_BUDGET          largest budget one API job may ask for
    ...                         every field below, upper-cased, with the prefix
"""

from __future__ import annotations

from pathlib import Path

from pydantic import AliasChoices, Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from placeit.config import DEFAULT_DATA_DIR, database_url_from_env
from placeit.schemas.jobs import MAX_BUDGET

MIB = 1 << 20


class Settings(BaseSettings):
    """Settings of one API instance.

    Attributes:
        data_dir: The data folder (meshes, datasets, catalogue when SQLite).
        database_url: Catalogue URL; ``None`` means SQLite ``<data_dir>/catalog.sqlite``.
        ray_address: A Ray address ``/readyz`` checks (TCP reachability only; the
            Ray dashboard and jobs API are never proxied); ``None`` skips the check.
        migrate_on_startup: Run the catalogue migrations when the app starts.
        max_upload_bytes: Largest accepted mesh file; the request body is counted while
            it streams and the upload is aborted with 413 at this size.
        max_body_bytes: Largest body of every other request (JSON).
        mesh_parse_timeout_s: Wall-clock limit of parsing and validating one mesh.
        mesh_parse_memory_mb: Address-space allowance of the parsing subprocess above
            its start-up size.
        mesh_max_vertices: Vertex count above which a mesh is refused from its header,
            before it is parsed.
        mesh_max_faces: Face count above which a mesh is refused from its header.
        mesh_parse_concurrency: Mesh parses running at once (others wait).
        max_budget: Most evaluations a job submitted through the API may ask for: its
            search budget plus its QDGP grasp budget plus its deployment's pick-side
            search budget (:func:`placeit.schemas.limits.evaluations_asked`).
        auth_cache_seconds: How long a verified API key is remembered (0: check the
            catalogue on every request). A revoked key stops working within this time.
        sse_poll_interval_s: How often a progress stream reads the job.
        sse_keepalive_s: Seconds between keep-alive comments of an idle stream.
        sse_max_seconds: A progress stream ends after this long (clients reconnect).
        readiness_timeout_s: Time limit of each readiness check.
        db_threads: Catalogue calls running at once (and connections kept open).
        verify_files_in_background: Hash dataset files that changed since they were
            hashed when a listing finds them (one low-priority thread), so that the
            list can say ``corrupt``; off, they stay ``unverified`` until downloaded.
    """

    model_config = SettingsConfigDict(
        env_prefix="PLACEIT_", extra="ignore", frozen=True, populate_by_name=True
    )

    data_dir: Path = Field(default=DEFAULT_DATA_DIR)
    database_url: str | None = None
    ray_address: str | None = Field(
        default=None,
        validation_alias=AliasChoices("ray_address", "PLACEIT_RAY_ADDRESS", "RAY_ADDRESS"),
    )
    migrate_on_startup: bool = True
    max_upload_bytes: int = Field(default=64 * MIB, ge=1024, le=4096 * MIB)
    max_body_bytes: int = Field(default=1 * MIB, ge=1024, le=256 * MIB)
    mesh_parse_timeout_s: float = Field(default=30.0, gt=0.0, le=3600.0)
    mesh_parse_memory_mb: int = Field(default=1024, ge=64, le=65536)
    mesh_max_vertices: int = Field(default=1_000_000, ge=4)
    mesh_max_faces: int = Field(default=500_000, ge=4)
    mesh_parse_concurrency: int = Field(default=2, ge=1, le=64)
    max_budget: int = Field(default=1_000_000, ge=1, le=MAX_BUDGET)
    auth_cache_seconds: float = Field(default=5.0, ge=0.0, le=3600.0)
    sse_poll_interval_s: float = Field(default=0.5, gt=0.0, le=60.0)
    sse_keepalive_s: float = Field(default=15.0, gt=0.0, le=600.0)
    sse_max_seconds: float = Field(default=3600.0, gt=0.0)
    readiness_timeout_s: float = Field(default=2.0, gt=0.0, le=60.0)
    db_threads: int = Field(default=8, ge=1, le=256)
    verify_files_in_background: bool = True

    @field_validator("database_url", "ray_address", mode="before")
    @classmethod
    def _blank_is_none(cls, value: object) -> object:
        if isinstance(value, str) and not value.strip():
            return None
        return value

    @property
    def resolved_data_dir(self) -> Path:
        """The data folder as an absolute path."""
        return Path(self.data_dir).expanduser().absolute()

    def catalogue_url(self) -> str:
        """The catalogue URL: ``database_url``, else SQLite in the data folder."""
        return database_url_from_env(self.resolved_data_dir, self.database_url)
