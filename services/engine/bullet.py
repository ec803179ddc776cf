"""PyBullet without its ``pybullet build time: …`` banner.

PyBullet's C module prints ``pybullet build time: <date>`` when it is imported — to
standard error in pybullet 3.2.7, to standard output in some older builds — once in
every process that imports it (the CLI, each evaluation process of a pool, each Ray
actor), so a command printed it up to three times. The import and every connection go
through here: while they run, file descriptors 1 and 2 point at a temporary file; the
banner line is dropped and anything else the C code wrote is passed on to standard
error, so no real message is lost and standard output (``--json``) stays clean.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
import tempfile
from collections.abc import Iterator

from placeit.engine.records import Closing

_LIBC = ctypes.CDLL(None)

#: The start of the line PyBullet prints on import.
BANNER_PREFIX = b"pybullet build time:"


def filter_banner(captured: bytes) -> bytes:
    """``captured`` without PyBullet's banner lines (other lines kept, in order)."""
    lines = captured.splitlines(keepends=True)
    return b"".join(line for line in lines if not line.lstrip().startswith(BANNER_PREFIX))


@contextlib.contextmanager
def _native_output_filtered(fds: tuple[int, ...]) -> Iterator[None]:
    """Capture what native code writes to ``fds``; pass all but the banner to stderr."""
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):  # a closed or replaced stream
            stream.flush()
    saved: dict[int, int] = {}
    for fd in fds:
        with contextlib.suppress(OSError):  # a closed descriptor: nothing to capture
            saved[fd] = os.dup(fd)
    with tempfile.TemporaryFile() as capture:
        try:
            for fd in saved:
                os.dup2(capture.fileno(), fd)
            yield
        finally:
            _LIBC.fflush(None)  # C stdio buffers the banner: flush it into the capture
            for stream in (sys.stdout, sys.stderr):
                with contextlib.suppress(Exception):
                    stream.flush()
            for fd, copy in saved.items():
                os.dup2(copy, fd)
                os.close(copy)
            capture.seek(0)
            rest = filter_banner(capture.read())
            if rest:
                with contextlib.suppress(OSError):
                    os.write(2, rest)


with _native_output_filtered((1, 2)):
    import pybullet


def connect_direct() -> int:
    """A new PyBullet DIRECT client id.

    Standard output is captured while the client connects (some PyBullet builds print
    there); standard error is left alone so that other threads' logs are not delayed.

    Raises:
        RuntimeError: PyBullet could not start a client.
    """
    with _native_output_filtered((1,)):
        client = pybullet.connect(pybullet.DIRECT)
    if client < 0:
        raise RuntimeError("could not start a PyBullet DIRECT client")
    return client


class BulletClient(Closing):
    """Owns one PyBullet DIRECT client (``client``), disconnected by :meth:`close`.

    Args:
        dt: the fixed time step, s.
        solver_iterations: the constraint solver's iterations per step.

    Raises:
        RuntimeError: PyBullet could not start a client.
    """

    def __init__(self, *, dt: float, solver_iterations: int) -> None:
        self.client = connect_direct()
        pybullet.setPhysicsEngineParameter(
            fixedTimeStep=dt,
            numSolverIterations=solver_iterations,
            deterministicOverlappingPairs=1,
            physicsClientId=self.client,
        )

    def close(self) -> None:
        """Disconnect the PyBullet client (idempotent)."""
        if self.client >= 0:
            with contextlib.suppress(pybullet.error):  # already disconnected
                pybullet.disconnect(self.client)
            self.client = -1


__all__ = ["BANNER_PREFIX", "BulletClient", "connect_direct", "filter_banner", "pybullet"]
