"""MuJoCo as a second engine: analytic scenes decided alike in both engines, batch invariance."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from placeit.engine.crosscheck import CrossCheckParams, crosscheck_columns
from placeit.engine.drops import MEASURE_DIM, DropResults
from placeit.engine.evaluator import Evaluator
from placeit.engine.mujoco_eval import MujocoEvaluator
from placeit.engine.qd import MeasurementArchive, make_optimizer
from placeit.engine.scene import ResolvedScenario, resolve_scenario
from placeit.engine.search import run_search
from placeit.engine.search_spaces import make_search_space, space_geometry
from placeit.engine.stability import draw_perturbations
from placeit.engine.validation import resimulate_drift
from placeit.schemas.enums import Status, status_code
from tests.conftest import CUBE_SIDE, analytic_spec

ON_FACE = (np.array([[0.02, -0.01, CUBE_SIDE / 2]]), np.array([[0.0, 0, 0, 1]]))
ON_EDGE = (
    np.array([[0.0, 0.0, CUBE_SIDE / math.sqrt(2.0)]]),
    Rotation.from_euler("x", 45.0, degrees=True).as_quat()[None, :],
)


@pytest.fixture(scope="module")
def cube(primitive_dir: Path) -> ResolvedScenario:
    return resolve_scenario(analytic_spec(primitive_dir, "cube.stl"))


@pytest.fixture(scope="module")
def engines(cube: ResolvedScenario) -> tuple[Evaluator, MujocoEvaluator]:
    with Evaluator(cube) as bullet, MujocoEvaluator(cube) as mujoco:
        yield bullet, mujoco


def test_a_box_resting_on_a_face_stays_in_both_engines(
    engines: tuple[Evaluator, MujocoEvaluator],
) -> None:
    bullet, mujoco = engines
    perturbations = draw_perturbations(np.random.default_rng(0), 1, 10)
    drift = resimulate_drift(bullet.simulation, *ON_FACE, steps=240)
    assert drift.within(0.005, math.radians(5.0))[0]
    assert bullet.stability_test(*ON_FACE, perturbations).robust[0]
    check = mujoco.crosscheck(*ON_FACE, perturbations)
    assert check.stays[0]
    assert check.pos_drift[0] < 1e-4  # it sinks into the soft contact by microns
    assert check.rot_drift[0] < math.radians(0.1)
    assert check.robust[0]
    assert check.stability.returned[0] == 1.0


def test_a_box_balanced_on_an_edge_falls_in_both_engines(
    engines: tuple[Evaluator, MujocoEvaluator],
) -> None:
    # Rotated 45° about x, the cube stands on one edge with its centre right above it:
    # an equilibrium, but a maximum of potential energy. A kick about x or along y tips
    # it over; the DR test says "not robust" in both engines, fast or full length.
    bullet, mujoco = engines
    perturbations = draw_perturbations(np.random.default_rng(0), 1, 10)
    sigma_robust = mujoco.scenario.spec.dr.sigma_robust
    tips = np.isin(perturbations.axis[0], [1, 3])
    assert tips.any() and (~tips).any()
    for early_exit in (True, False):
        in_bullet = bullet.stability_test(*ON_EDGE, perturbations, early_exit=early_exit)
        in_mujoco = mujoco.crosscheck(*ON_EDGE, perturbations, early_exit=early_exit).stability
        for result in (in_bullet, in_mujoco):
            assert not result.robust[0]
            assert result.variance_mean[0] >= sigma_robust
    # Full length, trial by trial: the same trials tip it over in both engines.
    for result in (in_bullet, in_mujoco):
        np.testing.assert_array_equal(result.trials[0] > sigma_robust, tips)
        assert result.returned[0] == pytest.approx(np.mean(~tips))


def test_a_pose_lifted_above_the_support_does_not_stay(
    engines: tuple[Evaluator, MujocoEvaluator],
) -> None:
    _, mujoco = engines
    position, quat = ON_FACE
    lifted = position + np.array([0.0, 0.0, 0.02])
    perturbations = draw_perturbations(np.random.default_rng(1), 2, 3)
    check = mujoco.crosscheck(
        np.concatenate([position, lifted]), np.repeat(quat, 2, 0), perturbations
    )
    assert check.stays.tolist() == [True, False]
    assert check.pos_drift[1] == pytest.approx(0.02, abs=1e-3)  # it fell onto the plane
    # A tighter "stays" than the drop: 2 cm is beyond 5 mm.
    assert check.pos_drift[1] > CrossCheckParams().distance


def test_the_stays_early_exit_gives_the_full_runs_decision(
    engines: tuple[Evaluator, MujocoEvaluator],
) -> None:
    _, mujoco = engines
    position = np.concatenate([ON_FACE[0], ON_FACE[0] + np.array([0.0, 0.0, 0.02]), ON_EDGE[0]])
    quat = np.concatenate([ON_FACE[1], ON_FACE[1], ON_EDGE[1]])
    full = mujoco.resimulate_drift(position, quat, steps=240)
    early = mujoco.resimulate_drift(position, quat, steps=240, params=CrossCheckParams())
    np.testing.assert_allclose(early[0], full[0], atol=1e-5)
    np.testing.assert_allclose(early[1], full[1], atol=1e-4)


def test_bullet_cross_checks_a_mujoco_search_with_the_same_rule(
    engines: tuple[Evaluator, MujocoEvaluator],
) -> None:
    # A MuJoCo job is cross-checked in Bullet: the resting cube stays and is robust,
    # the lifted one falls 2 cm, the one on its edge tips over under the kicks.
    bullet, _ = engines
    position = np.concatenate([ON_FACE[0], ON_FACE[0] + np.array([0.0, 0.0, 0.02]), ON_EDGE[0]])
    quat = np.concatenate([ON_FACE[1], ON_FACE[1], ON_EDGE[1]])
    perturbations = draw_perturbations(np.random.default_rng(0), 3, 10)
    check = bullet.crosscheck(position, quat, perturbations)
    assert check.engine == "bullet" and tuple(check.columns()) == crosscheck_columns("bullet")
    assert check.stays[:2].tolist() == [True, False]
    assert check.pos_drift[1] == pytest.approx(0.02, abs=1e-3)
    assert check.robust[0] and not check.robust[2]
    # Bullet's early exit (its own stillness thresholds, the default) gives the full
    # second's drift to well within the 5 mm / 5° of "stays", as in MuJoCo.
    params = CrossCheckParams.for_engine("bullet")
    assert params.rest_variance > CrossCheckParams.for_engine("mujoco").rest_variance
    full = bullet.resimulate_drift(position, quat, steps=240)
    early = bullet.resimulate_drift(position, quat, steps=240, params=params)
    np.testing.assert_allclose(early[0], full[0], atol=1e-4)
    np.testing.assert_allclose(early[1], full[1], atol=1e-3)
    np.testing.assert_array_equal(early[0], check.pos_drift)


def test_the_paper_perturbation_tells_a_face_from_an_edge(primitive_dir: Path) -> None:
    spec = analytic_spec(primitive_dir, "cube.stl")
    spec = spec.model_copy(update={"dr": spec.dr.model_copy(update={"perturbation": "paper"})})
    resolved = resolve_scenario(spec)
    perturbations = draw_perturbations(np.random.default_rng(2), 2, 10)
    position = np.concatenate([ON_FACE[0], ON_EDGE[0]])
    quat = np.concatenate([ON_FACE[1], ON_EDGE[1]])
    with Evaluator(resolved) as bullet, MujocoEvaluator(resolved) as mujoco:
        for engine in (bullet, mujoco):
            result = engine.stability_test(position, quat, perturbations)
            assert result.robust.tolist() == [True, False]


def test_drops_are_decided_like_bullets_on_analytic_cases(
    engines: tuple[Evaluator, MujocoEvaluator],
) -> None:
    bullet, mujoco = engines
    flat = Rotation.from_rotvec([0.0, 0.0, 0.3]).as_quat()
    position = np.array(
        [
            [0.05, -0.02, CUBE_SIDE / 2 + 0.01],  # 1 cm above the plane: lands flat
            [0.8, 0.0, 0.1],  # beside the plane: falls
            [0.0, 0.0, 0.0],  # inside the plane: overlap
        ]
    )
    quat = np.array([flat, [0.0, 0, 0, 1], [0.0, 0, 0, 1]])
    want = [status_code(s) for s in (Status.SUCCESS, Status.FELL, Status.OVERLAP)]
    for engine in (bullet, mujoco):
        res = engine.evaluate_poses(position, quat)
        assert res.status.tolist() == want
        assert res.final_pos[0, 2] == pytest.approx(CUBE_SIDE / 2, abs=5e-4)
        assert res.variance[0] < 1e-8
        assert res.steps[2] == 0 and math.isnan(res.variance[2])
    mj = mujoco.evaluate_poses(position, quat)
    assert isinstance(mj, DropResults)
    np.testing.assert_allclose(
        mj.final_pos[0], bullet.evaluate_poses(position, quat).final_pos[0], atol=1e-3
    )


def test_a_sphere_on_a_slope_rolls_away_in_mujoco(primitive_dir: Path) -> None:
    spec = analytic_spec(primitive_dir, "sphere.stl", slope_deg=20.0)
    with MujocoEvaluator.from_spec(spec) as ev:
        res = ev.evaluate_poses(np.array([[0.0, 0.0, 0.035]]), np.array([[0.0, 0, 0, 1]]))
    assert res.status[0] in {status_code(Status.FELL), status_code(Status.UNSTABLE)}


def test_results_do_not_depend_on_batch_split_order_or_threads(cube: ResolvedScenario) -> None:
    rng = np.random.default_rng(3)
    genomes = rng.uniform(-1.0, 1.0, size=(24, 6))
    with MujocoEvaluator(cube, block=16) as ev, MujocoEvaluator(cube, threads=2) as ev2:
        batch = ev.evaluate(genomes)
        alone = DropResults.concatenate([ev.evaluate(genomes[i : i + 1]) for i in range(24)])
        reverse = ev2.evaluate(genomes[::-1])
        assert batch.success.any() and (~batch.success).any()
        for field in DropResults.__dataclass_fields__:
            a = getattr(batch, field)
            np.testing.assert_array_equal(a, getattr(alone, field), err_msg=field)
            np.testing.assert_array_equal(a, getattr(reverse, field)[::-1], err_msg=field)
        ok = np.flatnonzero(batch.success)
        pos, quat = batch.final_pos[ok], batch.final_quat[ok]
        perturbations = draw_perturbations(np.random.default_rng(4), len(ok), 4)
        whole = ev.crosscheck(pos, quat, perturbations)
        split = [
            ev2.crosscheck(pos[i : i + 1], quat[i : i + 1], perturbations.rows(slice(i, i + 1)))
            for i in range(len(ok))
        ]
    for name, column in whole.columns().items():
        parts = np.concatenate([s.columns()[name] for s in split])
        np.testing.assert_array_equal(column, parts, err_msg=name)
    np.testing.assert_array_equal(
        whole.stability.trials, np.concatenate([s.stability.trials for s in split])
    )


@pytest.mark.parametrize("contact_window", ["last", "all"])
def test_early_exit_agrees_with_the_fixed_length_loop(
    cube: ResolvedScenario, contact_window: str
) -> None:
    spec = cube.spec
    sim = spec.sim.model_copy(update={"contact_window": contact_window})
    scenario = replace(cube, spec=spec.model_copy(update={"sim": sim}))
    genomes = np.random.default_rng(0).uniform(-1.0, 1.0, size=(40, 6))
    with MujocoEvaluator(scenario) as ev:
        fast = ev.evaluate(genomes)
        full = ev.evaluate(genomes, early_exit=False)
    assert fast.steps.sum() < full.steps.sum()
    np.testing.assert_array_equal(fast.success, full.success)


def test_the_search_runs_on_the_mujoco_evaluator_unchanged(cube: ResolvedScenario) -> None:
    with MujocoEvaluator(cube) as ev:
        space = make_search_space("naive", space_geometry(ev))
        spec = cube.spec
        optimizer = make_optimizer(
            "me_rand", space.genome_dim, MEASURE_DIM, spec.measure_resolution, None, 0
        )
        archive = MeasurementArchive(spec.measure_resolution, MEASURE_DIM)
        outcome = run_search(optimizer, lambda g: ev.evaluate(g, space), archive, 300)
    assert len(outcome.log) == 300
    assert outcome.archive.filled > 0
    assert outcome.log.drops.success.any()


def test_mismatched_perturbations_are_rejected(engines: tuple[Evaluator, MujocoEvaluator]) -> None:
    _, mujoco = engines
    with pytest.raises(ValueError, match="perturbations"):
        mujoco.stability_test(*ON_FACE, draw_perturbations(np.random.default_rng(0), 2, 3))


def test_a_diverging_simulation_is_an_error_not_a_reset(
    engines: tuple[Evaluator, MujocoEvaluator],
) -> None:
    _, mujoco = engines
    qpos = mujoco.simulation.qpos_from_object(*ON_FACE)
    qvel = np.zeros((2, 6))
    qvel[1, 2] = -1e12  # thrown into the plane at 1e12 m/s: MuJoCo's state blows up
    runs = mujoco.runner.run(np.repeat(qpos, 2, axis=0), qvel, 50)
    assert runs.error.tolist() == [False, True]
    assert np.all(np.isfinite(runs.qpos[0]))
