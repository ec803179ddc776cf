"""Grasp evaluation (QDG-6DoF protocol): hand pose in the object frame → held or not.

For each hand pose (hand frame in the object frame, fingers fully open):

1. the object floats without gravity with its mesh frame at the world origin; a start
   where the open hand overlaps it is refused (``collision_at_start``, not simulated);
2. the fingers close at the finger speed with the finger force until they stop; if
   not both fingers touch the object then, the status is ``no_contact`` (a close on
   nothing, or a push by one finger);
3. gravity is switched on; the hand, moved by its force-limited constraint, lifts the
   object ``lift_height`` and shakes it (translation along and rotation about the
   three world axes through the grasp centre, ``shake_time``);
4. success if both fingers still touch the object at the end, else ``slipped``.

Fitness: the grasp's robustness, the share of K pre-drawn pose perturbations of it
(:func:`draw_grasp_perturbations`) whose whole test (1–4) also succeeds; only
successes are perturbed (the others have robustness 0). ``variance`` is
1 − robustness (NaN when not simulated), so a :class:`~placeit.engine.search.Search`
logs grasps as it logs drops. Measures: :func:`~placeit.engine.grasping.spaces.grasp_measures`
of the *held* pose (after closing; the floating object moves while the fingers close).

Evaluation is pure given the pose and the perturbations: each test starts from a clean
state (bodies moved away and back, contact memory dropped), so a pose gives the same
outcome alone, in any batch and in any order.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from placeit.engine.body import canonical_quat, check_poses, rotate
from placeit.engine.bullet import pybullet
from placeit.engine.grasping.hand import HandGeometry, hand_geometry
from placeit.engine.grasping.scene import GraspScene
from placeit.engine.grasping.spaces import GraspSpace, grasp_measures
from placeit.engine.meshes import BodyGeometry
from placeit.engine.records import Closing, StatusRecords
from placeit.engine.scene import ResolvedScenario
from placeit.schemas.grasping import (
    GRASP_STATUS_CODES,
    GraspEvalParams,
    GraspStatus,
    HandSpec,
    grasp_status_code,
)
from placeit.schemas.scenario import Friction

__all__ = [
    "GraspEvaluator",
    "GraspResults",
    "draw_grasp_perturbations",
    "perturbed_poses",
]

logger = logging.getLogger(__name__)

_SUCCESS, _SLIPPED, _NO_CONTACT, _COLLISION, _ERROR = (
    grasp_status_code(s)
    for s in (
        GraspStatus.SUCCESS,
        GraspStatus.SLIPPED,
        GraspStatus.NO_CONTACT,
        GraspStatus.COLLISION_AT_START,
        GraspStatus.ERROR,
    )
)
#: Fingers slower than this (m/s) count as stopped.
_STOPPED_SPEED = 2e-3
#: A pad opening below this (m) is a full close: nothing between the fingers.
_CLOSED = 2e-4
_CHECK_EVERY = 10
_PRESHAPE_ITERATIONS = 4
_PRESHAPE_SLACK = 5e-4  # m: stop advancing once within gap + this
_RAMP_TIME = 0.1  # s, shake amplitude ramp at both ends


@dataclass(frozen=True)
class GraspResults(StatusRecords):
    """Outcomes of a batch of n grasp evaluations (poses: hand frame in the object frame).

    Attributes:
        pose_pos: (n, 3) the evaluated hand pose (fingers open), m.
        pose_quat: (n, 4) its orientation ``x, y, z, w``.
        hand_pos: (n, 3) the held grasp: the hand frame in the object frame once the
            fingers closed, m (the evaluated pose when the test stopped before).
        hand_quat: (n, 4) its orientation.
        finger_width: (n,) distance between the pads once closed, m (NaN if not simulated).
        status: (n,) int8 codes of :class:`~placeit.schemas.grasping.GraspStatus`.
        robustness: (n,) share of the K perturbations that also hold, in [0, 1]
            (0 for failures, NaN when not simulated).
        fitness: (n,) the robustness (NaN when not simulated).
        variance: (n,) 1 − robustness (NaN when not simulated: the search's marker).
        measures: (n, 5) grasp centre in the object's box and approach direction.
        trials: (n, K) bool, whether each perturbation held (False when not run).
        steps: (n,) int32 simulated steps, perturbations included.
    """

    pose_pos: np.ndarray
    pose_quat: np.ndarray
    hand_pos: np.ndarray
    hand_quat: np.ndarray
    finger_width: np.ndarray
    status: np.ndarray
    robustness: np.ndarray
    fitness: np.ndarray
    variance: np.ndarray
    measures: np.ndarray
    trials: np.ndarray
    steps: np.ndarray

    status_codes = GRASP_STATUS_CODES
    success_code = _SUCCESS  # the grasp held


def draw_grasp_perturbations(rng: np.random.Generator, params: GraspEvalParams) -> np.ndarray:
    """The K pose perturbations of the robustness test (all its randomness).

    Draw them once per grasp search and give the same array to every evaluator, so
    that a grasp's robustness does not depend on the batch it is evaluated in.

    Returns:
        (K, 6): translation (m) uniform in ±``perturb_translation`` per hand axis, then
        a rotation vector (rad) uniform in ±``perturb_rotation`` per hand axis, applied
        about the grasp centre.
    """
    k = params.trials
    translation = rng.uniform(-params.perturb_translation, params.perturb_translation, (k, 3))
    rotation = rng.uniform(-params.perturb_rotation, params.perturb_rotation, (k, 3))
    return np.concatenate([translation, rotation], axis=1)


def perturbed_poses(
    position: np.ndarray, quat: np.ndarray, perturbations: np.ndarray, grasp_centre: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """One hand pose moved by each perturbation (in the hand frame, about the grasp centre).

    Args:
        position: (3,) hand frame position, m.
        quat: (4,) its orientation.
        perturbations: (K, 6) from :func:`draw_grasp_perturbations`.
        grasp_centre: (3,) grasp centre in the hand frame, m.

    Returns:
        positions (K, 3), m, and quaternions (K, 4).
    """
    p = np.asarray(perturbations, dtype=np.float64)
    delta = Rotation.from_rotvec(p[:, 3:6])
    c = np.asarray(grasp_centre, dtype=np.float64)
    offset = c + p[:, :3] - rotate(delta, c)  # (K, 3): the perturbation's translation
    base = Rotation.from_quat(np.tile(np.asarray(quat, dtype=np.float64), (len(p), 1)))
    pos = np.asarray(position, dtype=np.float64) + rotate(base, offset)
    return pos, canonical_quat((base * delta).as_quat())


def _shake_profile(params: GraspEvalParams) -> tuple[np.ndarray, Rotation]:
    """Per step of the lift and shake: translation (T, 3) of the grasp centre, rotation about it."""
    dt = params.dt
    n_lift = max(1, math.ceil(params.lift_time / dt))
    n_shake = math.ceil(params.shake_time / dt)
    t_lift = (np.arange(n_lift) + 1) * dt
    lift = params.lift_height * 0.5 * (1.0 - np.cos(np.pi * t_lift / params.lift_time))
    t = (np.arange(n_shake) + 1) * dt
    ramp = np.clip(np.minimum(t, params.shake_time - t) / _RAMP_TIME, 0.0, 1.0)
    omega = 2.0 * np.pi * params.shake_frequency * np.array([1.0, 0.8, 0.6])
    wave = np.sin(np.outer(t, omega))  # (T, 3)
    wave_rot = np.sin(np.outer(t, omega[::-1]) + np.pi / 3.0)
    translation = np.zeros((n_lift + n_shake, 3))
    translation[:n_lift, 2] = lift
    translation[n_lift:] = params.shake_translation * ramp[:, None] * wave
    translation[n_lift:, 2] += params.lift_height
    rotvec = np.zeros((n_lift + n_shake, 3))
    rotvec[n_lift:] = params.shake_rotation * ramp[:, None] * wave_rot
    return translation, Rotation.from_rotvec(rotvec)


class GraspEvaluator(Closing):
    """Evaluates grasps of one object with one hand in a :class:`GraspScene`.

    Args:
        obj: the object's geometry.
        mass: kg.
        friction: the object's friction.
        hand: the hand (a spec or its loaded geometry).
        params: the test's parameters.
        perturbations: (K, 6) from :func:`draw_grasp_perturbations`, K = ``params.trials``.

    Raises:
        ValueError: the perturbations do not have shape (params.trials, 6).
    """

    def __init__(
        self,
        obj: BodyGeometry,
        *,
        mass: float,
        friction: Friction,
        hand: HandSpec | HandGeometry,
        params: GraspEvalParams,
        perturbations: np.ndarray,
    ) -> None:
        pert = np.asarray(perturbations, dtype=np.float64)
        if pert.shape != (params.trials, 6) or not np.all(np.isfinite(pert)):
            raise ValueError(
                f"perturbations must be finite with shape ({params.trials}, 6) (params.trials "
                f"rows; use draw_grasp_perturbations); got {pert.shape}"
            )
        self.hand_geometry = hand if isinstance(hand, HandGeometry) else hand_geometry(hand)
        self.hand_spec = self.hand_geometry.spec
        self.params = params
        self.perturbations = pert
        self.scene = GraspScene(
            obj, mass=mass, friction=friction, hand=self.hand_geometry, params=params
        )
        self.object_mesh = obj.mesh
        self.box = self.scene.object_box
        self._grasp_centre = np.asarray(self.hand_spec.grasp_centre, dtype=np.float64)
        self._shake_translation, self._shake_rotation = _shake_profile(params)
        travel_steps = self.hand_spec.finger_travel / self.hand_spec.finger_speed / params.dt
        self._settle_steps = max(1, math.ceil(params.settle_time / params.dt))
        self._close_steps = math.ceil(1.25 * travel_steps) + self._settle_steps

    @classmethod
    def from_scenario(
        cls,
        scenario: ResolvedScenario,
        hand: HandSpec | HandGeometry,
        params: GraspEvalParams,
        perturbations: np.ndarray,
    ) -> GraspEvaluator:
        """The evaluator of a scenario's object (its geometry, mass and friction)."""
        return cls(
            scenario.object,
            mass=scenario.mass,
            friction=scenario.object_friction,
            hand=hand,
            params=params,
            perturbations=perturbations,
        )

    # -- batch API ------------------------------------------------------------------

    def evaluate(self, genomes: np.ndarray, space: GraspSpace) -> GraspResults:
        """Evaluate genomes (n, d) in [-1, 1] through a grasp space."""
        position, quat = space.hand_poses(genomes)
        return self.evaluate_poses(position, quat)

    def evaluate_poses(self, position: np.ndarray, quat: np.ndarray) -> GraspResults:
        """Evaluate hand poses in the object frame.

        Args:
            position: (n, 3) hand frame positions in the object frame, m.
            quat: (n, 4) hand orientations ``x, y, z, w``.

        Returns:
            The batch's outcomes, in input order.
        """
        position, quat = check_poses(position, quat)
        n, k = len(position), self.params.trials
        status = np.empty(n, dtype=np.int8)
        width = np.full(n, np.nan)
        robustness = np.full(n, np.nan)
        trials = np.zeros((n, k), dtype=bool)
        steps = np.zeros(n, dtype=np.int32)
        held_pos = position.copy()
        held_quat = quat.copy()
        for i in range(n):
            code, h_pos, h_quat, w, s = self._test(position[i], quat[i])
            status[i], width[i], steps[i] = code, w, s
            if code in (_COLLISION, _ERROR):
                continue
            held_pos[i], held_quat[i] = h_pos, h_quat
            if code != _SUCCESS:
                robustness[i] = 0.0
                continue
            p_pos, p_quat = perturbed_poses(
                position[i], quat[i], self.perturbations, self._grasp_centre
            )
            for j in range(k):
                code_j, *_, s_j = self._test(p_pos[j], p_quat[j])
                trials[i, j] = code_j == _SUCCESS
                steps[i] += s_j
            robustness[i] = float(trials[i].mean())
        measures = grasp_measures(held_pos, held_quat, self.box, self._grasp_centre)
        logger.debug(
            "evaluated %d grasps: %d held",
            n,
            int((status == _SUCCESS).sum()),
            extra={"action": "grasping.evaluate", "grasps": n, "steps": int(steps.sum())},
        )
        return GraspResults(
            pose_pos=position,
            pose_quat=quat,
            hand_pos=held_pos,
            hand_quat=canonical_quat(held_quat),
            finger_width=width,
            status=status,
            robustness=robustness,
            fitness=robustness.copy(),
            variance=1.0 - robustness,
            measures=measures,
            trials=trials,
            steps=steps,
        )

    # -- one test -------------------------------------------------------------------

    def _test(
        self, position: np.ndarray, quat: np.ndarray
    ) -> tuple[int, np.ndarray, np.ndarray, float, int]:
        """One grasp test: (status, held position, held quat, finger width, steps)."""
        scene, hand, prm = self.scene, self.scene.hand, self.params
        c, obj = scene.client, scene.object_id
        scene.set_gravity(on=False)
        scene.place_object()
        hand.reset(position, quat, self.hand_spec.max_opening)
        if hand.penetrates((obj,), prm.collision_tolerance):
            return _COLLISION, position, quat, float("nan"), 0
        if prm.preshape_gap is not None:
            self._preshape(prm.preshape_gap)
        # Close until the fingers have stopped for the settle time.
        hand.command_opening(0.0)
        steps, still = 0, 0
        while steps < self._close_steps:
            hand.step()
            steps += 1
            opening, speed = hand.opening_and_speed()
            still = still + 1 if speed < _STOPPED_SPEED else 0
            if still >= self._settle_steps and steps > 2:
                break
            if opening < _CLOSED:
                break
        width = hand.opening()
        held = self._held_pose()
        if not np.all(np.isfinite(held[0])):
            return _ERROR, position, quat, float("nan"), steps
        if not all(hand.finger_contacts(obj)):
            return _NO_CONTACT, held[0], held[1], width, steps
        # Gravity on, lift and shake about the grasp centre.
        scene.set_gravity(on=True)
        start_pos, start_quat = hand.pose()
        start_rot = Rotation.from_quat(start_quat[None, :])
        centre = start_pos + rotate(start_rot, self._grasp_centre)[0]
        rot = self._shake_rotation * start_rot  # (T,) world rotations of the hand
        target_centre = centre + self._shake_translation
        target_pos = target_centre - rotate(rot, self._grasp_centre)
        # The path as lists, once (Hand.drive would convert each pose at each step).
        path = zip(
            target_pos.tolist(),
            canonical_quat(rot.as_quat()).tolist(),
            strict=True,
        )
        lost = False
        for t, (target_p, target_q) in enumerate(path):
            hand.drive_canonical(target_p, target_q)
            hand.step()
            steps += 1
            if (
                t % _CHECK_EVERY == _CHECK_EVERY - 1
                and not any(hand.finger_contacts(obj))
                and hand.distance_to(obj, prm.lost_distance) >= prm.lost_distance
            ):
                lost = True
                break
        obj_pos, _ = pybullet.getBasePositionAndOrientation(obj, physicsClientId=c)
        if not np.all(np.isfinite(obj_pos)):
            return _ERROR, held[0], held[1], width, steps
        code = _SUCCESS if not lost and all(hand.finger_contacts(obj)) else _SLIPPED
        return code, held[0], held[1], width, steps

    def _preshape(self, gap: float) -> None:
        """Advance the open fingers to ``gap`` from the object (conservative advancement)."""
        hand, obj = self.scene.hand, self.scene.object_id
        max_opening = self.hand_spec.max_opening
        opening = hand.opening()
        for _ in range(_PRESHAPE_ITERATIONS):
            d = min(hand.finger_distances(obj, max_opening))
            if d <= gap + _PRESHAPE_SLACK or opening <= 0.0:
                break
            opening = max(0.0, opening - 2.0 * (d - gap))
            hand.set_opening(opening)
        hand.command_opening(opening)

    def _held_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The hand frame in the object frame now."""
        obj = self.scene.object_pose()
        h_pos, h_quat = self.scene.hand.pose()
        r_inv = obj.rotation.inv()
        rel_rot = r_inv * Rotation.from_quat(h_quat[None, :])
        rel_pos = rotate(r_inv, h_pos - obj.position[0])[0]
        return rel_pos, canonical_quat(rel_rot.as_quat())[0]

    def close(self) -> None:
        """Disconnect the PyBullet client (idempotent)."""
        self.scene.close()
