"""Evidence for the drop defaults σ_st, the window δt and T, on analytic scenes.

Usage:
    python benchmarks/calibration.py --n 300 --seed 0

1. σ of objects at rest vs objects in motion. Random drops of a 5 cm cube on a flat
   plate with the full-length loop (T = 480, no early exit): σ over the last window
   of every drop that ends on the plate. Against that, a 3 cm sphere released on
   slopes of 2°, 5°, 10° and 20°: it rolls, and its σ over a 60-step window is the
   σ of "still moving". σ_st must sit between the two populations.
2. How long drops take to settle: for the table-top scenarios, the first step at
   which the window variance falls below σ_st (full-length loop); T must cover it.

The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
from pathlib import Path

import numpy as np
import trimesh

from placeit.engine.bullet import pybullet
from placeit.engine.drops import pose_variance
from placeit.engine.evaluator import Evaluator
from placeit.engine.scenarios import builtin_scenario
from placeit.schemas.scenario import ScenarioSpec


def _spec(folder: Path, obj: str, slope_deg: float) -> ScenarioSpec:
    half = math.radians(slope_deg) / 2
    return ScenarioSpec.model_validate(
        {
            "name": "calibration",
            "object": {"mesh": str(folder / obj), "mass": 0.2, "friction": [0.8, 0.001, 0.0001]},
            "support": {
                "mesh": str(folder / "plane.stl"),
                "friction": [0.8, 0.001, 0.0001],
                "pose": {"quaternion": [math.sin(half), 0, 0, math.cos(half)]},
            },
        }
    )


def _percentiles(values: np.ndarray) -> dict[str, float]:
    if len(values) == 0:
        return {}
    q = np.percentile(values, [1, 50, 99, 100])
    return {"p1": float(q[0]), "p50": float(q[1]), "p99": float(q[2]), "max": float(q[3])}


def settle_steps(ev: Evaluator, genomes: np.ndarray, sigma_st: float, window: int) -> np.ndarray:
    """First step at which the window variance is below σ_st, for drops that succeed."""
    sim = ev.simulation
    pos, quat = ev.naive_space.initial_poses(genomes)
    start = sim.body_world_from_object(pos, quat)
    start_quat = start.quat()
    full = ev.evaluate(genomes, early_exit=False)
    out = []
    for i in np.flatnonzero(full.success):
        sim.place_body(start.position[i], start_quat[i])
        traj = np.empty((ev.scenario.spec.sim.max_steps, 7))
        for t in range(len(traj)):
            pybullet.stepSimulation(physicsClientId=sim.client)
            p, o = pybullet.getBasePositionAndOrientation(sim.object_id, physicsClientId=sim.client)
            traj[t, :3], traj[t, 3:] = p, o
        for t in range(window, len(traj) + 1):
            if pose_variance(traj[t - window : t, :3], traj[t - window : t, 3:]) < sigma_st:
                out.append(t)
                break
    return np.asarray(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    result: dict[str, object] = {}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        trimesh.creation.box((0.05,) * 3).export(folder / "cube.stl")
        trimesh.creation.icosphere(subdivisions=3, radius=0.03).export(folder / "sphere.stl")
        plane = trimesh.creation.box((1.0, 1.0, 0.02))
        plane.apply_translation((0, 0, -0.01))
        plane.export(folder / "plane.stl")

        genomes = np.random.default_rng(args.seed).uniform(-1, 1, size=(args.n, 6))
        with Evaluator.from_spec(_spec(folder, "cube.stl", 0.0)) as ev:
            window = ev.scenario.spec.sim.window
            full = ev.evaluate(genomes, early_exit=False)
            on_plate = full.status == 0
            result["cube_at_rest_sigma"] = _percentiles(full.variance[on_plate])
            result["cube_at_rest_n"] = int(on_plate.sum())
        rolling = {}
        for slope in (2.0, 5.0, 10.0, 20.0):
            with Evaluator.from_spec(_spec(folder, "sphere.stl", slope)) as ev:
                sim = ev.simulation
                body = sim.body_world_from_object(
                    np.array([[0, 0, 0.0301]]), np.array([[0, 0, 0, 1.0]])
                )
                sim.place_body(body.position[0], body.quat()[0])
                traj = np.empty((240, 7))
                for t in range(240):
                    pybullet.stepSimulation(physicsClientId=sim.client)
                    p, o = pybullet.getBasePositionAndOrientation(
                        sim.object_id, physicsClientId=sim.client
                    )
                    traj[t, :3], traj[t, 3:] = p, o
                sigmas = [
                    pose_variance(traj[t - window : t, :3], traj[t - window : t, 3:])
                    for t in range(window, 241, 30)
                ]
                rolling[f"{slope:g}deg"] = {"min_sigma": float(np.min(sigmas))}
        result["sphere_rolling"] = rolling

    settle = {}
    for name in ("mug-on-table", "banana-on-table", "power-drill-on-table"):
        with Evaluator.from_spec(builtin_scenario(name)) as ev:
            sim_params = ev.scenario.spec.sim
            g = np.random.default_rng(args.seed + 1).uniform(-1, 1, size=(args.n, 6))
            steps = settle_steps(ev, g, sim_params.sigma_stable, sim_params.window)
            settle[name] = {**_percentiles(steps.astype(float)), "n": len(steps)}
    result["settle_steps"] = settle
    print(json.dumps(result))


if __name__ == "__main__":
    main()
