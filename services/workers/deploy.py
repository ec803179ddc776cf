"""The deploy stage's plain data: what the backends are asked, and the engine side.

Like the QDGP stages (:mod:`placeit.workers.qdgp`), the deploy stage sends its work to
the job's evaluation backend — in this process, a process pool, or the Ray evaluator
actors — as plain, picklable values:

* :class:`DeployTask` — what every episode depends on besides its own row (the
  deployment options), sent whole with every chunk;
* :class:`EpisodeInputs` — the episodes' rows: world, target, grasp, pick pose, seed;
* the answer is an :class:`~placeit.engine.deploy.episode.EpisodeResults`, one row per
  episode.

:class:`DeployBench` is the engine side every backend holds: the planning scene, the
arm model and one world of each kind, built on first use and kept for the next chunk.
An episode is a pure function of its row (its seed gives its world's draws and the
planner's), so any split of the rows gives the same results.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from placeit.engine.body import canonical_quat
from placeit.engine.deploy.contracts import (
    OPEN_MARGIN,
    EpisodeTolerances,
    PickPlace,
    PlannedEpisode,
    World,
    WorldPhysics,
    open_width_for,
)
from placeit.engine.deploy.episode import EpisodePlanner, EpisodeResults, run_episode
from placeit.engine.records import RowRecords
from placeit.engine.scene import ResolvedScenario
from placeit.schemas.deploy import DEPLOY_WORLDS, DeployOptions, DeployWorld
from placeit.workers.bench import Bench, writable

__all__ = ["OPEN_MARGIN", "DeployBench", "DeployTask", "EpisodeInputs"]


@dataclass(frozen=True)
class DeployTask:
    """What every episode depends on besides its row.

    Attributes:
        options: the deployment options (planning timeout, success tolerances).
    """

    options: DeployOptions

    def tolerances(self) -> EpisodeTolerances:
        """The success test."""
        return EpisodeTolerances(
            position=self.options.position_tolerance,
            rotation=math.radians(self.options.rotation_tolerance_deg),
        )


@dataclass(frozen=True)
class EpisodeInputs(RowRecords):
    """Episodes to run, one row each (n of them).

    Attributes:
        world: (n,) int64 index of each episode's world in :data:`DEPLOY_WORLDS`.
        target_position: (n, 3) m, the target placements in the support frame.
        target_quat: (n, 4) xyzw.
        alternatives: (n,) int64 the real (grasp, pick pose) alternatives of each (the
            first ``alternatives[i]`` of its K, tried in order).
        grasp_position: (n, K, 3) m, the hand frame in the object mesh frame.
        grasp_quat: (n, K, 4) xyzw.
        finger_width: (n, K) m, the grasps' openings.
        pick_position: (n, K, 3) m, the pick poses in the pick table's frame.
        pick_quat: (n, K, 4) xyzw.
        seed: (n,) int64 the episodes' seeds.
    """

    world: np.ndarray
    target_position: np.ndarray
    target_quat: np.ndarray
    alternatives: np.ndarray
    grasp_position: np.ndarray
    grasp_quat: np.ndarray
    finger_width: np.ndarray
    pick_position: np.ndarray
    pick_quat: np.ndarray
    seed: np.ndarray

    @staticmethod
    def world_index(name: DeployWorld) -> int:
        """The index of a world's name in :data:`DEPLOY_WORLDS`."""
        return DEPLOY_WORLDS.index(name)


def _compose(
    frame_position: np.ndarray, frame_quat: np.ndarray, position: np.ndarray, quat: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """A pose given in a frame, expressed in the frame's parent: (3,) m, (4,) xyzw."""
    rot = Rotation.from_quat(frame_quat)
    pos = np.asarray(frame_position, dtype=np.float64) + rot.apply(position)
    return pos, canonical_quat((rot * Rotation.from_quat(quat)).as_quat())


class DeployBench(Bench):
    """The deployment's engine objects of one backend (see `Bench`)."""

    def __init__(self, resolved: ResolvedScenario) -> None:
        super().__init__(resolved)
        self._planner: EpisodePlanner | None = None
        self._worlds: dict[str, World] = {}

    def _planner_parts(self) -> EpisodePlanner:
        if self._planner is None:
            self._planner = EpisodePlanner(self.resolved)
        return self._planner

    def _world(self, name: DeployWorld) -> World:
        if name not in self._worlds:
            layout = self._planner_parts().layout
            if name == "mujoco":
                from placeit.engine.deploy.mujoco_world import MujocoWorld

                self._worlds[name] = MujocoWorld(self.resolved, layout)
            else:
                from placeit.engine.deploy.bullet_world import BulletWorld

                self._worlds[name] = BulletWorld(self.resolved, layout)
        return self._worlds[name]

    def _physics(self, name: DeployWorld, rng: np.random.Generator) -> WorldPhysics:
        if name == "bullet-dr":
            from placeit.engine.deploy.bullet_world import draw_world_physics

            return draw_world_physics(rng)
        return WorldPhysics()

    def _alternative(
        self,
        episodes: EpisodeInputs,
        i: int,
        k: int,
        target_pos: np.ndarray,
        target_quat: np.ndarray,
        task: DeployTask,
        plan_seed: np.random.SeedSequence,
    ) -> Callable[[], PlannedEpisode]:
        """The planner of alternative ``k`` of episode ``i`` (each draws its own IK seeds)."""
        planner = self._planner_parts()
        layout = planner.layout
        pick_pos, pick_quat = _compose(
            layout.pick_table_position,
            layout.pick_table_quat,
            writable(episodes.pick_position[i, k]),
            writable(episodes.pick_quat[i, k]),
        )
        pair = PickPlace(
            pick_position=pick_pos,
            pick_quat=pick_quat,
            target_position=target_pos,
            target_quat=target_quat,
            grasp_position=writable(episodes.grasp_position[i, k]),
            grasp_quat=writable(episodes.grasp_quat[i, k]),
            open_width=open_width_for(float(episodes.finger_width[i, k])),
        )
        seed = int(episodes.seed[i])
        # Alternative 0 keeps the episode's plan seed; alternative k > 0 its child k.
        rng_seed = (
            plan_seed
            if k == 0
            else np.random.SeedSequence(plan_seed.entropy, spawn_key=(*plan_seed.spawn_key, k))
        )

        def plan() -> PlannedEpisode:
            return planner.plan(
                pair,
                rng=np.random.default_rng(rng_seed),
                seed=seed,
                timeout=task.options.planning_timeout,
            )

        return plan

    def deploy_episodes(self, task: DeployTask, episodes: EpisodeInputs) -> EpisodeResults:
        """Run episodes (n rows): plan, execute in its world and classify each.

        An episode is planned with its first (grasp, pick pose) alternative that is
        reachable and planned (:func:`~placeit.engine.deploy.episode.run_episode`).
        """
        planner = self._planner_parts()
        layout = planner.layout
        parts = []
        for i in range(len(episodes)):
            name = DEPLOY_WORLDS[int(episodes.world[i])]
            seed = int(episodes.seed[i])
            physics_seed, plan_seed, world_seed = np.random.SeedSequence(seed).spawn(3)
            physics = self._physics(name, np.random.default_rng(physics_seed))
            target_pos, target_quat = _compose(
                layout.support_position,
                layout.support_quat,
                writable(episodes.target_position[i]),
                writable(episodes.target_quat[i]),
            )
            plans = [
                self._alternative(episodes, i, k, target_pos, target_quat, task, plan_seed)
                for k in range(int(episodes.alternatives[i]))
            ]
            parts.append(
                run_episode(
                    plans,
                    self._world(name),
                    physics,
                    np.random.default_rng(world_seed),
                    support_position=layout.support_position,
                    support_quat=layout.support_quat,
                    tolerances=task.tolerances(),
                    planning_failures=planner.failures,
                )
            )
        return EpisodeResults.concatenate(parts) if parts else EpisodeResults.empty()

    def close(self) -> None:
        """Release the worlds and the planning scene (idempotent)."""
        for world in self._worlds.values():
            world.close()
        self._worlds.clear()
        if self._planner is not None:
            self._planner.close()
            self._planner = None
