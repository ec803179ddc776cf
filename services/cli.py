"""The ``placeit`` command line (typer + rich)."""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from placeit.engine.meshes import MeshError
from placeit.schemas.search import MethodName

app = typer.Typer(
    name="placeit",
    help="Diverse, physically validated object placements by quality-diversity search.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)
scenarios_app = typer.Typer(help="The built-in scenario library.", no_args_is_help=True)
app.add_typer(scenarios_app, name="scenarios")

console = Console(stderr=True)
stdout = Console()


class _KeyValueFormatter(logging.Formatter):
    """``level=… logger=… msg=… key=value …``: structured, greppable logs."""

    _SKIP = set(logging.LogRecord("", 0, "", 0, "", None, None).__dict__) | {"message"}

    def format(self, record: logging.LogRecord) -> str:
        extra = {k: v for k, v in record.__dict__.items() if k not in self._SKIP}
        fields = " ".join(f"{k}={json.dumps(v, default=str)}" for k, v in extra.items())
        return f"level={record.levelname} logger={record.name} msg={record.getMessage()!r} {fields}"


def _configure_logging(verbose: bool) -> None:
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_KeyValueFormatter())
    root = logging.getLogger("placeit")
    root.handlers[:] = [handler]
    root.setLevel(logging.INFO if verbose else logging.WARNING)


@app.callback()
def _main(
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Log progress events.")] = False,
) -> None:
    _configure_logging(verbose)


def _fail(message: str) -> typer.Exit:
    console.print(f"[bold red]error:[/] {message}")
    return typer.Exit(code=2)


def _load(scenario: str):
    from placeit.engine.scenarios import load_scenario

    try:
        return load_scenario(scenario)
    except KeyError as exc:
        raise _fail(str(exc.args[0])) from exc
    except ValueError as exc:
        raise _fail(f"{scenario}: {exc}") from exc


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
    table = Table("name", "kind", "object", "support", "description")
    for r in rows:
        table.add_row(r["name"], r["kind"], r["object"], r["support"], r["description"])
    stdout.print(table)


@scenarios_app.command("show")
def scenarios_show(
    name: Annotated[str, typer.Argument(help="Built-in name or scenario YAML path.")],
) -> None:
    """Show a scenario: its spec, meshes and derived geometry."""
    from placeit.engine.scene import resolve_scenario

    spec = _load(name)
    try:
        resolved = resolve_scenario(spec)
    except MeshError as exc:
        raise _fail(str(exc)) from exc
    info = {
        "spec": spec.model_dump(mode="json"),
        "resolved": resolved.metadata(),
        "object_mesh": resolved.object.report.to_dict(),
        "object_hulls": len(resolved.object.hulls),
        "support_mesh": resolved.support.report.to_dict(),
        "support_is_convex": resolved.support.is_convex,
    }
    stdout.print_json(json.dumps(info, default=str))


def _progress() -> Progress:
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(),
        console=console,
        transient=False,
    )


def _run(
    scenario: str, method: MethodName, budget: int, seed: int, out: Path, dr: bool, workers: int
) -> None:
    import time

    from placeit.workers.local import JobRequest, run_job_locally
    from placeit.workers.pool import default_processes

    if budget < 1 or budget > 100_000_000:
        raise _fail(f"the budget must be between 1 and 100000000 evaluations, got {budget}")
    if workers < 0 or workers > 1024:
        raise _fail(f"--workers must be between 0 (all cores) and 1024, got {workers}")
    processes = workers or default_processes()
    spec = _load(scenario)
    request = JobRequest(scenario=spec, method=method, budget=budget, seed=seed, dr=dr)
    start = time.perf_counter()
    with _progress() as bar:
        search_task = bar.add_task("search", total=budget, info="")
        dr_task = bar.add_task("DR filter", total=None, info="", visible=False)

        def on_progress(p) -> None:
            rate = p.evaluations / max(time.perf_counter() - start, 1e-9)
            bar.update(
                search_task,
                completed=p.evaluations,
                info=f"cvg {p.coverage:.4f} · {p.filled} cells · {p.successes} successes · "
                f"{rate:.0f} evals/s",
            )

        def on_stage(stage: str, done: int, total: int) -> None:
            bar.update(dr_task, visible=True, completed=done, total=total)

        try:
            summary = run_job_locally(
                request, out, on_progress=on_progress, on_stage=on_stage, processes=processes
            )
        except MeshError as exc:
            raise _fail(str(exc)) from exc
        except OSError as exc:
            raise _fail(f"could not write the dataset to {out}: {exc}") from exc
    d = summary.to_dict()
    console.print(
        f"[bold green]done[/] {d['evaluations']} evaluations in {d['search_seconds']:.1f} s "
        f"({d['evals_per_s']:.0f} evals/s) · success rate {d['success_rate']:.3f} · "
        f"coverage {d['coverage']:.4f} ({d['filled_cells']} cells) · "
        f"{d['placements']} placements"
        + (f", {d['robust']} robust" if d["robust"] is not None else "")
    )
    console.print("statuses: " + ", ".join(f"{k} {v}" for k, v in d["statuses"].items()))
    for f in summary.files:
        console.print(f"wrote {f.path} ({f.rows} rows)")
    stdout.print_json(json.dumps(d, default=str))


@app.command()
def sample(
    scenario: Annotated[str, typer.Argument(help="Built-in scenario name or YAML path.")],
    n: Annotated[int, typer.Option("--n", help="Random evaluations.")] = 1000,
    seed: Annotated[int, typer.Option(help="Seed.")] = 0,
    out: Annotated[Path, typer.Option(help="Output folder.")] = Path("placeit-out"),
    dr: Annotated[bool, typer.Option(help="Run the DR filter on the placements.")] = True,
    workers: Annotated[int, typer.Option(help="Evaluation processes (0: all cores).")] = 0,
) -> None:
    """N random drops (rand_sample), DR on the placements, Parquet dataset in OUT."""
    _run(scenario, MethodName.RAND_SAMPLE, n, seed, out, dr, workers)


@app.command()
def run(
    scenario: Annotated[str, typer.Argument(help="Built-in scenario name or YAML path.")],
    method: Annotated[MethodName, typer.Option(help="Search method.")] = MethodName.CMA_MAE,
    budget: Annotated[int, typer.Option(help="Evaluations.")] = 20_000,
    seed: Annotated[int, typer.Option(help="Seed.")] = 0,
    out: Annotated[Path, typer.Option(help="Output folder.")] = Path("placeit-out"),
    dr: Annotated[bool, typer.Option(help="Run the DR filter on the placements.")] = True,
    workers: Annotated[int, typer.Option(help="Evaluation processes (0: all cores).")] = 0,
) -> None:
    """A search, then the DR filter on its archive, then the Parquet dataset in OUT."""
    _run(scenario, method, budget, seed, out, dr, workers)


def main() -> None:
    """Console-script entry point."""
    app()


if __name__ == "__main__":
    main()
