"""Benchmark pair validation on a finished QDGP dataset, from its files alone.

Usage:
    nice -n 10 python benchmarks/pairing.py DATASET [DATASET ...] --placements 40

Per dataset (a ``placeit run … --qdgp`` output folder): the scenario is rebuilt from
the ``scenario_spec`` in the Parquet metadata and the meshes, the hand and the pairing
parameters from its ``qdgp`` metadata, the grasps from ``grasps.parquet``. The first
``--placements`` placements, robust first (the pairs stage's order), are paired again
with ``validate_ranked`` (geometric checks down the ranking, then at most
``pairs_per_placement`` releases per placement), in one process, timed:

- ``geometry_seconds``: the geometric checks alone of the same pairs
  (``validate(run_release=False)``); ``release_seconds`` the rest;
- ``s_per_placement``, ``pair_validations_per_s`` (checks + releases), steps;
- ``agreement_with_stored``: the share of the re-validated pairs whose four flags
  (``collision_free``, ``approach_free``, ``release_ok``, ``valid``) equal the ones
  stored in ``grasp_place_pairs.parquet`` (the pairs the dataset holds; a replay of
  the job's own results);
- with ``--full-retract``, the same pairs again with ``release_clearance = 0`` (the
  hand retracts the whole way instead of leaving the scene once clear of the object):
  ``full_retract.seconds`` and ``status_agreement`` with the default.

The last line printed is one JSON object with one entry per dataset.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq

from placeit.engine.grasping.pairing import PairValidator, validate_ranked
from placeit.engine.scene import resolve_scenario
from placeit.schemas.grasping import PAIR_STATUS_CODES, HandSpec, PairParams
from placeit.schemas.scenario import ScenarioSpec

_XYZ, _XYZW = ("x", "y", "z"), ("x", "y", "z", "w")


def _columns(table: dict[str, list], prefix: str, axes: tuple[str, ...]) -> np.ndarray:
    return np.column_stack([np.asarray(table[f"{prefix}_{a}"], dtype=np.float64) for a in axes])


def _statuses(codes: np.ndarray) -> dict[str, int]:
    names, counts = np.unique([PAIR_STATUS_CODES[int(c)].value for c in codes], return_counts=True)
    return {str(n): int(k) for n, k in zip(names, counts, strict=True)}


def bench_dataset(folder: Path, n_placements: int, full_retract: bool) -> dict[str, Any]:
    """Re-validates a dataset's first placements; see the module docstring."""
    placements_file = pq.read_table(folder / "placements.parquet")
    meta = json.loads(placements_file.schema.metadata[b"placeit"])
    scenario = resolve_scenario(ScenarioSpec.model_validate(meta["scenario_spec"]))
    hand = HandSpec.model_validate(meta["qdgp"]["hand_frame"]["spec"])
    params = PairParams.model_validate(meta["qdgp"]["options"]["pairing"])
    limit = int(meta["qdgp"]["options"]["pairs_per_placement"])
    places = placements_file.to_pydict()
    grasps = pq.read_table(folder / "grasps.parquet").to_pydict()
    stored = pq.read_table(folder / "grasp_place_pairs.parquet").to_pydict()

    robust = np.asarray(places["robust"], dtype=bool)
    rows = np.argsort(~robust, kind="stable")[:n_placements]
    place_pos = _columns(places, "pos", _XYZ)[rows]
    place_quat = _columns(places, "quat", _XYZW)[rows]
    grasp_args = (
        _columns(grasps, "hand_pos", _XYZ),
        _columns(grasps, "hand_quat", _XYZW),
        np.asarray(grasps["finger_width"], dtype=np.float64),
        np.asarray(grasps["robustness"], dtype=np.float64),
    )

    def run(pairing: PairParams) -> tuple[float, np.ndarray, np.ndarray, Any]:
        with PairValidator(scenario, hand, pairing) as validator:
            t0 = time.perf_counter()
            local, g_idx, res = validate_ranked(
                validator, place_pos, place_quat, *grasp_args, limit
            )
            return time.perf_counter() - t0, local, g_idx, res

    seconds, local, g_idx, res = run(params)
    with PairValidator(scenario, hand, params) as validator:
        t0 = time.perf_counter()
        validator.validate(
            place_pos[local],
            place_quat[local],
            res.hand_pos,
            res.hand_quat,
            res.finger_width,
            run_release=False,
        )
        geometry_seconds = time.perf_counter() - t0

    # The stored pairs of the same placements and grasps, by (eval_index, grasp_id).
    eval_index = np.asarray(places["eval_index"], dtype=np.int64)[rows][local]
    grasp_id = np.asarray(grasps["grasp_id"], dtype=np.int64)[g_idx]
    flags = ("collision_free", "approach_free", "release_ok", "valid")
    stored_flags = {
        (int(e), int(g)): tuple(bool(stored[f][k]) for f in flags)
        for k, (e, g) in enumerate(zip(stored["eval_index"], stored["grasp_id"], strict=True))
    }
    matched = [
        (k, stored_flags[(int(e), int(g))])
        for k, (e, g) in enumerate(zip(eval_index, grasp_id, strict=True))
        if (int(e), int(g)) in stored_flags
    ]
    agreement = (
        float(np.mean([tuple(bool(getattr(res, f)[k]) for f in flags) == s for k, s in matched]))
        if matched
        else None
    )
    releases = int((res.steps > 0).sum())
    out: dict[str, Any] = {
        "scenario": meta["scenario_spec"]["name"],
        "placements": len(rows),
        "robust_placements": int(robust[rows].sum()),
        "grasps": len(grasp_args[0]),
        "pairs_checked": len(res.status),
        "releases": releases,
        "valid": int(res.valid.sum()),
        "seconds": round(seconds, 2),
        "geometry_seconds": round(geometry_seconds, 2),
        "release_seconds": round(max(0.0, seconds - geometry_seconds), 2),
        "s_per_placement": round(seconds / max(1, len(rows)), 3),
        "pair_validations_per_s": round(len(res.status) / seconds, 1) if seconds else None,
        "steps_per_release": round(float(res.steps.sum()) / releases, 1) if releases else None,
        "statuses": _statuses(res.status),
        "stored_pairs_matched": len(matched),
        "agreement_with_stored": None if agreement is None else round(agreement, 4),
    }
    if full_retract:
        full_s, _, _, full = run(params.model_copy(update={"release_clearance": 0.0}))
        out["full_retract"] = {
            "seconds": round(full_s, 2),
            "steps_per_release": round(float(full.steps.sum()) / releases, 1) if releases else None,
            "status_agreement": round(float(np.mean(full.status == res.status)), 4),
            "valid": int(full.valid.sum()),
            "speedup": round(full_s / seconds, 2) if seconds else None,
        }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("datasets", nargs="+", type=Path)
    parser.add_argument("--placements", type=int, default=40)
    parser.add_argument("--full-retract", action="store_true")
    args = parser.parse_args()
    t0 = time.perf_counter()
    results = {}
    for folder in args.datasets:
        results[str(folder)] = bench_dataset(folder, args.placements, args.full_retract)
        print(json.dumps({str(folder): results[str(folder)]}), flush=True)
    print(
        json.dumps(
            {
                "benchmark": "pairing",
                "machine": f"{platform.machine()}, {os.cpu_count()} cpus, "
                f"Python {platform.python_version()}",
                "load_avg_1m": round(os.getloadavg()[0], 2),
                "total_seconds": round(time.perf_counter() - t0, 1),
                "datasets": results,
            }
        )
    )


if __name__ == "__main__":
    main()
