"""The ``placeit`` command line (typer + rich), one module per command group.

* :mod:`~placeit.cli.app`: the typer application, its options, logging and version;
* :mod:`~placeit.cli.output`: consoles, error exits, JSON output and the progress
  display (the stages' progress labels);
* :mod:`~placeit.cli.options` and :mod:`~placeit.cli.catalogue`: options and the
  catalogue, as several commands share them;
* the commands: :mod:`~placeit.cli.scenarios` (``scenarios list|show``),
  :mod:`~placeit.cli.run` (``run``, ``sample``, ``render``, ``report``),
  :mod:`~placeit.cli.deploy` (``deploy``),
  :mod:`~placeit.cli.jobs` (``submit``, ``jobs``, ``status``, ``cancel``, ``worker``,
  ``batch``), :mod:`~placeit.cli.datasets` (``datasets``, ``verify``, ``export``),
  :mod:`~placeit.cli.service` (``serve``, ``keys create|list|revoke``) and
  :mod:`~placeit.cli.mesh` (``mesh repair``).

Importing this package registers every command on :data:`app`.
"""

from __future__ import annotations

from placeit.cli.app import app

# isort: off
# The command groups register on `app` in this order: the order of `placeit --help`.
from placeit.cli import run, deploy, jobs, datasets, service, scenarios, mesh

# isort: on
from placeit.cli.output import StageBars, print_mesh_event
from placeit.cli.run import EXIT_INTERRUPTED, GRASP_CACHE_FOLDER

__all__ = [
    "EXIT_INTERRUPTED",
    "GRASP_CACHE_FOLDER",
    "StageBars",
    "_StageBars",
    "_print_mesh_event",
    "app",
    "datasets",
    "deploy",
    "jobs",
    "main",
    "mesh",
    "print_mesh_event",
    "run",
    "scenarios",
    "service",
]

_StageBars = StageBars
"""The name the tests (and earlier code) import."""
_print_mesh_event = print_mesh_event
"""The name the tests (and earlier code) import."""


def main() -> None:
    """Console-script entry point."""
    app()
