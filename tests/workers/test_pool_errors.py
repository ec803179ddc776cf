"""A pool that cannot start or loses a process fails with a clear error, never hangs."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

# A user's script with no `if __name__ == "__main__":` guard: each spawned pool process
# runs it again and opens a pool of its own. Python refuses that in the child, which
# then dies at start-up; the parent used to wait for ever writing the scenario to it.
UNGUARDED_SCRIPT = textwrap.dedent(
    """
    import numpy as np

    from placeit.engine.scenarios import builtin_scenario
    from placeit.engine.scene import resolve_scenario
    from placeit.schemas.search import SearchParams, SearchSpaceName
    from placeit.workers.local import PoolBackend

    resolved = resolve_scenario(builtin_scenario("mug-on-table"))
    backend = PoolBackend(resolved, SearchSpaceName.NAIVE, SearchParams(), processes=2)
    genomes = np.random.default_rng(0).uniform(-1.0, 1.0, (8, 6))
    print(int(backend.evaluate(genomes).success.sum()))
    backend.close()
    """
)


@pytest.mark.skipif(sys.platform == "win32", reason="a POSIX pipe's buffer is the point")
def test_a_script_without_a_main_guard_fails_naming_the_guard(tmp_path: Path) -> None:
    script = tmp_path / "place.py"
    script.write_text(UNGUARDED_SCRIPT)
    temp = tmp_path / "tmp"  # where the pool's scenario file goes
    temp.mkdir()
    try:  # the limit is for a hung run (the bug), not a speed figure
        done = subprocess.run(
            [sys.executable, str(script)],
            cwd=tmp_path,
            env={**os.environ, "TMPDIR": str(temp)},
            capture_output=True,
            text=True,
            timeout=180,
            check=False,
        )
    except subprocess.TimeoutExpired as exc:
        pytest.fail(f"the script hung instead of failing: {exc}")
    err = " ".join(done.stderr.split())
    assert done.returncode == 1, done.stderr
    # The child says why it refused, the parent names the exit and the fix.
    assert "a process pool cannot be opened while Python is starting a pool process" in err
    assert "EvaluationProcessError: an evaluation process ended while it held work" in err
    # The exit code is named when the pool still lists its processes: one code, or one
    # for each process that ended on its own (both refuse at once: "1, 1"). When
    # CPython's broken-pool path has already emptied that table (seen about once in a
    # few full runs under load) it reads "unknown". The fix is named either way.
    assert re.search(r"\(exit code (1(, 1)*|unknown);", err), err
    assert 'if __name__ == "__main__":' in err
    assert list(temp.iterdir()) == []  # the scenario file went with the pool
