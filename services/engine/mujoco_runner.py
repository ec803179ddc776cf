"""Stepping many MuJoCo simulations of a scene at once, between Python checks.

Every batch runs in native code across threads on a ``mujoco.batch.Batch``: its rows
hold the whole integration state (warm start included), and :meth:`MujocoRunner.run`
advances the simulations still running by one chunk of steps between the checks of
the early exits (a :data:`CheckFn`). Results are the same bits for any split of a
batch, any order and any number of threads (each simulation's state is its own row;
MuJoCo documents the batch as bit-identical to a loop over one ``MjData`` per
simulation).

This module does not import PyBullet, directly or through another module.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np
from mujoco import batch as mj_batch
from scipy.spatial.transform import Rotation

from placeit.engine.labels import pose_variances
from placeit.engine.mujoco_scene import MujocoScene

logger = logging.getLogger(__name__)

__all__ = [
    "DEFAULT_BLOCK",
    "CheckFn",
    "MujocoRunner",
    "Runs",
    "angle_between",
    "finite_or",
    "route_warnings_to_logging",
]

#: Simulations per batch block: bounds the memory of recorded trajectories.
DEFAULT_BLOCK = 512


@dataclass
class Runs:
    """Recorded runs of m simulations (a block).

    Attributes:
        qpos: (m, steps, 7) the body's pose after each step.
        touching: (m, steps) bool, a contact with the support within the touch
            distance at each step (found at the start of the step, as Bullet's
            contact points after it).
        qvel: (m, 6) velocity after the last recorded step.
        done: (m,) steps simulated (where the run stopped).
        error: (m,) bool, MuJoCo raised or warned.
    """

    qpos: np.ndarray
    touching: np.ndarray
    qvel: np.ndarray
    done: np.ndarray
    error: np.ndarray

    def window_variance(self, rows: np.ndarray, t: int, window: int) -> np.ndarray:
        """(len(rows),) σ of the body's poses over steps [t − window, t) of those runs.

        :func:`~placeit.engine.labels.pose_variances` (the same bits as one run at a
        time), for the early exits' at-rest tests between chunks.
        """
        tails = self.qpos[rows, t - window : t]
        return pose_variances(tails[..., :3], tails[..., 3:])


#: A check between chunks: (local ids of the running simulations, steps so far,
#: the runs) → (k,) bool, which of them stop now.
CheckFn = Callable[[np.ndarray, int, "Runs"], np.ndarray]


class MujocoRunner:
    """Steps many simulations of a scene on a ``mujoco.batch.Batch``.

    Args:
        scene: the MuJoCo scene.
        threads: threads of the batch (≥ 1; 1 runs on the calling thread).
        block: simulations per batch at most (memory: block × steps × 7 floats).
    """

    def __init__(self, scene: MujocoScene, *, threads: int = 1, block: int = DEFAULT_BLOCK) -> None:
        if threads < 1 or block < 1:
            raise ValueError(f"threads and block must be ≥ 1, got {threads} and {block}")
        self.scene = scene
        self.threads = threads
        self.block = block
        self.substeps = scene.settings.substeps
        self._batch = mj_batch.Batch(scene.model, block, threads)
        self._qpos = self._batch.bind("qpos")
        self._qvel = self._batch.bind("qvel")
        # Bound before any call: a derived field bound between calls reads zero.
        self._sensordata = self._batch.bind("sensordata")
        self._found = scene.contact_address

    def run(
        self,
        qpos: np.ndarray,
        qvel: np.ndarray,
        steps: int,
        *,
        check: CheckFn | None = None,
        first_check: int = 1,
        check_every: int = 10,
        record: bool = True,
    ) -> Runs:
        """Run simulations from states (m ≤ block), checking between chunks.

        Args:
            qpos: (m, 7) initial poses of the body.
            qvel: (m, 6) initial velocities.
            steps: steps (of ``SimParams.dt``) to simulate at most.
            check: decides which running simulations stop, after ``first_check``
                steps and then every ``check_every`` steps (None: run them all to the end).
            first_check: steps before the first check.
            check_every: steps between checks.
            record: keep every step's pose (else only the last one is kept).
        """
        m = len(qpos)
        if m > self.block:
            raise ValueError(f"{m} simulations exceed the block size {self.block}")
        kept = steps if record else 1
        runs = Runs(
            qpos=np.full((m, kept, 7), np.nan),
            touching=np.zeros((m, kept), dtype=bool),
            qvel=np.zeros((m, 6)),
            done=np.full(m, steps, dtype=np.int64),
            error=np.zeros(m, dtype=bool),
        )
        batch = self._batch
        ids = np.arange(m, dtype=np.int32)
        batch.reset(ids, stage=mujoco.mjtStage.mjSTAGE_NONE)
        self._qpos[:m] = qpos
        self._qvel[:m] = qvel
        warnings = batch.warning[:m, :, 1].sum(axis=1).copy()
        if check is None:
            ends = [steps]
        else:
            ends = [*range(min(first_check, steps), steps, check_every), steps]
        active = np.arange(m)
        t = 0
        for end in ends:
            if len(active) == 0:
                break
            chunk = (end - t) * self.substeps
            out = {
                "qpos": np.empty((len(active), chunk, 7)),
                "qvel": np.empty((len(active), chunk, 6)),
                "sensordata": np.empty((len(active), chunk, batch.model.nsensordata)),
            }
            try:
                batch.rollout(
                    chunk,
                    record=("qpos", "qvel", "sensordata"),
                    ids=active.astype(np.int32),
                    out=out,
                )
                failed = np.zeros(len(active), dtype=bool)
            except mj_batch.SimulationError as exc:
                failed = np.isin(active, exc.ids)
            failed |= batch.warning[active, :, 1].sum(axis=1) > warnings[active]
            for name in ("qpos", "qvel"):  # a failed call leaves its records unwritten
                out[name][failed] = np.nan
            s = self.substeps
            pose = out["qpos"][:, s - 1 :: s]
            touch = out["sensordata"][:, s - 1 :: s, self._found] > 0.0
            if record:
                runs.qpos[active, t:end] = pose
                runs.touching[active, t:end] = touch
            else:
                runs.qpos[active, 0] = pose[:, -1]
                runs.touching[active, 0] = touch[:, -1]
            runs.qvel[active] = out["qvel"][:, -1]
            if failed.any():
                bad = active[failed]
                runs.error[bad] = True
                runs.done[bad] = end
                active = active[~failed]
            t = end
            if check is not None and t < steps and len(active):
                stop = check(active, t, runs)
                runs.done[active[stop]] = t
                active = active[~stop]
        return runs

    def contacts(self, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Contacts of the object with the support at poses (m ≤ block, 7), none simulated.

        Returns:
            (m,) number of contacts within the touch distance, and (m,) the smallest
            signed distance among them, m (negative: penetration; 0 if none).
        """
        m = len(qpos)
        if m > self.block:
            raise ValueError(f"{m} poses exceed the block size {self.block}")
        ids = np.arange(m, dtype=np.int32)
        self._batch.reset(ids, stage=mujoco.mjtStage.mjSTAGE_NONE)
        self._qpos[:m] = qpos
        self._qvel[:m] = 0.0
        self._batch.forward(ids, stage=mujoco.mjtStage.mjSTAGE_VEL)
        sensor = self._sensordata[:m, self._found : self._found + 2]
        return sensor[:, 0].copy(), sensor[:, 1].copy()


def _log_mujoco_warning(message: str) -> None:
    logger.debug("mujoco: %s", message.strip(), extra={"action": "mujoco_warning"})


def route_warnings_to_logging() -> None:
    """Send MuJoCo's warnings to this logger instead of ``MUJOCO_LOG.TXT`` in the cwd.

    MuJoCo's warning handler is one per process; an unstable state is already reported
    per evaluation (status ``error``), so a warning is only worth a debug line.
    """
    if mujoco.get_mju_user_warning() is not _log_mujoco_warning:
        mujoco.set_mju_user_warning(_log_mujoco_warning)


def finite_or(qpos: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """``qpos`` (m, 7) with its non-finite rows replaced by ``fallback``'s (a diverged run)."""
    ok = np.all(np.isfinite(qpos), axis=1)
    return np.where(ok[:, None], qpos, fallback)


def angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(m,) rotation angle between orientations (m, 4) ``x, y, z, w``, rad."""
    return (Rotation.from_quat(a) * Rotation.from_quat(b).inv()).magnitude()
