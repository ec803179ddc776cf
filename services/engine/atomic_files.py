"""Writing a file atomically: a unique temporary name, fsync, rename, fsync the folder.

A reader sees the old file or the whole new one, never a part; processes writing the
same path at once never write into each other's temporary file.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Sequence
from pathlib import Path


def write_atomic(path: Path, parts: Sequence[bytes]) -> None:
    """Write ``parts`` in order to ``path``: temporary name, fsync, rename, fsync folder.

    Raises:
        OSError: the folder is not writable or the disk is full; nothing is left behind
            (an older file at ``path`` stays as it was).
    """
    path = Path(path).absolute()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    try:
        with tmp.open("wb") as fh:
            for part in parts:
                fh.write(part)
            fh.flush()
            os.fsync(fh.fileno())
        tmp.replace(path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
