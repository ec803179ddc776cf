"""The REST service: ``placeit serve`` and its API keys (``placeit keys …``)."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from placeit.cli.app import app
from placeit.cli.options import DatabaseUrlOpt, DataDirOpt, ExecutorOpt, JsonOpt, RayAddressOpt
from placeit.cli.output import console, fail, stdout

keys_app = typer.Typer(help="API keys of the REST service.", no_args_is_help=True)
app.add_typer(keys_app, name="keys")


def _keys_command(
    fn: Callable[..., Any],
    *args: Any,
    show: Callable[[Any], None],
    as_json: bool,
    data_dir: Path | None,
    database_url: str | None,
) -> None:
    """Run a function of :mod:`placeit.api.keys_cli`: print its result as JSON, or ``show`` it."""
    from placeit.api.keys_cli import KeyCommandError

    try:
        result = fn(*args, data_dir=data_dir, database_url=database_url)
    except KeyCommandError as exc:
        raise fail(str(exc)) from exc
    if as_json:
        typer.echo(json.dumps(result))
    else:
        show(result)


@keys_app.command("create")
def keys_create(
    name: Annotated[str, typer.Argument(help="A unique name for the key.")],
    as_json: JsonOpt = False,
    data_dir: DataDirOpt = None,
    database_url: DatabaseUrlOpt = None,
) -> None:
    """Create an API key; it is printed once (only its hash is stored)."""
    from placeit.api.keys_cli import create_key

    def show(created: dict[str, Any]) -> None:
        console.print(f"API key {name!r} (id {created['id']}), shown once (a Bearer token):")
        typer.echo(created["key"])

    _keys_command(
        create_key, name, show=show, as_json=as_json, data_dir=data_dir, database_url=database_url
    )


@keys_app.command("list")
def keys_list(
    as_json: JsonOpt = False, data_dir: DataDirOpt = None, database_url: DatabaseUrlOpt = None
) -> None:
    """List API keys (names, ids, dates; never the keys)."""
    from placeit.api.keys_cli import list_keys

    def show(rows: list[dict[str, Any]]) -> None:
        table = Table("name", "id", "created", "revoked")
        for r in rows:
            table.add_row(r["name"], r["id"], r["created_at"], r["revoked_at"] or "")
        stdout.print(table)

    _keys_command(
        list_keys, show=show, as_json=as_json, data_dir=data_dir, database_url=database_url
    )


@keys_app.command("revoke")
def keys_revoke(
    name: Annotated[str, typer.Argument(help="Key name or id.")],
    as_json: JsonOpt = False,
    data_dir: DataDirOpt = None,
    database_url: DatabaseUrlOpt = None,
) -> None:
    """Revoke an API key (requests with it get 401 within PLACEIT_AUTH_CACHE_SECONDS)."""
    from placeit.api.keys_cli import revoke_key

    def show(revoked: dict[str, Any]) -> None:
        console.print(f"revoked {revoked['name']!r} at {revoked['revoked_at']}")

    _keys_command(
        revoke_key, name, show=show, as_json=as_json, data_dir=data_dir, database_url=database_url
    )


@app.command()
def serve(
    host: Annotated[str, typer.Option(help="Interface (0.0.0.0 to expose it).")] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="TCP port.")] = 8000,
    executor: ExecutorOpt = "auto",
    processes: Annotated[int, typer.Option(help="Local executor: processes (0: all cores).")] = 0,
    no_worker: Annotated[
        bool, typer.Option("--no-worker", help="API only (run `placeit worker` elsewhere).")
    ] = False,
    ray_address: RayAddressOpt = None,
    data_dir: DataDirOpt = None,
    database_url: DatabaseUrlOpt = None,
) -> None:
    """Run the REST API, one worker and a local Ray: SQLite and a data folder, one command."""
    from placeit.api.serve import main as serve_main

    raise typer.Exit(
        serve_main(
            host=host,
            port=port,
            executor=executor,
            processes=processes,
            worker=not no_worker,
            ray_address=ray_address,
            data_dir=data_dir,
            database_url=database_url,
        )
    )
