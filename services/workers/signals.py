"""Process signals: handlers kept across ``ray.init``, helpers that die with their parent.

:func:`signal_handlers_kept`. ``ray.init`` in a driver's main thread replaces the
Python SIGTERM handler with Ray's, which exits the process, and Ray's C++ core puts
abseil's failure-signal handler in front of it, which prints a stack dump and arms a
3-second abort alarm (ray-project/ray#64830). A worker daemon that stops gracefully on
SIGTERM — finish the batch, checkpoint, requeue the job — would instead exit mid-job.
Re-installing the program's handlers after ``ray.init`` replaces both
(``signal.signal`` sets the process's handler, so abseil's is gone too).

:func:`die_with_parent`. A helper process (a pool worker of ``placeit run``, the
worker daemon of ``placeit serve``) asks Linux for a signal when the thread that
started it exits (``prctl(PR_SET_PDEATHSIG)``), so that killing the program — SIGTERM
with no handler, SIGKILL, the OOM killer — does not leave its helpers computing on
as orphans. The signal comes when the starting *thread* ends, so a helper must be
started by a thread that outlives it (the pool of a job is opened and closed by the
job's thread).
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import os
import signal
import sys
import threading
from collections.abc import Iterator

KEPT_SIGNALS = (signal.SIGTERM, signal.SIGINT)
PR_SET_PDEATHSIG = 1
"""``prctl`` option: the signal this process gets when its parent thread exits (Linux)."""

logger = logging.getLogger(__name__)


def set_parent_death_signal(sig: signal.Signals = signal.SIGTERM) -> bool:
    """Ask the kernel to send this process ``sig`` when its parent thread exits.

    Safe between ``fork`` and ``exec`` (``subprocess``'s ``preexec_fn``): it only
    calls ``prctl`` and logs nothing.

    Returns:
        Whether it was set: False off Linux or where ``prctl`` is not available.
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        return int(libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0)) == 0
    except (OSError, AttributeError):
        return False


def die_with_parent(parent_pid: int, sig: signal.Signals = signal.SIGTERM) -> None:
    """Make this helper process get ``sig`` once ``parent_pid`` is gone.

    Sets the parent-death signal, then checks that the parent is still the one that
    started this process: if it died before the signal was set (this process was
    re-parented), ``sig`` is sent now.

    Args:
        parent_pid: the process that started this one (``os.getpid()`` there).
        sig: the signal to get; SIGTERM, whose default action ends the process.
    """
    if not set_parent_death_signal(sig):
        logger.debug(
            "no parent-death signal on this platform",
            extra={"action": "pdeathsig_unavailable", "platform": sys.platform},
        )
        return
    if os.getppid() != parent_pid:
        os.kill(os.getpid(), sig)


@contextlib.contextmanager
def signal_handlers_kept() -> Iterator[None]:
    """Restore the Python handlers of SIGTERM and SIGINT set before the block.

    Only handlers that are Python callables are restored (``SIG_DFL``/``SIG_IGN``
    leave whatever the block installed, e.g. Ray's own clean exit). Outside the main
    thread nothing can be (or was) changed, and nothing is done.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    saved = {sig: signal.getsignal(sig) for sig in KEPT_SIGNALS}
    try:
        yield
    finally:
        for sig, handler in saved.items():
            if callable(handler) and signal.getsignal(sig) is not handler:
                signal.signal(sig, handler)
