"""SIGTERM to ``placeit run`` mid-search: it stops its workers, writes nothing, says so."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from placeit.cli import EXIT_INTERRUPTED
from tests.process_testing import process_running


def _pool_workers(pid: int) -> list[int]:
    """The multiprocessing-spawned children of ``pid`` (not its resource tracker)."""
    children: list[int] = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        text = (task / "children").read_text().split()
        children += [int(c) for c in text]
    workers = []
    for child in children:
        try:
            cmdline = Path(f"/proc/{child}/cmdline").read_bytes()
        except FileNotFoundError:
            continue
        if b"spawn_main" in cmdline:
            workers.append(child)
    return workers


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_sigterm_mid_search_stops_the_workers_and_leaves_no_partial_folder(
    tmp_path: Path,
) -> None:
    out = tmp_path / "out"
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
        while len(workers := _pool_workers(run.pid)) < 2 and time.monotonic() < deadline:
            time.sleep(0.1)
        assert len(workers) == 2, f"the pool did not start: {workers}"
        assert list(tmp_path.glob(".out.partial-*")), "the staging folder is being written"
        run.send_signal(signal.SIGTERM)
        _, err = run.communicate(timeout=120)
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
    assert run.returncode == EXIT_INTERRUPTED, err
    assert f"stopped: nothing was written to {out}" in err.replace("\n", "")
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []  # no staging folder left behind
    assert not [pid for pid in workers if process_running(pid)]
