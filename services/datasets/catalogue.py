"""Datasets in the catalogue: publish, record, verify and export.

A worker writes a job's files into a hidden *partial* folder, then
:func:`publish_folder` renames it to ``datasets/<dataset_id>/`` (one atomic rename,
then an fsync of the parent) and :func:`dataset_record` describes the files for
``JobQueue.complete``. The catalogue row is committed only after the rename, so a
reader that goes through the catalogue only ever sees complete files (docs/design.md §6).

:func:`verify_dataset` re-reads a catalogued dataset and compares sizes, sha256 and
Parquet row counts with the catalogue; :func:`export_dataset` copies it into a
self-describing bundle (data files, ``meta/info.json``, a ``README.md`` dataset card).

Integrity without re-hashing: :func:`dataset_record` stores each file's
:func:`file_fingerprint` (device, inode, size, mtime and ctime in ns) beside its
sha256. A file that still has that fingerprint was not written since it was hashed
(any write, truncation, replacement or ``touch`` changes mtime or ctime or the inode,
and ctime cannot be set back), so a reader may trust the digest from one ``stat``.
:func:`quick_check` says from a ``stat`` alone whether a file is ``ok``, ``missing``,
``corrupt`` (wrong size) or ``unverified`` (changed since it was hashed, or recorded
without a fingerprint); :func:`check_open_file` settles it by hashing an open file.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import stat
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any, BinaryIO

import pyarrow.parquet as pq

from placeit.catalog import Dataset, DatasetFileRecord, DatasetRecord, Job
from placeit.datasets.files import WrittenFile, fsync_dir, read_metadata
from placeit.schemas.datasets import (
    DEPLOYMENTS_FILE,
    DEPLOYMENTS_SCHEMA,
    EVALUATIONS_SCHEMA,
    FRAMES_DOC,
    GRASP_PLACE_PAIRS_SCHEMA,
    GRASPS_SCHEMA,
    PLACEMENTS_SCHEMA,
    SCHEMA_VERSION,
)

__all__ = [
    "ExportResult",
    "FileCheck",
    "FileHealth",
    "FileState",
    "NotRegularFileError",
    "VerifyReport",
    "check_open_file",
    "dataset_record",
    "dataset_state",
    "export_dataset",
    "file_fingerprint",
    "fsync_dir",
    "open_regular",
    "publish_folder",
    "quick_check",
    "remove_tree",
    "schema_description",
    "verify_dataset",
]

_HASH_CHUNK = 1 << 20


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
        st = path.stat()
        if st.st_size != f.bytes:
            raise ValueError(f"{path}: {st.st_size} bytes on disk but {f.bytes} were written")
        records.append(
            DatasetFileRecord(
                name=f.name,
                path=str(path),
                rows=f.rows,
                bytes=f.bytes,
                sha256=f.sha256,
                fingerprint=file_fingerprint(st),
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
    try:
        handle = _open_regular(path)
    except FileNotFoundError:
        return FileCheck(record.name, str(path), False, ("missing",), None, None, None)
    except NotRegularFileError as exc:
        return FileCheck(record.name, str(path), False, (str(exc),), None, None, None)
    except OSError as exc:
        problem = f"cannot be read: {exc.strerror or exc}"
        return FileCheck(record.name, str(path), False, (problem,), None, None, None)
    with handle:
        try:
            size, digest = _hash_handle(handle)
        except OSError as exc:
            problem = f"cannot be read: {exc.strerror or exc}"
            return FileCheck(record.name, str(path), False, (problem,), None, None, None)
        rows: int | None = None
        if size != record.bytes:
            problems.append(f"size {size} bytes, catalogue says {record.bytes}")
        if digest != record.sha256:
            problems.append(f"sha256 {digest}, catalogue says {record.sha256}")
        if path.suffix == ".parquet":
            try:
                handle.seek(0)
                rows = pq.ParquetFile(handle).metadata.num_rows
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
    with contextlib.suppress(OSError):
        if folder.is_dir():
            extra = tuple(sorted(p.name for p in folder.iterdir() if p.name not in listed))
    return VerifyReport(dataset_id=dataset.id, files=checks, extra_files=extra)


# ------------------------------------------------------------------------- integrity


class FileState(StrEnum):
    """What is known of a catalogued file on disk, from best to worst.

    ``ok``: its bytes are the catalogued ones (hashed, or unchanged since hashed);
    ``unverified``: the right size, but changed since it was hashed (or never hashed
    with a fingerprint) — hashing it will say ``ok`` or ``corrupt``; ``corrupt``: its
    bytes differ from the catalogue's (size or sha256), or it cannot be read;
    ``missing``: no regular file at its path (deleted, or replaced by a folder…).
    """

    OK = "ok"
    UNVERIFIED = "unverified"
    CORRUPT = "corrupt"
    MISSING = "missing"


_SEVERITY = {FileState.OK: 0, FileState.UNVERIFIED: 1, FileState.CORRUPT: 2, FileState.MISSING: 3}


@dataclass(frozen=True)
class FileHealth:
    """The state of one catalogued file.

    Attributes:
        name: File name.
        state: See :class:`FileState`.
        problem: What is wrong, for people (``None`` when ok).
        fingerprint: The file's :func:`file_fingerprint` when it was checked (``None``
            when missing).
    """

    name: str
    state: FileState
    problem: str | None = None
    fingerprint: str | None = None


class NotRegularFileError(OSError):
    """A catalogued path that exists but is not a regular file (a folder, a FIFO…)."""


def file_fingerprint(st: os.stat_result) -> str:
    """``dev:inode:size:mtime_ns:ctime_ns`` of a file: changes whenever it is written."""
    return f"{st.st_dev}:{st.st_ino}:{st.st_size}:{st.st_mtime_ns}:{st.st_ctime_ns}"


def dataset_state(files: Sequence[FileHealth]) -> FileState:
    """The worst state of a dataset's files (``ok`` for none)."""
    return max((f.state for f in files), key=_SEVERITY.__getitem__, default=FileState.OK)


def _open_regular(path: Path) -> BinaryIO:
    """Opens a regular file for reading without blocking on a FIFO.

    Raises:
        FileNotFoundError: Nothing at ``path``.
        NotRegularFileError: Something other than a regular file is there.
        OSError: It cannot be opened (permissions…).
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except IsADirectoryError:
        raise NotRegularFileError(f"{path} is a folder, not a file") from None
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise NotRegularFileError(f"{path} is not a regular file")
        os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def open_regular(path: Path | str) -> BinaryIO:
    """Opens a catalogued file for reading; see :func:`_open_regular` for the errors."""
    return _open_regular(Path(path))


def _hash_handle(handle: BinaryIO) -> tuple[int, str]:
    """``(bytes read, sha256 hex)`` of an open file, from its start (it is left at EOF)."""
    digest = hashlib.sha256()
    size = 0
    handle.seek(0)
    while chunk := handle.read(_HASH_CHUNK):
        digest.update(chunk)
        size += len(chunk)
    return size, digest.hexdigest()


def _mismatch(record: DatasetFileRecord, size: int) -> str:
    return f"{record.name} has {size} bytes, the catalogue says {record.bytes}"


def _unreadable(
    record: DatasetFileRecord, exc: OSError, fingerprint: str | None = None
) -> FileHealth:
    problem = f"{record.name} cannot be read: {exc.strerror or exc}"
    return FileHealth(record.name, FileState.CORRUPT, problem, fingerprint)


def quick_check(record: DatasetFileRecord) -> FileHealth:
    """The state of a catalogued file from one ``stat`` (never reads it).

    ``ok`` only when the file still has the fingerprint recorded with its sha256.
    """
    try:
        st = os.stat(record.path)
    except FileNotFoundError:
        return FileHealth(record.name, FileState.MISSING, f"{record.name} is missing")
    except OSError as exc:
        return _unreadable(record, exc)
    if not stat.S_ISREG(st.st_mode):
        problem = f"{record.name} is not a regular file"
        return FileHealth(record.name, FileState.MISSING, problem)
    return _stat_verdict(record, st)


def _stat_verdict(record: DatasetFileRecord, st: os.stat_result) -> FileHealth:
    """What a regular file's ``stat`` tells: corrupt, ok or (to be hashed) unverified.

    Corrupt when its size is not the catalogue's, ok when its fingerprint is the one
    recorded with its sha256, else unverified.
    """
    fingerprint = file_fingerprint(st)
    if st.st_size != record.bytes:
        return FileHealth(
            record.name, FileState.CORRUPT, _mismatch(record, st.st_size), fingerprint
        )
    if record.fingerprint is not None and fingerprint == record.fingerprint:
        return FileHealth(record.name, FileState.OK, None, fingerprint)
    problem = (
        f"{record.name} changed since it was hashed"
        if record.fingerprint is not None
        else f"{record.name} has not been hashed yet"
    )
    return FileHealth(record.name, FileState.UNVERIFIED, problem, fingerprint)


def check_open_file(record: DatasetFileRecord, handle: BinaryIO) -> FileHealth:
    """The state of an open catalogued file, hashing it unless its fingerprint is unchanged.

    Args:
        record: The catalogue's record of the file.
        handle: The file, opened for reading (e.g. by :func:`open_regular`); its
            position is undefined afterwards.

    Returns:
        ``ok`` or ``corrupt`` (with the fingerprint of what was checked); never raises
        for a file that cannot be read — that is ``corrupt`` with the reason.
    """
    try:
        st = os.fstat(handle.fileno())
    except OSError as exc:
        return _unreadable(record, exc)
    verdict = _stat_verdict(record, st)
    if verdict.state is not FileState.UNVERIFIED:
        return verdict
    fingerprint = verdict.fingerprint
    try:
        size, digest = _hash_handle(handle)
    except OSError as exc:
        return _unreadable(record, exc, fingerprint)
    if size != record.bytes:
        return FileHealth(record.name, FileState.CORRUPT, _mismatch(record, size), fingerprint)
    if digest != record.sha256:
        problem = f"{record.name} has sha256 {digest}, the catalogue says {record.sha256}"
        return FileHealth(record.name, FileState.CORRUPT, problem, fingerprint)
    return FileHealth(record.name, FileState.OK, None, fingerprint)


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
        "grasps.parquet": fields(GRASPS_SCHEMA),
        "grasp_place_pairs.parquet": fields(GRASP_PLACE_PAIRS_SCHEMA),
        DEPLOYMENTS_FILE: fields(DEPLOYMENTS_SCHEMA),
    }


@dataclass(frozen=True)
class ExportResult:
    """What :func:`export_dataset` wrote.

    Attributes:
        folder: The bundle folder.
        files: Every file in the bundle, relative to ``folder``.
        warnings: What the user should know (e.g. why the meshes are missing).
    """

    folder: Path
    files: tuple[str, ...] = field(default_factory=tuple)
    warnings: tuple[str, ...] = field(default_factory=tuple)


def _iso(value: Any) -> Any:
    return value.isoformat() if hasattr(value, "isoformat") else value


def export_dataset(
    dataset: Dataset,
    job: Job | None,
    dest: Path,
    *,
    overwrite: bool = False,
    mesh_dir: Path | None = None,
    cache_dir: Path | None = None,
    require_meshes: bool = False,
) -> ExportResult:
    """Copies a catalogued dataset into a self-contained bundle.

    A thin wrapper of :func:`placeit.datasets.bundle.export_bundle` (the bundle layout
    is documented there): the catalogued files are checked against the catalogue
    first and their copies must match its sha256; the catalogue rows go into
    ``meta/info.json``. The bundle is built beside ``dest`` and swapped in, so
    ``dest`` is complete or as it was.

    Args:
        dataset: The dataset.
        job: The job that produced it (for the spec), if known.
        dest: The bundle folder; must not exist, or be an empty folder (or, with
            ``overwrite``, a placeit dataset to replace).
        overwrite: Replace a non-empty ``dest`` that holds a placeit dataset.
        mesh_dir: The uploaded-mesh store (for ``mesh_id`` meshes).
        cache_dir: The convex-decomposition cache (default: the engine's).
        require_meshes: Fail instead of bundling without meshes.

    Raises:
        FileExistsError: ``dest`` exists and is not empty (an ``OutputFolderError``).
        ValueError: A data file does not match the catalogue (run ``placeit verify``).
        OSError: A file could not be read or written.
    """
    from placeit.datasets.bundle import export_bundle

    report = verify_dataset(dataset)
    if not report.ok:
        bad = "; ".join(f"{f.name}: {', '.join(f.problems)}" for f in report.files if not f.ok)
        raise ValueError(f"dataset {dataset.id} does not match the catalogue ({bad})")
    rows = _info(dataset, job, {})
    result = export_bundle(
        Path(dataset.path),
        dest,
        overwrite=overwrite,
        files={f.name: Path(f.path) for f in dataset.files},
        expected_sha256={f.name: f.sha256 for f in dataset.files},
        dataset_id=dataset.id,
        catalogue={"dataset": rows["dataset"], "job": rows["job"]},
        mesh_dir=mesh_dir,
        cache_dir=cache_dir,
        require_meshes=require_meshes,
    )
    return ExportResult(folder=result.folder, files=result.files, warnings=tuple(result.warnings))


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
