"""Images of the deployment cell: the Panda, the pick table, the support and the object.

A :class:`CellRenderer` is the project's renderer (:class:`~placeit.engine.render.SceneRenderer`,
PyBullet's TinyRenderer) of a scenario with the cell added to its client: the Panda of
``pybullet_data/franka_panda/panda.urdf`` fixed at the cell's base pose
(:class:`~placeit.engine.deploy.arm.PandaModel`), the pick table's box and a floor at
:func:`~placeit.engine.deploy.cell.floor_height_world`. :meth:`CellRenderer.render`
draws the arm at a configuration (its fingers at an opening) and the object at a pose
in the support frame, as an episode's keyframes give them
(:class:`~placeit.engine.deploy.episode.EpisodeResults`). The cameras frame the whole
cell: the arm's base, the pick table and the support.

The keyframes hold the arm's seven joints, not the fingers:
:func:`keyframe_fingers` gives the opening the episode commanded at each instant (the
grasp's finger width while the gripper is closed, the pre-grasp opening otherwise).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from placeit.engine.body import rotate
from placeit.engine.bullet import pybullet
from placeit.engine.deploy.arm import HOME, PandaModel
from placeit.engine.deploy.cell import cell_layout, floor_height_world, pick_table_spec
from placeit.engine.deploy.contracts import KEYFRAMES, CellLayout, open_width_for
from placeit.engine.deploy.episode import pose_in_frame
from placeit.engine.records import Closing
from placeit.engine.render import Camera, Render, SceneRenderer, project_points, scene_renderer
from placeit.engine.scene import ResolvedScenario

__all__ = [
    "ARM_RGBA",
    "CLOSED_AT",
    "PICK_TABLE_RGBA",
    "CellRenderer",
    "fit_camera",
    "keyframe_fingers",
]

#: The arm's colour (a blue-grey: the URDF's white is lost on a light background).
ARM_RGBA = (0.62, 0.68, 0.78, 1.0)
#: The hand's and fingers' colour (darker, so the gripper shows against the object).
HAND_RGBA = (0.30, 0.33, 0.40, 1.0)
#: The pick table's colour (greyer than the support's, so the two tables differ).
PICK_TABLE_RGBA = (0.62, 0.60, 0.56, 1.0)
#: The floor's colour.
FLOOR_RGBA = (0.86, 0.86, 0.84, 1.0)
#: The :data:`~placeit.engine.deploy.contracts.KEYFRAMES` at which the gripper is closed
#: on the object (the grasp segment closes it, the release segment opens it).
CLOSED_AT: tuple[str, ...] = ("grasp", "lift", "move", "place")
#: The default camera direction, degrees (around world z from +x; above horizontal).
AZIMUTH_DEG, ELEVATION_DEG = -100.0, 40.0
#: m, how far the Panda's links reach from its base in any configuration (0.855 m reach
#: plus the hand and the links' girth), for the scene's extent.
_ARM_EXTENT = 1.3
#: m, half side of the floor drawn around the cell.
_FLOOR_HALF_SIDE = 1.1


def _corners(box: np.ndarray) -> np.ndarray:
    """(8, 3) corners of a (2, 3) box."""
    lo, hi = np.asarray(box, dtype=np.float64)
    return np.array(
        [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    )


def fit_camera(
    points: np.ndarray,
    *,
    azimuth_deg: float,
    elevation_deg: float,
    width: int,
    height: int,
    fill: float = 0.94,
    fov_deg: float = 30.0,
    far: float = 10.0,
) -> Camera:
    """A camera from a direction whose image the points fill, centred.

    Starts from :meth:`~placeit.engine.render.Camera.framing` of the points' box, then
    (a few times) moves the look-at point so that the points' projection is centred and
    the distance so that it spans ``fill`` of the image's width or height.

    Args:
        points: (n, 3) world points, m.
        azimuth_deg: direction of the camera around world z, from +x.
        elevation_deg: its height above the points' horizontal plane.
        width: px.
        height: px.
        fill: the share of the image the points' projection spans (0–1).
        fov_deg: vertical field of view.
        far: far clipping distance, m (at least).

    Raises:
        ValueError: no point, or a point that is not finite.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if not len(pts) or not np.all(np.isfinite(pts)):
        raise ValueError("a camera needs at least one point, all finite, to frame")
    box = np.stack([pts.min(axis=0), pts.max(axis=0)])
    cam = Camera.framing(
        box, azimuth_deg=azimuth_deg, elevation_deg=elevation_deg, fov_deg=fov_deg,
        width=width, height=height, far=far,
    )  # fmt: skip
    for _ in range(4):
        px, depth = project_points(cam, pts)
        lo, hi = px.min(axis=0), px.max(axis=0)
        view = cam.view_matrix()
        right, up = view[0, :3], view[1, :3]
        # pixels per metre at the target's distance: shift the target by the offset
        focal = height / (2.0 * math.tan(math.radians(fov_deg) / 2.0))
        d = cam.distance
        offset = ((lo + hi) / 2.0 - np.array([width, height]) / 2.0) * d / focal
        target = np.asarray(cam.target) + right * offset[0] - up * offset[1]
        scale = max((hi[0] - lo[0]) / width, (hi[1] - lo[1]) / height) / fill
        direction = (np.asarray(cam.eye) - np.asarray(cam.target)) / d
        distance = d * scale
        cam = Camera(
            eye=tuple((target + distance * direction).tolist()),
            target=tuple(target.tolist()),
            up=cam.up,
            fov_deg=fov_deg,
            width=width,
            height=height,
            near=min(0.05, 0.5 * float(depth.min())),
            far=max(far, distance + 4.0 * float(np.linalg.norm(box[1] - box[0]))),
        )
    return cam


def keyframe_fingers(finger_width: float) -> np.ndarray:
    """Each finger's joint position at the keyframes, as the episode commanded them.

    Args:
        finger_width: m, the grasp's finger width (the opening between the pads when
            they hold the object).

    Returns:
        (K,) m per finger (half the opening): ``finger_width`` / 2 at :data:`CLOSED_AT`,
        half the pre-grasp opening (:func:`~placeit.engine.deploy.contracts.open_width_for`)
        at the other instants.
    """
    closed = float(finger_width) / 2.0
    opened = open_width_for(float(finger_width)) / 2.0
    return np.array([closed if name in CLOSED_AT else opened for name in KEYFRAMES])


class CellRenderer(Closing):
    """The scenario's renderer with the cell: the Panda, the pick table and a floor.

    Args:
        scenario: the resolved scenario (its support and object, drawn as
            :func:`~placeit.engine.render.scene_renderer` draws them).
        layout: the cell (default: :func:`~placeit.engine.deploy.cell.cell_layout`).
        scene: a renderer of ``scenario`` to add the cell to (default: a new one); it
            is closed with this object.

    Attributes:
        scene: the renderer (its client holds the cell's bodies).
        layout: the cell.
        arm: the Panda in the renderer's client.
    """

    def __init__(
        self,
        scenario: ResolvedScenario,
        layout: CellLayout | None = None,
        *,
        scene: SceneRenderer | None = None,
    ) -> None:
        self.layout = layout if layout is not None else cell_layout(scenario)
        self.scene = scene if scene is not None else scene_renderer(scenario)
        try:
            self._build()
        except Exception:
            self.scene.close()
            raise

    def _build(self) -> None:
        c, layout = self.scene.client, self.layout
        self.arm = PandaModel(c, layout.base_position, layout.base_quat)
        hand = {self.arm.hand_link, *self.arm.finger_joints.tolist()}
        for link in range(-1, pybullet.getNumJoints(self.arm.body, physicsClientId=c)):
            rgba = HAND_RGBA if link in hand else ARM_RGBA
            pybullet.changeVisualShape(self.arm.body, link, rgbaColor=list(rgba), physicsClientId=c)
        reach = float(np.linalg.norm(layout.base_position)) + _ARM_EXTENT
        self.scene.add_bodies([self.arm.body], reach)
        spec = pick_table_spec()
        r_table = Rotation.from_quat(layout.pick_table_quat)
        centre = layout.pick_table_position + rotate(r_table, spec.box_center)[0]
        self.pick_table = self.scene.add_box(
            spec.half_extents, centre, layout.pick_table_quat, PICK_TABLE_RGBA
        )
        #: (8, 3) m, the pick table box's corners in the world.
        self.pick_table_corners = centre + r_table.apply(
            _corners(np.stack([-spec.half_extents, spec.half_extents]))
        )
        floor_z = floor_height_world(layout)
        mid = (layout.base_position + layout.support_position + layout.pick_table_position) / 3.0
        self.floor = self.scene.add_box(
            (_FLOOR_HALF_SIDE, _FLOOR_HALF_SIDE, 0.002),
            (float(mid[0]), float(mid[1]), floor_z - 0.002),
            rgba=FLOOR_RGBA,
        )
        self.set_arm(HOME, open_width_for(0.0) / 2.0)

    # -- poses ------------------------------------------------------------------------

    def set_arm(self, q: Sequence[float], finger: float) -> None:
        """Pose the arm: (7,) ``q`` rad, each finger at ``finger`` m (0–0.04)."""
        self.arm.set_configuration(np.asarray(q, dtype=np.float64), float(finger))

    def pick_in_support(
        self, position: Sequence[float], quat: Sequence[float]
    ) -> tuple[np.ndarray, np.ndarray]:
        """A pose in the pick table's frame (a pick pose) in the support frame.

        Args:
            position: (3,) m, in the pick table's frame.
            quat: (4,) x, y, z, w.

        Returns:
            (3,) m and (4,) x, y, z, w (w ≥ 0) in the support frame.
        """
        layout = self.layout
        r_table = Rotation.from_quat(layout.pick_table_quat)
        world_p = layout.pick_table_position + r_table.apply(np.asarray(position, dtype=float))
        world_q = (r_table * Rotation.from_quat(np.asarray(quat, dtype=float))).as_quat()
        return pose_in_frame(world_p, world_q, layout.support_position, layout.support_quat)

    # -- images -----------------------------------------------------------------------

    def cell_points(self, configurations: Sequence[np.ndarray] = ()) -> np.ndarray:
        """(n, 3) m, world points of the cell: the support's box, the pick table, the arm.

        Args:
            configurations: (7,) rad arm configurations whose links' boxes are included
                (the arm at :data:`~placeit.engine.deploy.arm.HOME` always is; a
                configuration with a NaN is skipped).
        """
        c = self.scene.client
        points = [self.pick_table_corners, self.layout.base_position[None]]
        boxes = self.scene.world_bounds()
        if "support" in boxes:
            points.append(_corners(boxes["support"]))
        current = self.arm.configuration()
        for q in (HOME, *configurations):
            if not np.all(np.isfinite(q)):
                continue
            self.arm.set_configuration(q)
            for link in range(-1, pybullet.getNumJoints(self.arm.body, physicsClientId=c)):
                lo, hi = pybullet.getAABB(self.arm.body, link, physicsClientId=c)
                points.append(_corners(np.array([lo, hi])))
        self.arm.set_configuration(current)
        return np.concatenate(points)

    def camera(
        self,
        *,
        width: int = 200,
        height: int = 200,
        configurations: Sequence[np.ndarray] = (),
        azimuth_deg: float = AZIMUTH_DEG,
        elevation_deg: float = ELEVATION_DEG,
        fill: float = 0.94,
    ) -> Camera:
        """A camera that frames the cell (:meth:`cell_points`) tightly.

        The default direction looks from the pick table's side: the pick table in
        front, the support behind it on the right, the arm on the left.

        Args:
            width: px.
            height: px.
            configurations: arm configurations to keep in view (rad, (7,) each).
            azimuth_deg: direction of the camera around world z, from +x.
            elevation_deg: its height above the cell's horizontal plane.
            fill: the share of the image's width or height (whichever binds) the cell
                spans, centred.
        """
        return fit_camera(
            self.cell_points(configurations),
            azimuth_deg=azimuth_deg,
            elevation_deg=elevation_deg,
            width=width,
            height=height,
            fill=fill,
            far=self.scene.light_distance + 2.0 * self.scene.scene_radius,
        )

    def render(
        self,
        camera: Camera,
        q: Sequence[float],
        finger: float,
        object_position: Sequence[float],
        object_quat: Sequence[float],
    ) -> Render:
        """The cell with the arm at ``q`` and the object at a pose in the support frame.

        Args:
            camera: the camera.
            q: (7,) rad.
            finger: m, each finger's joint position.
            object_position: (3,) m, the object mesh frame in the support frame.
            object_quat: (4,) x, y, z, w.
        """
        self.set_arm(q, finger)
        return self.scene.render(camera, object_position, object_quat)

    def close(self) -> None:
        """Release the renderer's client (idempotent)."""
        self.scene.close()
