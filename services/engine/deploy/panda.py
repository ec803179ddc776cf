"""The Franka Panda's names and URDF that the Bullet and the MuJoCo sides share.

The URDF is ``pybullet_data/franka_panda/panda.urdf``: :mod:`placeit.engine.deploy.arm`
loads it in Bullet, :mod:`placeit.engine.deploy.mujoco_arm` compiles it with MuJoCo
(docs/design.md §10). This module imports no PyBullet code (``pybullet_data`` holds
files only), so the MuJoCo world can use it.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["ARM_JOINTS", "FINGER_JOINTS", "panda_urdf_path"]

#: The arm's 7 revolute joints, base to flange (the URDF's names).
ARM_JOINTS: tuple[str, ...] = tuple(f"panda_joint{i}" for i in range(1, 8))
#: The two prismatic finger joints (left opens along the hand's +y, right along −y).
FINGER_JOINTS: tuple[str, str] = ("panda_finger_joint1", "panda_finger_joint2")


def panda_urdf_path() -> Path:
    """``pybullet_data/franka_panda/panda.urdf``.

    Raises:
        FileNotFoundError: pybullet_data has no Panda.
    """
    import pybullet_data  # data only: the package holds files, no PyBullet code runs

    path = Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"
    if not path.is_file():
        raise FileNotFoundError(f"the Panda's URDF is missing: {path}")
    return path
