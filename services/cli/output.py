"""What the commands show: the consoles, error exits, JSON output and the progress display.

The progress labels of a job's stages and which of them are counted come from the
stage registry (each stage declares its own: :mod:`placeit.workers.pipeline.registry`).
"""

from __future__ import annotations

import contextlib
import json
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

import typer
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

console = Console(stderr=True)
stdout = Console()


def fail(message: str) -> typer.Exit:
    """Print ``error: message`` on stderr; the exit (code 2) to raise."""
    from rich.markup import escape

    console.print(f"[bold red]error:[/] {escape(message)}", soft_wrap=True, highlight=False)
    return typer.Exit(code=2)


@contextlib.contextmanager
def write_errors(dest: Path, what: str) -> Iterator[None]:
    """A command's write to ``dest`` failing as an exit (2) with what to do.

    ``FileExistsError`` says itself (the folder is there: ``--overwrite``); any other
    ``OSError`` names what could not be written where.

    Args:
        dest: the file or folder written.
        what: what is written, e.g. ``"the dataset"``.
    """
    try:
        yield
    except FileExistsError as exc:
        raise fail(str(exc)) from exc
    except OSError as exc:
        raise fail(f"could not write {what} to {dest}: {exc}") from exc


Model = TypeVar("Model")


def validated(model: Callable[..., Model], source: str, **fields: Any) -> Model:
    """``model(**fields)`` (a pydantic model built from a command's options), or exit 2.

    Args:
        model: the model class.
        source: what the message calls the options (``"options"``, ``"deployment
            options"``).
        **fields: the model's fields.

    Returns:
        The validated model.

    Raises:
        typer.Exit: code 2, the problems of every field in one message naming ``source``.
    """
    from pydantic import ValidationError

    from placeit.schemas.errors import validation_message

    try:
        return model(**fields)
    except ValidationError as exc:
        raise fail(validation_message(exc, source=source)) from exc


def print_json(data: object) -> None:
    """Print ``data`` as JSON on stdout (anything not JSON as its ``str``)."""
    stdout.print_json(json.dumps(data, default=str))


def progress_bar() -> Progress:
    """The rich progress display of a command (on stderr)."""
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


class StageBars:
    """Progress of a job's stages: rich bars on a terminal, plain lines otherwise.

    Without a terminal (a log, ``nohup``, CI) each stage gets a line when it starts and
    then, while it runs, a line with its count, elapsed time and estimate at most every
    ``every_s`` seconds: a 20-minute stage is not silent in a log.

    Args:
        bar: the rich progress display, or None for plain lines.
        every_s: seconds between two plain progress lines of one stage.
        clock: monotonic seconds (a parameter so that tests can drive it).
    """

    def __init__(
        self,
        bar: Progress | None,
        *,
        every_s: float = 30.0,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        from placeit.workers.pipeline import default_registry

        registry = default_registry()
        self._labels = registry.labels()  # from each stage's declaration
        self._counted = registry.counted()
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
        """Show ``p``, a :class:`~placeit.workers.pipeline.JobProgress`."""
        now = self._clock()
        if p.stage != self._stage:
            self._stage = p.stage
            self._start = self._last_line = now
            if self._bar is None and p.stage != "done":  # the summary line follows
                console.print(f"{self._labels.get(p.stage, p.stage)} …", highlight=False)
        if p.stage not in self._counted:
            return
        info = self._info(p, now - self._start)
        if self._bar is None:
            if now - self._last_line >= self._every_s and p.stage_total:
                self._last_line = now
                eta = "" if p.eta_seconds is None else f", about {p.eta_seconds:.0f} s left"
                console.print(
                    f"  {self._labels[p.stage]}: {p.stage_done}/{p.stage_total} "
                    f"({100 * p.stage_done / p.stage_total:.0f} %) after {now - self._start:.0f} s"
                    f"{eta}" + (f" · {info}" if info else ""),
                    highlight=False,
                    soft_wrap=True,  # one line per report in a log, however long
                )
            return
        if p.stage not in self._tasks:
            self._tasks[p.stage] = self._bar.add_task(
                self._labels[p.stage], total=p.stage_total or None, info=info
            )
        self._bar.update(
            self._tasks[p.stage], completed=p.stage_done, total=p.stage_total or None, info=info
        )


def print_mesh_event(event: Any) -> None:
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
