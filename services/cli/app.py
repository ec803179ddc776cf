"""The ``placeit`` typer application: its options, logging and version (no commands)."""

from __future__ import annotations

import json
import logging
import sys
from typing import Annotated

import typer

app = typer.Typer(
    name="placeit",
    help="Diverse, physically validated object placements by quality-diversity search.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)


class _KeyValueFormatter(logging.Formatter):
    """``level=… logger=… msg=… key=value …``: structured, greppable logs."""

    _SKIP = set(logging.LogRecord("", 0, "", 0, "", None, None).__dict__) | {"message"}

    def format(self, record: logging.LogRecord) -> str:
        extra = {  # Ray adds _ray_timestamp_ns to every record in its processes: noise here
            k: v
            for k, v in record.__dict__.items()
            if k not in self._SKIP and not k.startswith("_ray")
        }
        fields = " ".join(f"{k}={json.dumps(v, default=str)}" for k, v in extra.items())
        return f"level={record.levelname} logger={record.name} msg={record.getMessage()!r} {fields}"


def _configure_logging(verbose: bool) -> None:
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_KeyValueFormatter())
    root = logging.getLogger("placeit")
    root.handlers[:] = [handler]
    root.setLevel(logging.INFO if verbose else logging.WARNING)


def _print_version(value: bool) -> None:
    if value:
        import importlib.metadata
        import platform

        versions = {
            name: importlib.metadata.version(name) for name in ("placeit", "pybullet", "ribs")
        }
        typer.echo(
            f"placeit {versions['placeit']} (pybullet {versions['pybullet']}, pyribs "
            f"{versions['ribs']}, Python {platform.python_version()})"
        )
        raise typer.Exit()


@app.callback()
def _main(
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Log progress events.")] = False,
    version: Annotated[
        bool,
        typer.Option(
            "--version",
            callback=_print_version,
            is_eager=True,
            help="Print the version of placeit and of its physics and QD libraries.",
        ),
    ] = False,
) -> None:
    _configure_logging(verbose)
