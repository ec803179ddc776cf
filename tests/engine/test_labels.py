"""The shared labelling rules (placeit.engine.labels) on hand-made values."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from placeit.engine import labels
from placeit.schemas.enums import Status, status_code
from placeit.schemas.scenario import DRParams, SimParams

SIM = SimParams()
DR = DRParams()


def test_fitness_is_minus_sigma_and_keeps_nan() -> None:
    f = labels.fitness(np.array([0.0, 2.5e-7, np.nan]))
    assert f[1] == -2.5e-7
    assert f[0] == 0.0 and np.isnan(f[2])


def test_sigma_of_a_known_trajectory() -> None:
    # Positions ±a along x about 0: variance a²; a constant orientation adds nothing.
    a = 0.003
    pos = np.array([[a, 0.0, 0.0], [-a, 0.0, 0.0]])
    still = np.tile([0.0, 0.0, 0.0, 1.0], (2, 1))
    assert labels.pose_variance(pos, still) == pytest.approx(a * a, rel=1e-12)
    # Identity and a turn θ about z, in place: 4 × quaternion variance = 2 (1 − cos θ/2),
    # which is θ²/4 (the variance of the rotation angles 0 and θ) to second order.
    theta = 0.02
    turned = np.array([[0.0, 0.0, 0.0, 1.0], [0.0, 0.0, math.sin(theta / 2), math.cos(theta / 2)]])
    sigma = labels.pose_variance(np.zeros((2, 3)), turned)
    assert sigma == pytest.approx(2.0 * (1.0 - math.cos(theta / 2)), rel=1e-9)
    assert sigma == pytest.approx(theta**2 / 4, rel=1e-4)
    # A quaternion and its negative are the same orientation.
    flipped = turned.copy()
    flipped[1] *= -1.0
    assert labels.pose_variance(np.zeros((2, 3)), flipped) == sigma


def test_drop_status_decides_in_the_loops_order() -> None:
    below, above = -1.0, 0.5
    calm, shaky = SIM.sigma_stable / 2, SIM.sigma_stable * 2
    assert labels.drop_status(below, 0.0, True, shaky, SIM) == status_code(Status.FELL)
    assert labels.drop_status(above, 0.0, True, calm, SIM) == status_code(Status.NO_CONTACT)
    assert labels.drop_status(above, 0.0, False, calm, SIM) == status_code(Status.SUCCESS)
    assert labels.drop_status(above, 0.0, False, shaky, SIM) == status_code(Status.UNSTABLE)
    # σ exactly at σ_st is not below it.
    at = labels.drop_status(above, 0.0, False, SIM.sigma_stable, SIM)
    assert at == status_code(Status.UNSTABLE)


def test_stays_put_at_and_beyond_the_tolerances() -> None:
    d, a = SIM.verify_distance, SIM.verify_angle
    moved = np.array([0.0, d, d * 1.01, 0.0])
    turned = np.array([0.0, a, 0.0, a * 1.01])
    assert labels.stays_put(moved, turned, SIM).tolist() == [True, True, False, False]


def test_drop_measures_normalise_the_com_and_the_rotation() -> None:
    box = np.array([[-1.0, -2.0, 0.0], [1.0, 2.0, 4.0]])
    com = np.array([[0.0, 0.0, 2.0], [-1.0, -2.0, 0.0], [5.0, 0.0, 1.0]])
    quarter = [0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4)]  # π/2 about z
    quat = np.array([[0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 1.0], quarter])
    m = labels.drop_measures(com, quat, box)
    assert m.shape == (3, 6)
    np.testing.assert_allclose(m[0], 0.0, atol=1e-15)
    np.testing.assert_allclose(m[1, :3], -1.0)
    np.testing.assert_allclose(m[2], [1.0, 0.0, -0.5, 0.0, 0.0, 0.5], atol=1e-12)  # x clipped


def test_returned_to_the_pose_within_both_tolerances() -> None:
    p, a = DR.return_position, DR.return_angle
    distance = np.array([[0.0, p, p * 2], [np.nan, 0.0, 0.0]])
    angle = np.array([[0.0, a, 0.0], [0.0, a * 2, 0.0]])
    assert labels.returned_to(distance, angle, DR).tolist() == [
        [True, True, False],
        [False, False, True],
    ]


def test_the_sequential_decision_stops_at_m_times_sigma_dr() -> None:
    trials = 4
    limit = trials * DR.sigma_robust
    assert not labels.surely_not_robust(limit * 0.999, trials, DR)
    assert labels.surely_not_robust(limit, trials, DR)
    totals = np.array([0.0, limit * 0.5, limit * 3])
    assert labels.surely_not_robust(totals, trials, DR).tolist() == [False, False, True]


def test_dr_labels_on_hand_made_trials() -> None:
    s = DR.sigma_robust
    # Pose 0: three trials, all run, mean s/3: robust, two came back.
    # Pose 1: stopped after two trials (NaN: not run): Σ = 3.3 s, mean 1.1 s: not robust.
    sigma = np.array([[0.0, s / 2, s / 2], [s * 3, s * 0.3, np.nan]])
    came_back = np.array([[True, True, False], [False, True, False]])
    total = np.array([s, s * 3.3])
    out = labels.dr_labels(total, sigma, came_back, np.array([3, 2]), DR)
    np.testing.assert_allclose(out["variance_mean"], [s / 3, s * 1.1])
    np.testing.assert_array_equal(out["variance_max"], [s / 2, s * 3])
    np.testing.assert_array_equal(out["returned"], [2 / 3, 1 / 2])
    assert out["robust"].tolist() == [True, False]
    # No trial run: returned is 0, not a division by zero.
    none = labels.dr_labels(np.zeros(1), np.full((1, 2), np.nan), np.zeros((1, 2), bool), [0], DR)
    assert none["returned"].tolist() == [0.0] and none["variance_max"].tolist() == [-np.inf]


def test_the_shared_rules_and_body_import_no_engine() -> None:
    # labels, body, the evaluator interface and the MuJoCo scene and runner load
    # without PyBullet: neither engine's code decides a label.
    code = (
        "import sys\n"
        "import placeit.engine.labels, placeit.engine.body, placeit.engine.evaluator_base\n"
        "import placeit.engine.mujoco_scene, placeit.engine.mujoco_runner\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] == 'pybullet'))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_pose_variances_are_pose_variance_bit_for_bit() -> None:
    # The early exits decide at thresholds: the batched σ must be the same bits as the
    # one-at-a-time σ, on slices of a recorded (m, steps, 7) trajectory as the runner has.
    rng = np.random.default_rng(7)
    for _ in range(50):
        m, steps, window = int(rng.integers(1, 40)), 200, int(rng.integers(2, 120))
        scale = 10.0 ** rng.uniform(-9, 0)
        runs = rng.normal(size=(m, 1, 7)) + scale * rng.normal(size=(m, steps, 7))
        runs[..., 3:] /= np.linalg.norm(runs[..., 3:], axis=2, keepdims=True)
        runs[: m // 2, :, 3:] *= np.where(rng.random((m // 2, steps, 1)) < 0.5, -1.0, 1.0)
        t = int(rng.integers(window, steps + 1))
        tails = runs[:, t - window : t]
        batched = labels.pose_variances(tails[..., :3], tails[..., 3:])
        one = np.array([labels.pose_variance(tail[:, :3], tail[:, 3:]) for tail in tails])
        assert np.array_equal(batched, one)
    # A still pose has σ ≈ 0 (rounding of the mean only).
    still = np.tile([0.1, 0.2, 0.3, 0.0, 0.0, 0.0, 1.0], (1, 10, 1))
    assert labels.pose_variances(still[..., :3], still[..., 3:])[0] < 1e-30
