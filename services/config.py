"""Where Placeit keeps its files and catalogue: the settings the CLI, workers and API share.

One place resolves them, in this order: an explicit value (a command-line option or a
constructor argument), then the environment, then the embedded default:

==================  ========================  ==========================================
setting             environment               default
==================  ========================  ==========================================
data folder         ``PLACEIT_DATA_DIR``      ``./placeit-data``
catalogue database  ``PLACEIT_DATABASE_URL``  SQLite ``<data folder>/catalog.sqlite``
==================  ========================  ==========================================

The data folder::

    catalog.sqlite                     the embedded catalogue (when no database URL)
    datasets/<dataset_id>/             published datasets (catalogued, complete)
    datasets/.partial-<job>-<attempt>-<dataset_id>/   being written (never catalogued)
    jobs/<job_id>/                     a running job's stage checkpoints (search, DR, …)
    meshes/<id>.<ext>                  uploaded meshes (``mesh_id`` references)

This module needs only the standard library (the catalogue package is imported only to
build the default SQLite URL and to open the catalogue), so every entry point can import
it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = [
    "DATABASE_URL_ENV",
    "DATA_DIR_ENV",
    "DEFAULT_DATA_DIR",
    "PARTIAL_PREFIX",
    "CatalogueOpenError",
    "DataLayout",
    "data_dir_from_env",
    "database_url_from_env",
    "open_data_catalogue",
]

DATA_DIR_ENV = "PLACEIT_DATA_DIR"
DATABASE_URL_ENV = "PLACEIT_DATABASE_URL"
DEFAULT_DATA_DIR = Path("placeit-data")
PARTIAL_PREFIX = ".partial-"


def data_dir_from_env(value: str | Path | None = None) -> Path:
    """The data folder: ``value``, else ``PLACEIT_DATA_DIR``, else ``./placeit-data``."""
    if value is not None and str(value).strip():
        return Path(value)
    env = os.environ.get(DATA_DIR_ENV, "").strip()
    return Path(env) if env else DEFAULT_DATA_DIR


def database_url_from_env(data_dir: Path, value: str | None = None) -> str:
    """The catalogue URL: ``value``, else ``PLACEIT_DATABASE_URL``, else SQLite in ``data_dir``."""
    if value is not None and value.strip():
        return value.strip()
    env = os.environ.get(DATABASE_URL_ENV, "").strip()
    if env:
        return env
    from placeit.catalog import default_url  # the catalogue's own embedded default

    return default_url(data_dir)


@dataclass(frozen=True)
class DataLayout:
    """The data folder's layout (see the module docstring).

    Attributes:
        root: The data folder (made absolute).
    """

    root: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root).expanduser().absolute())

    @property
    def datasets(self) -> Path:
        """Folder of published datasets."""
        return self.root / "datasets"

    @property
    def jobs(self) -> Path:
        """Folder of per-job working files (stage checkpoints)."""
        return self.root / "jobs"

    @property
    def meshes(self) -> Path:
        """Uploaded-mesh store."""
        return self.root / "meshes"

    @property
    def grasps(self) -> Path:
        """Grasp archives, shared by every job with the same object and hand."""
        return self.root / "grasps"

    def job_dir(self, job_id: str) -> Path:
        """A job's working folder: its stage checkpoints."""
        return self.jobs / job_id

    def dataset_dir(self, dataset_id: str) -> Path:
        """Where a published dataset lives."""
        return self.datasets / dataset_id

    def partial_dir(self, job_id: str, attempt: int, dataset_id: str) -> Path:
        """The hidden folder an attempt writes its dataset into before publishing it."""
        return self.datasets / f"{PARTIAL_PREFIX}{job_id}-{attempt}-{dataset_id}"

    @staticmethod
    def parse_partial(name: str) -> tuple[str, int, str] | None:
        """``(job_id, attempt, dataset_id)`` of a partial folder name; None for other names."""
        if not name.startswith(PARTIAL_PREFIX):
            return None
        parts = name[len(PARTIAL_PREFIX) :].split("-")
        if len(parts) != 3 or not parts[1].isdigit():
            return None
        return parts[0], int(parts[1]), parts[2]


class CatalogueOpenError(Exception):
    """The catalogue of a data folder could not be opened; the message says why.

    It names the database with its password hidden and keeps to one line.
    """


def open_data_catalogue(
    data_dir: str | Path | None = None, database_url: str | None = None
) -> tuple[Any, DataLayout]:
    """Opens (and migrates) the catalogue of a data folder, as the commands do.

    Args:
        data_dir: the data folder (default: ``PLACEIT_DATA_DIR``, then ``./placeit-data``).
        database_url: the catalogue (default: ``PLACEIT_DATABASE_URL``, then SQLite in the
            data folder).

    Returns:
        The open :class:`~placeit.catalog.Catalogue` (the caller closes it) and the data
        folder's layout.

    Raises:
        CatalogueOpenError: the URL is not a catalogue's, or the database cannot be
            reached or migrated.
    """
    from placeit.catalog import CatalogUnavailable, display_url, open_catalogue

    root = data_dir_from_env(data_dir)
    url = database_url_from_env(root, database_url)
    try:
        catalogue = open_catalogue(url)
    except ValueError as exc:
        raise CatalogueOpenError(
            f"cannot use the catalogue database {display_url(url)}: {exc}"
        ) from exc
    except (CatalogUnavailable, OSError) as exc:
        lines = str(exc).strip().splitlines()
        reason = lines[0] if lines else type(exc).__name__
        raise CatalogueOpenError(
            f"cannot open the catalogue at {display_url(url)}: {reason}"
        ) from exc
    return catalogue, DataLayout(root)
