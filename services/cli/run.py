"""Local runs and their outputs: ``placeit run|sample|render|report``."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Any, Literal

import typer

from placeit.cli.app import app
from placeit.cli.catalogue import dataset_folder
from placeit.cli.options import (
    DatabaseUrlOpt,
    DataDirOpt,
    DatasetArg,
    JsonOpt,
    OverwriteOpt,
    ReportOpt,
)
from placeit.cli.output import (
    StageBars,
    console,
    fail,
    print_json,
    print_mesh_event,
    progress_bar,
    validated,
    write_errors,
)
from placeit.cli.scenarios import load_scenario_arg
from placeit.engine.meshes import MeshError
from placeit.schemas.layout import REPORT_FOLDER, REPORT_HTML
from placeit.schemas.search import MethodName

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


def _dr_spec(dr: bool, dr_trials: int | None) -> dict[str, int]:
    """The job's ``dr:`` from --dr/--no-dr and --dr-trials (empty: the scenario's)."""
    if not dr:
        return {"trials": 0}
    return {} if dr_trials is None else {"trials": dr_trials}


@dataclasses.dataclass(frozen=True)
class _Output:
    """Where and how ``run``/``sample`` write: the folder and the output flags."""

    out: Path
    report: bool
    overwrite: bool
    as_json: bool


def _run(
    scenario: str,
    job: dict[str, Any],
    output: _Output,
    *,
    workers: int,
    budget_option: str,
    grasp_cache: Path | None = None,
) -> None:
    """Run one job in this process and write its dataset to ``output.out``.

    Args:
        scenario: the scenario argument (a built-in name or a YAML path).
        job: the job's own fields (method, budget, seed, dr, placements, qdgp).
        output: the output folder and flags.
        workers: evaluation processes (0: all cores).
        budget_option: the option that set the budget, named in its error.
        grasp_cache: the QDGP grasp cache (default: beside the output folder).
    """
    from placeit.schemas.jobs import MAX_BUDGET, JobSpec
    from placeit.workers.executors import LocalExecutor
    from placeit.workers.local import EvaluationProcessError, default_processes
    from placeit.workers.pipeline import JobContext

    out, overwrite = output.out, output.overwrite
    budget = job["budget"]
    if not 1 <= budget <= MAX_BUDGET:
        raise fail(
            f"{budget_option} (the number of evaluations, the job's budget) must be between 1 "
            f"and {MAX_BUDGET}, got {budget}"
        )
    if workers < 0 or workers > 1024:
        raise fail(f"--workers must be between 0 (all cores) and 1024, got {workers}")
    processes = workers or default_processes()
    loaded = load_scenario_arg(scenario)
    spec = validated(
        JobSpec,
        "options",
        scenario=loaded,
        scenario_ref=scenario,
        report=output.report,
        **job,
    )
    if spec.qdgp is not None and grasp_cache is None:
        grasp_cache = out.absolute().parent / GRASP_CACHE_FOLDER
    from placeit.datasets.files import check_output_folder, relocated, replace_folder

    try:  # refused before any work, not after it
        check_output_folder(out, overwrite=overwrite)
    except FileExistsError as exc:
        raise fail(str(exc)) from exc
    interactive = console.is_terminal
    with (
        _sigterm_as_interrupt(),
        progress_bar() if interactive else contextlib.nullcontext() as bar,
    ):
        try:
            with (
                write_errors(out, "the dataset"),
                replace_folder(out, overwrite=overwrite) as staging,
            ):
                summary = LocalExecutor(processes=processes).run(
                    JobContext(
                        spec,
                        staging,
                        on_progress=StageBars(bar if interactive else None),
                        on_mesh_event=print_mesh_event,
                        grasp_dir=grasp_cache,
                    )
                )
        except MeshError as exc:
            raise fail(str(exc)) from exc
        except EvaluationProcessError as exc:
            raise fail(f"{exc} Nothing was written to {out}.") from exc
        except KeyboardInterrupt:
            console.print(f"stopped: nothing was written to {out}", highlight=False)
            raise typer.Exit(code=EXIT_INTERRUPTED) from None
    summary = dataclasses.replace(summary, files=relocated(summary.files, out))
    d = summary.to_dict()
    console.print(
        f"[bold green]done[/] {d['evaluations']} evaluations in {d['search_seconds']:.1f} s "
        f"({d['evals_per_s'] or 0:.0f} evals/s) · success rate {d['success_rate']:.3f} · "
        f"coverage {d['coverage']:.4f} ({d['filled_cells']} cells) · "
        + (f"{d['resting_poses']} resting poses · " if d["resting_poses"] is not None else "")
        + f"{d['placements']} placements"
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
        of_all = q.get("valid_share_of_candidates")
        share_all = "n/a" if of_all is None else f"{of_all:.3f}"
        console.print(
            f"QDGP: {q['grasps']} grasps ({q['grasp_filled_cells']} cells, "
            f"{q['grasp_evaluations']} grasp evaluations"
            + (", from the cache" if q["grasps_from_cache"] else "")
            + f") · {q['pairs_checked']} pairs checked at {q['placements_paired']} placements, "
            f"{q['valid_pairs']} valid (share {share} of {q['releases_simulated']} releases, "
            f"{share_all} of every candidate pair) · "
            f"{q['placements_with_a_valid_pair']} placements with a valid pair",
            soft_wrap=True,
        )
    for f in summary.files:
        console.print(f"wrote {f.path} ({f.rows} rows)")
    if spec.report:
        console.print(f"report: {out / REPORT_FOLDER / REPORT_HTML}")
    if output.as_json:
        typer.echo(json.dumps(d, default=str))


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
    job = {"method": MethodName.RAND_SAMPLE, "budget": n, "seed": seed, "placements": "successes"}
    _run(
        scenario,
        {**job, "dr": _dr_spec(dr, dr_trials)},
        _Output(out, report, overwrite, as_json),
        workers=workers,
        budget_option="--n",
    )


_QDGP_PANEL = "QDGP (grasps and grasp–place pairs)"
"""The help panel of ``run``'s QDGP options (listed apart from the search's)."""


def _qdgp(help_text: str) -> Any:
    """A QDGP option of ``run`` (None unless given: the schema's default holds)."""
    return typer.Option(help=help_text, rich_help_panel=_QDGP_PANEL, show_default=False)


@app.command()
def run(
    scenario: Annotated[str, typer.Argument(help="Built-in scenario name or YAML path.")],
    method: Annotated[MethodName, typer.Option(help="Search method.")] = MethodName.CMA_MAE,
    budget: Annotated[int, typer.Option(help="Evaluations.")] = 20_000,
    seed: Annotated[int, typer.Option(help="Seed.")] = 0,
    dr: DrOpt = True,
    dr_trials: DrTrialsOpt = None,
    workers: Annotated[int, typer.Option(help="Evaluation processes (0: all cores).")] = 0,
    qdgp: Annotated[
        bool,
        typer.Option(
            "--qdgp",
            rich_help_panel=_QDGP_PANEL,
            help="Then QDGP: a grasp search of the object and every placement paired with "
            "its grasps (grasps.parquet, grasp_place_pairs.parquet, valid_grasps).",
        ),
    ] = False,
    grasp_budget: Annotated[int | None, _qdgp("Grasp evaluations (default 2000).")] = None,
    grasp_method: Annotated[str | None, _qdgp("Grasp search optimiser (default me_scs).")] = None,
    pairs_per_placement: Annotated[
        int | None, _qdgp("Release simulations per placement (default 20).")
    ] = None,
    pair_placements: Annotated[
        int | None, _qdgp("Placements paired at most, in --pair-order (default: all).")
    ] = None,
    pair_order: Annotated[
        str | None,
        _qdgp(
            "Which placements --pair-placements keeps: robust_first (default) or uniform "
            "(a seeded random sample, robust and non-robust in proportion)."
        ),
    ] = None,
    grasp_cache: Annotated[
        Path | None, _qdgp(f"Grasp cache folder (default: {GRASP_CACHE_FOLDER} beside OUT).")
    ] = None,
    out: Annotated[Path, typer.Option(help="Output folder.")] = Path("placeit-out"),
    report: ReportOpt = True,
    overwrite: OverwriteOpt = False,
    as_json: JsonOpt = False,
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
            ("pair_order", pair_order),
        )
        if v is not None
    }
    if (qdgp_options or grasp_cache is not None) and not qdgp:
        raise fail(
            "--grasp-budget, --grasp-method, --pairs-per-placement, --pair-placements, "
            "--pair-order and --grasp-cache are QDGP options: add --qdgp"
        )
    job = {"method": method, "budget": budget, "seed": seed, "dr": _dr_spec(dr, dr_trials)}
    _run(
        scenario,
        {**job, "qdgp": qdgp_options if qdgp else None},
        _Output(out, report, overwrite, as_json),
        workers=workers,
        budget_option="--budget",
        grasp_cache=grasp_cache,
    )


@app.command()
def render(
    ident: DatasetArg,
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

    folder, mesh_dir = dataset_folder(ident, data_dir, database_url)
    try:
        result = render_grid(
            folder, out, n=n, robust_only=robust, mode=mode, seed=seed,
            exclude_edges=no_edges, mesh_dir=mesh_dir,
        )  # fmt: skip
    except (AnalysisError, MeshError, ValueError) as exc:
        raise fail(str(exc)) from exc
    if as_json:
        print_json(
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
    ident: DatasetArg,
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
    heatmap_weight: Annotated[
        Literal["robustness", "paper", "frequency"] | None,
        typer.Option(
            "--heatmap-weight",
            help="Heatmap weight: robustness (−log σ_DR; default with DR labels, it shows "
            "quality), paper (fitness − f_min, ≈ frequency) or frequency.",
        ),
    ] = None,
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
    from placeit.workers.pipeline import default_registry

    folder, mesh_dir = dataset_folder(ident, data_dir, database_url)
    pooled = [dataset_folder(p, data_dir, database_url)[0] for p in pool or []]
    references = [dataset_folder(r, data_dir, database_url)[0] for r in reference or []]
    interactive = console.is_terminal
    with progress_bar() if interactive else contextlib.nullcontext() as bar:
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
                heatmap_weight=heatmap_weight, on_progress=on_progress,
                extra_sections=default_registry().report_sections(None, folder),
            )  # fmt: skip
        except (AnalysisError, MeshError, ValueError) as exc:
            raise fail(str(exc)) from exc
    if as_json:
        print_json({"html": str(paths.html), "json": str(paths.json)})
        return
    console.print(f"report: {paths.html}")
