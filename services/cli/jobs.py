"""Jobs on the catalogue queue: ``placeit submit|jobs|status|cancel|worker|batch``.

Every command takes --data-dir (PLACEIT_DATA_DIR, default ./placeit-data) and
--database-url (PLACEIT_DATABASE_URL, default: SQLite in the data folder).
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from placeit.cli.app import app
from placeit.cli.catalogue import get_job, open_catalogue, short_ids
from placeit.cli.options import (
    DatabaseUrlOpt,
    DataDirOpt,
    ExecutorOpt,
    JsonOpt,
    QuietOpt,
    RayAddressOpt,
)
from placeit.cli.output import console, fail, print_json, progress_bar, stdout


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
        raise fail(str(exc)) from exc
    with open_catalogue(data_dir, database_url) as (queue, _repo, _layout):
        job = submit_job(queue, spec)
    if as_json:
        print_json({"id": job.id, "status": str(job.status), "budget": job.budget})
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
        raise fail(f"unknown status {status!r}; use one of {', '.join(s.value for s in JobStatus)}")
    if not 1 <= limit <= 1000:
        raise fail(f"--limit must be in 1..1000, got {limit}")
    with open_catalogue(data_dir, database_url) as (queue, _repo, _layout):
        jobs = queue.list_jobs(status=status, limit=limit)
    rows = [job_status(j) for j in jobs]
    if as_json:
        print_json(rows)
        return
    short_job = short_ids([r["id"] for r in rows])
    short_ds = short_ids([r["dataset_id"] for r in rows if r["dataset_id"]])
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
        raise fail(f"--interval must be between 0.05 and 3600 s, got {interval}")
    with open_catalogue(data_dir, database_url) as (queue, _repo, _layout):
        job = get_job(queue, job_id)
        if watch and not job.status.is_terminal:
            with progress_bar() as bar:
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
        print_json(d)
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

    with open_catalogue(data_dir, database_url) as (queue, _repo, _layout):
        try:
            job = queue.request_cancel(get_job(queue, job_id).id)
        except JobNotFound:
            raise fail(f"no job {job_id!r} (see `placeit jobs`)") from None
    d = {"id": job.id, "status": str(job.status), "cancel_requested": job.cancel_requested}
    if as_json:
        print_json(d)
        return
    if job.status == "cancelled":
        console.print(f"job {job.id} cancelled")
    elif job.status == "running":
        console.print(f"job {job.id} is running; its worker stops it at the next heartbeat")
    else:
        console.print(f"job {job.id} already finished ({job.status}); nothing to cancel")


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
    ray_address: RayAddressOpt = None,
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
    data_dir: DataDirOpt = None,
    database_url: DatabaseUrlOpt = None,
    quiet: QuietOpt = False,
) -> None:
    """The worker daemon: claim jobs, run them, publish their datasets.

    SIGTERM/SIGINT stop it gracefully: the running job is checkpointed and requeued.
    With --once it exits 0 when the job succeeded (or no job was queued), else 1.
    """
    from placeit.workers.daemon import Worker, WorkerConfig
    from placeit.workers.executors import make_executor

    _info_logging(quiet)
    if processes < 0 or processes > 1024:
        raise fail(f"--processes must be between 0 (all cores) and 1024, got {processes}")
    if checkpoint_every is not None and checkpoint_every < 1:
        raise fail(f"--checkpoint-every must be >= 1, got {checkpoint_every}")
    if wait < 0:
        raise fail(f"--wait must be >= 0, got {wait}")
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
        raise fail(str(exc)) from exc
    with open_catalogue(data_dir, database_url) as (queue, _repo, layout):
        daemon = Worker(queue, runner, layout, config)
        with _stop_on_signals(daemon.stop):
            if not once:
                daemon.run()
                return
            outcome = daemon.run_once(wait=wait)
    if outcome is None:
        console.print("no job queued")
        print_json({"job_id": None, "status": None})
        return
    print_json(outcome.to_dict())
    if outcome.status != "succeeded":
        raise typer.Exit(code=1)


@app.command()
def batch(
    experiment_file: Annotated[
        Path, typer.Argument(metavar="EXPERIMENT.yaml", help="The experiment grid (YAML).")
    ],
    executor: ExecutorOpt = "auto",
    ray_address: RayAddressOpt = None,
    concurrency: Annotated[
        int | None, typer.Option(help="Jobs at once (default: from the cluster's CPUs).")
    ] = None,
    lease: Annotated[float, typer.Option(help="Lease seconds of each job.")] = 60.0,
    checkpoint_every: Annotated[
        int | None, typer.Option(help="Local executors: evaluations between checkpoints.")
    ] = None,
    data_dir: DataDirOpt = None,
    database_url: DatabaseUrlOpt = None,
    quiet: QuietOpt = False,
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
        raise fail(f"--concurrency must be in 1..1024, got {concurrency}")
    try:
        experiment = load_experiment(experiment_file)
        specs = expand(experiment, base_dir=experiment_file.parent.absolute())
        config = WorkerConfig(lease_seconds=lease)
    except (InvalidJobSpec, ValueError) as exc:
        raise fail(str(exc)) from exc
    with open_catalogue(data_dir, database_url) as (queue, _repo, layout):
        try:
            plan = plan_batch(
                len(specs),
                executor=executor,
                concurrency=concurrency or experiment.concurrency,
                ray_address=ray_address,
            )
        except (ValueError, RuntimeError, ConnectionError) as exc:
            raise fail(str(exc)) from exc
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
    print_json(result.to_dict())
    if not result.ok:
        raise typer.Exit(code=1)
