"""Keep a program's own SIGTERM / SIGINT handlers across ``ray.init``.

``ray.init`` in a driver's main thread replaces the Python SIGTERM handler with Ray's,
which exits the process, and Ray's C++ core puts abseil's failure-signal handler in
front of it, which prints a stack dump and arms a 3-second abort alarm
(ray-project/ray#64830). A worker daemon that stops gracefully on SIGTERM — finish the
batch, checkpoint, requeue the job — would instead exit mid-job. Re-installing the
program's handlers after ``ray.init`` replaces both (``signal.signal`` sets the
process's handler, so abseil's is gone too).
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator

KEPT_SIGNALS = (signal.SIGTERM, signal.SIGINT)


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
