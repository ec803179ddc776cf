"""Atomic, checksummed files and folders: a reader sees complete ones or none.

- :func:`write_parquet_atomic`: one Parquet file (temporary name, fsync, rename).
- :func:`replace_folder`: a whole dataset folder, written beside its target and swapped
  in at once, so an existing dataset is never half-replaced; a non-empty target is
  refused unless ``overwrite`` is given (:func:`check_output_folder`, to call before a
  long job so that the refusal comes first).
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import errno
import hashlib
import json
import logging
import os
import re
import shutil
import uuid
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from placeit.schemas.datasets import METADATA_KEY

_CHUNK = 1 << 20

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class WrittenFile:
    """A file that is complete on disk.

    Attributes:
        name: file name inside the dataset folder.
        path: absolute path.
        rows: row count.
        bytes: size in bytes.
        sha256: hex digest of the bytes.
    """

    name: str
    path: Path
    rows: int
    bytes: int
    sha256: str


def sha256_file(path: Path) -> str:
    """Hex sha256 of a file, read in chunks."""
    digest = hashlib.sha256()
    with path.open("rb") as fh:
        while chunk := fh.read(_CHUNK):
            digest.update(chunk)
    return digest.hexdigest()


def fsync_dir(folder: Path) -> None:
    """Flushes a folder's entries (renames, new files) to disk."""
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def with_metadata(table: pa.Table, meta: dict[str, object]) -> pa.Table:
    """Attach the dataset's JSON metadata under the schema key ``placeit``."""
    existing = dict(table.schema.metadata or {})
    existing[METADATA_KEY] = json.dumps(meta, sort_keys=True, default=str).encode()
    return table.replace_schema_metadata(existing)


def write_parquet_atomic(table: pa.Table, path: Path) -> WrittenFile:
    """Write ``table`` to ``path`` atomically: temporary name, fsync, rename, fsync folder.

    Raises:
        OSError: the folder is not writable or the disk is full; no partial file is
            left under either name.
    """
    path = Path(path).absolute()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    try:
        pq.write_table(table, tmp, compression="zstd")
        with tmp.open("rb") as fh:
            os.fsync(fh.fileno())
        digest = sha256_file(tmp)
        size = tmp.stat().st_size
        tmp.replace(path)
        fsync_dir(path.parent)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return WrittenFile(name=path.name, path=path, rows=table.num_rows, bytes=size, sha256=digest)


def read_metadata(path: Path) -> dict[str, object]:
    """The ``placeit`` JSON metadata of a dataset file.

    Raises:
        ValueError: the file carries no placeit metadata.
    """
    schema = pq.read_schema(path)
    raw = (schema.metadata or {}).get(METADATA_KEY)
    if raw is None:
        raise ValueError(f"{path} has no '{METADATA_KEY.decode()}' metadata: not a placeit file")
    return json.loads(raw)


# ------------------------------------------------------------------ dataset folders

#: Paths (relative to a folder) whose presence makes it a placeit dataset or bundle.
DATASET_MARKERS: tuple[str, ...] = (
    "placements.parquet",
    "evaluations.parquet",
    "data/placements.parquet",
    "data/evaluations.parquet",
    "meta/info.json",
)

_STAGING_TAG = ".partial-"
_OLD_TAG = ".replaced-"


_STAGED_NAME = re.compile(r"^\.(?P<name>.+)\.partial-[0-9a-f]{32}$")
"""The staging folder of :func:`replace_folder`: ``.<name>.partial-<uuid hex>``."""
_WORKER_PARTIAL = re.compile(r"^\.partial-[0-9a-f]+-\d+-(?P<name>[^-]+)$")
"""A worker's attempt folder: ``.partial-<job>-<attempt>-<dataset>`` (``partial_dir``)."""


def published_folder(folder: str | Path) -> Path:
    """The folder a dataset is published as, for one still in its hidden staging folder.

    A dataset is written into a hidden folder and renamed when complete (by
    :func:`replace_folder` for ``placeit run --out``, by the worker for a job), so
    what is written during the run (the report's header, ``report.json``) names the
    folder the dataset will have, not the temporary one.

    Args:
        folder: a dataset folder, staged or not.

    Returns:
        ``folder`` itself, or the final folder of a staging folder's name.
    """
    folder = Path(folder)
    for pattern in (_STAGED_NAME, _WORKER_PARTIAL):
        match = pattern.match(folder.name)
        if match:
            return folder.with_name(match["name"])
    return folder


class OutputFolderError(FileExistsError):
    """An output folder that cannot be (re)placed; the message says what to do."""


def is_dataset_folder(folder: Path) -> bool:
    """Whether ``folder`` holds a placeit dataset or bundle (see :data:`DATASET_MARKERS`)."""
    folder = Path(folder)
    return folder.is_dir() and any((folder / m).is_file() for m in DATASET_MARKERS)


def _listing(folder: Path, limit: int = 4) -> str:
    names = sorted(p.name + ("/" if p.is_dir() else "") for p in folder.iterdir())
    shown = ", ".join(names[:limit])
    return shown + (f" and {len(names) - limit} more" if len(names) > limit else "")


def check_output_folder(target: Path, *, overwrite: bool, option: str = "--overwrite") -> None:
    """Refuse an output folder that would silently replace something.

    A missing or empty folder is fine. A non-empty one is refused unless ``overwrite``,
    and even then only a placeit dataset (:func:`is_dataset_folder`) may be replaced —
    never, say, a home folder given by mistake.

    Args:
        target: the dataset folder to be written.
        overwrite: the user asked to replace an existing dataset.
        option: how the user asks for that (named in the message).

    Raises:
        OutputFolderError: ``target`` is a file, or a non-empty folder that may not be
            replaced.
    """
    target = Path(target)
    if not target.exists():
        return
    if not target.is_dir():
        raise OutputFolderError(f"{target} is a file, not a folder; choose another folder")
    if not any(target.iterdir()):
        return
    if not overwrite:
        raise OutputFolderError(
            f"{target} is not empty (it holds {_listing(target)}); choose another folder, "
            f"or pass {option} to replace it"
        )
    if not is_dataset_folder(target):
        raise OutputFolderError(
            f"{target} is not empty and is not a placeit dataset (it holds "
            f"{_listing(target)}); refusing to replace it even with {option}: choose "
            "another folder"
        )


def _fsync_tree(folder: Path) -> None:
    """Flush every file under ``folder``, then every folder (deepest first)."""
    folders = [folder]
    for path in folder.rglob("*"):
        if path.is_dir() and not path.is_symlink():
            folders.append(path)
        elif path.is_file() and not path.is_symlink():
            with path.open("rb") as fh:
                os.fsync(fh.fileno())
    for sub in sorted(folders, key=lambda p: len(p.parts), reverse=True):
        fsync_dir(sub)


def _remove_tree(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()


_AT_FDCWD = -100
_RENAME_EXCHANGE = 2


def exchange_paths(a: Path, b: Path) -> bool:
    """Atomically swap two existing paths (Linux ``renameat2(RENAME_EXCHANGE)``).

    Returns:
        True when swapped; False when this system or file system cannot (then
        nothing changed and the caller falls back to two renames).

    Raises:
        OSError: the swap was possible but failed (nothing changed).
    """
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    renameat2.argtypes = [
        ctypes.c_int,
        ctypes.c_char_p,
        ctypes.c_int,
        ctypes.c_char_p,
        ctypes.c_uint,
    ]
    renameat2.restype = ctypes.c_int
    result = renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE)
    if result == 0:
        return True
    code = ctypes.get_errno()
    if code in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(code, f"could not swap {a} and {b}: {os.strerror(code)}")


def swap_folder(staging: Path, target: Path) -> None:
    """Put the complete folder ``staging`` at ``target`` (same file system), atomically.

    A missing or empty ``target`` is replaced by one rename. An existing one is
    exchanged with ``staging`` in one step where the system can (Linux
    ``renameat2``), else moved aside and restored if the second rename fails; then
    the old contents are deleted. Either way a reader of ``target`` sees the old
    folder or the new one, never a mix. (With the fallback, a crash between its two
    renames leaves the old folder at ``.<name>.replaced-<id>`` beside ``target``.)

    Raises:
        OSError: the swap failed; ``target`` is as it was.
    """
    staging, target = Path(staging), Path(target)
    _fsync_tree(staging)
    if not target.exists() or (target.is_dir() and not any(target.iterdir())):
        os.rename(staging, target)  # replaces an empty folder in one step
        fsync_dir(target.parent)
        return
    if exchange_paths(staging, target):
        fsync_dir(target.parent)
        _remove_tree(staging)  # now holds the old folder
        return
    old = target.with_name(f".{target.name}{_OLD_TAG}{uuid.uuid4().hex}")
    os.rename(target, old)
    try:
        os.rename(staging, target)
    except BaseException:
        os.rename(old, target)
        raise
    fsync_dir(target.parent)
    _remove_tree(old)


@contextlib.contextmanager
def replace_folder(
    target: Path, *, overwrite: bool = False, option: str = "--overwrite"
) -> Iterator[Path]:
    """Write a folder beside ``target``, then swap it in whole.

    Yields a new empty staging folder next to ``target`` (same file system); write
    every file there. When the block ends without an exception the staging folder is
    fsynced and swapped in (:func:`swap_folder`); when it raises (a failed write,
    Ctrl-C), the staging folder is deleted and ``target`` is untouched. Files written
    into the staging folder move with it: re-root their paths with :func:`relocated`.

    Example:
        >>> check_output_folder(out, overwrite=args.overwrite)   # before a long job
        >>> with replace_folder(out, overwrite=args.overwrite) as tmp:
        ...     files = write_dataset(tmp, ...)
        >>> files = relocated(files, out)

    Args:
        target: the folder to create or replace.
        overwrite: replace an existing non-empty dataset folder.
        option: the user's way to say ``overwrite`` (named in error messages).

    Raises:
        OutputFolderError: ``target`` may not be replaced (checked before the block runs
            and again before the swap).
        OSError: the staging folder could not be made or swapped in.
    """
    target = Path(target).expanduser()
    if target.is_symlink():
        target = target.resolve()
    target = target.absolute()
    check_output_folder(target, overwrite=overwrite, option=option)
    target.parent.mkdir(parents=True, exist_ok=True)
    staging = target.with_name(f".{target.name}{_STAGING_TAG}{uuid.uuid4().hex}")
    staging.mkdir()
    try:
        yield staging
        check_output_folder(target, overwrite=overwrite, option=option)
        swap_folder(staging, target)
    except BaseException:
        _remove_tree(staging)
        raise
    logger.info(
        "dataset folder written",
        extra={"action": "folder_swap", "path": str(target), "overwrite": overwrite},
    )


def relocated(files: Iterable[WrittenFile], folder: Path) -> list[WrittenFile]:
    """``files`` with their paths re-rooted in ``folder`` (after :func:`replace_folder`)."""
    folder = Path(folder).absolute()
    return [dataclasses.replace(f, path=folder / f.path.name) for f in files]
