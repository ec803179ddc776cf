"""Inverse kinematics of the Panda's hand frame: several seeds, verified by FK.

:func:`solve_ik` runs PyBullet's damped-least-squares IK
(``calculateInverseKinematics``) from several seeds — the current configuration,
the home configuration turned about joint 1 towards the target, the home
configuration, and random configurations drawn from the caller's generator —
refines each solution iteratively, verifies the reached ``panda_hand`` pose by forward
kinematics (≤ 1 mm, ≤ 1°) and the joint limits (and, optionally, a validity checker),
and keeps the valid solution closest to the current configuration.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

import numpy as np
from scipy.spatial.transform import Rotation

from placeit.engine.body import canonical_quat
from placeit.engine.bullet import pybullet
from placeit.engine.deploy.arm import HOME, PandaModel

__all__ = ["POSITION_TOLERANCE", "ROTATION_TOLERANCE", "IkFailed", "pose_error", "solve_ik"]

logger = logging.getLogger(__name__)

#: A solution's largest hand position error, m.
POSITION_TOLERANCE = 1.0e-3
#: A solution's largest hand orientation error, rad (1°).
ROTATION_TOLERANCE = np.deg2rad(1.0)
#: Refinement rounds per seed (each a full ``calculateInverseKinematics`` call).
_ROUNDS = 16
#: After this many rounds, a seed still farther than ``_HOPELESS`` m is abandoned.
_PATIENCE = 3
_HOPELESS = 0.02
#: Stop refining once the error is this far below the tolerances.
_REFINED = 0.05


class IkFailed(ValueError):  # noqa: N818 (the name the deployment shares)
    """No seed reached the hand pose within the tolerances and the joint limits.

    Attributes:
        position_error: m, the best position error reached.
        rotation_error: rad, its rotation error.
    """

    def __init__(self, message: str, position_error: float, rotation_error: float) -> None:
        super().__init__(message)
        self.position_error = position_error
        self.rotation_error = rotation_error


def pose_error(
    position: np.ndarray, quat: np.ndarray, target_position: np.ndarray, target_quat: np.ndarray
) -> tuple[float, float]:
    """Position error (m) and rotation angle error (rad) between two poses."""
    dp = float(np.linalg.norm(np.asarray(position) - np.asarray(target_position)))
    rel = Rotation.from_quat(target_quat).inv() * Rotation.from_quat(quat)
    return dp, float(rel.magnitude())


def solve_ik(
    model: PandaModel,
    position: np.ndarray,
    quat: np.ndarray,
    q_current: np.ndarray,
    rng: np.random.Generator,
    *,
    seeds: int = 8,
    is_valid: Callable[[np.ndarray], bool] | None = None,
) -> np.ndarray:
    """A configuration that puts the ``panda_hand`` frame at a world pose.

    Resets the model's joints (it works in the model's client).

    Args:
        model: the arm.
        position: (3,) m, the hand frame's target position in the world.
        quat: (4,) xyzw, its orientation.
        q_current: (7,) rad, the current configuration (the first seed, and what the
            solution should be close to).
        rng: draws the random seeds (uniform within the joint limits).
        seeds: how many seeds in all (the current configuration, home turned towards
            the target, home, then random).
        is_valid: optional checker of a configuration (e.g. collision-free).

    Returns:
        (7,) rad, the valid solution closest to ``q_current`` (Euclidean joint distance).

    Raises:
        IkFailed: no seed gave a valid solution (the message gives the best error).
        ValueError: ``seeds`` < 1 or a malformed pose.
    """
    if seeds < 1:
        raise ValueError(f"seeds must be at least 1, got {seeds}")
    target_p = np.asarray(position, dtype=np.float64).reshape(3)
    target_q = canonical_quat(np.asarray(quat, dtype=np.float64).reshape(4))
    q_current = np.asarray(q_current, dtype=np.float64).reshape(7)
    limits = model.limits.position
    # the home posture turned towards the target about joint 1: a natural elbow-up seed
    local = Rotation.from_quat(model.base_quat).inv().apply(target_p - model.base_position)
    heading = HOME.copy()
    heading[0] = np.clip(np.arctan2(local[1], local[0]), limits[0, 0], limits[0, 1])
    starts = [q_current, heading, HOME]
    starts += [rng.uniform(limits[:, 0], limits[:, 1]) for _ in range(max(0, seeds - 3))]
    starts = starts[:seeds]
    solutions: list[np.ndarray] = []
    best = (np.inf, np.inf)
    for start in starts:
        q, err = _refine(model, start, target_p, target_q)
        if err[0] + err[1] < best[0] + best[1]:
            best = err
        if err[0] > POSITION_TOLERANCE or err[1] > ROTATION_TOLERANCE:
            continue
        if not model.limits.within(q):
            continue
        if is_valid is not None and not is_valid(q):
            continue
        solutions.append(q)
    if not solutions:
        raise IkFailed(
            f"no IK solution for the hand at {np.round(target_p, 4).tolist()} m: best error "
            f"{best[0] * 1e3:.2f} mm, {np.rad2deg(best[1]):.2f}° over {len(starts)} seeds "
            "(or no valid one)",
            best[0],
            best[1],
        )
    distances = [float(np.linalg.norm(s - q_current)) for s in solutions]
    return solutions[int(np.argmin(distances))]


def _refine(
    model: PandaModel, start: np.ndarray, target_p: np.ndarray, target_q: np.ndarray
) -> tuple[np.ndarray, tuple[float, float]]:
    """Iterate Bullet's IK from ``start``; the (7,) result and its (m, rad) error."""
    limits = model.limits.position
    n_dof = 9  # 7 arm joints and 2 fingers: Bullet's IK works on every movable joint
    lower = np.concatenate([limits[:, 0], [0.0, 0.0]]).tolist()
    upper = np.concatenate([limits[:, 1], [0.04, 0.04]]).tolist()
    ranges = (np.array(upper) - np.array(lower)).tolist()
    q = np.clip(np.asarray(start, dtype=np.float64), limits[:, 0], limits[:, 1])
    err = (np.inf, np.inf)
    for round_ in range(_ROUNDS):
        model.set_configuration(q)
        kwargs: dict[str, object] = {}
        if round_ == 0:  # the null space keeps the first step inside the limits
            kwargs = {
                "lowerLimits": lower,
                "upperLimits": upper,
                "jointRanges": ranges,
                "restPoses": np.concatenate([q, [0.02, 0.02]]).tolist(),
            }
        solution = pybullet.calculateInverseKinematics(
            model.body,
            model.hand_link,
            target_p.tolist(),
            target_q.tolist(),
            maxNumIterations=30,
            residualThreshold=1e-6,
            physicsClientId=model.client,
            **kwargs,
        )
        q = np.clip(np.asarray(solution[:7], dtype=np.float64), limits[:, 0], limits[:, 1])
        if len(solution) != n_dof:
            raise RuntimeError(f"Bullet's IK returned {len(solution)} joints, expected {n_dof}")
        p, r = model.hand_pose(q)
        err = pose_error(p, r, target_p, target_q)
        if err[0] < _REFINED * POSITION_TOLERANCE and err[1] < _REFINED * ROTATION_TOLERANCE:
            break
        if round_ >= _PATIENCE and err[0] > _HOPELESS:
            break  # this seed is not converging (an unreachable pose, or a bad branch)
    return q, err
