"""Cheaper steps of the grasp test, measured for agreement: solver, friction, palm hull.

Usage:
    python benchmarks/grasp_step_cost.py                           # mug, drill, bowl
    python benchmarks/grasp_step_cost.py --scenarios mug-on-table --n 200

A grasp evaluation (``GraspEvaluator``) is one close–lift–shake test of ≈ 380 Bullet
steps, and a grasp that holds is tested 1 + K times; ``stepSimulation`` is ~90 % of
its time (RESULTS §12i). What a step costs is Bullet's constraint solver (its
iterations over the contact and friction rows) and its collision detection (the
hand's three hulls against the object's). Each can be made cheaper by changing the
simulation. This measures what each buys and what it changes, on the same hand
poses, against the defaults:

- ``solver_iterations=N``: N solver iterations instead of ``grasp_eval.solver_iterations``;
- ``residual=R``: PyBullet's ``solverResidualThreshold`` R (the solver stops once its
  residual is below it; PyBullet's default is 1e-7);
- ``pyramid_friction``: PyBullet's pyramid friction instead of its implicit cone
  (``enableConeFriction=0``);
- ``palm_vertices=N``: the palm hull simplified to N vertices (farthest-point
  sampling, :func:`~placeit.engine.meshes.simplify_hull`; the Panda palm has 102).

The hand poses are those a default grasp search (``--grasp-budget``, seed ``--seed``)
evaluated, without the ones refused for a collision at start (nothing is simulated
for them): the first ``--n``. Per variant:

- ``cpu_s``: CPU seconds of ``GraspEvaluator.evaluate_poses`` (the variants are
  interleaved chunk by chunk, so that they see the same machine) and
  ``cpu_vs_default``; ``us_per_step``;
- ``steps``: steps simulated, perturbation tests included;
- ``status_agreement``: share of poses with the default's status;
- ``test_agreement``: share of the default's grasp tests (each pose's own, and the K
  perturbation tests of each pose that held) whose held / not held the variant
  repeats (a perturbation test the variant did not run, because its pose did not
  hold, counts as not held);
- ``successes`` and ``robustness_mean`` (over the poses that closed on the object).

Each variant is a grasp scene of its own. The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
from host import machine

from placeit.engine.bullet import pybullet
from placeit.engine.grasping.evaluation import (
    GraspEvaluator,
    GraspResults,
    draw_grasp_perturbations,
)
from placeit.engine.grasping.hand import HandGeometry, hand_geometry
from placeit.engine.grasping.runner import grasp_seeds, search_grasps
from placeit.engine.grasping.spaces import make_grasp_space
from placeit.engine.meshes import simplify_hull
from placeit.engine.scenarios import builtin_scenario
from placeit.engine.scene import ResolvedScenario, resolve_scenario
from placeit.schemas.grasping import GraspStatus, QdgpOptions, grasp_status_code

DEFAULT_SCENARIOS = ["mug-on-table", "power-drill-on-table", "bowl-on-plate"]
_COLLISION = grasp_status_code(GraspStatus.COLLISION_AT_START)
_SUCCESS = grasp_status_code(GraspStatus.SUCCESS)


@dataclasses.dataclass(frozen=True)
class Variant:
    """One way of simulating the grasp test.

    Attributes:
        name: as reported.
        engine: ``setPhysicsEngineParameter`` keywords applied to its scene.
        palm_vertices: the palm hull's vertices (None: the hand's own hull).
    """

    name: str
    engine: dict[str, float | int]
    palm_vertices: int | None = None


def variants(args: argparse.Namespace) -> Iterator[Variant]:
    """The default, then each cheaper variant asked for."""
    yield Variant("default", {})
    for n in args.solver_iterations:
        yield Variant(f"solver_iterations={n}", {"numSolverIterations": n})
    for r in args.residuals:
        yield Variant(f"residual={r:g}", {"solverResidualThreshold": r})
    if args.pyramid_friction:
        yield Variant("pyramid_friction", {"enableConeFriction": 0})
    for n in args.palm_vertices:
        yield Variant(f"palm_vertices={n}", {}, palm_vertices=n)


def hand_poses(
    resolved: ResolvedScenario, geometry: HandGeometry, options: QdgpOptions, seed: int, n: int
) -> tuple[np.ndarray, np.ndarray]:
    """The first ``n`` poses a default grasp search simulated: (n, 3) m, (n, 4)."""
    space = make_grasp_space(options.grasp_space, resolved.object.mesh, geometry)
    searched = search_grasps(resolved, space, options, np.random.SeedSequence(seed)).results
    keep = np.flatnonzero(searched.status != _COLLISION)[:n]
    return searched.pose_pos[keep], searched.pose_quat[keep]


def evaluator(
    resolved: ResolvedScenario,
    geometry: HandGeometry,
    options: QdgpOptions,
    perturbations: np.ndarray,
    variant: Variant,
) -> GraspEvaluator:
    """The grasp evaluator of one variant."""
    if variant.palm_vertices is not None:
        geometry = dataclasses.replace(
            geometry, palm=simplify_hull(geometry.palm, variant.palm_vertices)
        )
    ev = GraspEvaluator.from_scenario(resolved, geometry, options.grasp_eval, perturbations)
    if variant.engine:
        pybullet.setPhysicsEngineParameter(physicsClientId=ev.scene.client, **variant.engine)
    return ev


def agreement(res: GraspResults, base: GraspResults) -> dict[str, float]:
    """Status and grasp-test agreement of ``res`` with the default's ``base``."""
    held, base_held = res.status == _SUCCESS, base.status == _SUCCESS
    trials_differ = (res.trials != base.trials)[base_held].sum()
    tests = len(base.status) + base.trials.shape[1] * int(base_held.sum())
    return {
        "status_agreement": round(float(np.mean(res.status == base.status)), 4),
        "test_agreement": round(1.0 - float((held != base_held).sum() + trials_differ) / tests, 4),
    }


def measure(scenario: str, args: argparse.Namespace) -> dict[str, Any]:
    """Every variant of one scenario's grasp test on the same hand poses."""
    resolved = resolve_scenario(builtin_scenario(scenario))
    options = QdgpOptions(grasp_budget=args.grasp_budget)
    geometry = hand_geometry(options.hand_spec())
    position, quat = hand_poses(resolved, geometry, options, args.seed, args.n)
    _, rng = grasp_seeds(np.random.SeedSequence(args.seed))  # the search's perturbations
    perturbations = draw_grasp_perturbations(rng, options.grasp_eval)
    evaluators = {
        v.name: evaluator(resolved, geometry, options, perturbations, v) for v in variants(args)
    }
    seconds = dict.fromkeys(evaluators, 0.0)
    parts: dict[str, list[GraspResults]] = {name: [] for name in evaluators}
    try:
        for chunk in np.array_split(np.arange(len(position)), max(1, len(position) // 10)):
            for name, ev in evaluators.items():
                t0 = time.process_time()
                parts[name].append(ev.evaluate_poses(position[chunk], quat[chunk]))
                seconds[name] += time.process_time() - t0
    finally:
        for ev in evaluators.values():
            ev.close()
    results = {name: GraspResults.concatenate(p) for name, p in parts.items()}
    base = results["default"]
    rows = {}
    for name, res in results.items():
        steps = int(res.steps.sum())
        rows[name] = {
            "cpu_s": round(seconds[name], 3),
            "cpu_vs_default": round(seconds[name] / seconds["default"], 3),
            "steps": steps,
            "us_per_step": round(1e6 * seconds[name] / max(steps, 1), 1),
            **agreement(res, base),
            "successes": int((res.status == _SUCCESS).sum()),
            "robustness_mean": round(float(np.nanmean(res.robustness)), 4),
        }
    return {"poses": len(position), "variants": rows}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="*", default=DEFAULT_SCENARIOS)
    parser.add_argument("--n", type=int, default=120, help="hand poses simulated per variant")
    parser.add_argument(
        "--grasp-budget", type=int, default=800, help="evaluations of the poses' search"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--solver-iterations", type=int, nargs="*", default=[5])
    parser.add_argument("--residuals", type=float, nargs="*", default=[1e-5, 1e-4])
    parser.add_argument("--pyramid-friction", action=argparse.BooleanOptionalAction, default=True)
    parser.add_argument("--palm-vertices", type=int, nargs="*", default=[32])
    args = parser.parse_args()
    out: dict[str, Any] = {}
    for scenario in args.scenarios:
        out[scenario] = measure(scenario, args)
        print(json.dumps({"scenario": scenario, **out[scenario]}), flush=True)
    print(
        json.dumps(
            {
                "benchmark": "grasp_step_cost",
                "n": args.n,
                "grasp_budget": args.grasp_budget,
                "seed": args.seed,
                "scenarios": out,
                "machine": machine(),
            }
        )
    )


if __name__ == "__main__":
    main()
