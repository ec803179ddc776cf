"""What the deployment's parts hand each other: the cell, a planned episode, a world's trace.

A deployment episode (docs/design.md §10) is planned once, in joint space, against the
Bullet model of the cell (:mod:`placeit.engine.deploy.planning`), and then executed in
one of two worlds that differ from the data's (:class:`World`): MuJoCo, or Bullet with
randomised physics. The plan is engine-free data (:class:`EpisodeScript`), so both
worlds execute exactly the same joint trajectories and gripper commands.

Frames: the *world* of an episode is the scenario's world (gravity −z; the support
frame at the scenario's ``support.pose``). The arm base and the pick table are placed
relative to the support frame by :class:`CellLayout`. Quaternions are ``x, y, z, w``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np

# The instants of an episode's keyframes: ``start``, then the end of each of the seven
# segments of :func:`placeit.engine.deploy.script.plan_episode` (the dataset's schema
# documents them, so they are defined there).
from placeit.schemas.datasets import KEYFRAMES

__all__ = [
    "KEYFRAMES",
    "MAX_OPENING",
    "OPEN_MARGIN",
    "OUTCOMES",
    "CellLayout",
    "EpisodeScript",
    "EpisodeTolerances",
    "ExecutionTrace",
    "GripperCommand",
    "JointTrajectory",
    "Outcome",
    "PickPlace",
    "PlannedEpisode",
    "Segment",
    "World",
    "WorldPhysics",
    "open_width_for",
]

Outcome = Literal[
    "success", "ik_failed", "plan_failed", "grasp_slipped", "collision", "placement_failed"
]
#: Every episode gets exactly one of these classes, in this (fixed, documented) order.
OUTCOMES: tuple[Outcome, ...] = (
    "success", "ik_failed", "plan_failed", "grasp_slipped", "collision", "placement_failed",
)  # fmt: skip

OPEN_MARGIN = 0.02
"""m added to a grasp's finger width for the opening before grasping and at release
(capped at :data:`MAX_OPENING`)."""
MAX_OPENING = 0.08
"""m, the Panda hand's largest opening between the pads."""


def open_width_for(finger_width: float) -> float:
    """The opening between the pads before grasping and at release, m.

    Args:
        finger_width: m, the grasp's finger width (the pads on the object).

    Returns:
        ``finger_width`` + :data:`OPEN_MARGIN`, at most :data:`MAX_OPENING`.
    """
    return float(min(MAX_OPENING, float(finger_width) + OPEN_MARGIN))


GripperCommand = Literal["open", "close", "hold"]
"""What the gripper does during a segment: ``open`` drives the fingers to the pre-grasp
opening, ``close`` closes them on the object with the hand's finger force, ``hold``
keeps the previous command."""


@dataclass(frozen=True)
class CellLayout:
    """Where the arm and the pick table stand, in the world (the scenario's world).

    Attributes:
        base_position: (3,) m, the Panda's base (``panda_link0``) frame in the world.
        base_quat: (4,) xyzw, its orientation.
        pick_table_position: (3,) m, the pick table's support frame in the world.
        pick_table_quat: (4,) xyzw.
        support_position: (3,) m, the scenario's support frame in the world.
        support_quat: (4,) xyzw.
    """

    base_position: np.ndarray
    base_quat: np.ndarray
    pick_table_position: np.ndarray
    pick_table_quat: np.ndarray
    support_position: np.ndarray
    support_quat: np.ndarray


@dataclass(frozen=True)
class JointTrajectory:
    """A time-parameterised joint-space path of the arm's 7 joints.

    Attributes:
        time: (n,) s, increasing from 0.
        position: (n, 7) rad.
        velocity: (n, 7) rad/s.
        acceleration: (n, 7) rad/s².
    """

    time: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray

    @property
    def duration(self) -> float:
        """Seconds from the first sample to the last."""
        return float(self.time[-1] - self.time[0])

    @property
    def length(self) -> float:
        """Joint-space path length, rad (sum of the samples' Euclidean steps)."""
        return float(np.sum(np.linalg.norm(np.diff(self.position, axis=0), axis=1)))

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """The (7,) position (rad) and (7,) velocity (rad/s) at ``t`` s (held at the ends)."""
        t = float(np.clip(t, self.time[0], self.time[-1]))
        q = np.array([np.interp(t, self.time, self.position[:, j]) for j in range(7)])
        qd = np.array([np.interp(t, self.time, self.velocity[:, j]) for j in range(7)])
        return q, qd


@dataclass(frozen=True)
class Segment:
    """One stretch of an episode: a trajectory with one gripper command.

    Attributes:
        name: ``approach``, ``grasp``, ``lift``, ``move``, ``place``, ``release`` or
            ``retreat`` (the episode's order: pick → lift → move → pre-place → place →
            open → retreat).
        trajectory: the joint trajectory (a single sample for a segment that only
            moves the gripper).
        gripper: the gripper command during the segment.
        settle: s the world keeps simulating after the trajectory's end, holding its
            last sample.
        attached: whether the object should be in the hand during this segment (the
            planner attached it for collision checking; a world reports a slip when it
            is not).
    """

    name: str
    trajectory: JointTrajectory
    gripper: GripperCommand
    settle: float
    attached: bool


@dataclass(frozen=True)
class PickPlace:
    """One grasp–place pair to plan: the object's poses in the world, the grasp on it.

    Attributes:
        pick_position: (3,) m, the object mesh frame at the pick pose, in the world.
        pick_quat: (4,) xyzw.
        target_position: (3,) m, the target placement (object mesh frame) in the world.
        target_quat: (4,) xyzw.
        grasp_position: (3,) m, the hand frame in the object mesh frame.
        grasp_quat: (4,) xyzw.
        open_width: m, the opening between the pads before grasping (0–0.08).
    """

    pick_position: np.ndarray
    pick_quat: np.ndarray
    target_position: np.ndarray
    target_quat: np.ndarray
    grasp_position: np.ndarray
    grasp_quat: np.ndarray
    open_width: float


@dataclass(frozen=True)
class EpisodeScript:
    """A planned episode: what every world executes, and what it is checked against.

    Attributes:
        q_start: (7,) rad, the arm's configuration at the start.
        segments: the segments in order.
        open_width: m, the opening between the finger pads before grasping.
        object_position: (3,) m, the object mesh frame at the pick pose, in the world.
        object_quat: (4,) xyzw.
        target_position: (3,) m, the target placement (object mesh frame) in the world.
        target_quat: (4,) xyzw.
    """

    q_start: np.ndarray
    segments: tuple[Segment, ...]
    open_width: float
    object_position: np.ndarray
    object_quat: np.ndarray
    target_position: np.ndarray
    target_quat: np.ndarray

    @property
    def length(self) -> float:
        """Joint-space length of all the segments' trajectories, rad."""
        return float(sum(s.trajectory.length for s in self.segments))


@dataclass(frozen=True)
class WorldPhysics:
    """How a world differs from the data's (all 1 / 0 in the nominal world).

    Attributes:
        friction_scale: factor on every friction coefficient (±30 % in ``bullet-dr``).
        mass_scale: factor on the object's mass and inertia (±20 %).
        pick_position_noise: (3,) m, added to the object's pick position (5 mm).
        pick_rotation_noise: (3,) rad, rotation vector applied to the pick orientation
            (3°).
        tracking_noise: rad, standard deviation of the controller's per-joint tracking
            error (a constant offset per segment, drawn from the episode's generator).
    """

    friction_scale: float = 1.0
    mass_scale: float = 1.0
    pick_position_noise: np.ndarray = field(default_factory=lambda: np.zeros(3))
    pick_rotation_noise: np.ndarray = field(default_factory=lambda: np.zeros(3))
    tracking_noise: float = 0.0


@dataclass(frozen=True)
class ExecutionTrace:
    """What a world reports after executing an :class:`EpisodeScript`.

    Attributes:
        object_position: (3,) m, the object mesh frame at rest at the end, in the world.
        object_quat: (4,) xyzw.
        held: per segment, whether the object was in the hand at the segment's end
            (both fingers touching it and it moved with the hand).
        collision: whether the arm, the hand or the held object hit the support or a
            table with more than the world's collision force threshold outside the
            moments the plan expects contact (grasping, placing).
        executed_length: rad, joint-space length of the path the arm really followed.
        frames: (len(segments) + 1, 7) rad, the arm's configuration at the start (after
            the world's settling, before the first segment) and at each segment's end
            (for the episode's seven segments, the instants of :data:`KEYFRAMES`).
        frame_objects: (len(segments) + 1, 7) the object mesh frame's pose in the world
            at those instants (x, y, z m, then quaternion x, y, z, w).
    """

    object_position: np.ndarray
    object_quat: np.ndarray
    held: tuple[bool, ...]
    collision: bool
    executed_length: float
    frames: np.ndarray
    frame_objects: np.ndarray


@dataclass(frozen=True)
class EpisodeTolerances:
    """The success test of an episode (the issue's 1 cm / 10°).

    Attributes:
        position: m, largest distance of the object frame from the target's.
        rotation: rad, largest angle between the two orientations.
    """

    position: float = 0.01
    rotation: float = math.radians(10.0)


@dataclass(frozen=True)
class PlannedEpisode:
    """A planner's answer: the script and what its parts cost.

    Attributes:
        script: the planned episode.
        ik_seconds: s spent in inverse kinematics.
        planning_seconds: s spent in motion planning and time parameterisation.
    """

    script: EpisodeScript
    ik_seconds: float
    planning_seconds: float


class World(Protocol):
    """A world that executes a planned episode (MuJoCo, or Bullet with randomised physics)."""

    name: str

    def execute(
        self, script: EpisodeScript, physics: WorldPhysics, rng: np.random.Generator
    ) -> ExecutionTrace:
        """Run ``script`` from its start to rest and report what happened.

        Args:
            script: the planned episode.
            physics: how this world differs from the data's.
            rng: draws of the tracking error (the only randomness a world uses).

        Returns:
            The trace.
        """
        ...

    def close(self) -> None:
        """Free the engine's resources."""
        ...
