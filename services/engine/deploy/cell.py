"""The deployment cell: where the Panda's base and the pick table stand (docs/design.md §10).

Everything is given in the *support frame* (the scenario's support mesh frame, z up)
and carried into the world by the scenario's ``support.pose``:

- The arm base (``panda_link0``) at ``BASE_IN_SUPPORT`` = (−0.45, 0, 0) m, yaw 0: it
  faces +x, towards the support's origin 0.45 m away, its mounting plane at the
  support frame's z = 0 (the top of the built-in 0.6 m table; the bottom of the other
  built-in supports). The built-in table's edge is at x = −0.3 m, so the base stands
  0.15 m clear of it.
- The pick table: a 0.6 × 0.6 × 0.04 m box (the built-in ``table`` support, top at
  z = 0 of its own frame) centred at ``PICK_TABLE_IN_SUPPORT`` = (−0.45, −0.62, 0) m,
  yaw 0, beside the support: its centre is 0.62 m from the base (to its right), its
  nearest edge 0.32 m, and it stays 2 cm clear of the built-in table (y = −0.3 m).
- A floor (a static plane) at z = ``FLOOR_HEIGHT`` = −0.04 m of the support frame, the
  tables' underside: the arm never goes below the tables' level.

With these, the targets of the seven Table I scenarios and the pick table's centre
area (:data:`PICK_AREA_HALF_SIDE`) are within the Panda's 0.855 m reach with the hand
pointing down. Measured with top-down hand poses (yaw 0 and 90°), the TCP 3–20 cm above
the support's top: every point over the small supports (hole block, mug, plate,
screwdriver rack, mug tree) is reachable; over the whole 0.6 m table 80–92 % are (its
far corners, 0.8 m away, are not). Horizontal approaches from the base's side reach
less at height (4–100 % by support and height).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from placeit.engine.body import canonical_quat
from placeit.engine.deploy.contracts import CellLayout
from placeit.engine.procedural import table
from placeit.engine.scene import ResolvedScenario
from placeit.schemas.scenario import Friction, Pose

__all__ = [
    "BASE_IN_SUPPORT",
    "FLOOR_HEIGHT",
    "PICK_AREA_HALF_SIDE",
    "PICK_TABLE_IN_SUPPORT",
    "PickTableSpec",
    "cell_layout",
    "cell_layout_for_pose",
    "floor_height_world",
    "pick_table_spec",
]

#: The arm base (``panda_link0``) in the support frame: position m, yaw 0 (faces +x).
BASE_IN_SUPPORT = np.array([-0.45, 0.0, 0.0])
#: The pick table's frame (centre of its top surface) in the support frame, m, yaw 0.
PICK_TABLE_IN_SUPPORT = np.array([-0.45, -0.62, 0.0])
#: The floor plane's height in the support frame, m (the tables' underside).
FLOOR_HEIGHT = -0.04
#: m, half side of the pick area: the square of the pick table's top, centred on it,
#: where an episode's pick pose should lie. Top-down hand poses (any yaw) with the TCP
#: 2–10 cm above every point of it are reachable (checked at 75 points, 3 yaws); the
#: table's corners, 0.85 m from the base, are not all.
PICK_AREA_HALF_SIDE = 0.15


@dataclass(frozen=True)
class PickTableSpec:
    """The pick table, for any engine to build.

    Attributes:
        half_extents: (3,) m, half sizes of the box (0.3, 0.3, 0.02).
        box_center: (3,) m, the box's centre in the pick-table frame (its top surface is
            the frame's z = 0, so the centre is at z = −0.02).
        friction: its friction (the built-in table's: lateral 1.0, spinning 0.01,
            rolling 0.001).
    """

    half_extents: np.ndarray
    box_center: np.ndarray
    friction: Friction

    def mesh(self) -> trimesh.Trimesh:
        """The box as a mesh in the pick-table frame (the built-in ``table``)."""
        size = 2.0 * self.half_extents
        return table(size_x=float(size[0]), size_y=float(size[1]), thickness=float(size[2])).mesh


def pick_table_spec() -> PickTableSpec:
    """The pick table: the built-in 0.6 m square, 0.04 m thick table top."""
    return PickTableSpec(
        half_extents=np.array([0.3, 0.3, 0.02]),
        box_center=np.array([0.0, 0.0, -0.02]),
        friction=Friction(),
    )


def cell_layout_for_pose(support_pose: Pose) -> CellLayout:
    """The cell around a support frame at ``support_pose`` in the world.

    Args:
        support_pose: the support frame's pose in the world.

    Returns:
        The base, pick-table and support poses in the world.
    """
    p_sup = np.asarray(support_pose.position, dtype=np.float64)
    r_sup = Rotation.from_quat(np.asarray(support_pose.quaternion, dtype=np.float64))
    q_sup = canonical_quat(r_sup.as_quat())
    return CellLayout(
        base_position=p_sup + r_sup.apply(BASE_IN_SUPPORT),
        base_quat=q_sup.copy(),
        pick_table_position=p_sup + r_sup.apply(PICK_TABLE_IN_SUPPORT),
        pick_table_quat=q_sup.copy(),
        support_position=p_sup,
        support_quat=q_sup,
    )


def cell_layout(scenario: ResolvedScenario) -> CellLayout:
    """The cell of a resolved scenario (its support's pose in the world).

    Args:
        scenario: the resolved scenario.

    Returns:
        The base, pick-table and support poses in the world.
    """
    return cell_layout_for_pose(scenario.spec.support.pose)


def floor_height_world(layout: CellLayout) -> float:
    """The floor plane's height in the world, m (the support frame's z = −0.04 lifted).

    The floor is horizontal; with a tilted support frame its height is that of the
    support origin plus ``FLOOR_HEIGHT`` (a support is expected upright in a cell).
    """
    return float(layout.support_position[2] + FLOOR_HEIGHT)
