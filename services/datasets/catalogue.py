"""Datasets in the catalogue: publish, record, verify and export.

A worker writes a job's files into a hidden *partial* folder, then
:func:`publish_folder` renames it to ``datasets/<dataset_id>/`` (one atomic rename,
then an fsync of the parent) and :func:`dataset_record` describes the files for
``JobQueue.complete``. The catalogue row is committed only after the rename, so a
reader that goes through the catalogue only ever sees complete files (DESIGN.md §6).

:func:`verify_dataset` re-reads a catalogued dataset and compares sizes, sha256 and
Parquet row counts with the catalogue; :func:`export_dataset` copies it into a
self-describing bundle (data files, ``meta/info.json``, a ``README.md`` dataset card).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import time
import uuid
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq

from placeit.catalog import Dataset, DatasetFileRecord, DatasetRecord, Job
from placeit.datasets.card import render_card
from placeit.datasets.files import WrittenFile, read_metadata, sha256_file
from placeit.schemas.datasets import (
    EVALUATIONS_SCHEMA,
    FRAMES_DOC,
    PLACEMENTS_SCHEMA,
    SCHEMA_VERSION,
)

__all__ = [
    "ExportResult",
    "FileCheck",
    "VerifyReport",
    "dataset_record",
    "export_dataset",
    "fsync_dir",
    "publish_folder",
    "remove_tree",
    "schema_description",
    "verify_dataset",
]


def fsync_dir(folder: Path) -> None:
    """Flushes a folder's entries (renames, new files) to disk."""
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def remove_tree(path: Path) -> None:
    """Removes a folder (or file) if it exists; never raises for a missing path."""
    path = Path(path)
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()


def publish_folder(partial: Path, final: Path) -> Path:
    """Renames a complete partial folder to its final name, atomically.

    Args:
        partial: The folder the files were written into (same file system as ``final``).
        final: The dataset folder; must not exist.

    Returns:
        ``final``.

    Raises:
        FileExistsError: ``final`` exists.
        OSError: The rename failed (nothing was published).
    """
    partial, final = Path(partial), Path(final)
    if final.exists():
        raise FileExistsError(f"dataset folder {final} already exists")
    fsync_dir(partial)
    partial.rename(final)
    fsync_dir(final.parent)
    return final


def dataset_record(
    dataset_id: str,
    folder: Path,
    files: Iterable[WrittenFile],
    meta: Mapping[str, Any],
) -> DatasetRecord:
    """The catalogue record of a published dataset.

    ``files`` are as the executor wrote them (possibly in the partial folder); their
    paths are re-rooted in ``folder``, and each must exist there with its recorded size.

    Raises:
        FileNotFoundError: A file is missing from ``folder``.
        ValueError: A file's size differs from what was written.
    """
    folder = Path(folder).absolute()
    records = []
    for f in files:
        path = folder / f.name
        size = path.stat().st_size
        if size != f.bytes:
            raise ValueError(f"{path}: {size} bytes on disk but {f.bytes} were written")
        records.append(
            DatasetFileRecord(
                name=f.name, path=str(path), rows=f.rows, bytes=f.bytes, sha256=f.sha256
            )
        )
    return DatasetRecord(id=dataset_id, path=str(folder), files=tuple(records), meta=dict(meta))


# ------------------------------------------------------------------------- verify


@dataclass(frozen=True)
class FileCheck:
    """The check of one file against the catalogue.

    Attributes:
        name: File name.
        path: Where it was looked for.
        ok: Whether everything matched.
        problems: What did not match (empty when ok).
        rows: Rows found (``None`` if unreadable).
        bytes: Bytes found (``None`` if missing).
        sha256: Digest found (``None`` if missing).
    """

    name: str
    path: str
    ok: bool
    problems: tuple[str, ...]
    rows: int | None
    bytes: int | None
    sha256: str | None


@dataclass(frozen=True)
class VerifyReport:
    """Result of :func:`verify_dataset`.

    Attributes:
        dataset_id: The dataset checked.
        files: One check per catalogued file.
        extra_files: Files in the folder the catalogue does not list (not an error).
    """

    dataset_id: str
    files: tuple[FileCheck, ...]
    extra_files: tuple[str, ...] = ()

    @property
    def ok(self) -> bool:
        """Whether every catalogued file matched."""
        return all(f.ok for f in self.files)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {
            "dataset_id": self.dataset_id,
            "ok": self.ok,
            "files": [f.__dict__ | {"problems": list(f.problems)} for f in self.files],
            "extra_files": list(self.extra_files),
        }


def _check_file(record: DatasetFileRecord) -> FileCheck:
    path = Path(record.path)
    problems: list[str] = []
    if not path.is_file():
        return FileCheck(record.name, str(path), False, ("missing",), None, None, None)
    size = path.stat().st_size
    digest = sha256_file(path)
    rows: int | None = None
    if size != record.bytes:
        problems.append(f"size {size} bytes, catalogue says {record.bytes}")
    if digest != record.sha256:
        problems.append(f"sha256 {digest}, catalogue says {record.sha256}")
    if path.suffix == ".parquet":
        try:
            rows = pq.ParquetFile(path).metadata.num_rows
        except Exception as exc:  # a damaged file is a finding, not a crash
            problems.append(f"not readable as Parquet: {exc}")
        else:
            if rows != record.rows:
                problems.append(f"{rows} rows, catalogue says {record.rows}")
    return FileCheck(record.name, str(path), not problems, tuple(problems), rows, size, digest)


def verify_dataset(dataset: Dataset) -> VerifyReport:
    """Checks a dataset's files against the catalogue: presence, size, sha256, rows."""
    checks = tuple(_check_file(f) for f in dataset.files)
    folder = Path(dataset.path)
    listed = {f.name for f in dataset.files}
    extra: tuple[str, ...] = ()
    if folder.is_dir():
        extra = tuple(sorted(p.name for p in folder.iterdir() if p.name not in listed))
    return VerifyReport(dataset_id=dataset.id, files=checks, extra_files=extra)


# ------------------------------------------------------------------------- export


def schema_description() -> dict[str, Any]:
    """The dataset files' Arrow schemas with their field docs (for ``meta/info.json``)."""

    def fields(schema: Any) -> list[dict[str, Any]]:
        out = []
        for f in schema:
            doc = (f.metadata or {}).get(b"doc", b"").decode()
            out.append({"name": f.name, "type": str(f.type), "nullable": f.nullable, "doc": doc})
        return out

    return {
        "version": SCHEMA_VERSION,
        "conventions": FRAMES_DOC,
        "placements.parquet": fields(PLACEMENTS_SCHEMA),
        "evaluations.parquet": fields(EVALUATIONS_SCHEMA),
    }


@dataclass(frozen=True)
class ExportResult:
    """What :func:`export_dataset` wrote.

    Attributes:
        folder: The bundle folder.
        files: Every file in the bundle, relative to ``folder``.
    """

    folder: Path
    files: tuple[str, ...] = field(default_factory=tuple)


def _iso(value: Any) -> Any:
    return value.isoformat() if hasattr(value, "isoformat") else value


def export_dataset(dataset: Dataset, job: Job | None, dest: Path) -> ExportResult:
    """Copies a catalogued dataset into a self-describing bundle.

    The bundle holds the data files (checked against the catalogue's sha256 while
    copying), ``meta/info.json`` (the catalogue rows, the schema, the parameters and
    the Parquet ``placeit`` metadata) and ``README.md`` (a dataset card). It is built
    in a temporary sibling folder and renamed into place, so ``dest`` is complete or
    absent.

    Args:
        dataset: The dataset.
        job: The job that produced it (for the spec), if known.
        dest: The bundle folder; must not exist, or be an empty folder.

    Raises:
        FileExistsError: ``dest`` exists and is not empty.
        ValueError: A data file does not match the catalogue (run ``placeit verify``).
        OSError: A file could not be read or written.
    """
    dest = Path(dest).absolute()
    if dest.exists() and (not dest.is_dir() or any(dest.iterdir())):
        raise FileExistsError(f"{dest} exists and is not an empty folder; choose another")
    report = verify_dataset(dataset)
    if not report.ok:
        bad = "; ".join(f"{f.name}: {', '.join(f.problems)}" for f in report.files if not f.ok)
        raise ValueError(f"dataset {dataset.id} does not match the catalogue ({bad})")
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = dest.with_name(f".{dest.name}.{uuid.uuid4().hex}.tmp")
    try:
        (tmp / "data").mkdir(parents=True)
        (tmp / "meta").mkdir()
        for f in dataset.files:
            target = tmp / "data" / f.name
            shutil.copyfile(f.path, target)
            digest = sha256_file(target)
            if digest != f.sha256:
                raise ValueError(
                    f"{f.name} changed while it was copied (sha256 {digest}, catalogue {f.sha256})"
                )
        parquet_meta = _parquet_meta(dataset)
        info = _info(dataset, job, parquet_meta)
        (tmp / "meta" / "info.json").write_text(
            json.dumps(info, indent=2, sort_keys=True, default=str) + "\n", encoding="utf-8"
        )
        (tmp / "README.md").write_text(render_card(info), encoding="utf-8")
        if dest.exists():
            dest.rmdir()
        tmp.rename(dest)
        fsync_dir(dest.parent)
    except BaseException:
        remove_tree(tmp)
        raise
    files = tuple(sorted(str(p.relative_to(dest)) for p in dest.rglob("*") if p.is_file()))
    return ExportResult(folder=dest, files=files)


def _parquet_meta(dataset: Dataset) -> dict[str, Any]:
    for name in ("placements.parquet", "evaluations.parquet"):
        for f in dataset.files:
            if f.name == name:
                return dict(read_metadata(Path(f.path)))
    return {}


def _info(dataset: Dataset, job: Job | None, parquet_meta: dict[str, Any]) -> dict[str, Any]:
    job_info: dict[str, Any] | None = None
    if job is not None:
        job_info = job.as_dict()
    return {
        "bundle_format": "placeit.bundle/1",
        "exported_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "dataset": {
            "id": dataset.id,
            "job_id": dataset.job_id,
            "owner": dataset.owner,
            "path": dataset.path,
            "created_at": _iso(dataset.created_at),
            "meta": dataset.meta,
            "files": [
                {
                    "name": f.name,
                    "path": f"data/{f.name}",
                    "rows": f.rows,
                    "bytes": f.bytes,
                    "sha256": f.sha256,
                }
                for f in dataset.files
            ],
        },
        "job": job_info,
        "schema": schema_description(),
        "parameters": parquet_meta,
    }
