"""Atomic, checksummed Parquet files: a reader sees a complete file or none."""

from __future__ import annotations

import hashlib
import json
import os
import uuid
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from placeit.schemas.datasets import METADATA_KEY

_CHUNK = 1 << 20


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


def _fsync_dir(folder: Path) -> None:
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
        _fsync_dir(path.parent)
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
