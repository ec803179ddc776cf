"""``placeit serve`` (API + one worker, one command) walked by the REST demo client."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq


def test_demo_runs_the_rest_path_against_placeit_serve(tmp_path: Path) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "placeit.api.demo", "--out", str(tmp_path), "--budget", "200",
         "--method", "rand_sample", "--executor", "local"],
        capture_output=True, text=True, timeout=500, check=False,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-4000:]
    summary = json.loads(out.stdout.strip().splitlines()[-1])
    assert summary["evaluations"] == 200
    placements = pq.read_table(summary["files"][0])
    robust = pq.read_table(summary["files"][1])
    assert placements.num_rows == summary["placements"] > 0
    assert robust.num_rows == summary["robust"]
    assert all(robust["robust"].to_pylist())
    assert "event: " not in out.stdout  # progress goes to stderr
    assert "progress: running" in out.stderr or "progress: queued" in out.stderr
