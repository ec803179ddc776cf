"""Recorded benchmark runs are reproduced bit for bit by today's code.

``tests/benchmarks/records/`` holds cache records of ``benchmarks/methods.py`` (the
format of ``benchmarks/cache/``: config, curves every 500 evaluations, the filled cells'
bitset, the DR test) at a budget small enough to re-run in a test. Each is re-run with
:func:`run_one` and must give the same curves, cells and DR labels, exactly — so a change
of the engine's results cannot drift past unnoticed, as the one behind RESULTS §3c did
(the §3b records, made by the code of their time, are reproducible in their statistics
only).

A record made on purpose obsolete (a deliberate change of results) is regenerated with
the benchmark script itself, and the change said in the commit::

    python benchmarks/methods.py --scenarios mug-on-table --methods cma_mae --seeds 0 \\
        --budget 500 --jobs 1 --dr-max 2 --cache /tmp/rec/cache --results /tmp/rec/results
    cp /tmp/rec/cache/*.json tests/benchmarks/records/
"""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
RECORDS = Path(__file__).resolve().parent / "records"


def _methods() -> ModuleType:
    """``benchmarks/methods.py`` as a module (``benchmarks/`` is not a package)."""
    spec = importlib.util.spec_from_file_location(
        "placeit_benchmark_methods", ROOT / "benchmarks" / "methods.py"
    )
    if spec is None or spec.loader is None:
        raise ImportError("cannot load benchmarks/methods.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault(spec.name, module)
    spec.loader.exec_module(module)
    return module


def _records() -> list[Path]:
    return sorted(RECORDS.glob("*.json"))


def test_there_is_a_small_record() -> None:
    records = [json.loads(p.read_text()) for p in _records()]
    assert records and all(r["config"]["budget"] <= 1000 for r in records)


@pytest.mark.slow
@pytest.mark.parametrize("path", _records(), ids=lambda p: p.stem)
def test_a_recorded_run_is_reproduced_bit_for_bit(path: Path) -> None:
    methods = _methods()
    record = json.loads(path.read_text())
    config = methods._upgraded(record["config"])
    c = config
    today = methods._config(c["scenario"], c["method"], c["seed"], c["budget"], {})
    # The record's identity is today's: same scenario definition, parameters, version.
    assert config == today, "the record's config is no longer today's; regenerate it"
    assert path.name == methods._cache_file(RECORDS, config).name
    dr = record.get("dr")
    rerun = methods.run_one(config, dr_max=0 if dr is None else dr["tested"])
    assert rerun["status"] == "done"
    run = rerun["run"]
    for key in ("evaluations", "coverage", "filled", "qd_score", "success_rate"):
        assert run[key] == record[key], key
    np.testing.assert_array_equal(
        methods.decode_cells(run["cells"]), methods.decode_cells(record["cells"])
    )
    if dr is not None:
        for key in ("elites", "tested", "robust", "survival"):
            assert run["dr"][key] == dr[key], f"dr.{key}"
        np.testing.assert_array_equal(
            methods.decode_cells(run["dr"]["robust_cells"]),
            methods.decode_cells(dr["robust_cells"]),
        )
