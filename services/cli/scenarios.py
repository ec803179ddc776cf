"""The built-in scenario library: ``placeit scenarios list|show``."""

from __future__ import annotations

import json
from typing import Annotated

import typer
from rich.table import Table

from placeit.cli.app import app
from placeit.cli.output import fail, stdout
from placeit.engine.meshes import MeshError

scenarios_app = typer.Typer(help="The built-in scenario library.", no_args_is_help=True)
app.add_typer(scenarios_app, name="scenarios")


def load_scenario_arg(scenario: str):
    """The scenario named by a command's argument (built-in name or YAML path), or exit 2."""
    from pydantic import ValidationError

    from placeit.engine.scenarios import load_scenario
    from placeit.schemas.errors import validation_message
    from placeit.schemas.scenario import ScenarioSpec

    try:
        return load_scenario(scenario)
    except KeyError as exc:
        raise fail(str(exc.args[0])) from exc
    except ValidationError as exc:
        raise fail(validation_message(exc, source=scenario, model=ScenarioSpec)) from exc
    except ValueError as exc:  # the message names the file already (e.g. a YAML error)
        text = str(exc)
        raise fail(text if scenario in text else f"{scenario}: {text}") from exc


@scenarios_app.command("list")
def scenarios_list(
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
) -> None:
    """List the built-in scenarios."""
    from placeit.engine.scenarios import builtin_scenario, builtin_scenario_names, scenario_kind

    rows = []
    for name in builtin_scenario_names():
        spec = builtin_scenario(name)
        rows.append(
            {
                "name": name,
                "kind": scenario_kind(name),
                "object": spec.object.mesh.describe(),
                "support": spec.support.mesh.describe(),
                "description": spec.description,
            }
        )
    if as_json:
        stdout.print_json(json.dumps(rows))
        return
    table = Table()
    table.add_column("name", no_wrap=True)  # names are what the user types: never cut
    table.add_column("kind", no_wrap=True)
    table.add_column("object", overflow="fold")
    table.add_column("support", overflow="fold")
    table.add_column("description", ratio=1)
    for r in rows:
        table.add_row(
            r["name"],
            r["kind"],
            r["object"].removeprefix("builtin:"),
            r["support"].removeprefix("builtin:"),
            r["description"],
        )
    stdout.print(table)


@scenarios_app.command("show")
def scenarios_show(
    name: Annotated[str, typer.Argument(help="Built-in name or scenario YAML path.")],
) -> None:
    """Show a scenario: its spec, meshes and derived geometry."""
    from placeit.engine.scene import resolve_scenario

    spec = load_scenario_arg(name)
    try:
        resolved = resolve_scenario(spec)
    except MeshError as exc:
        raise fail(str(exc)) from exc
    info = {
        "spec": spec.model_dump(mode="json"),
        "resolved": resolved.metadata(),
        "object_mesh": resolved.object.report.to_dict(),
        "object_hulls": len(resolved.object.hulls),
        "support_mesh": resolved.support.report.to_dict(),
        "support_is_convex": resolved.support.is_convex,
    }
    stdout.print_json(json.dumps(info, default=str))
