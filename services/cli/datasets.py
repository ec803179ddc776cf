"""Catalogued datasets: ``placeit datasets|verify|export``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich import box
from rich.table import Table

from placeit.cli.app import app
from placeit.cli.catalogue import dataset_folder, get_dataset, open_catalogue, short_ids
from placeit.cli.options import DatabaseUrlOpt, DataDirOpt, JsonOpt, OverwriteOpt
from placeit.cli.output import console, fail, print_json, stdout, write_errors
from placeit.engine.meshes import MeshError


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
        raise fail(f"--limit must be in 1..1000, got {limit}")
    with open_catalogue(data_dir, database_url) as (_queue, repo, _layout):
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
        print_json(rows)
        return
    short_ds = short_ids([r["id"] for r in rows])
    short_job = short_ids([r["job_id"] for r in rows])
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
    perturbations, and compares them with the labels of the engine that made it (stays,
    robust) or, in the other engine, with the dataset's cross-check there (mj_stays /
    mj_robust of a Bullet dataset, bt_stays / bt_robust of a MuJoCo one).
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

    with open_catalogue(data_dir, database_url) as (queue, repo, _layout):
        dataset = get_dataset(repo, queue, ident)
    from rich.markup import escape

    report = verify_dataset(dataset)
    if as_json:
        print_json(report.to_dict())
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
        raise fail(f"--engine must be mujoco or bullet, got {engine!r}")
    folder, mesh_dir = dataset_folder(ident, data_dir, database_url)
    try:
        report = verify_physics(
            folder, engine=engine, sample=sample, seed=seed, mesh_dir=mesh_dir,
            min_agreement=min_agreement, max_disagreements=max_disagreements,
        )  # fmt: skip
    except (AnalysisError, MeshError, ValueError) as exc:
        raise fail(str(exc)) from exc
    if as_json:
        print_json(report.to_dict())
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
        with write_errors(dest, "the bundle"):
            if folder.is_dir():
                result: Any = export_bundle(folder, dest, overwrite=overwrite)
            else:
                from placeit.catalog import JobNotFound
                from placeit.datasets.catalogue import export_dataset

                with open_catalogue(data_dir, database_url) as (queue, repo, layout):
                    dataset = get_dataset(repo, queue, ident)
                    dataset_id = dataset.id
                    try:
                        job = queue.get(dataset.job_id)
                    except JobNotFound:
                        job = None
                result = export_dataset(
                    dataset, job, dest, overwrite=overwrite, mesh_dir=layout.meshes
                )
    except BundleError as exc:
        raise fail(str(exc)) from exc
    except ValueError as exc:
        raise fail(f"{exc}; run `placeit verify {dataset_id or ident}`") from exc
    for warning in result.warnings:
        console.print(f"[yellow]warning:[/] {warning}", soft_wrap=True, highlight=False)
    if as_json:
        print_json(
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
