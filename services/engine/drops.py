"""Drop evaluation (paper §III-B, eq. 3): initial pose → simulated outcome.

For each initial pose: overlap check → gravity for at most T steps → status, pose
variance σ over the last δt steps, fitness f = −σ, final pose (object frame in the
support frame) and the 6-D measures. The loop stops early once the object has been
at rest for a whole window (with a margin, see ``SimParams.early_rest_factor``) or
has fallen below the support; both decisions are final in the full-length loop too.

Contact (``SimParams.contact_window``): ``"last"`` (default) requires a contact with
the support at the window's last step; ``"all"`` at every step of the window, as
eq. 2 of the paper writes it (a pose whose contact flickers, or that lands inside the
window, is ``no_contact``). With ``"all"`` the early exit at rest also waits for a
window without a gap, so that it decides as the full-length loop does.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from itertools import chain

import numpy as np

from placeit.engine.body import SceneGeometry, check_poses
from placeit.engine.bullet import pybullet
from placeit.engine.labels import (
    ERROR,
    FELL,
    OVERLAP,
    REST_ANGULAR_SPEED,
    REST_LINEAR_SPEED,
    SUCCESS,
    UNSTABLE,
    drop_measures,
    drop_status,
    fitness,
    pose_variance,
    stays_put,
)
from placeit.engine.records import StatusRecords
from placeit.engine.simulation import Simulation
from placeit.schemas.enums import STATUS_CODES
from placeit.schemas.scenario import SimParams

logger = logging.getLogger(__name__)

MEASURE_DIM = 6

__all__ = ["MEASURE_DIM", "DropResults", "DropSimulator", "drop_results", "pose_variance"]


@dataclass(frozen=True)
class DropResults(StatusRecords):
    """Outcomes of a batch of n drops (poses: object frame in the support frame).

    Attributes:
        init_pos: (n, 3) initial position, m.
        init_quat: (n, 4) initial orientation ``x, y, z, w``.
        final_pos: (n, 3) final position, m (initial pose for overlaps).
        final_quat: (n, 4) final orientation.
        status: (n,) int8 status codes (``schemas.enums.STATUS_CODES``).
        variance: (n,) σ over the last window, m² + rad² (NaN when not simulated).
        fitness: (n,) −σ (NaN when not simulated).
        measures: (n, 6) final COM position normalised to the measure box and
            rotation vector / π, each in [-1, 1].
        steps: (n,) simulated steps.
    """

    init_pos: np.ndarray
    init_quat: np.ndarray
    final_pos: np.ndarray
    final_quat: np.ndarray
    status: np.ndarray
    variance: np.ndarray
    fitness: np.ndarray
    measures: np.ndarray
    steps: np.ndarray

    status_codes = STATUS_CODES
    success_code = SUCCESS


def drop_results(
    scene: SceneGeometry,
    measure_box: np.ndarray,
    init_pos: np.ndarray,
    init_quat: np.ndarray,
    final_pos: np.ndarray,
    final_quat: np.ndarray,
    status: np.ndarray,
    variance: np.ndarray,
    steps: np.ndarray,
) -> DropResults:
    """The results of n drops, labelled by the shared rules (either engine's scene).

    Drops that were not simulated (overlap, error) keep their initial pose as final
    pose (``final_pos`` and ``final_quat`` are changed in place); the fitness is −σ
    and the measures are those of the final poses.

    Args:
        scene: the scene (its body frame gives the centres of mass).
        measure_box: (2, 3) the box the COM measures are normalised to (support frame, m).
        init_pos: (n, 3) initial positions, m.
        init_quat: (n, 4) initial orientations ``x, y, z, w``.
        final_pos: (n, 3) final positions, m.
        final_quat: (n, 4) final orientations.
        status: (n,) int8 status codes.
        variance: (n,) σ, m² + rad² (NaN when not simulated).
        steps: (n,) int32 steps simulated.
    """
    not_simulated = (status == OVERLAP) | (status == ERROR)
    final_pos[not_simulated] = init_pos[not_simulated]
    final_quat[not_simulated] = init_quat[not_simulated]
    com = scene.com_in_support(final_pos, final_quat)
    return DropResults(
        init_pos=init_pos,
        init_quat=init_quat,
        final_pos=final_pos,
        final_quat=final_quat,
        status=status,
        variance=variance,
        fitness=fitness(variance),
        measures=drop_measures(com, final_quat, measure_box),
        steps=steps,
    )


def _flying_away(
    pos: tuple[float, float, float],
    x_lo: float,
    x_hi: float,
    y_lo: float,
    y_hi: float,
    body: int,
    client: int,
) -> bool:
    """Outside the support's reach horizontally and not moving back towards it.

    With gravity along world -z and no body but the support, a free object's
    horizontal velocity is constant: once beyond the reach box (the support's world
    AABB grown by the object's radius) and not heading back, it can never touch.
    """
    x, y = pos[0], pos[1]
    if x_lo <= x <= x_hi and y_lo <= y <= y_hi:
        return False
    (vx, vy, _), _ = pybullet.getBaseVelocity(body, physicsClientId=client)
    return not (
        (x < x_lo and vx > 0)
        or (x > x_hi and vx < 0)
        or (y < y_lo and vy > 0)
        or (y > y_hi and vy < 0)
    )


def _pose_array(poses: list[tuple[tuple[float, ...], tuple[float, ...]]]) -> np.ndarray:
    """(k, 7) rows ``x, y, z, qx, qy, qz, qw`` from PyBullet's (position, orientation) pairs.

    One flat iterator into one buffer: 2.5× faster than an array of k row tuples.
    """
    flat = chain.from_iterable(p + q for p, q in poses)
    return np.fromiter(flat, dtype=np.float64, count=7 * len(poses)).reshape(len(poses), 7)


def _too_spread_to_rest(
    first: tuple[tuple[float, ...], tuple[float, ...]],
    last: tuple[tuple[float, ...], tuple[float, ...]],
    k: int,
    threshold: float,
) -> bool:
    """Whether a window's σ is surely above ``threshold``, from its first and last poses.

    Over k samples a coordinate's population variance is at least (a − b)² / (2k) for
    any two of its samples a, b, so σ (:func:`~placeit.engine.labels.pose_variance`,
    the quaternions sign-aligned with the last one) is at least
    (|Δp|² + 4 · min(|q₀ − q₋₁|², |q₀ + q₋₁|²)) / (2k). When that bound exceeds twice
    the threshold, σ is computed for nothing (the factor 2 is far beyond rounding):
    the rest check fails either way, so this changes no decision. It skips 1 793 of
    the 2 017 failing rest checks of the mug's 2 000 random drops.
    """
    (p0, q0), (p1, q1) = first, last
    dp = (p1[0] - p0[0]) ** 2 + (p1[1] - p0[1]) ** 2 + (p1[2] - p0[2]) ** 2
    minus = sum((a - b) ** 2 for a, b in zip(q0, q1, strict=True))
    plus = sum((a + b) ** 2 for a, b in zip(q0, q1, strict=True))
    return (dp + 4.0 * min(minus, plus)) / (2.0 * k) > 2.0 * threshold


def _rotation_angle(quat_a: tuple[float, ...] | np.ndarray, quat_b: np.ndarray) -> float:
    """Angle of the rotation from orientation b to orientation a, rad (``x, y, z, w``).

    Both are normalised, then a · b⁻¹ is formed and its angle read as
    2 · atan2(|vector part|, |scalar part|): scipy's ``Rotation.magnitude`` of
    ``from_quat(a) * from_quat(b).inv()`` without building two rotation objects
    (this runs once per successful drop).
    """
    ax, ay, az, aw = (float(v) for v in quat_a)
    bx, by, bz, bw = (float(v) for v in quat_b)
    na = math.sqrt(ax * ax + ay * ay + az * az + aw * aw)
    nb = math.sqrt(bx * bx + by * by + bz * bz + bw * bw)
    ax, ay, az, aw = ax / na, ay / na, az / na, aw / na
    bx, by, bz, bw = -bx / nb, -by / nb, -bz / nb, bw / nb  # b⁻¹: the conjugate
    x = aw * bx + ax * bw + ay * bz - az * by
    y = aw * by - ax * bz + ay * bw + az * bx
    z = aw * bz + ax * by - ay * bx + az * bw
    w = aw * bw - ax * bx - ay * by - az * bz
    return 2.0 * math.atan2(math.sqrt(x * x + y * y + z * z), abs(w))


class DropSimulator:
    """Evaluates drops in one :class:`Simulation` (one PyBullet client).

    Args:
        simulation: the scene, built once.
        measure_box: (2, 3) lower/upper corners (support frame, m) of the box the COM
            position measures are normalised to.
    """

    def __init__(self, simulation: Simulation, measure_box: np.ndarray) -> None:
        self.simulation = simulation
        self.params: SimParams = simulation.sim
        self.measure_box = np.asarray(measure_box, dtype=np.float64)

    def evaluate(
        self, init_pos: np.ndarray, init_quat: np.ndarray, *, early_exit: bool | None = None
    ) -> DropResults:
        """Drop the object from each initial pose.

        Args:
            init_pos: (n, 3) object-frame positions in the support frame, m.
            init_quat: (n, 4) object-frame orientations, ``x, y, z, w``.
            early_exit: override ``SimParams.early_exit`` (the benchmark's naive loop).

        Returns:
            The batch's outcomes, in input order.
        """
        init_pos, init_quat = check_poses(init_pos, init_quat)
        n = len(init_pos)
        status = np.empty(n, dtype=np.int8)
        variance = np.full(n, np.nan)
        steps = np.zeros(n, dtype=np.int32)
        body_pos = np.empty((n, 3))
        body_quat = np.empty((n, 4))
        start = self.simulation.body_world_from_object(init_pos, init_quat)
        start_quat = start.quat()
        use_early = self.params.early_exit if early_exit is None else early_exit
        for i in range(n):
            code, sigma, k, pos, quat = self._drop(start.position[i], start_quat[i], use_early)
            status[i], variance[i], steps[i] = code, sigma, k
            body_pos[i], body_quat[i] = pos, quat
        final = self.simulation.object_from_body_world(body_pos, body_quat)
        return drop_results(
            self.simulation,
            self.measure_box,
            init_pos,
            init_quat,
            final.position,
            final.quat(),
            status,
            variance,
            steps,
        )

    def _drop(
        self, position: np.ndarray, quat: np.ndarray, early_exit: bool
    ) -> tuple[int, float, int, np.ndarray, np.ndarray]:
        """One drop from a body-frame world pose: (status, σ, steps, body pos, body quat).

        The poses PyBullet returns are kept as its tuples (one list append per step) and
        turned into arrays only for the windows the rest check and the σ read; the
        steps between two checks run in an inner loop with nothing else in it.
        """
        sim, prm = self.simulation, self.params
        c, body = sim.client, sim.object_id
        sim.place_body(position, quat)
        if sim.penetrates_support():
            return OVERLAP, float("nan"), 0, position, quat
        total, window, check_every = prm.max_steps, prm.window, prm.check_every
        rest_threshold = prm.early_rest_factor * prm.sigma_stable
        step, get_pose, get_vel = (
            pybullet.stepSimulation,
            pybullet.getBasePositionAndOrientation,
            pybullet.getBaseVelocity,
        )
        fall_z = sim.fall_height
        (x_lo, y_lo, _), (x_hi, y_hi, _) = sim.reach_box
        # contact_window "all" (eq. 2 as written): the last step without a contact.
        # The object and the support are the only bodies, so any contact point of the
        # object is one with the support (what touching_support() tests).
        every_step = prm.contact_window == "all"
        contacts = pybullet.getContactPoints
        poses: list[tuple[tuple[float, ...], tuple[float, ...]]] = []
        record = poses.append
        gap = -1
        done = total
        # The checks run after steps t = 0, k, 2k, ... (t % check_every == 0), as
        # long as early exits are on; without them the loop runs to the end.
        t = 0
        stop = 1 if early_exit else total
        while t < total:
            if every_step:
                for s in range(t, stop):
                    step(physicsClientId=c)
                    record(get_pose(body, physicsClientId=c))
                    if not contacts(body, physicsClientId=c):
                        gap = s
            else:
                for _ in range(stop - t):
                    step(physicsClientId=c)
                    record(get_pose(body, physicsClientId=c))
            t = stop
            stop = min(total, t + check_every)
            if not early_exit or (t - 1) % check_every:
                continue
            pos = poses[-1][0]
            if pos[2] < fall_z or _flying_away(pos, x_lo, x_hi, y_lo, y_hi, body, c):
                last = np.array(pos + poses[-1][1])
                return FELL, float("nan"), t, last[:3], last[3:]
            if t >= window and gap <= t - 1 - window:
                lin, ang = get_vel(body, physicsClientId=c)
                if (
                    lin[0] ** 2 + lin[1] ** 2 + lin[2] ** 2 < REST_LINEAR_SPEED**2
                    and ang[0] ** 2 + ang[1] ** 2 + ang[2] ** 2 < REST_ANGULAR_SPEED**2
                ) and not _too_spread_to_rest(
                    poses[t - window], poses[t - 1], window, rest_threshold
                ):
                    tail = _pose_array(poses[t - window : t])
                    sigma = pose_variance(tail[:, :3], tail[:, 3:])
                    if sigma < rest_threshold:
                        done = t
                        break
        else:  # no early exit at rest: σ of the last window
            tail = _pose_array(poses[done - window : done])
            sigma = pose_variance(tail[:, :3], tail[:, 3:])
        last = tail[-1]
        if not np.all(np.isfinite(tail)):
            return ERROR, float("nan"), done, position, quat
        # "all": a step of the window without contact; "last": none at the last step.
        lost_contact = gap >= done - window if every_step else not sim.touching_support()
        code = drop_status(last[2], fall_z, lost_contact, sigma, prm)
        if code == SUCCESS:
            done += prm.verify_steps
            if not self._stays_when_replaced(last[:3], last[3:]):
                code = UNSTABLE
        return code, sigma, done, last[:3].copy(), last[3:].copy()

    def _stays_when_replaced(self, position: np.ndarray, quat: np.ndarray) -> bool:
        """Re-place the body at rest at a pose; does it stay there for ``verify_steps``?"""
        prm, sim = self.params, self.simulation
        if prm.verify_steps == 0:
            return True
        sim.place_body(position, quat)
        c, body = sim.client, sim.object_id
        for _ in range(prm.verify_steps):
            pybullet.stepSimulation(physicsClientId=c)
        pos, orn = pybullet.getBasePositionAndOrientation(body, physicsClientId=c)
        moved = float(np.linalg.norm(np.asarray(pos) - position))
        turned = _rotation_angle(orn, quat)
        # Distance of the COM; the mesh origin moves at most radius × angle more.
        return bool(stays_put(np.array([moved]), np.array([turned]), prm)[0])
