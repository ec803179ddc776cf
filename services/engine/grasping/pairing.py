"""Grasp–place pairs: frame composition, ranking, geometric checks and the release test.

A pair is a placement pose X (object frame in the support frame) and a held grasp G
(hand frame in the object frame, fingers at the grasp's ``finger_width``). The hand in
the support frame is H = X × G (:func:`hand_in_support`; scipy ``Rotation``). The
pre-place pose is H moved back by ``retract_distance`` along the hand's own −z
(:func:`preplace_poses`): where the hand, carrying the object, starts its straight
approach, and where it ends after letting go.

Validation of one pair (:class:`PairValidator`), cheap checks first:

1. ``collision_free``: the hand at H with its fingers at ``finger_width`` does not
   penetrate the support (deeper than ``collision_tolerance``);
2. ``approach_free``: along the approach path (every ``path_step`` from H to the
   pre-place pose) neither the hand holding the object nor the object penetrates the
   support, and the hand with its fingers opened for the release
   (``finger_width + release_margin``) retracts along its −z freely. The carrying
   path is along the hand's −z (``carry_axis="hand"``, the default) or straight up
   against gravity (``carry_axis="up"``: the pre-place pose is then H raised by
   ``retract_distance``, e.g. to insert along a vertical hole whatever the grasp);
3. ``release_ok``: the release simulation — the object held by the closed hand
   ``release_lift`` above the placement, gravity on, the fingers open, the hand
   retracts along its −z (driven by its force-limited constraint) — leaves the object
   at rest within ``position_tolerance`` and ``angle_tolerance`` of X.

``valid`` = all three. The release only runs when 1 and 2 passed.
"""

from __future__ import annotations

import itertools
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.spatial.transform import Rotation

from placeit.engine.body import canonical_quat, rotate
from placeit.engine.bullet import pybullet
from placeit.engine.grasping.hand import HandGeometry, hand_geometry
from placeit.engine.grasping.scene import PlaceScene
from placeit.engine.labels import REST_ANGULAR_SPEED, REST_LINEAR_SPEED
from placeit.engine.records import Closing, StatusRecords
from placeit.engine.scene import ResolvedScenario
from placeit.schemas.grasping import (
    PAIR_STATUS_CODES,
    HandSpec,
    PairParams,
    PairStatus,
    pair_status_code,
)

__all__ = [
    "PairResults",
    "PairValidator",
    "compose_poses",
    "grasp_in_object",
    "hand_in_support",
    "invert_poses",
    "preplace_poses",
    "rank_pairs",
    "replay_pairs",
    "validate_ranked",
]

logger = logging.getLogger(__name__)

_VALID, _HAND_COLLISION, _BLOCKED, _START_COLLISION, _MOVED, _ERROR, _NOT_TRIED = (
    pair_status_code(s)
    for s in (
        PairStatus.VALID,
        PairStatus.HAND_COLLISION,
        PairStatus.APPROACH_BLOCKED,
        PairStatus.RELEASE_START_COLLISION,
        PairStatus.RELEASE_MOVED,
        PairStatus.ERROR,
        PairStatus.NOT_TRIED,
    )
)
_REST_STEPS = 30
_CHECK_EVERY = 5
# Path checks measure clearances up to this range (m) and skip the poses they prove
# free, less this margin (m) for the error of Bullet's distances.
_CLEARANCE_RANGE = 0.05
_CLEARANCE_MARGIN = 5e-4


# -- frames -------------------------------------------------------------------------


def _pose_arrays(position: np.ndarray, quat: np.ndarray) -> tuple[np.ndarray, Rotation]:
    pos = np.atleast_2d(np.asarray(position, dtype=np.float64))
    q = np.atleast_2d(np.asarray(quat, dtype=np.float64))
    if pos.shape[1] != 3 or q.shape[1] != 4 or len(pos) != len(q):
        raise ValueError(
            f"expected positions (n, 3) and quaternions (n, 4); got {pos.shape} and {q.shape}"
        )
    return pos, Rotation.from_quat(q)


def compose_poses(
    a_pos: np.ndarray, a_quat: np.ndarray, b_pos: np.ndarray, b_quat: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """A × B for batches of poses (frame B given in frame A, A given in a parent frame).

    Args:
        a_pos: (n, 3) positions of A, m.
        a_quat: (n, 4) orientations of A, ``x, y, z, w``.
        b_pos: (n, 3) positions of B in A, m.
        b_quat: (n, 4) orientations of B in A.

    Returns:
        B in the parent frame: positions (n, 3), quaternions (n, 4) with ``w ≥ 0``.
    """
    pa, ra = _pose_arrays(a_pos, a_quat)
    pb, rb = _pose_arrays(b_pos, b_quat)
    if len(pa) != len(pb):
        raise ValueError(f"compose_poses: {len(pa)} poses A but {len(pb)} poses B")
    return pa + rotate(ra, pb), canonical_quat((ra * rb).as_quat())


def invert_poses(position: np.ndarray, quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The inverse transforms of (n, 3), (n, 4) poses."""
    p, r = _pose_arrays(position, quat)
    inv = r.inv()
    return -rotate(inv, p), canonical_quat(inv.as_quat())


def hand_in_support(
    place_pos: np.ndarray, place_quat: np.ndarray, grasp_pos: np.ndarray, grasp_quat: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Hand frame in the support frame = placement pose × grasp pose (n pairs)."""
    return compose_poses(place_pos, place_quat, grasp_pos, grasp_quat)


def grasp_in_object(
    place_pos: np.ndarray, place_quat: np.ndarray, hand_pos: np.ndarray, hand_quat: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Hand frame in the object frame from a placement and the hand in the support frame."""
    inv_pos, inv_quat = invert_poses(place_pos, place_quat)
    return compose_poses(inv_pos, inv_quat, hand_pos, hand_quat)


def preplace_poses(
    hand_pos: np.ndarray, hand_quat: np.ndarray, distance: float
) -> tuple[np.ndarray, np.ndarray]:
    """Hand poses moved back by ``distance`` (m) along their own −z (the approach axis)."""
    p, r = _pose_arrays(hand_pos, hand_quat)
    return p - distance * rotate(r, [0.0, 0.0, 1.0]), canonical_quat(r.as_quat())


# -- ranking ------------------------------------------------------------------------


def rank_pairs(
    robustness: np.ndarray,
    grasp_quat: np.ndarray,
    place_quat: np.ndarray,
    up: np.ndarray,
    limit: int,
    *,
    approach_weight: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """The grasps to try at each placement, at most ``limit`` each, best first.

    Score of grasp g at placement p: ``robustness[g] + approach_weight · (−a · up)``,
    with a the approach axis (hand +z) in the support frame: grasps that hold best and
    come from above (against gravity, a = −up scores +1) first; ties by grasp index.

    Args:
        robustness: (g,) robustness of the (successful) grasps, in [0, 1].
        grasp_quat: (g, 4) their held orientations (hand in object frame).
        place_quat: (p, 4) placement orientations (object in support frame).
        up: (3,) the world's up in the support frame.
        limit: grasps per placement at most (``pairs_per_placement``).
        approach_weight: weight of the approach term.

    Returns:
        (place_index (m,), grasp_index (m,)) int64, grouped by placement in input
        order, best grasp first within a placement.
    """
    rob = np.asarray(robustness, dtype=np.float64)
    gq = np.atleast_2d(np.asarray(grasp_quat, dtype=np.float64))
    pq = np.atleast_2d(np.asarray(place_quat, dtype=np.float64))
    if limit < 1:
        raise ValueError(f"limit must be ≥ 1 grasp per placement, got {limit}")
    if len(gq) != len(rob):
        raise ValueError(f"{len(rob)} robustness values for {len(gq)} grasps")
    g = len(rob)
    if g == 0 or pq.size == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    upv = np.asarray(up, dtype=np.float64)
    upv = upv / np.linalg.norm(upv)
    approach_obj = rotate(Rotation.from_quat(gq), [0.0, 0.0, 1.0])  # (g, 3)
    # Per placement, the up vector in the object frame: a_s · up = a_o · (R_pᵀ up).
    up_obj = rotate(Rotation.from_quat(pq).inv(), upv)  # (p, 3)
    down = -(up_obj @ approach_obj.T)  # (p, g)
    score = np.nan_to_num(rob, nan=0.0)[None, :] + approach_weight * down
    take = min(limit, g)
    order = np.lexsort((np.broadcast_to(np.arange(g), score.shape), -score), axis=1)[:, :take]
    place_index = np.repeat(np.arange(len(pq), dtype=np.int64), take)
    return place_index, order.reshape(-1).astype(np.int64)


# -- validation ---------------------------------------------------------------------


@dataclass(frozen=True)
class PairResults(StatusRecords):
    """Validation of n (placement, grasp) pairs (poses in the support frame).

    Attributes:
        hand_pos: (n, 3) hand frame at the placement, m; hand_quat: (n, 4).
        preplace_pos: (n, 3) where the carrying-in path starts: the hand retracted along
            its −z (or raised, ``carry_axis="up"``), m; preplace_quat: (n, 4).
        finger_width: (n,) the grasp's opening, m.
        collision_free: (n,) the hand at the placement does not penetrate the support.
        approach_free: (n,) the approach / retract path is free (False if not checked).
        release_ok: (n,) the release left the object at the placement (False if not run).
        release_pos_error: (n,) distance of the object frame from the placement at
            rest, m (NaN if not run).
        release_rot_error: (n,) angle from the placement orientation, rad (NaN if not run).
        valid: (n,) all checks passed.
        status: (n,) int8 codes of :class:`~placeit.schemas.grasping.PairStatus`.
        steps: (n,) int32 simulated steps.
    """

    hand_pos: np.ndarray
    hand_quat: np.ndarray
    preplace_pos: np.ndarray
    preplace_quat: np.ndarray
    finger_width: np.ndarray
    collision_free: np.ndarray
    approach_free: np.ndarray
    release_ok: np.ndarray
    release_pos_error: np.ndarray
    release_rot_error: np.ndarray
    valid: np.ndarray
    status: np.ndarray
    steps: np.ndarray

    status_codes = PAIR_STATUS_CODES
    success_code = _VALID  # success: the same rows as ``valid``

    @classmethod
    def empty(cls) -> PairResults:
        """The results of zero pairs."""
        floats, flags = np.zeros(0, dtype=np.float64), np.zeros(0, dtype=bool)
        return cls(
            hand_pos=np.zeros((0, 3)),
            hand_quat=np.zeros((0, 4)),
            preplace_pos=np.zeros((0, 3)),
            preplace_quat=np.zeros((0, 4)),
            finger_width=floats,
            collision_free=flags,
            approach_free=flags.copy(),
            release_ok=flags.copy(),
            release_pos_error=floats.copy(),
            release_rot_error=floats.copy(),
            valid=flags.copy(),
            status=np.zeros(0, dtype=np.int8),
            steps=np.zeros(0, dtype=np.int32),
        )


class _Pair(NamedTuple):
    """One pair in the support frame: placement and hand, (1, 3) m and (1, 4); opening, m."""

    place_pos: np.ndarray
    place_quat: np.ndarray
    hand_pos: np.ndarray
    hand_quat: np.ndarray
    width: float


@dataclass(frozen=True)
class _PairFrames:
    """What the geometric checks of n pairs need in the world, computed for all at once.

    Every path pose is a translation of the pose at the placement, so the world bases
    at the placement and the world directions of the carry and approach axes are all
    the checks need (the same arithmetic row by row as one pair at a time, so the same
    bits).

    Attributes:
        hand_base: (n, 3) the hand's base frame (what PyBullet places) at the
            placement, m; hand_orn: (n,) its orientation as a list.
        carry: (n, 3) world displacement of a unit step back along the carrying path, m.
        back: (n, 3) world displacement of a unit step back along the hand's −z, m.
        body_pos: (n, 3) the object's body frame at the placement, m; body_orn: (n,)
            its orientation as a list.
    """

    hand_base: np.ndarray
    hand_orn: list[list[float]]
    carry: np.ndarray
    back: np.ndarray
    body_pos: np.ndarray
    body_orn: list[list[float]]


class PairValidator(Closing):
    """Validates (placement, grasp) pairs in one scenario's placement scene with the hand.

    Validation is pure given the pair: bodies are reset with no contact memory before
    each check and each release, so a pair's result does not depend on the batch.

    Args:
        scenario: the resolved scenario (support, object, physics).
        hand: the hand (a spec or its loaded geometry).
        params: pair validation parameters.
    """

    def __init__(
        self, scenario: ResolvedScenario, hand: HandSpec | HandGeometry, params: PairParams
    ) -> None:
        geometry = hand if isinstance(hand, HandGeometry) else hand_geometry(hand)
        self.params = params
        self.hand_spec = geometry.spec
        self.scene = PlaceScene(scenario, geometry)
        sim = self.scene.simulation
        self._dt = sim.sim.dt
        self._support = sim.support_ids
        self._path = np.arange(0.0, params.retract_distance + 1e-12, params.path_step)
        if self._path[-1] < params.retract_distance - 1e-9:
            self._path = np.append(self._path, params.retract_distance)
        self._hold_steps = math.ceil(params.hold_time / self._dt)
        self._retract_steps = max(1, math.ceil(params.retract_time / self._dt))
        self._settle_steps = math.ceil(params.settle_time / self._dt)

    @property
    def up(self) -> np.ndarray:
        """(3,) the world's up in the support frame."""
        return self.scene.up

    def release_width(self, finger_width: float) -> float:
        """The opening the fingers open to at the release, m."""
        return min(self.hand_spec.max_opening, float(finger_width) + self.params.release_margin)

    def validate(
        self,
        place_pos: np.ndarray,
        place_quat: np.ndarray,
        hand_pos: np.ndarray,
        hand_quat: np.ndarray,
        finger_width: np.ndarray,
        *,
        run_release: bool = True,
        stop_after_passes: int | None = None,
    ) -> PairResults:
        """Validate n pairs given in the support frame.

        Args:
            place_pos: (n, 3) placement positions (object frame in the support frame), m.
            place_quat: (n, 4) placement orientations.
            hand_pos: (n, 3) hand frame in the support frame at the placement
                (:func:`hand_in_support`), m.
            hand_quat: (n, 4) its orientations.
            finger_width: (n,) the grasps' openings, m.
            run_release: False runs the geometric checks only: pairs that pass them
                get the status ``not_tried`` (release not simulated, not valid).
            stop_after_passes: with ``run_release=False``, stop once this many pairs
                passed the geometric checks (one placement's candidates in rank order,
                :func:`validate_ranked`): the results then hold the first m ≤ n pairs,
                those checked.

        Returns:
            The pairs' results, in input order.

        Raises:
            ValueError: inconsistent lengths, a negative or non-finite width, or
                ``stop_after_passes`` with the release (or below 1).
        """
        if stop_after_passes is not None and (run_release or stop_after_passes < 1):
            raise ValueError(
                "stop_after_passes counts geometric passes: give run_release=False and "
                f"a count ≥ 1 (got run_release={run_release}, {stop_after_passes})"
            )
        pp, pr = _pose_arrays(place_pos, place_quat)
        hp, hr = _pose_arrays(hand_pos, hand_quat)
        width = np.atleast_1d(np.asarray(finger_width, dtype=np.float64))
        n = len(pp)
        if len(hp) != n or width.shape != (n,):
            raise ValueError(
                f"validate: {n} placements, {len(hp)} hand poses and {width.shape} widths; "
                "give one of each per pair"
            )
        if not np.all(np.isfinite(width)) or np.any(width < 0.0):
            raise ValueError("finger_width must be finite and ≥ 0 m for every pair")
        place_quat = canonical_quat(pr.as_quat())
        hand_quat = canonical_quat(hr.as_quat())
        if self.params.carry_axis == "hand":
            pre_pos, pre_quat = preplace_poses(hp, hand_quat, self.params.retract_distance)
        else:
            pre_pos, pre_quat = hp + self.params.retract_distance * self.up, hand_quat.copy()
        out = {
            "collision_free": np.zeros(n, dtype=bool),
            "approach_free": np.zeros(n, dtype=bool),
            "release_ok": np.zeros(n, dtype=bool),
            "release_pos_error": np.full(n, np.nan),
            "release_rot_error": np.full(n, np.nan),
            "status": np.empty(n, dtype=np.int8),
            "steps": np.zeros(n, dtype=np.int32),
        }
        frames = self._frames(pp, place_quat, hp, hand_quat)
        passes, checked = 0, n
        for i in range(n):
            one = _Pair(
                pp[i : i + 1],
                place_quat[i : i + 1],
                hp[i : i + 1],
                hand_quat[i : i + 1],
                float(width[i]),
            )
            code, steps, errors = self._validate_one(one, frames, i, run_release)
            out["status"][i], out["steps"][i] = code, steps
            out["collision_free"][i] = code != _HAND_COLLISION
            out["approach_free"][i] = code not in (_HAND_COLLISION, _BLOCKED)
            out["release_ok"][i] = code == _VALID
            out["release_pos_error"][i], out["release_rot_error"][i] = errors
            passes += code == _NOT_TRIED
            if passes == stop_after_passes:
                checked = i + 1
                break
        self.scene.hand.park()
        if checked < n:
            out = {k: v[:checked] for k, v in out.items()}
            hp, hand_quat, width = hp[:checked], hand_quat[:checked], width[:checked]
            pre_pos, pre_quat = pre_pos[:checked], pre_quat[:checked]
            n = checked
        logger.debug(
            "validated %d pairs: %d valid",
            n,
            int((out["status"] == _VALID).sum()),
            extra={"action": "grasping.validate_pairs", "pairs": n},
        )
        return PairResults(
            hand_pos=hp,
            hand_quat=hand_quat,
            preplace_pos=pre_pos,
            preplace_quat=pre_quat,
            finger_width=width,
            valid=out["status"] == _VALID,
            **out,
        )

    # -- one pair -------------------------------------------------------------------

    def _frames(
        self,
        place_pos: np.ndarray,
        place_quat: np.ndarray,
        hand_pos: np.ndarray,
        hand_quat: np.ndarray,
    ) -> _PairFrames:
        """:class:`_PairFrames` of n pairs: (n, 3), (n, 4) in the support frame, quats canonical."""
        scene, hand = self.scene, self.scene.hand
        axis = rotate(Rotation.from_quat(hand_quat), [0.0, 0.0, 1.0])  # (n, 3) support frame
        at_place = scene.world_from_support(hand_pos, hand_quat)
        place_w = at_place.position
        hand_base, hand_orn = hand.base_from_hand(place_w, at_place.quat())
        body = scene.simulation.body_world_from_object(place_pos, place_quat)
        back = place_w - scene.world_from_support(hand_pos + axis, hand_quat).position
        if self.params.carry_axis == "hand":
            carry = back  # carried in along the hand's own axis
        else:
            up = hand_pos - scene.up[None, :]
            carry = place_w - scene.world_from_support(up, hand_quat).position
        return _PairFrames(
            hand_base=hand_base,
            hand_orn=hand_orn,
            carry=carry,
            back=back,
            body_pos=body.position,
            body_orn=body.quat().tolist(),
        )

    def _validate_one(
        self, pair: _Pair, frames: _PairFrames, i: int, run_release: bool
    ) -> tuple[int, int, tuple[float, float]]:
        """(status, steps, (position error, angle error)) of pair ``i`` of ``frames``."""
        prm, hand = self.params, self.scene.hand
        nan2 = (float("nan"), float("nan"))
        # 1. The hand at the placement, fingers at the grasp's opening.
        hand.set_base(frames.hand_base[i], frames.hand_orn[i], pair.width)
        if hand.penetrates(self._support, prm.collision_tolerance):
            return _HAND_COLLISION, 0, nan2
        # 2. The approach path: carrying in (hand closed + object), retracting (hand open).
        if not self._path_free(frames, i, pair.width):
            return _BLOCKED, 0, nan2
        if not run_release:
            return _NOT_TRIED, 0, nan2
        # 3. The release.
        return self._release(pair)

    def _object_penetrates(self, tolerance: float) -> bool:
        sim = self.scene.simulation
        for support in self._support:
            points = pybullet.getClosestPoints(
                sim.object_id, support, distance=0.0, physicsClientId=sim.client
            )
            if any(p[8] < -tolerance for p in points):
                return True
        return False

    def _object_clearance(self) -> float:
        """Signed distance of the object from the support, m (capped at the query range)."""
        sim = self.scene.simulation
        best = _CLEARANCE_RANGE
        for support in self._support:
            for p in pybullet.getClosestPoints(
                sim.object_id, support, distance=_CLEARANCE_RANGE, physicsClientId=sim.client
            ):
                best = min(best, p[8])
        return best

    def _hand_clearance(self) -> float:
        """Signed distance of the hand from the support, m (capped at the query range)."""
        hand = self.scene.hand
        return min(hand.distance_to(support, _CLEARANCE_RANGE) for support in self._support)

    def _place_object(self, position: np.ndarray, quat: np.ndarray) -> None:
        sim = self.scene.simulation
        body = sim.body_world_from_object(position, quat)
        sim.place_body(body.position[0], body.quat()[0])

    def _sweep_free(self, clearance_at: Callable[[float], float], first: int = 0) -> bool:
        """Whether a body translated along the path stays out of the support.

        Exactly the check of every path pose ``self._path[first:]`` (blocked where the
        body penetrates deeper than ``collision_tolerance``), with fewer queries by
        conservative advancement: a translation by δ changes the body's distance to
        the support by at most δ, so every pose within the measured clearance (plus
        the tolerance, less a margin for Bullet's distance error) of a checked one is
        free and is not queried.

        Args:
            clearance_at: puts the body at path distance t (m) and returns its signed
                distance from the support, m.
            first: index of the first path pose to check.
        """
        tol = self.params.collision_tolerance
        path = self._path
        k = first
        while k < len(path):
            t = float(path[k])
            clearance = clearance_at(t)
            if clearance < -tol:
                return False
            reach = t + clearance + tol - _CLEARANCE_MARGIN
            k = max(k + 1, int(np.searchsorted(path, reach, side="right")))
        return True

    def _path_free(self, frames: _PairFrames, i: int, width: float) -> bool:
        """Whether the approach path of pair ``i`` is free (see the module docstring, 2)."""
        hand, sim = self.scene.hand, self.scene.simulation
        c = sim.client
        open_width = self.release_width(width)
        hand_base, hand_orn = frames.hand_base[i], frames.hand_orn[i]
        carry_w, back_w = frames.carry[i], frames.back[i]
        body_pos, body_orn = frames.body_pos[i], frames.body_orn[i]

        def carried_object(t: float) -> float:
            pybullet.resetBasePositionAndOrientation(
                sim.object_id, (body_pos + t * carry_w).tolist(), body_orn, physicsClientId=c
            )
            return self._object_clearance()

        def carrying_hand(t: float) -> float:
            # The closed hand that carries the object in, back along the carry axis.
            hand.set_base(hand_base + t * carry_w, hand_orn, width)
            return self._hand_clearance()

        def retracting_hand(t: float) -> float:
            # The opened hand, back along its own -z after the release.
            hand.set_base(hand_base + t * back_w, hand_orn, open_width)
            return self._hand_clearance()

        # The object at the placement touches the support by definition: from t > 0 on.
        return (
            self._sweep_free(carrying_hand)
            and self._sweep_free(retracting_hand)
            and self._sweep_free(carried_object, first=1)
        )

    def _release(self, pair: _Pair) -> tuple[int, int, tuple[float, float]]:
        """Hold, open, retract and settle: (status, steps, (position, angle error))."""
        prm, scene, hand = self.params, self.scene, self.scene.hand
        place_pos, place_quat, hand_pos, hand_quat, width = pair
        sim = scene.simulation
        c, obj = sim.client, sim.object_id
        nan2 = (float("nan"), float("nan"))
        lift = prm.release_lift * scene.up
        self._place_object(place_pos + lift, place_quat)
        start = scene.world_from_support(hand_pos + lift, hand_quat)
        start_pos, start_quat = start.position[0], start.quat()[0]
        hand.reset(start_pos, start_quat, width)
        if hand.penetrates(self._support, prm.collision_tolerance) or self._object_penetrates(
            prm.collision_tolerance
        ):
            return _START_COLLISION, 0, nan2
        hand.command_opening(0.0)  # hold: squeeze with the finger force
        steps = 0
        for _ in range(self._hold_steps):
            hand.step()
            steps += 1
        hand.command_opening(self.release_width(width))
        axis = rotate(Rotation.from_quat(start_quat), [0.0, 0.0, 1.0])[0]
        open_steps = math.ceil(0.5 * prm.release_margin / self.hand_spec.finger_speed / self._dt)
        for _ in range(open_steps):
            hand.step()
            steps += 1
        n_retract = self._retract_steps
        travel = np.array(
            [0.5 * (1.0 - math.cos(math.pi * k / n_retract)) for k in range(1, n_retract + 1)]
        )
        retract_path = (start_pos - (travel * prm.retract_distance)[:, None] * axis).tolist()
        retract_quat = canonical_quat(np.asarray(start_quat, dtype=np.float64)).tolist()
        for k, target in enumerate(retract_path, start=1):
            hand.drive_canonical(target, retract_quat)
            hand.step()
            steps += 1
            # Clear of the object and moving away: the rest of the retract cannot touch it.
            if (
                prm.release_clearance > 0.0
                and k % _CHECK_EVERY == 0
                and hand.distance_to(obj, prm.release_clearance) >= prm.release_clearance
            ):
                hand.park()
                break
        rest = 0
        for k in range(self._settle_steps):
            hand.step()
            steps += 1
            if k % _CHECK_EVERY:
                continue
            lin, ang = pybullet.getBaseVelocity(obj, physicsClientId=c)
            slow = np.dot(lin, lin) < REST_LINEAR_SPEED**2 and np.dot(ang, ang) < (
                REST_ANGULAR_SPEED**2
            )
            rest = rest + _CHECK_EVERY if slow else 0
            if rest >= _REST_STEPS:
                break
        pos, orn = pybullet.getBasePositionAndOrientation(obj, physicsClientId=c)
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(orn))):
            return _ERROR, steps, nan2
        final = sim.object_from_body_world(np.asarray(pos)[None, :], np.asarray(orn)[None, :])
        pos_error = float(np.linalg.norm(final.position[0] - place_pos[0]))
        rot_error = float((final.rotation * Rotation.from_quat(place_quat).inv()).magnitude()[0])
        ok = pos_error <= prm.position_tolerance and rot_error <= prm.angle_tolerance
        return (_VALID if ok else _MOVED), steps, (pos_error, rot_error)

    def close(self) -> None:
        """Disconnect the PyBullet client (idempotent)."""
        self.scene.close()


def validate_ranked(
    validator: PairValidator,
    place_pos: np.ndarray,
    place_quat: np.ndarray,
    grasp_pos: np.ndarray,
    grasp_quat: np.ndarray,
    finger_width: np.ndarray,
    robustness: np.ndarray,
    limit: int,
    *,
    max_checks: int | None = None,
    approach_weight: float = 1.0,
) -> tuple[np.ndarray, np.ndarray, PairResults]:
    """Geometry first, then at most ``limit`` release simulations per placement.

    For each placement the grasps are taken in :func:`rank_pairs` order and checked
    geometrically (collision, approach path) until ``limit`` of them pass, or
    ``max_checks`` were checked; only those that passed are release-simulated. This
    finds valid pairs where few grasps fit (an inserted peg needs its grasp's approach
    axis within a few degrees of the hole's) for a bounded cost: at most ``max_checks``
    cheap checks and ``limit`` simulations per placement.

    Args:
        validator: the scenario's validator.
        place_pos: (p, 3) placements (object frame in the support frame), m.
        place_quat: (p, 4) their orientations.
        grasp_pos: (g, 3) held grasps (hand frame in the object frame), m.
        grasp_quat: (g, 4) their orientations.
        finger_width: (g,) their openings, m.
        robustness: (g,) their robustness, for the ranking.
        limit: release simulations per placement at most (``pairs_per_placement``).
        max_checks: geometric checks per placement at most (default 5 × ``limit``).
        approach_weight: see :func:`rank_pairs`.

    Returns:
        (place_index (m,), grasp_index (m,), results (m pairs)) of every pair checked,
        grouped by placement in input order and in rank order within a placement;
        geometric rejects included (``collision_free`` / ``approach_free`` False).
    """
    pp, pr = _pose_arrays(place_pos, place_quat)
    gp, gr = _pose_arrays(grasp_pos, grasp_quat)
    width = np.atleast_1d(np.asarray(finger_width, dtype=np.float64))
    checks = 5 * limit if max_checks is None else max_checks
    if checks < limit:
        raise ValueError(f"max_checks ({checks}) must be at least limit ({limit})")
    pq, gq = canonical_quat(pr.as_quat()), canonical_quat(gr.as_quat())
    p_idx, g_idx = rank_pairs(
        robustness, gq, pq, validator.up, min(checks, len(gp)), approach_weight=approach_weight
    )
    if len(p_idx) == 0:
        return p_idx, g_idx, PairResults.empty()
    hand_pos, hand_quat = hand_in_support(pp[p_idx], pq[p_idx], gp[g_idx], gq[g_idx])

    def validate(
        rows: slice | np.ndarray, *, run_release: bool, stop_after_passes: int | None = None
    ) -> PairResults:
        """Validate the candidate pairs at ``rows``."""
        place, grasp = p_idx[rows], g_idx[rows]
        return validator.validate(
            pp[place],
            pq[place],
            hand_pos[rows],
            hand_quat[rows],
            width[grasp],
            run_release=run_release,
            stop_after_passes=stop_after_passes,
        )

    keep = np.zeros(len(p_idx), dtype=bool)
    passed_geometry = np.zeros(len(p_idx), dtype=bool)
    geometry: list[PairResults] = []
    bounds = np.searchsorted(p_idx, np.arange(len(pp) + 1))  # p_idx is grouped, in order
    for start, stop in itertools.pairwise(bounds.tolist()):
        if stop == start:
            continue
        # This placement's candidates in rank order, until `limit` pass.
        res = validate(slice(start, stop), run_release=False, stop_after_passes=limit)
        geometry.append(res)
        keep[start : start + len(res.status)] = True
        passed_geometry[start : start + len(res.status)] = res.status == _NOT_TRIED
    checked = np.flatnonzero(keep)
    if not geometry:
        return p_idx[checked], g_idx[checked], PairResults.empty()
    results = PairResults.concatenate(geometry)
    fields = PairResults.__dataclass_fields__
    merged = {k: getattr(results, k).copy() for k in fields}
    sim = np.flatnonzero(passed_geometry[checked])
    if len(sim):
        rows = checked[sim]
        released = validate(rows, run_release=True)
        for name in fields:
            merged[name][sim] = getattr(released, name)
    return p_idx[checked], g_idx[checked], PairResults(**merged)


def replay_pairs(
    scenario: ResolvedScenario,
    hand: HandSpec,
    params: PairParams,
    place_pos: np.ndarray,
    place_quat: np.ndarray,
    hand_pos: np.ndarray,
    hand_quat: np.ndarray,
    finger_width: np.ndarray,
) -> PairResults:
    """Validate stored pairs again from plain arrays, in a fresh scene.

    Everything is rebuilt from the scenario's meshes and physics and the hand's
    description; the pairs come as the stored columns: the placement pose
    (``placements.parquet`` ``pos_*``/``quat_*`` at the pair's ``eval_index``), the
    hand pose in the support frame and the finger width (``grasp_place_pairs.parquet``).

    Returns:
        The pairs' results; ``valid`` should equal the stored ``valid``.
    """
    with PairValidator(scenario, hand, params) as validator:
        return validator.validate(place_pos, place_quat, hand_pos, hand_quat, finger_width)
