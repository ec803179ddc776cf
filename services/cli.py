"""The ``placeit`` command line (typer + rich)."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Annotated, Any, ClassVar

import typer
from rich import box
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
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


def _fail(message: str) -> typer.Exit:
    from rich.markup import escape

    console.print(f"[bold red]error:[/] {escape(message)}", soft_wrap=True, highlight=False)
    return typer.Exit(code=2)


def _load(scenario: str):
    from pydantic import ValidationError

    from placeit.engine.scenarios import load_scenario
    from placeit.schemas.errors import validation_message
    from placeit.schemas.scenario import ScenarioSpec

    try:
        return load_scenario(scenario)
    except KeyError as exc:
        raise _fail(str(exc.args[0])) from exc
    except ValidationError as exc:
        raise _fail(validation_message(exc, source=scenario, model=ScenarioSpec)) from exc
    except ValueError as exc:  # the message names the file already (e.g. a YAML error)
        text = str(exc)
        raise _fail(text if scenario in text else f"{scenario}: {text}") from exc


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


JsonOpt = Annotated[bool, typer.Option("--json", help="Print JSON.")]
ReportOpt = Annotated[
    bool,
    typer.Option(help="End with the report (OUT/report/report.html: heatmap, modes, renders)."),
]
OverwriteOpt = Annotated[
    bool,
    typer.Option(
        "--overwrite", help="Replace an existing dataset in the output folder (else refused)."
    ),
]


def _progress() -> Progress:
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(),
        TextColumn("eta"),
        TimeRemainingColumn(),
        console=console,
        transient=False,
    )


class _StageBars:
    """Progress of a job's stages: rich bars on a terminal, plain lines otherwise.

    Without a terminal (a log, ``nohup``, CI) each stage gets a line when it starts and
    then, while it runs, a line with its count, elapsed time and estimate at most every
    ``every_s`` seconds: a 20-minute stage is not silent in a log.

    Args:
        bar: the rich progress display, or None for plain lines.
        every_s: seconds between two plain progress lines of one stage.
        clock: monotonic seconds (a parameter so that tests can drive it).
    """

    _LABELS: ClassVar[dict[str, str]] = {
        "prepare": "preparing meshes",
        "search": "search",
        "dr": "DR filter",
        "grasps": "grasp search (QDGP)",
        "pairs": "grasp–place pairs (QDGP)",
        "crosscheck": "cross-check in MuJoCo",
        "dataset": "writing the dataset",
        "analysis": "report",
    }
    _COUNTED: ClassVar[tuple[str, ...]] = ("search", "dr", "grasps", "pairs", "analysis")

    def __init__(
        self,
        bar: Progress | None,
        *,
        every_s: float = 30.0,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        self._bar = bar
        self._every_s = every_s
        self._clock = clock
        self._tasks: dict[str, Any] = {}
        self._stage: str | None = None
        self._start = clock()
        self._last_line = self._start

    def _info(self, p: Any, elapsed: float) -> str:
        if p.stage != "search":
            return ""
        rate = p.stage_done / max(elapsed, 1e-9)
        return (
            f"cvg {p.coverage:.4f} · {p.filled} cells · {p.successes} successes · "
            f"{rate:.0f} evals/s"
        )

    def __call__(self, p: Any) -> None:
        now = self._clock()
        if p.stage != self._stage:
            self._stage = p.stage
            self._start = self._last_line = now
            if self._bar is None and p.stage != "done":  # the summary line follows
                console.print(f"{self._LABELS.get(p.stage, p.stage)} …", highlight=False)
        if p.stage not in self._COUNTED:
            return
        info = self._info(p, now - self._start)
        if self._bar is None:
            if now - self._last_line >= self._every_s and p.stage_total:
                self._last_line = now
                eta = "" if p.eta_seconds is None else f", about {p.eta_seconds:.0f} s left"
                console.print(
                    f"  {self._LABELS[p.stage]}: {p.stage_done}/{p.stage_total} "
                    f"({100 * p.stage_done / p.stage_total:.0f} %) after {now - self._start:.0f} s"
                    f"{eta}" + (f" · {info}" if info else ""),
                    highlight=False,
                    soft_wrap=True,  # one line per report in a log, however long
                )
            return
        if p.stage not in self._tasks:
            self._tasks[p.stage] = self._bar.add_task(
                self._LABELS[p.stage], total=p.stage_total or None, info=info
            )
        self._bar.update(
            self._tasks[p.stage], completed=p.stage_done, total=p.stage_total or None, info=info
        )


def _print_mesh_event(event: Any) -> None:
    """Mesh preparation as the user should see it (decompositions, warnings).

    Warnings about the built-in library's own meshes (the YCB mug is not watertight,
    and so on) are known and handled; they go to the log (``-v``) only, so that a first
    run of a built-in scenario does not open with an alarm about our own data.
    """
    from rich.markup import escape

    if event.kind == "warning" and event.source.startswith("builtin:"):
        return
    if event.kind == "warning":
        console.print(f"[yellow]warning:[/] {escape(event.message)}", soft_wrap=True)
    elif event.kind == "prepare":
        console.print(f"preparing meshes: {escape(event.message)}", soft_wrap=True)
    elif event.kind == "prepared":
        console.print(f"  done: {escape(event.message)}", soft_wrap=True)


EXIT_INTERRUPTED = 130
"""Exit code of a ``run``/``sample`` stopped by Ctrl-C or SIGTERM (128 + SIGINT)."""


@contextlib.contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """SIGTERM ends ``run``/``sample`` the way Ctrl-C does: helpers stopped, nothing written.

    SIGTERM's default action would end the program before its clean-up, leaving the
    half-written staging folder beside OUT. The handler first ends this process's
    worker processes (the pool's: the clean-up then does not wait for their chunks),
    then raises KeyboardInterrupt in the main thread, which unwinds like Ctrl-C. The
    previous handler is restored on exit; outside the main thread nothing is changed.
    """
    import multiprocessing
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, _frame: object) -> None:
        logging.getLogger("placeit.cli").warning(
            "signal received; stopping, nothing is written",
            extra={"action": "signal", "signal": signal.Signals(signum).name},
        )
        for child in multiprocessing.active_children():
            child.terminate()
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _run(
    scenario: str,
    method: MethodName,
    budget: int,
    seed: int,
    out: Path,
    dr_trials: int | None,
    workers: int,
    *,
    budget_option: str,
    as_json: bool,
    overwrite: bool,
    report: bool,
    placements: str = "elites",
    qdgp: dict[str, Any] | None = None,
    grasp_cache: Path | None = None,
) -> None:
    from pydantic import ValidationError

    from placeit.schemas.jobs import MAX_BUDGET, JobSpec
    from placeit.workers.executors import LocalExecutor
    from placeit.workers.local import EvaluationProcessError, default_processes

    if not 1 <= budget <= MAX_BUDGET:
        raise _fail(
            f"{budget_option} (the number of evaluations, the job's budget) must be between 1 "
            f"and {MAX_BUDGET}, got {budget}"
        )
    if workers < 0 or workers > 1024:
        raise _fail(f"--workers must be between 0 (all cores) and 1024, got {workers}")
    processes = workers or default_processes()
    loaded = _load(scenario)
    try:
        spec = JobSpec(
            scenario=loaded,
            scenario_ref=scenario,
            method=method,
            budget=budget,
            seed=seed,
            dr={"trials": dr_trials} if dr_trials is not None else {},
            placements=placements,
            report=report,
            qdgp=qdgp,
        )
    except ValidationError as exc:
        from placeit.workers.jobs import format_validation_error

        raise _fail(format_validation_error(exc, "options")) from exc
    if spec.qdgp is not None and grasp_cache is None:
        grasp_cache = out.absolute().parent / GRASP_CACHE_FOLDER
    from placeit.datasets.card import write_card
    from placeit.datasets.files import check_output_folder, relocated, replace_folder

    try:  # refused before any work, not after it
        check_output_folder(out, overwrite=overwrite)
    except FileExistsError as exc:
        raise _fail(str(exc)) from exc
    interactive = console.is_terminal
    with (
        _sigterm_as_interrupt(),
        _progress() if interactive else contextlib.nullcontext() as bar,
    ):
        try:
            with replace_folder(out, overwrite=overwrite) as staging:
                summary = LocalExecutor(processes=processes).run(
                    spec,
                    staging,
                    on_progress=_StageBars(bar if interactive else None),
                    on_mesh_event=_print_mesh_event,
                    grasp_dir=grasp_cache,
                )
                write_card(staging)
        except MeshError as exc:
            raise _fail(str(exc)) from exc
        except FileExistsError as exc:
            raise _fail(str(exc)) from exc
        except OSError as exc:
            raise _fail(f"could not write the dataset to {out}: {exc}") from exc
        except EvaluationProcessError as exc:
            raise _fail(f"{exc} Nothing was written to {out}.") from exc
        except KeyboardInterrupt:
            console.print(f"stopped: nothing was written to {out}", highlight=False)
            raise typer.Exit(code=EXIT_INTERRUPTED) from None
    summary = dataclasses.replace(summary, files=relocated(summary.files, out))
    d = summary.to_dict()
    console.print(
        f"[bold green]done[/] {d['evaluations']} evaluations in {d['search_seconds']:.1f} s "
        f"({d['evals_per_s'] or 0:.0f} evals/s) · success rate {d['success_rate']:.3f} · "
        f"coverage {d['coverage']:.4f} ({d['filled_cells']} cells) · "
        f"{d['placements']} placements"
        + (
            f", {d['robust']} robust (DR {d['dr_seconds']:.1f} s)"
            if d["robust"] is not None
            else ""
        ),
        soft_wrap=True,
    )
    console.print(
        "statuses: " + ", ".join(f"{k} {v}" for k, v in d["statuses"].items()), soft_wrap=True
    )
    if summary.qdgp is not None:
        q = summary.qdgp
        share = "n/a" if q["valid_share"] is None else f"{q['valid_share']:.3f}"
        console.print(
            f"QDGP: {q['grasps']} grasps ({q['grasp_filled_cells']} cells, "
            f"{q['grasp_evaluations']} grasp evaluations"
            + (", from the cache" if q["grasps_from_cache"] else "")
            + f") · {q['pairs_checked']} pairs checked at {q['placements_paired']} placements, "
            f"{q['valid_pairs']} valid (share {share} of {q['releases_simulated']} releases) · "
            f"{q['placements_with_a_valid_pair']} placements with a valid pair",
            soft_wrap=True,
        )
    for f in summary.files:
        console.print(f"wrote {f.path} ({f.rows} rows)")
    if spec.report:
        console.print(f"report: {out / 'report' / 'report.html'}")
    if as_json:
        typer.echo(json.dumps(d, default=str))


DrTrialsOpt = Annotated[
    int | None,
    typer.Option(
        "--dr-trials",
        min=0,
        help="M, DR perturbations per placement (0: no DR filter; default: the scenario's).",
        show_default=False,
    ),
]
DrOpt = Annotated[
    bool, typer.Option(help="Run the DR filter on the placements (--no-dr: --dr-trials 0).")
]


GRASP_CACHE_FOLDER = ".placeit-grasps"
"""``placeit run --qdgp``'s default grasp cache: this folder beside OUT."""


def _dr_trials(dr: bool, dr_trials: int | None) -> int | None:
    if not dr:
        return 0
    return dr_trials


@app.command()
def sample(
    scenario: Annotated[str, typer.Argument(help="Built-in scenario name or YAML path.")],
    n: Annotated[int, typer.Option("--n", help="Random evaluations.")] = 1000,
    seed: Annotated[int, typer.Option(help="Seed.")] = 0,
    out: Annotated[Path, typer.Option(help="Output folder.")] = Path("placeit-out"),
    dr: DrOpt = True,
    dr_trials: DrTrialsOpt = None,
    workers: Annotated[int, typer.Option(help="Evaluation processes (0: all cores).")] = 0,
    report: ReportOpt = True,
    overwrite: OverwriteOpt = False,
    as_json: JsonOpt = False,
) -> None:
    """N random drops (rand_sample), DR on every success, Parquet dataset in OUT.

    Every successful drop is a placement (``run`` keeps one elite per archive cell).

    Example: placeit sample mug-on-table --n 2000 --seed 0 --out out/mug
    """
    _run(
        scenario,
        MethodName.RAND_SAMPLE,
        n,
        seed,
        out,
        _dr_trials(dr, dr_trials),
        workers,
        budget_option="--n",
        as_json=as_json,
        overwrite=overwrite,
        report=report,
        placements="successes",
    )


@app.command()
def run(
    scenario: Annotated[str, typer.Argument(help="Built-in scenario name or YAML path.")],
    method: Annotated[MethodName, typer.Option(help="Search method.")] = MethodName.CMA_MAE,
    budget: Annotated[int, typer.Option(help="Evaluations.")] = 20_000,
    seed: Annotated[int, typer.Option(help="Seed.")] = 0,
    out: Annotated[Path, typer.Option(help="Output folder.")] = Path("placeit-out"),
    dr: DrOpt = True,
    dr_trials: DrTrialsOpt = None,
    workers: Annotated[int, typer.Option(help="Evaluation processes (0: all cores).")] = 0,
    report: ReportOpt = True,
    overwrite: OverwriteOpt = False,
    as_json: JsonOpt = False,
    qdgp: Annotated[
        bool,
        typer.Option(
            "--qdgp",
            help="Then QDGP: a grasp search of the object and every placement paired with "
            "its grasps (grasps.parquet, grasp_place_pairs.parquet, valid_grasps).",
        ),
    ] = False,
    grasp_budget: Annotated[
        int | None,
        typer.Option(help="QDGP grasp evaluations (default 2000).", show_default=False),
    ] = None,
    grasp_method: Annotated[
        str | None,
        typer.Option(help="QDGP grasp search optimiser (default me_scs).", show_default=False),
    ] = None,
    pairs_per_placement: Annotated[
        int | None,
        typer.Option(
            help="QDGP release simulations per placement (default 20).", show_default=False
        ),
    ] = None,
    pair_placements: Annotated[
        int | None,
        typer.Option(
            help="QDGP: placements paired at most, robust first (default: all).",
            show_default=False,
        ),
    ] = None,
    grasp_cache: Annotated[
        Path | None,
        typer.Option(
            help=f"QDGP grasp cache folder (default: {GRASP_CACHE_FOLDER} beside OUT).",
            show_default=False,
        ),
    ] = None,
) -> None:
    """A search, then the DR filter on its archive (then QDGP), then the Parquet dataset in OUT.

    With --qdgp the grasps of the object are searched once per object, hand and grasp
    parameters and cached in --grasp-cache (default: .placeit-grasps beside OUT), so
    scenarios of the same object share them.

    Example: placeit run mug-on-table --method cma_mae --budget 20000 --seed 0 --out out/mug-cma
    """
    qdgp_options = {
        k: v
        for k, v in (
            ("grasp_budget", grasp_budget),
            ("grasp_method", grasp_method),
            ("pairs_per_placement", pairs_per_placement),
            ("max_placements", pair_placements),
        )
        if v is not None
    }
    if (qdgp_options or grasp_cache is not None) and not qdgp:
        raise _fail(
            "--grasp-budget, --grasp-method, --pairs-per-placement, --pair-placements and "
            "--grasp-cache are QDGP options: add --qdgp"
        )
    _run(
        scenario,
        method,
        budget,
        seed,
        out,
        _dr_trials(dr, dr_trials),
        workers,
        budget_option="--budget",
        as_json=as_json,
        overwrite=overwrite,
        report=report,
        qdgp=qdgp_options if qdgp else None,
        grasp_cache=grasp_cache,
    )


# --------------------------------------------------------------------------- jobs
#
# Jobs, workers, datasets and batches (DESIGN.md §6c, §7). Every command takes
# --data-dir (PLACEIT_DATA_DIR, default ./placeit-data) and --database-url
# (PLACEIT_DATABASE_URL, default: SQLite in the data folder).

DataDirOpt = Annotated[
    Path | None,
    typer.Option(
        "--data-dir",
        envvar="PLACEIT_DATA_DIR",
        help="Data folder (datasets, checkpoints, SQLite catalogue). Default ./placeit-data.",
        show_default=False,
    ),
]
DatabaseUrlOpt = Annotated[
    str | None,
    typer.Option(
        "--database-url",
        envvar="PLACEIT_DATABASE_URL",
        help="Catalogue database URL (sqlite:///… or postgresql+psycopg://…). "
        "Default: SQLite in the data folder.",
        show_default=False,
    ),
]
ExecutorOpt = Annotated[
    str,
    typer.Option(
        "--executor",
        help="auto (Ray runtime if installed, else local), local, ray or ray-task.",
    ),
]
RayAddressOpt = Annotated[
    str | None,
    typer.Option(
        "--ray-address",
        envvar="RAY_ADDRESS",
        help="Ray cluster address (default: RAY_ADDRESS, else a local Ray instance).",
        show_default=False,
    ),
]


@contextlib.contextmanager
def _catalogue(data_dir: Path | None, database_url: str | None) -> Iterator[Any]:
    """Opens (and migrates) the catalogue; yields (queue, repository, layout)."""
    from sqlalchemy.exc import SQLAlchemyError

    from placeit.catalog import JobQueue, Repository, make_engine, upgrade
    from placeit.config import DataLayout, data_dir_from_env, database_url_from_env

    root = data_dir_from_env(data_dir)
    url = database_url_from_env(root, database_url)
    try:
        engine = make_engine(url)
    except (ValueError, SQLAlchemyError) as exc:
        raise _fail(f"cannot use the catalogue database {url!r}: {exc}") from exc
    try:
        try:
            upgrade(engine)
        except (SQLAlchemyError, OSError) as exc:
            raise _fail(f"cannot open the catalogue at {_safe_url(url)}: {_one_line(exc)}") from exc
        yield JobQueue(engine), Repository(engine), DataLayout(root)
    finally:
        engine.dispose()


def _safe_url(url: str) -> str:
    from sqlalchemy import make_url

    try:
        return make_url(url).render_as_string(hide_password=True)
    except Exception:
        return "<unparsable URL>"


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def _catalog_errors() -> tuple[type[BaseException], ...]:
    from placeit.catalog import CatalogError

    return (CatalogError,)


def _short_ids(ids: list[str], minimum: int = 8) -> dict[str, str]:
    """Each id's shortest prefix (at least ``minimum`` characters) unique among ``ids``."""
    out: dict[str, str] = {}
    for ident in ids:
        length = minimum
        while length < len(ident) and any(
            other != ident and other.startswith(ident[:length]) for other in ids
        ):
            length += 1
        out[ident] = ident[:length]
    return out


def _print_json(data: object) -> None:
    stdout.print_json(json.dumps(data, default=str))


_PREFIX_SCAN = 1000
"""How many of the newest jobs / datasets a unique id prefix is looked for in."""


def _by_prefix(ident: str, candidates: list[str], what: str) -> str | None:
    """The one id of ``candidates`` that starts with ``ident`` (None: none does).

    Raises:
        typer.Exit: several do (the message lists them).
    """
    matches = [c for c in candidates if c.startswith(ident)]
    if len(matches) > 1:
        shown = ", ".join(sorted(matches)[:5])
        raise _fail(f"{ident!r} is the start of several {what} ids ({shown}); give more of it")
    return matches[0] if matches else None


def _get_dataset(repo: Any, queue: Any, ident: str) -> Any:
    """A dataset by its id, the id of the job that produced it, or a unique prefix of either."""
    from placeit.catalog import DatasetNotFound

    for lookup in (repo.get_dataset, repo.get_dataset_for_job):
        try:
            return lookup(ident)
        except DatasetNotFound:
            continue
    if len(ident) >= 4:
        datasets = repo.list_datasets(limit=_PREFIX_SCAN)
        found = _by_prefix(ident, [d.id for d in datasets], "dataset")
        if found is None:
            job = _by_prefix(ident, [d.job_id for d in datasets], "job")
            found = next((d.id for d in datasets if d.job_id == job), None)
        if found is not None:
            return repo.get_dataset(found)
    raise _fail(
        f"no dataset {ident!r} (give a dataset id, the id of a succeeded job, or a unique "
        "start of one; see `placeit datasets`)"
    )


def _get_job(queue: Any, ident: str) -> Any:
    """A job by its id or a unique prefix of it."""
    from placeit.catalog import JobNotFound

    try:
        return queue.get(ident)
    except JobNotFound:
        pass
    if len(ident) >= 4:
        found = _by_prefix(ident, [j.id for j in queue.list_jobs(limit=_PREFIX_SCAN)], "job")
        if found is not None:
            return queue.get(found)
    raise _fail(f"no job {ident!r} (give its id or a unique start of it; see `placeit jobs`)")


@app.command()
def submit(
    spec_file: Annotated[Path, typer.Argument(metavar="SPEC.yaml", help="Job spec (YAML).")],
    as_json: JsonOpt = False,
    data_dir: DataDirOpt = None,
    database_url: DatabaseUrlOpt = None,
) -> None:
    """Queue a job: scenario, method, budget, seed, dr, search overrides."""
    from placeit.workers.jobs import InvalidJobSpec, load_job_spec_file, submit_job

    try:
        spec = load_job_spec_file(spec_file)
    except InvalidJobSpec as exc:
        raise _fail(str(exc)) from exc
    with _catalogue(data_dir, database_url) as (queue, _repo, _layout):
        job = submit_job(queue, spec)
    if as_json:
        _print_json({"id": job.id, "status": str(job.status), "budget": job.budget})
        return
    console.print(
        f"queued job [bold]{job.id}[/] ({spec.scenario_name}, {spec.method.value}, "
        f"{spec.budget} evaluations, seed {spec.seed}); run `placeit worker` to process it"
    )
    stdout.print(job.id)


@app.command("jobs")
def jobs_list(
    status: Annotated[
        str | None,
        typer.Option("--status", help="Only jobs in this status (queued, running, …)."),
    ] = None,
    limit: Annotated[int, typer.Option(help="At most this many (newest first).")] = 100,
    as_json: JsonOpt = False,
    data_dir: DataDirOpt = None,
    database_url: DatabaseUrlOpt = None,
) -> None:
    """List jobs, newest first."""
    from placeit.catalog import JobStatus
    from placeit.workers.jobs import job_status

    if status is not None and status not in {s.value for s in JobStatus}:
        raise _fail(
            f"unknown status {status!r}; use one of {', '.join(s.value for s in JobStatus)}"
        )
    if not 1 <= limit <= 1000:
        raise _fail(f"--limit must be in 1..1000, got {limit}")
    with _catalogue(data_dir, database_url) as (queue, _repo, _layout):
        jobs = queue.list_jobs(status=status, limit=limit)
    rows = [job_status(j) for j in jobs]
    if as_json:
        _print_json(rows)
        return
    short_job = _short_ids([r["id"] for r in rows])
    short_ds = _short_ids([r["dataset_id"] for r in rows if r["dataset_id"]])
    table = Table(caption="ids are unique prefixes: every command accepts them")
    for name in ("id", "status", "scenario", "method", "seed", "evaluations", "dataset"):
        table.add_column(name, no_wrap=True)
    table.add_column("error", ratio=1, overflow="fold")
    for r in rows:
        table.add_row(
            short_job[r["id"]],
            r["status"],
            str(r["scenario"]),
            str(r["method"]),
            str(r["seed"]),
            f"{r['evaluations']}/{r['budget']}",
            short_ds.get(r["dataset_id"], ""),
            (r["last_error"] or "").splitlines()[0][:60] if r["last_error"] else "",
        )
    stdout.print(table)


@app.command()
def status(
    job_id: Annotated[str, typer.Argument(metavar="ID", help="Job id.")],
    as_json: JsonOpt = False,
    watch: Annotated[
        bool, typer.Option("--watch", help="Show a live progress bar until the job ends.")
    ] = False,
    interval: Annotated[float, typer.Option(help="Seconds between polls with --watch.")] = 1.0,
    data_dir: DataDirOpt = None,
    database_url: DatabaseUrlOpt = None,
) -> None:
    """Show a job: status, evaluations / budget, dataset (--watch: a live progress bar)."""
    import time

    from placeit.workers.jobs import job_status

    if not 0.05 <= interval <= 3600:
        raise _fail(f"--interval must be between 0.05 and 3600 s, got {interval}")
    with _catalogue(data_dir, database_url) as (queue, _repo, _layout):
        job = _get_job(queue, job_id)
        if watch and not job.status.is_terminal:
            with _progress() as bar:
                task = bar.add_task(f"job {job.id[:8]}", total=job.budget, info="")
                while True:
                    p = job.progress
                    info = f"{job.status}"
                    if "coverage" in p:
                        info += f" · cvg {float(p['coverage']):.4f}"
                    if p.get("stage"):
                        info += f" · {p['stage']}"
                    if job.attempts > 1:
                        info += f" · attempt {job.attempts}"
                    bar.update(task, completed=job.evaluations, total=job.budget, info=info)
                    if job.status.is_terminal:
                        break
                    time.sleep(interval)
                    job = queue.get(job.id)
    d = job_status(job)
    if as_json:
        _print_json(d)
    else:
        table = Table(show_header=False)
        for key in (
            "id",
            "status",
            "scenario",
            "method",
            "seed",
            "evaluations",
            "budget",
            "attempts",
            "dataset_id",
            "last_error",
            "created_at",
            "finished_at",
        ):
            value = d.get(key)
            table.add_row(key, "" if value is None else str(value))  # fmt: skip
        stdout.print(table)
    if watch and job.status != "succeeded":
        raise typer.Exit(code=1)


@app.command()
def cancel(
    job_id: Annotated[str, typer.Argument(metavar="ID", help="Job id.")],
    as_json: JsonOpt = False,
    data_dir: DataDirOpt = None,
    database_url: DatabaseUrlOpt = None,
) -> None:
    """Cancel a job: a queued job at once, a running one at its worker's next heartbeat."""
    from placeit.catalog import JobNotFound

    with _catalogue(data_dir, database_url) as (queue, _repo, _layout):
        try:
            job = queue.request_cancel(_get_job(queue, job_id).id)
        except JobNotFound:
            raise _fail(f"no job {job_id!r} (see `placeit jobs`)") from None
    d = {"id": job.id, "status": str(job.status), "cancel_requested": job.cancel_requested}
    if as_json:
        _print_json(d)
        return
    if job.status == "cancelled":
        console.print(f"job {job.id} cancelled")
    elif job.status == "running":
        console.print(f"job {job.id} is running; its worker stops it at the next heartbeat")
    else:
        console.print(f"job {job.id} already finished ({job.status}); nothing to cancel")


@app.command("datasets")
def datasets_list(
    as_json: JsonOpt = False,
    limit: Annotated[int, typer.Option(help="At most this many (newest first).")] = 100,
    data_dir: DataDirOpt = None,
    database_url: DatabaseUrlOpt = None,
) -> None:
    """List catalogued datasets, newest first, with the state of their files.

    ``state`` is the worst of the files' (ok, unverified, corrupt, missing), from one
    ``stat`` each (``placeit verify ID`` hashes them).
    """
    from placeit.datasets.catalogue import dataset_state, quick_check

    if not 1 <= limit <= 1000:
        raise _fail(f"--limit must be in 1..1000, got {limit}")
    with _catalogue(data_dir, database_url) as (_queue, repo, _layout):
        datasets = repo.list_datasets(limit=limit)
    rows = []
    for ds in datasets:
        spec = ds.meta.get("job_spec") or {}
        scenario = spec.get("scenario")
        health = [quick_check(f) for f in ds.files]  # one stat per file, never a read
        rows.append(
            {
                "id": ds.id,
                "job_id": ds.job_id,
                "path": ds.path,
                "created_at": ds.created_at.isoformat(),
                "scenario": scenario.get("name") if isinstance(scenario, dict) else scenario,
                "method": spec.get("method"),
                "seed": spec.get("seed"),
                "state": dataset_state(health).value,
                "files": [
                    {
                        "name": f.name,
                        "rows": f.rows,
                        "bytes": f.bytes,
                        "sha256": f.sha256,
                        "state": h.state.value,
                        "problem": h.problem,
                    }
                    for f, h in zip(ds.files, health, strict=True)
                ],
            }
        )
    if as_json:
        _print_json(rows)
        return
    short_ds = _short_ids([r["id"] for r in rows])
    short_job = _short_ids([r["job_id"] for r in rows])
    table = Table(
        caption="newest first; ids are unique prefixes (every command accepts them); "
        "--json adds dates, sizes and sha256s",
        box=box.SIMPLE_HEAD,
        pad_edge=False,
        collapse_padding=True,
    )
    for name in ("id", "job", "scenario", "method", "seed"):
        table.add_column(name, no_wrap=True)
    table.add_column("rows per file", ratio=1, min_width=12, overflow="fold")
    for r in rows:
        counts = ", ".join(
            f"{f['rows']} {f['name'].removesuffix('.parquet')}{_state_note(f['state'])}"
            for f in r["files"]
        )
        table.add_row(
            short_ds[r["id"]], short_job[r["job_id"]], str(r["scenario"]), str(r["method"]),
            str(r["seed"]), counts,
        )  # fmt: skip
    stdout.print(table)
    damaged = [r for r in rows if r["state"] in ("corrupt", "missing")]
    for r in damaged:
        problems = "; ".join(f["problem"] for f in r["files"] if f["problem"])
        console.print(
            f"dataset {short_ds[r['id']]} is {r['state']}: {problems}. "
            f"Check it with `placeit verify {short_ds[r['id']]}`; re-run its job to replace it."
        )
    if any(r["state"] == "unverified" for r in rows):
        console.print(
            "unverified: a file changed since it was hashed (or was never hashed); "
            "`placeit verify ID` hashes it."
        )


_STATE_STYLE = {
    "unverified": "[yellow]unverified[/yellow]",
    "corrupt": "[bold red]corrupt[/bold red]",
    "missing": "[bold red]missing[/bold red]",
}


def _state_note(state: str) -> str:
    """`` corrupt`` (styled) after a damaged file's name in a table; nothing when ok."""
    return f" {_STATE_STYLE[state]}" if state in _STATE_STYLE else ""


@app.command()
def verify(
    ident: Annotated[
        str,
        typer.Argument(
            metavar="ID_OR_FOLDER",
            help="Dataset id (or its job's id), or (with --physics) a dataset folder.",
        ),
    ],
    physics: Annotated[
        bool,
        typer.Option(
            "--physics", help="Re-simulate a sample of placements and compare their labels."
        ),
    ] = False,
    engine: Annotated[
        str, typer.Option(help="--physics: mujoco (the cross-check) or bullet (its own engine).")
    ] = "mujoco",
    sample: Annotated[
        int, typer.Option(min=1, help="--physics: placements re-simulated (random sample).")
    ] = 200,
    min_agreement: Annotated[
        float,
        typer.Option(
            min=0.0, max=1.0, help="--physics: exit 1 below this share of agreeing labels."
        ),
    ] = 0.99,
    max_disagreements: Annotated[
        int,
        typer.Option(
            min=0,
            help="--physics: exit 1 when more disagreeing placements than this moved beyond "
            "the 'stays' tolerance (5 mm or 5° in 1 s at rest).",
        ),
    ] = 0,
    seed: Annotated[int, typer.Option(help="--physics: seed of the sample.")] = 0,
    as_json: JsonOpt = False,
    data_dir: DataDirOpt = None,
    database_url: DatabaseUrlOpt = None,
) -> None:
    """Check a dataset: its files against the catalogue, or (--physics) its labels.

    --physics puts a sample of placements back at their stored poses in a scene rebuilt
    from the dataset's own files and meshes, 1 s at rest, then the dataset's own DR
    perturbations, and compares stays / robust (Bullet) or mj_stays / mj_robust (MuJoCo).
    Every disagreeing placement is listed (eval_index, labels, how far it moved).

    Example: placeit verify out/mug-cma --physics --engine mujoco --sample 200 --json
    """
    if physics:
        _verify_physics(
            ident, engine, sample, min_agreement, max_disagreements, seed, as_json,
            data_dir, database_url,
        )  # fmt: skip
        return
    from placeit.datasets.catalogue import verify_dataset

    with _catalogue(data_dir, database_url) as (queue, repo, _layout):
        dataset = _get_dataset(repo, queue, ident)
    from rich.markup import escape

    report = verify_dataset(dataset)
    if as_json:
        _print_json(report.to_dict())
    else:
        for f in report.files:
            mark = "[green]ok[/]" if f.ok else "[bold red]MISMATCH[/]"
            detail = f"{f.rows} rows, {f.bytes} bytes" if f.ok else "; ".join(f.problems)
            console.print(f"{mark} {f.name}: {escape(detail)}", soft_wrap=True)
    if not report.ok:
        bad = ", ".join(f.name for f in report.files if not f.ok)
        console.print(
            f"[bold red]error:[/] dataset {dataset.id} does not match the catalogue: {bad}"
        )
        raise typer.Exit(code=1)
    console.print(f"dataset {dataset.id}: {len(report.files)} files verified")


_DISAGREEMENTS_SHOWN = 50
"""Disagreeing placements ``verify --physics`` prints (``--json`` lists every one)."""


def _verify_physics(
    ident: str,
    engine: str,
    sample: int,
    min_agreement: float,
    max_disagreements: int,
    seed: int,
    as_json: bool,
    data_dir: Path | None,
    database_url: str | None,
) -> None:
    from placeit.datasets.analysis import AnalysisError
    from placeit.datasets.physics import verify_physics

    if engine not in ("mujoco", "bullet"):
        raise _fail(f"--engine must be mujoco or bullet, got {engine!r}")
    folder, mesh_dir = _dataset_folder(ident, data_dir, database_url)
    try:
        report = verify_physics(
            folder, engine=engine, sample=sample, seed=seed, mesh_dir=mesh_dir,
            min_agreement=min_agreement, max_disagreements=max_disagreements,
        )  # type: ignore[arg-type]  # fmt: skip
    except (AnalysisError, MeshError, ValueError) as exc:
        raise _fail(str(exc)) from exc
    if as_json:
        _print_json(report.to_dict())
    else:
        robust = (
            "" if report.robust_agreement is None
            else f", DR labels agree on {report.robust_agreement:.1%}"
        )  # fmt: skip
        console.print(
            f"{engine}: {report.sampled} of {report.of} placements re-simulated; "
            f"{report.stays:.1%} stay, stays agrees on {report.stays_agreement:.1%}{robust} "
            f"(compared with the {report.compared_with} labels); agreement "
            f"{report.agreement:.1%} (threshold {report.threshold:.0%}); "
            f"{report.moved} moved beyond the tolerance (at most {report.max_disagreements})"
        )
        shown = report.disagreements[:_DISAGREEMENTS_SHOWN]
        for d in shown:
            console.print(f"  {d.describe()}", highlight=False, soft_wrap=True)
        if len(report.disagreements) > len(shown):
            console.print(
                f"  … and {len(report.disagreements) - len(shown)} more (--json lists them all)"
            )
    if not report.ok:
        raise typer.Exit(code=1)


@app.command()
def export(
    ident: Annotated[
        str,
        typer.Argument(
            metavar="ID_OR_FOLDER",
            help="Dataset id (or its job's id, or a unique prefix), or a dataset folder.",
        ),
    ],
    dest: Annotated[Path, typer.Argument(metavar="DIR", help="Bundle folder (new or empty).")],
    overwrite: OverwriteOpt = False,
    as_json: JsonOpt = False,
    data_dir: DataDirOpt = None,
    database_url: DatabaseUrlOpt = None,
) -> None:
    """Export a self-contained bundle: data, meshes, scenario.yaml, card, meta/info.json.

    The bundle loads with pyarrow, pandas, duckdb or `datasets.load_dataset(DIR)`, and
    holds the object's and support's meshes, so its poses can be re-simulated or
    rendered anywhere.

    Example: placeit export out/mug-cma bundle/   (a folder written by `placeit run`)
    """
    from placeit.datasets.bundle import BundleError, export_bundle

    folder = Path(ident).expanduser()
    dataset_id: str | None = None
    try:
        if folder.is_dir():
            result: Any = export_bundle(folder, dest, overwrite=overwrite)
        else:
            from placeit.catalog import JobNotFound
            from placeit.datasets.catalogue import export_dataset

            with _catalogue(data_dir, database_url) as (queue, repo, layout):
                dataset = _get_dataset(repo, queue, ident)
                dataset_id = dataset.id
                try:
                    job = queue.get(dataset.job_id)
                except JobNotFound:
                    job = None
            result = export_dataset(dataset, job, dest, overwrite=overwrite, mesh_dir=layout.meshes)
    except FileExistsError as exc:
        raise _fail(str(exc)) from exc
    except BundleError as exc:
        raise _fail(str(exc)) from exc
    except ValueError as exc:
        raise _fail(f"{exc}; run `placeit verify {dataset_id or ident}`") from exc
    except OSError as exc:
        raise _fail(f"could not write the bundle to {dest}: {exc}") from exc
    for warning in result.warnings:
        console.print(f"[yellow]warning:[/] {warning}", soft_wrap=True, highlight=False)
    if as_json:
        _print_json(
            {
                "dataset_id": dataset_id,
                "folder": str(result.folder),
                "files": list(result.files),
                "warnings": list(result.warnings),
            }
        )
        return
    console.print(f"exported {dataset_id or folder} to {result.folder}")
    for name in result.files:
        console.print(f"  {name}")


def _dataset_folder(
    ident: str, data_dir: Path | None, database_url: str | None
) -> tuple[Path, Any]:
    """A dataset folder given as a path, or the folder of a catalogued dataset (or job)."""
    folder = Path(ident).expanduser()
    if folder.is_dir():
        return folder, None
    with _catalogue(data_dir, database_url) as (queue, repo, layout):
        dataset = _get_dataset(repo, queue, ident)
        return Path(dataset.path), layout.meshes


@app.command()
def render(
    ident: Annotated[
        str, typer.Argument(metavar="DATASET", help="A dataset folder, or a dataset/job id.")
    ],
    out: Annotated[Path, typer.Option("--out", help="The PNG to write.")] = Path("grid.png"),
    n: Annotated[int, typer.Option("--n", min=1, max=400, help="Placements shown.")] = 16,
    robust: Annotated[bool, typer.Option("--robust", help="Only robust placements.")] = False,
    mode: Annotated[
        int | None,
        typer.Option("--mode", min=0, help="Only pose mode K of the report (0: the largest)."),
    ] = None,
    no_edges: Annotated[
        bool, typer.Option("--no-edges", help="Leave out poses hooked over the support's edge.")
    ] = False,
    seed: Annotated[int, typer.Option(help="Seed of the choice of placements.")] = 0,
    as_json: JsonOpt = False,
    data_dir: DataDirOpt = None,
    database_url: DatabaseUrlOpt = None,
) -> None:
    """Render a grid of placements (robust ones framed green) with PyBullet's TinyRenderer.

    Example: placeit render out/mug-cma --n 16 --robust --out grid.png
    """
    from placeit.datasets.analysis import AnalysisError
    from placeit.datasets.report import render_grid

    folder, mesh_dir = _dataset_folder(ident, data_dir, database_url)
    try:
        result = render_grid(
            folder, out, n=n, robust_only=robust, mode=mode, seed=seed,
            exclude_edges=no_edges, mesh_dir=mesh_dir,
        )  # fmt: skip
    except (AnalysisError, MeshError, ValueError) as exc:
        raise _fail(str(exc)) from exc
    if as_json:
        _print_json(
            {
                "path": str(result.path),
                "eval_index": result.eval_index.tolist(),
                "robust": result.robust.tolist(),
                "title": result.title,
            }
        )
        return
    console.print(f"{result.title} → {result.path}")


@app.command()
def report(
    ident: Annotated[
        str, typer.Argument(metavar="DATASET", help="A dataset folder, or a dataset/job id.")
    ],
    out: Annotated[Path, typer.Option("--out", help="Folder of report.html and report.json.")],
    pool: Annotated[
        list[str] | None,
        typer.Option("--pool", help="Another seed's dataset pooled into the histogram."),
    ] = None,
    reference: Annotated[
        list[str] | None,
        typer.Option("--reference", help="A dataset drawn as a reference coverage curve."),
    ] = None,
    no_edges: Annotated[
        bool, typer.Option("--no-edges", help="Leave edge poses out of heatmap and histogram.")
    ] = False,
    no_3d: Annotated[
        bool, typer.Option("--no-3d", help="No interactive 3-D heatmap view.")
    ] = False,
    seed: Annotated[int, typer.Option(help="Seed of the choice of rendered placements.")] = 0,
    as_json: JsonOpt = False,
    data_dir: DataDirOpt = None,
    database_url: DatabaseUrlOpt = None,
) -> None:
    """Write a self-contained report.html (and report.json with every number) for a dataset.

    Example: placeit report out/mug-cma --out out/mug-cma/report
    """
    from placeit.datasets.analysis import AnalysisError
    from placeit.datasets.report import write_report

    folder, mesh_dir = _dataset_folder(ident, data_dir, database_url)
    pooled = [_dataset_folder(p, data_dir, database_url)[0] for p in pool or []]
    references = [_dataset_folder(r, data_dir, database_url)[0] for r in reference or []]
    interactive = console.is_terminal
    with _progress() if interactive else contextlib.nullcontext() as bar:
        tasks: dict[str, Any] = {}

        def on_progress(stage: str, done: int, total: int) -> None:
            if bar is None:
                return
            if stage not in tasks:
                tasks[stage] = bar.add_task(stage, total=total, info="")
            bar.update(tasks[stage], completed=done, total=total)

        try:
            paths = write_report(
                folder, out, pooled=pooled, references=references, mesh_dir=mesh_dir,
                exclude_edges=no_edges, interactive=not no_3d, seed=seed,
                on_progress=on_progress,
            )  # fmt: skip
        except (AnalysisError, MeshError, ValueError) as exc:
            raise _fail(str(exc)) from exc
    if as_json:
        _print_json({"html": str(paths.html), "json": str(paths.json)})
        return
    console.print(f"report: {paths.html}")


@contextlib.contextmanager
def _stop_on_signals(stop: Callable[[], None]) -> Iterator[None]:
    """SIGTERM / SIGINT → graceful ``stop()``; a second SIGINT (Ctrl-C) exits at once.

    A second SIGTERM while stopping is ignored (logged): the worker is handing its job
    back to the queue, and a parent that dies on its own second signal (``placeit
    serve`` forced out) sends its children SIGTERM too — that must not cut the hand-back
    short. SIGKILL or a second Ctrl-C still exit at once. The previous handlers are
    restored on exit (the CLI may run inside another program, e.g. a test runner).
    """
    import os
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    seen: list[int] = []

    def handler(signum: int, _frame: object) -> None:
        if seen and signum == signal.SIGINT:
            os._exit(128 + signum)
        if seen:
            logging.getLogger("placeit.cli").warning(
                "already stopping (handing the job back); SIGINT or SIGKILL to exit at once",
                extra={"action": "signal_ignored", "signal": signal.Signals(signum).name},
            )
            return
        seen.append(signum)
        logging.getLogger("placeit.cli").warning(
            "signal received; stopping after the current batch",
            extra={"action": "signal", "signal": signal.Signals(signum).name},
        )
        stop()

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def _info_logging(quiet: bool) -> None:
    if not quiet:
        logging.getLogger("placeit").setLevel(logging.INFO)


@app.command()
def worker(
    once: Annotated[bool, typer.Option("--once", help="Process one job, then exit.")] = False,
    wait: Annotated[
        float, typer.Option(help="With --once: wait up to this many seconds for a job.")
    ] = 0.0,
    poll_interval: Annotated[
        float, typer.Option("--poll-interval", help="Seconds between claims when idle.")
    ] = 2.0,
    lease: Annotated[float, typer.Option(help="Lease seconds (heartbeat every lease/3).")] = 60.0,
    heartbeat_interval: Annotated[
        float | None, typer.Option(help="Seconds between heartbeats (default lease/3).")
    ] = None,
    reap_interval: Annotated[
        float | None, typer.Option(help="Seconds between reaper runs (default lease/2).")
    ] = None,
    progress_interval: Annotated[
        float, typer.Option(help="Seconds between progress reports (status --watch).")
    ] = 2.0,
    executor: ExecutorOpt = "auto",
    processes: Annotated[
        int, typer.Option(help="Local executor: evaluation processes (0: all cores).")
    ] = 0,
    checkpoint_every: Annotated[
        int | None,
        typer.Option(help="Evaluations between checkpoints (default: the executor's, ~2000)."),
    ] = None,
    num_evaluators: Annotated[
        int | None, typer.Option(help="Ray executor: evaluator actors per job.")
    ] = None,
    worker_id: Annotated[
        str | None, typer.Option(help="Lease owner id (default host:pid:random).")
    ] = None,
    ray_address: RayAddressOpt = None,
    data_dir: DataDirOpt = None,
    database_url: DatabaseUrlOpt = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="Log warnings only.")] = False,
) -> None:
    """The worker daemon: claim jobs, run them, publish their datasets.

    SIGTERM/SIGINT stop it gracefully: the running job is checkpointed and requeued.
    With --once it exits 0 when the job succeeded (or no job was queued), else 1.
    """
    from placeit.workers.daemon import Worker, WorkerConfig
    from placeit.workers.executors import make_executor

    _info_logging(quiet)
    if processes < 0 or processes > 1024:
        raise _fail(f"--processes must be between 0 (all cores) and 1024, got {processes}")
    if checkpoint_every is not None and checkpoint_every < 1:
        raise _fail(f"--checkpoint-every must be >= 1, got {checkpoint_every}")
    if wait < 0:
        raise _fail(f"--wait must be >= 0, got {wait}")
    try:
        config = WorkerConfig(
            lease_seconds=lease,
            heartbeat_interval=heartbeat_interval,
            poll_interval=poll_interval,
            reap_interval=reap_interval,
            progress_interval=progress_interval,
            **({"worker_id": worker_id} if worker_id else {}),
        )
        runner = make_executor(
            executor,
            ray_address=ray_address,
            processes=processes,
            checkpoint_every=checkpoint_every,
            num_evaluators=num_evaluators,
        )
    except ValueError as exc:
        raise _fail(str(exc)) from exc
    with _catalogue(data_dir, database_url) as (queue, _repo, layout):
        daemon = Worker(queue, runner, layout, config)
        with _stop_on_signals(daemon.stop):
            if not once:
                daemon.run()
                return
            outcome = daemon.run_once(wait=wait)
    if outcome is None:
        console.print("no job queued")
        _print_json({"job_id": None, "status": None})
        return
    _print_json(outcome.to_dict())
    if outcome.status != "succeeded":
        raise typer.Exit(code=1)


@app.command()
def batch(
    experiment_file: Annotated[
        Path, typer.Argument(metavar="EXPERIMENT.yaml", help="The experiment grid (YAML).")
    ],
    executor: ExecutorOpt = "auto",
    concurrency: Annotated[
        int | None, typer.Option(help="Jobs at once (default: from the cluster's CPUs).")
    ] = None,
    lease: Annotated[float, typer.Option(help="Lease seconds of each job.")] = 60.0,
    checkpoint_every: Annotated[
        int | None, typer.Option(help="Local executors: evaluations between checkpoints.")
    ] = None,
    ray_address: RayAddressOpt = None,
    data_dir: DataDirOpt = None,
    database_url: DatabaseUrlOpt = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="Log warnings only.")] = False,
) -> None:
    """Run an experiment grid (scenarios × methods × seeds × budgets) on Ray.

    Works as the entrypoint of `ray job submit -- placeit batch exp.yaml`. Prints a
    JSON summary last; exits 1 if a job did not succeed.
    """
    import threading

    from placeit.workers.batch import expand, load_experiment, plan_batch, run_batch
    from placeit.workers.daemon import WorkerConfig
    from placeit.workers.jobs import InvalidJobSpec

    _info_logging(quiet)
    if concurrency is not None and not 1 <= concurrency <= 1024:
        raise _fail(f"--concurrency must be in 1..1024, got {concurrency}")
    try:
        experiment = load_experiment(experiment_file)
        specs = expand(experiment, base_dir=experiment_file.parent.absolute())
        config = WorkerConfig(lease_seconds=lease)
    except (InvalidJobSpec, ValueError) as exc:
        raise _fail(str(exc)) from exc
    with _catalogue(data_dir, database_url) as (queue, _repo, layout):
        try:
            plan = plan_batch(
                len(specs),
                executor=executor,
                concurrency=concurrency or experiment.concurrency,
                ray_address=ray_address,
            )
        except (ValueError, RuntimeError, ConnectionError) as exc:
            raise _fail(str(exc)) from exc
        stop = threading.Event()
        console.print(
            f"batch {experiment.name}: {len(specs)} jobs, executor {plan.executor_name}, "
            f"{plan.concurrency} at once"
        )
        with _stop_on_signals(stop.set):
            result = run_batch(
                queue,
                layout,
                experiment,
                specs,
                plan,
                worker_config=config,
                stop_event=stop,
                checkpoint_every=checkpoint_every,
            )
    _print_json(result.to_dict())
    if not result.ok:
        raise typer.Exit(code=1)


keys_app = typer.Typer(help="API keys of the REST service.", no_args_is_help=True)
app.add_typer(keys_app, name="keys")


def _keys_call(fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    from placeit.api.keys_cli import KeyCommandError

    try:
        return fn(*args, **kwargs)
    except KeyCommandError as exc:
        raise _fail(str(exc)) from exc


@keys_app.command("create")
def keys_create(
    name: Annotated[str, typer.Argument(help="A unique name for the key.")],
    as_json: JsonOpt = False,
    data_dir: DataDirOpt = None,
    database_url: DatabaseUrlOpt = None,
) -> None:
    """Create an API key; it is printed once (only its hash is stored)."""
    from placeit.api.keys_cli import create_key

    created = _keys_call(create_key, name, data_dir=data_dir, database_url=database_url)
    if as_json:
        typer.echo(json.dumps(created))
    else:
        console.print(f"API key {name!r} (id {created['id']}), shown once (a Bearer token):")
        typer.echo(created["key"])


@keys_app.command("list")
def keys_list(
    as_json: JsonOpt = False, data_dir: DataDirOpt = None, database_url: DatabaseUrlOpt = None
) -> None:
    """List API keys (names, ids, dates; never the keys)."""
    from placeit.api.keys_cli import list_keys

    rows = _keys_call(list_keys, data_dir=data_dir, database_url=database_url)
    if as_json:
        typer.echo(json.dumps(rows))
        return
    table = Table("name", "id", "created", "revoked")
    for r in rows:
        table.add_row(r["name"], r["id"], r["created_at"], r["revoked_at"] or "")
    stdout.print(table)


@keys_app.command("revoke")
def keys_revoke(
    name: Annotated[str, typer.Argument(help="Key name or id.")],
    as_json: JsonOpt = False,
    data_dir: DataDirOpt = None,
    database_url: DatabaseUrlOpt = None,
) -> None:
    """Revoke an API key (requests with it get 401 within PLACEIT_AUTH_CACHE_SECONDS)."""
    from placeit.api.keys_cli import revoke_key

    revoked = _keys_call(revoke_key, name, data_dir=data_dir, database_url=database_url)
    if as_json:
        typer.echo(json.dumps(revoked))
    else:
        console.print(f"revoked {revoked['name']!r} at {revoked['revoked_at']}")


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


def main() -> None:
    """Console-script entry point."""
    app()


if __name__ == "__main__":
    main()
