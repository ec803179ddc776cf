"""``placeit run`` stopped mid-search — by SIGTERM, or by a pool process killed under it:
it stops its workers, writes nothing, and says what happened."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from placeit.cli import EXIT_INTERRUPTED
from tests.process_testing import pool_workers, process_running


def _start_a_long_run(out: Path) -> tuple[subprocess.Popen[str], list[int]]:
    """A ``placeit run`` on 2 processes into ``out``, once its search has started."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("PLACEIT_")}
    command = [
        sys.executable, "-m", "placeit.cli", "run", "mug-on-table",
        "--method", "cma_mae", "--budget", "100000", "--workers", "2",
        "--dr-trials", "0", "--no-report", "--out", str(out),
    ]  # fmt: skip
    run = subprocess.Popen(
        command,
        stderr=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        lines: list[str] = []
        while run.stderr is not None and (line := run.stderr.readline()):
            lines.append(line)
            if line.startswith("search"):
                break
        assert any(line.startswith("search") for line in lines), "".join(lines)
        deadline = time.monotonic() + 120  # a limit for a hung test, not a speed figure
        while len(workers := pool_workers(run.pid)) < 2 and time.monotonic() < deadline:
            time.sleep(0.1)
        assert len(workers) == 2, f"the pool did not start: {workers}"
    except BaseException:
        run.kill()
        run.wait()
        raise
    return run, workers


def _wait_after(run: subprocess.Popen[str], stop: Callable[[], None]) -> str:
    """Calls ``stop`` and waits for the run to end; its stderr."""
    try:
        stop()
        _, err = run.communicate(timeout=120)
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
    return err


def _assert_nothing_left(tmp_path: Path, out: Path, workers: list[int]) -> None:
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []  # no staging folder left behind
    assert not [pid for pid in workers if process_running(pid)]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_sigterm_mid_search_stops_the_workers_and_leaves_no_partial_folder(
    tmp_path: Path,
) -> None:
    out = tmp_path / "out"
    run, workers = _start_a_long_run(out)
    staging = list(tmp_path.glob(".out.partial-*"))
    err = _wait_after(run, lambda: run.send_signal(signal.SIGTERM))
    assert staging, "the staging folder was being written"
    assert run.returncode == EXIT_INTERRUPTED, err
    assert f"stopped: nothing was written to {out}" in err.replace("\n", "")
    _assert_nothing_left(tmp_path, out, workers)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_killed_pool_process_fails_the_run_with_its_signal_and_writes_nothing(
    tmp_path: Path,
) -> None:
    """What the out-of-memory killer does to a worker: a clear error, not a traceback."""
    out = tmp_path / "out"
    run, workers = _start_a_long_run(out)
    err = _wait_after(run, lambda: os.kill(workers[0], signal.SIGKILL))
    message = " ".join(err.split())
    assert run.returncode == 2, err
    assert "error: an evaluation process ended while it held work (exit code -9 (SIGKILL)" in (
        message
    )
    assert "out-of-memory killer" in message and f"Nothing was written to {out}." in message
    assert "Traceback" not in err
    _assert_nothing_left(tmp_path, out, workers)
