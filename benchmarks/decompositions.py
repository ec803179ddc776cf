"""Robust placements re-simulated with another convex decomposition, per search engine.

Usage:
    python benchmarks/decompositions.py                      # 8 objects, both engines
    python benchmarks/decompositions.py --objects soup_can --budget 2000

The question it answers: would making MuJoCo the default search engine for table-top
objects (a convex support) lower the validity of the exported ``robust`` label? A user's
held-out object is simulated by someone else with *their* convex decomposition, so the
label must hold under another decomposition, not only under the job's own.

Per object on the table (defaults otherwise: DR, the cross-check, ``robust`` in both
engines): one whole job per search engine (``sim.engine`` bullet, mujoco; the same
method, budget and seed). Then every exported robust placement is put at rest at its
stored pose in both engines with *another* convex decomposition of the object (CoACD
at ``--threshold`` with ``--alt-seed``, not the job's hulls; for the procedural
objects, whose parts are exact, CoACD of the mesh) and simulated for 1 s. It *stays*
when it moved < 5 mm and turned < 5° (the cross-check's rule, every step simulated).

Per object and search engine: placements, robust, and the share of the robust ones
that stay in Bullet and in MuJoCo with the other decomposition. The last line is one
JSON object; ``by_engine`` sums over the objects.
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
from object_files import object_with_hulls

from placeit.engine.crosscheck import CrossCheckParams
from placeit.engine.evaluator import open_evaluator
from placeit.engine.library import load_builtin
from placeit.engine.meshes import convex_decomposition
from placeit.engine.scene import ResolvedScenario, resolve_scenario
from placeit.schemas.datasets import PLACEMENTS_FILE
from placeit.schemas.jobs import JobSpec
from placeit.schemas.scenario import ScenarioSpec
from placeit.workers.executors import LocalExecutor
from placeit.workers.pipeline import JobContext

#: Objects no built-in table-top scenario places (and the three that do), with the mass
#: of those that have no default one (the built-in scenarios' choices), kg.
OBJECTS: dict[str, float | None] = {
    "cracker_box": None,
    "soup_can": None,
    "bowl": None,
    "spoon": 0.035,
    "screwdriver": 0.09,
    "banana": None,
    "power_drill": None,
    "mug": None,
}
ENGINES = ("bullet", "mujoco")
POSE_COLUMNS = ["pos_x", "pos_y", "pos_z", "quat_x", "quat_y", "quat_z", "quat_w"]


def object_entry(name: str) -> dict[str, Any]:
    """The scenario's ``object`` for a built-in mesh (with its mass where it has none)."""
    mass = OBJECTS.get(name)
    return {"builtin": name} if mass is None else {"builtin": name, "mass": mass}


def alternative(
    name: str, support: str, folder: Path, threshold: float, seed: int
) -> tuple[ResolvedScenario, int]:
    """The object with another convex decomposition, same mass and friction; its hull count."""
    base = resolve_scenario(
        ScenarioSpec.model_validate(
            {"name": f"{name}-base", "object": object_entry(name), "support": {"builtin": support}}
        )
    )
    unscaled = load_builtin(name)
    hulls = convex_decomposition(
        unscaled.mesh, f"{unscaled.sha256}-alt", None, threshold=threshold, max_hulls=16, seed=seed
    )
    obj = object_with_hulls(
        unscaled.mesh, hulls, base.mass, base.object_friction, folder, f"{name}-alt"
    )
    spec = ScenarioSpec.model_validate(
        {"name": f"{name}-alt", "object": obj, "support": {"builtin": support}}
    )
    return resolve_scenario(spec), len(hulls)


def run_job(name: str, support: str, engine: str, args: argparse.Namespace, out: Path) -> None:
    """One whole job of the object on the support, searched in ``engine``."""
    scenario = ScenarioSpec.model_validate(
        {
            "name": f"{name}-on-{support}",
            "object": object_entry(name),
            "support": {"builtin": support},
            "sim": {"engine": engine},
        }
    )
    spec = JobSpec(scenario=scenario, method=args.method, budget=args.budget, seed=args.seed)
    LocalExecutor(processes=args.processes).run(JobContext(spec, out))


def stays_share(alt: ResolvedScenario, engine: str, pose: np.ndarray) -> tuple[float | None, int]:
    """(share that stays, count that does not) of (n, 7) poses, in ``engine``, 1 s."""
    if len(pose) == 0:
        return None, 0
    rule = CrossCheckParams()
    steps = round(rule.seconds / alt.spec.sim.dt)
    with open_evaluator(alt, engine=engine) as ev:
        distance, angle = ev.resimulate_drift(pose[:, :3], pose[:, 3:], steps=steps)
    stays = (distance < rule.distance) & (angle < rule.angle)
    return round(float(stays.mean()), 4), int((~stays).sum())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", nargs="*", default=list(OBJECTS), choices=list(OBJECTS))
    parser.add_argument("--support", default="table")
    parser.add_argument("--method", default="cma_mae")
    parser.add_argument("--budget", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--processes", type=int, default=2)
    parser.add_argument("--threshold", type=float, default=0.1, help="the other CoACD threshold")
    parser.add_argument("--alt-seed", type=int, default=1, help="the other CoACD seed")
    args = parser.parse_args()

    t0 = time.perf_counter()
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="placeit-decompositions-") as tmp:
        work = Path(tmp)
        for name in args.objects:
            alt, n_hulls = alternative(name, args.support, work, args.threshold, args.alt_seed)
            row: dict[str, Any] = {"object": name, "alt_hulls": n_hulls}
            for engine in ENGINES:
                out = work / f"{name}-{engine}"
                run_job(name, args.support, engine, args, out)
                table = pq.read_table(out / PLACEMENTS_FILE, columns=[*POSE_COLUMNS, "robust"])
                robust = table.column("robust").to_numpy(zero_copy_only=False)
                pose = np.column_stack([table.column(c).to_numpy() for c in POSE_COLUMNS])[robust]
                result: dict[str, Any] = {"placements": table.num_rows, "robust": len(pose)}
                for check in ENGINES:
                    share, moved = stays_share(alt, check, pose)
                    result[f"alt_{check}_stays"] = share
                    result[f"alt_{check}_moved"] = moved
                row[engine] = result
            rows.append(row)
            print(json.dumps(row), flush=True)
    by_engine = {}
    for engine in ENGINES:
        robust = sum(r[engine]["robust"] for r in rows)
        summary: dict[str, Any] = {"robust": robust}
        for check in ENGINES:
            moved = sum(r[engine][f"alt_{check}_moved"] for r in rows)
            summary[f"alt_{check}_stays"] = round(1.0 - moved / robust, 4) if robust else None
        summary["objects_below_99"] = [
            r["object"]
            for r in rows
            if any((r[engine][f"alt_{c}_stays"] or 1.0) < 0.99 for c in ENGINES)
        ]
        by_engine[engine] = summary
    print(
        json.dumps(
            {
                "benchmark": "decompositions",
                "support": args.support,
                "method": args.method,
                "budget": args.budget,
                "seed": args.seed,
                "threshold": args.threshold,
                "alt_seed": args.alt_seed,
                "objects": rows,
                "by_engine": by_engine,
                "seconds": round(time.perf_counter() - t0, 1),
                "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
            }
        )
    )


if __name__ == "__main__":
    main()
