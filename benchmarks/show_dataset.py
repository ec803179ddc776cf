"""Print a short summary of a dataset folder (used by ``make demo``).

Usage:
    python benchmarks/show_dataset.py DIR
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pyarrow.compute as pc
import pyarrow.parquet as pq


def main() -> None:
    folder = Path(sys.argv[1])
    placements = pq.read_table(folder / "placements.parquet")
    evaluations = pq.read_table(folder / "evaluations.parquet", columns=["status"])
    meta = json.loads(placements.schema.metadata[b"placeit"])
    robust = pq.read_table(folder / "placements.parquet", filters=[("robust", "==", True)])
    statuses = pc.value_counts(evaluations["status"]).to_pylist()
    print(
        f"{folder}: {evaluations.num_rows} evaluations, {placements.num_rows} placements, "
        f"{robust.num_rows} robust"
    )
    print("statuses:", {s["values"]: s["counts"] for s in statuses})
    print(
        "scenario:", meta["scenario"]["name"], "| method:", meta["method"], "| seed:", meta["seed"]
    )
    if "mj_robust" in placements.column_names and placements["mj_robust"].null_count == 0:
        agree = pc.sum(pc.cast(placements["engines_agree"], "int64")).as_py()
        stays = pc.sum(pc.cast(placements["mj_stays"], "int64")).as_py()
        names = placements.column_names  # schema < 1.6: robust was the search engine's label
        own_column = "robust_search_engine" if "robust_search_engine" in names else "robust"
        own = pc.sum(pc.cast(placements[own_column], "int64")).as_py()
        print(
            f"second engine (MuJoCo): {stays} of {placements.num_rows} placements stay; "
            f"{agree} of the {own} robust in Bullet are robust in MuJoCo too "
            f"(robust_in: {meta.get('robust_in')}: robust = {robust.num_rows})"
        )
    print("first robust placement (object frame in support frame, m / xyzw):")
    row = robust.slice(0, 1).to_pylist()
    if row:
        r = row[0]
        print(
            f"  pos = ({r['pos_x']:.4f}, {r['pos_y']:.4f}, {r['pos_z']:.4f})  "
            f"quat = ({r['quat_x']:.4f}, {r['quat_y']:.4f}, {r['quat_z']:.4f}, {r['quat_w']:.4f})"
        )
    report = folder / "report" / "report.html"
    if report.is_file():
        print(f"report (open it in a browser): {report.resolve()}")


if __name__ == "__main__":
    main()
