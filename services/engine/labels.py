"""The labelling rules of a drop and of a DR test, shared by both engines (no engine imported).

The Bullet evaluator (:mod:`placeit.engine.drops`, :mod:`placeit.engine.stability`)
and the MuJoCo one (:mod:`placeit.engine.mujoco_drops`,
:mod:`placeit.engine.mujoco_stability`) simulate differently but label alike: each
calls these functions, so the MuJoCo cross-check compares two simulations, never two
readings of the rules.

- a drop (paper eq. 2–3): :func:`pose_variance` (σ), :func:`fitness` (f = −σ),
  :func:`drop_status` (fell / no contact / unstable / success, before the
  re-placement check), :func:`stays_put` (the re-placement check),
  :func:`drop_measures` (the 6-D measures) and the at-rest pre-check speeds;
- a DR test (paper eq. 4): :func:`returned_to` (a trial came back to its pose),
  :func:`surely_not_robust` (the sequential decision) and :func:`dr_labels`
  (σ_DR mean and max, share returned, robust).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from placeit.engine.body import canonical_quat
from placeit.schemas.enums import Status, status_code
from placeit.schemas.scenario import DRParams, SimParams

__all__ = [
    "REST_ANGULAR_SPEED",
    "REST_LINEAR_SPEED",
    "dr_labels",
    "drop_measures",
    "drop_status",
    "fitness",
    "pose_variance",
    "pose_variances",
    "returned_to",
    "stays_put",
    "surely_not_robust",
]

#: The drop statuses' int8 codes (``schemas.enums.STATUS_CODES``).
SUCCESS, UNSTABLE, NO_CONTACT, FELL, OVERLAP, ERROR = (
    status_code(s)
    for s in (
        Status.SUCCESS,
        Status.UNSTABLE,
        Status.NO_CONTACT,
        Status.FELL,
        Status.OVERLAP,
        Status.ERROR,
    )
)

#: The drop loop's at-rest pre-check before the (costlier) variance: speeds below these.
REST_LINEAR_SPEED = 0.005  # m/s
REST_ANGULAR_SPEED = 0.05  # rad/s


def pose_variance(positions: np.ndarray, quats: np.ndarray) -> float:
    """σ of a pose trajectory: position variance plus rotation variance.

    The rotation variance is 4 × the total variance of the unit quaternions after
    aligning their signs with the last one. For the small spreads that decide
    stability this equals the variance of the rotation vectors about their mean to
    second order (q ≈ (θ/2 · axis, 1)), without any quaternion composition: it costs
    ~10 µs instead of ~100 µs with scipy, and this runs inside the simulation loop.
    For large motions it saturates (at most 4 rad² · …) but stays far above σ_st.

    Args:
        positions: (k, 3) positions, m.
        quats: (k, 4) orientations ``x, y, z, w`` (any consistent order works).

    Returns:
        trace of the position covariance (m²) + rotation variance (rad²).
    """
    k = len(positions)
    dp = positions - positions.sum(axis=0) / k
    signs = np.where(quats @ quats[-1] < 0.0, -1.0, 1.0)
    q = quats * signs[:, None]
    dq = q - q.sum(axis=0) / k
    return float(((dp * dp).sum() + 4.0 * (dq * dq).sum()) / k)


def pose_variances(positions: np.ndarray, quats: np.ndarray) -> np.ndarray:
    """:func:`pose_variance` of m trajectories at once, the same bits as one at a time.

    The early exits check many running simulations between chunks; one call for all of
    them instead of one per simulation (the sums run in the same order, so a decision
    at a threshold cannot differ).

    Args:
        positions: (m, k, 3) positions, m.
        quats: (m, k, 4) orientations ``x, y, z, w`` (any consistent order works).

    Returns:
        (m,) σ of each trajectory, m² + rad².
    """
    m, k = positions.shape[0], positions.shape[1]
    dp = positions - positions.sum(axis=1, keepdims=True) / k
    signs = np.where((quats * quats[:, -1:, :]).sum(axis=2) < 0.0, -1.0, 1.0)
    q = quats * signs[:, :, None]
    dq = q - q.sum(axis=1, keepdims=True) / k
    spread = (dp * dp).reshape(m, k * 3).sum(axis=1) + 4.0 * (dq * dq).reshape(m, k * 4).sum(axis=1)
    return spread / k


def fitness(variance: np.ndarray) -> np.ndarray:
    """(n,) f = −σ of drops with σ (n,), m² + rad² (NaN where not simulated)."""
    return -np.asarray(variance)


def drop_status(
    final_z: float, fall_height: float, lost_contact: bool, sigma: float, params: SimParams
) -> int:
    """The status of a drop that ran to its end (neither overlapping nor diverged).

    Args:
        final_z: world z of the body's centre of mass at the end, m.
        fall_height: the scene's fall height, m.
        lost_contact: no contact with the support where ``params.contact_window``
            asks for one.
        sigma: σ over the last window, m² + rad².
        params: the drop's parameters (``sigma_stable``).

    Returns:
        ``fell``, ``no_contact``, ``unstable``, or ``success`` — a provisional
        success that the re-placement check (:func:`stays_put`) confirms or turns
        into ``unstable``.
    """
    if final_z < fall_height:
        return FELL
    if lost_contact:
        return NO_CONTACT
    if sigma < params.sigma_stable:
        return SUCCESS
    return UNSTABLE


def stays_put(moved: np.ndarray, turned: np.ndarray, params: SimParams) -> np.ndarray:
    """(m,) bool: the re-placement check passed — re-placed at rest, the body stayed.

    Args:
        moved: (m,) displacement of the centre of mass over ``verify_steps``, m.
        turned: (m,) rotation over them, rad.
        params: ``verify_distance`` and ``verify_angle``.
    """
    return (np.asarray(moved) <= params.verify_distance) & (
        np.asarray(turned) <= params.verify_angle
    )


def drop_measures(com: np.ndarray, quat: np.ndarray, box: np.ndarray) -> np.ndarray:
    """(n, 6) measures of final poses, each in [-1, 1].

    Args:
        com: (n, 3) centres of mass in the support frame, m.
        quat: (n, 4) object-frame orientations in the support frame ``x, y, z, w``.
        box: (2, 3) lower/upper corners (support frame, m) the COM is normalised to.

    Returns:
        The COM normalised to ``box`` and the rotation vector / π, clipped.
    """
    lo, hi = box
    pos = 2.0 * (com - lo) / (hi - lo) - 1.0
    rot = Rotation.from_quat(canonical_quat(quat)).as_rotvec() / np.pi
    return np.clip(np.concatenate([pos, rot], axis=1), -1.0, 1.0)


def returned_to(distance: np.ndarray, angle: np.ndarray, params: DRParams) -> np.ndarray:
    """(…) bool: a trial ended within the return tolerances of the pose it started from.

    Args:
        distance: (…) displacement of the object frame's origin, m.
        angle: (…) rotation, rad.
        params: ``return_position`` and ``return_angle``.
    """
    return (distance <= params.return_position) & (angle <= params.return_angle)


def surely_not_robust(total: np.ndarray | float, trials: int, params: DRParams) -> np.ndarray:
    """The sequential decision: σ_DR so far already sum to M · σ^DR or more.

    σ_DR ≥ 0, so the mean over all M trials can only be larger: the pose is not
    robust whatever its remaining trials give.

    Args:
        total: (n,) or scalar, Σ σ_DR of the trials run so far, m² + rad².
        trials: M, the trials per pose.
        params: ``sigma_robust``.
    """
    return np.asarray(total) / trials >= params.sigma_robust


def dr_labels(
    total: np.ndarray,
    sigma: np.ndarray,
    came_back: np.ndarray,
    trials_run: np.ndarray,
    params: DRParams,
) -> dict[str, np.ndarray]:
    """The DR statistics of n poses of M trials each.

    Args:
        total: (n,) Σ σ_DR of the trials counted, m² + rad².
        sigma: (n, M) σ_DR of each trial (NaN: not run).
        came_back: (n, M) bool, the trial returned (:func:`returned_to`).
        trials_run: (n,) trials counted.
        params: ``sigma_robust``.

    Returns:
        ``variance_mean`` (n,) Σ / M, ``variance_max`` (n,) the largest σ_DR counted,
        ``returned`` (n,) share of the trials run that came back, ``robust`` (n,)
        ``variance_mean < σ^DR``.
    """
    mean = total / sigma.shape[1]
    return {
        "variance_mean": mean,
        "variance_max": np.where(np.isnan(sigma), -np.inf, sigma).max(axis=1),
        "returned": came_back.sum(axis=1) / np.maximum(trials_run, 1),
        "robust": mean < params.sigma_robust,
    }
