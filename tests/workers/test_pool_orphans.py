"""A killed program leaves no pool worker computing on (the processes die with it).

The program under test is a real process holding a :class:`PoolBackend` of two
processes, each busy in a task that would run for an hour; it is killed with SIGKILL
(no handler, no clean-up: the harshest case of ``kill`` on ``placeit run``), and both
workers must be gone soon after.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from tests.process_testing import process_running

PROGRAM = textwrap.dedent(
    """
    import multiprocessing
    import time

    from placeit.engine.scenarios import builtin_scenario
    from placeit.engine.scene import resolve_scenario
    from placeit.schemas.search import SearchParams, SearchSpaceName
    from placeit.workers.local import PoolBackend

    resolved = resolve_scenario(builtin_scenario("mug-on-table"))
    backend = PoolBackend(
        resolved, SearchSpaceName.NAIVE, SearchParams(), processes=2
    )
    busy = [backend._pool.submit(time.sleep, 3600) for _ in range(2)]
    while len(multiprocessing.active_children()) < 2:
        time.sleep(0.05)
    # Killed now, a worker still in its initializer finds itself re-parented and exits.
    print(" ".join(str(p.pid) for p in multiprocessing.active_children()), flush=True)
    time.sleep(3600)
    """
)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="prctl is Linux-only")
def test_pool_workers_die_with_a_killed_program(tmp_path: Path) -> None:
    program = subprocess.Popen(
        [sys.executable, "-c", PROGRAM],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        line = program.stdout.readline() if program.stdout else ""
        workers = [int(p) for p in line.split()]
        assert len(workers) == 2, f"the program did not start its pool: {line!r}"
        assert all(process_running(pid) for pid in workers)
        os.kill(program.pid, signal.SIGKILL)
        program.wait(timeout=30)
        deadline = time.monotonic() + 60  # a limit for a hung test, not a speed figure
        while any(process_running(pid) for pid in workers) and time.monotonic() < deadline:
            time.sleep(0.1)
        left = [pid for pid in workers if process_running(pid)]
        for pid in left:  # do not leave them behind if the test fails
            os.kill(pid, signal.SIGKILL)
        assert not left, f"pool workers {left} outlived the killed program"
    finally:
        if program.poll() is None:
            program.kill()
            program.wait()
