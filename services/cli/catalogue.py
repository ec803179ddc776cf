"""The catalogue as the commands open it, and jobs and datasets by id or unique prefix."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from placeit.cli.output import fail


@contextlib.contextmanager
def open_catalogue(data_dir: Path | None, database_url: str | None) -> Iterator[Any]:
    """Opens (and migrates) the catalogue; yields (queue, repository, layout)."""
    from placeit.config import CatalogueOpenError, open_data_catalogue

    try:
        catalogue, layout = open_data_catalogue(data_dir, database_url)
    except CatalogueOpenError as exc:
        raise fail(str(exc)) from exc
    with catalogue:
        yield catalogue.queue, catalogue.repository, layout


def short_ids(ids: list[str], minimum: int = 8) -> dict[str, str]:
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
        raise fail(f"{ident!r} is the start of several {what} ids ({shown}); give more of it")
    return matches[0] if matches else None


def get_dataset(repo: Any, queue: Any, ident: str) -> Any:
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
    raise fail(
        f"no dataset {ident!r} (give a dataset id, the id of a succeeded job, or a unique "
        "start of one; see `placeit datasets`)"
    )


def get_job(queue: Any, ident: str) -> Any:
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
    raise fail(f"no job {ident!r} (give its id or a unique start of it; see `placeit jobs`)")


def dataset_folder(ident: str, data_dir: Path | None, database_url: str | None) -> tuple[Path, Any]:
    """A dataset folder given as a path, or the folder of a catalogued dataset (or job)."""
    folder = Path(ident).expanduser()
    if folder.is_dir():
        return folder, None
    with open_catalogue(data_dir, database_url) as (queue, repo, layout):
        dataset = get_dataset(repo, queue, ident)
        return Path(dataset.path), layout.meshes
