"""PyBullet without its banner on standard output.

PyBullet's C code prints ``pybullet build time: …`` to file descriptor 1 when a
client connects, which would corrupt machine-readable output (``--json``). The
import and every connection go through here, with descriptor 1 pointed at
/dev/null for their duration.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
from collections.abc import Iterator

_LIBC = ctypes.CDLL(None)


@contextlib.contextmanager
def _stdout_silenced() -> Iterator[None]:
    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        _LIBC.fflush(None)  # C stdio buffers the banner: flush it into /dev/null
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


with _stdout_silenced():
    import pybullet


def connect_direct() -> int:
    """A new PyBullet DIRECT client id.

    Raises:
        RuntimeError: PyBullet could not start a client.
    """
    with _stdout_silenced():
        client = pybullet.connect(pybullet.DIRECT)
    if client < 0:
        raise RuntimeError("could not start a PyBullet DIRECT client")
    return client


__all__ = ["connect_direct", "pybullet"]
