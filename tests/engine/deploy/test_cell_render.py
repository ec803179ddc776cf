"""Images of the cell: the arm is drawn where its forward kinematics puts it, framed.

The Panda is added to the scenario's renderer (PyBullet's TinyRenderer) at the cell's
base pose; its hand, projected with the camera's own matrices, must land on arm pixels
and move with the configuration; the cell camera keeps the base, the pick table and
the support in view, filling the image.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
from scipy.ndimage import binary_dilation

from placeit.engine.deploy.arm import HOME
from placeit.engine.deploy.cell_render import CLOSED_AT, CellRenderer, fit_camera, keyframe_fingers
from placeit.engine.deploy.contracts import KEYFRAMES, open_width_for
from placeit.engine.render import OBJECT, OTHER, project_points
from placeit.engine.scenarios import builtin_scenario
from placeit.engine.scene import resolve_scenario

#: A configuration with the hand out over the pick table (joint 1 turned −75°).
REACH = HOME + np.array([-1.3, 0.4, 0.0, 0.5, 0.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def cell() -> Iterator[CellRenderer]:
    with CellRenderer(resolve_scenario(builtin_scenario("mug-on-table"))) as renderer:
        yield renderer


def _on_arm(cell: CellRenderer, q: np.ndarray, camera: object) -> tuple[float, np.ndarray]:
    """The share of the hand's projected pixels that show the arm, and the mask."""
    out = cell.render(camera, q, 0.03, [0.1, 0.1, 0.05], [0.0, 0.0, 0.0, 1.0])
    hand, _ = cell.arm.hand_pose(q)
    px, _ = project_points(camera, hand[None])
    col, row = np.floor(px[0]).astype(int)
    near = binary_dilation(out.mask == OTHER, iterations=2)
    return float(near[row, col]), out.mask


def test_the_arm_is_drawn_where_its_hand_is(cell: CellRenderer) -> None:
    camera = cell.camera(width=200, height=200, configurations=[REACH])
    at_home, mask_home = _on_arm(cell, HOME, camera)
    reaching, mask_reach = _on_arm(cell, REACH, camera)
    assert at_home == 1.0 and reaching == 1.0
    assert (mask_home == OTHER).sum() > 500 and (mask_home == OBJECT).sum() > 10
    # moving the arm changes what is drawn (the mask is the arm's, not a fixed picture)
    assert np.mean((mask_home == OTHER) != (mask_reach == OTHER)) > 0.01


def test_the_cell_camera_frames_the_cell(cell: CellRenderer) -> None:
    for width, height in ((200, 200), (320, 180)):
        camera = cell.camera(width=width, height=height, configurations=[REACH])
        points = cell.cell_points([REACH])
        px, depth = project_points(camera, points)
        assert np.all(depth > camera.near)
        lo, hi = px.min(axis=0), px.max(axis=0)
        assert lo[0] >= 0 and lo[1] >= 0 and hi[0] <= width and hi[1] <= height
        # tight: the points span most of the binding side, centred
        span = max((hi[0] - lo[0]) / width, (hi[1] - lo[1]) / height)
        assert span == pytest.approx(0.94, abs=0.03)
        np.testing.assert_allclose((lo + hi) / 2.0, [width / 2.0, height / 2.0], atol=0.05 * width)
    # the pick table and the support are among the framed points
    assert any(np.allclose(p, cell.pick_table_corners[0]) for p in points)
    with pytest.raises(ValueError, match="at least one point"):
        fit_camera(np.zeros((0, 3)), azimuth_deg=0.0, elevation_deg=30.0, width=10, height=10)


def test_fingers_follow_the_gripper_commands() -> None:
    fingers = keyframe_fingers(0.03)
    assert fingers.shape == (len(KEYFRAMES),)
    for name, value in zip(KEYFRAMES, fingers, strict=True):
        expected = 0.015 if name in CLOSED_AT else open_width_for(0.03) / 2.0
        assert value == pytest.approx(expected)
