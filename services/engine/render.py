"""Headless images of placements with PyBullet's TinyRenderer (no display, no OpenGL).

A :class:`SceneRenderer` owns one PyBullet DIRECT client holding visual-only bodies:
the support at its pose in the world and the object, moved to each placement. The
camera is explicit (:class:`Camera`: a look-at view matrix and a perspective
projection), and :func:`project_points` maps world points to pixels with exactly the
matrices handed to ``getCameraImage``, so a placement's pixels can be predicted.

Frames (docs/design.md §3): a placement is the object mesh frame in the support frame; the
support frame's pose in the world is ``scenario.support.pose``; gravity is world −z,
so cameras use world +z as their up.

Per-vertex scalars (a contact heatmap) are drawn by giving each vertex the texture
coordinate (value, ½) into a one-row colour-map texture: TinyRenderer interpolates
texture coordinates across triangles, which it does not do for vertex colours.

Example:
    >>> with scene_renderer(resolved) as r:
    ...     cam = r.placement_camera(pos, quat)
    ...     image = r.render(cam, pos, quat).rgb      # (H, W, 3) uint8
"""

from __future__ import annotations

import io
import logging
import math
import struct
import tempfile
import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import trimesh
from PIL.Image import Image as PILImage
from PIL.Image import Resampling as PILResampling
from scipy.spatial.transform import Rotation

from placeit.engine.bullet import connect_direct, pybullet
from placeit.engine.meshes import MESH_FILE_TYPES
from placeit.engine.scene import ResolvedScenario
from placeit.engine.textures import TextureError, TextureHeader, check_textures
from placeit.schemas.scenario import MeshRef

logger = logging.getLogger(__name__)

#: Segmentation labels of :attr:`Render.mask` (``OTHER``: a body added with
#: :meth:`SceneRenderer.add_bodies`, e.g. an arm).
BACKGROUND, OBJECT, SUPPORT, OTHER = 0, 1, 2, 3

OBJECT_RGBA = (0.80, 0.32, 0.25, 1.0)
SUPPORT_RGBA = (0.72, 0.62, 0.50, 1.0)

Framing = Literal["auto", "support", "object"]

RENDER_TEXTURE_SIDE = 1024
"""Largest texture side handed to TinyRenderer (px); renders are a few hundred px wide."""


# --------------------------------------------------------------------------------------
# Meshes to draw
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class VisualMesh:
    """A mesh to draw, in its own frame (m).

    Attributes:
        vertices: (V, 3).
        faces: (F, 3) vertex indices.
        normals: (V, 3) unit vertex normals.
        uvs: (V, 2) texture coordinates, or None without a texture.
        texture: (H, W, 3) uint8 image, or None.
        rgba: colour when there is no texture (multiplies the texture otherwise).
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    uvs: np.ndarray | None = None
    texture: np.ndarray | None = None
    rgba: tuple[float, float, float, float] = OBJECT_RGBA

    @classmethod
    def from_trimesh(
        cls, mesh: trimesh.Trimesh, rgba: tuple[float, float, float, float] = OBJECT_RGBA
    ) -> VisualMesh:
        """A trimesh with its texture when it has one (else flat ``rgba``, sharp edges kept).

        A texture over :data:`placeit.engine.textures.MAX_TEXTURE_PIXELS` is not drawn.
        """
        visual = getattr(mesh, "visual", None)
        uv = getattr(visual, "uv", None)
        image = _material_image(getattr(visual, "material", None))
        texture = _texture_rgb(image, "the mesh's texture") if image is not None else None
        if texture is not None and uv is not None and len(uv) == len(mesh.vertices):
            return cls.textured(mesh, np.asarray(uv, dtype=np.float64), texture)
        return cls.flat(mesh, rgba)

    @classmethod
    def textured(cls, mesh: trimesh.Trimesh, uv: np.ndarray, texture: np.ndarray) -> VisualMesh:
        """A mesh drawn with a texture.

        Args:
            mesh: the geometry (its own frame, m).
            uv: (V, 2) texture coordinates of its vertices.
            texture: (H, W, 3) uint8.
        """
        return cls(
            vertices=np.asarray(mesh.vertices, dtype=np.float64),
            faces=np.asarray(mesh.faces, dtype=np.int64),
            normals=np.asarray(mesh.vertex_normals, dtype=np.float64),
            uvs=uv,
            texture=texture,
            rgba=(1.0, 1.0, 1.0, 1.0),
        )

    @classmethod
    def flat(
        cls, mesh: trimesh.Trimesh, rgba: tuple[float, float, float, float] = OBJECT_RGBA
    ) -> VisualMesh:
        """A mesh drawn in one colour, smooth-shaded with its sharp edges kept."""
        shaded = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False).smooth_shaded
        return cls(
            vertices=np.asarray(shaded.vertices, dtype=np.float64),
            faces=np.asarray(shaded.faces, dtype=np.int64),
            normals=np.asarray(shaded.vertex_normals, dtype=np.float64),
            rgba=rgba,
        )

    @classmethod
    def with_scalars(
        cls, vertices: np.ndarray, faces: np.ndarray, values: np.ndarray, lut: np.ndarray
    ) -> VisualMesh:
        """A mesh coloured by per-vertex values in [0, 1] through a colour map.

        Args:
            vertices: (V, 3), m.
            faces: (F, 3).
            values: (V,) in [0, 1] (clipped).
            lut: (K, 3) uint8 colours from value 0 to 1.
        """
        mesh = trimesh.Trimesh(vertices, faces, process=False)
        k = len(lut)
        u = (0.5 + np.clip(np.nan_to_num(values), 0.0, 1.0) * (k - 1)) / k
        texture = np.repeat(np.asarray(lut, dtype=np.uint8)[None, :, :3], 4, axis=0)
        return cls(
            vertices=np.asarray(vertices, dtype=np.float64),
            faces=np.asarray(faces, dtype=np.int64),
            normals=np.asarray(mesh.vertex_normals, dtype=np.float64),
            uvs=np.column_stack([u, np.full(len(u), 0.5)]),
            texture=texture,
            rgba=(1.0, 1.0, 1.0, 1.0),
        )


def _material_image(material: object) -> PILImage | None:
    """The colour image of a trimesh material (PBR base colour or simple image), if any."""
    if material is None:
        return None
    image = getattr(material, "baseColorTexture", None)
    if image is None:
        image = getattr(material, "image", None)
    return image if isinstance(image, PILImage) else None


def _texture_rgb(image: PILImage, name: str) -> np.ndarray | None:
    """A texture as (H, W, 3) uint8 at most :data:`RENDER_TEXTURE_SIDE` px a side.

    The image's size is checked first: an image read from a file is still undecoded
    here (PIL opens lazily), and one over the texture limits, or in a format other than
    PNG or JPEG, is never decoded (None: the mesh is drawn in flat colour).
    """
    header = TextureHeader(
        name=name,
        format=image.format or "PNG",  # an in-memory image: nothing left to decode
        width=int(image.width),
        height=int(image.height),
    )
    try:
        check_textures([header])
        rgb = image.convert("RGB")
    except (TextureError, OSError, ValueError) as exc:  # a limit, or corrupt image data
        logger.warning(
            "texture not drawn: %s",
            exc,
            extra={"action": "render_texture_skipped", "texture": name},
        )
        return None
    if max(rgb.size) > RENDER_TEXTURE_SIDE:
        factor = RENDER_TEXTURE_SIDE / max(rgb.size)
        size = (max(1, round(rgb.width * factor)), max(1, round(rgb.height * factor)))
        rgb = rgb.resize(size, PILResampling.BOX)
    array = np.asarray(rgb, dtype=np.uint8)
    return array if array.ndim == 3 and array.size else None


@dataclass(frozen=True)
class _Textured:
    """One geometry of a mesh file with its colour image, still undecoded."""

    mesh: trimesh.Trimesh
    uv: np.ndarray
    image: PILImage


def _load_textured(path: Path, uploaded: bool) -> _Textured | None:
    """A mesh file's one textured geometry, or None when it has none (or several).

    The file is loaded as a scene: trimesh opens images lazily, whereas concatenating a
    scene's geometries (``force="mesh"``) decodes and merges every texture, however
    large. Only a scene of one textured geometry instance is drawn textured.

    Raises:
        Exception: whatever trimesh raises for a file it cannot read.
    """
    file_type = path.suffix.lower().lstrip(".")
    if uploaded:  # parsed without access to the file system
        scene = trimesh.load_scene(
            io.BytesIO(path.read_bytes()), file_type=file_type, resolver=None, process=False
        )
    else:
        scene = trimesh.load_scene(path, process=False)
    nodes = scene.graph.nodes_geometry
    if len(nodes) != 1:
        return None
    transform, name = scene.graph[nodes[0]]
    geometry = scene.geometry[name]
    if not isinstance(geometry, trimesh.Trimesh):
        return None
    uv = getattr(geometry.visual, "uv", None)
    image = _material_image(getattr(geometry.visual, "material", None))
    if image is None or uv is None or len(uv) != len(geometry.vertices):
        return None
    mesh = trimesh.Trimesh(
        trimesh.transform_points(geometry.vertices, transform), geometry.faces, process=False
    )
    return _Textured(mesh=mesh, uv=np.asarray(uv, dtype=np.float64), image=image)


def visual_mesh(
    ref: MeshRef,
    scale: float,
    fallback: trimesh.Trimesh,
    *,
    mesh_dir: Path | None = None,
    rgba: tuple[float, float, float, float] = OBJECT_RGBA,
) -> VisualMesh:
    """The visual mesh of a scenario body, with its texture where the file has one.

    Mesh files (and uploaded meshes) are read again with their materials; built-ins
    and files without a texture are drawn from ``fallback`` (the scenario's scaled
    geometry) in ``rgba``. An uploaded mesh is parsed without access to the file
    system (its materials must be embedded, as in GLB).

    Memory is bounded: the file's geometry is what the upload check (or the scenario's
    own load) already parsed; only a file of one textured geometry is drawn textured,
    and only after its image's header shows it within the texture limits
    (:mod:`placeit.engine.textures`), so at most one image of at most
    ``MAX_TEXTURE_PIXELS`` is ever decoded; it is drawn at most
    :data:`RENDER_TEXTURE_SIDE` px a side. Anything else is drawn in flat colour.

    Args:
        ref: where the mesh comes from.
        scale: its scale.
        fallback: the scaled geometry (``ResolvedScenario.object.mesh``).
        mesh_dir: uploaded-mesh store (for ``mesh_id``).
        rgba: colour without a texture.
    """
    path: Path | None = None
    if ref.mesh is not None:
        path = Path(ref.mesh)
    elif ref.mesh_id is not None and mesh_dir is not None:
        matches = sorted(mesh_dir.glob(f"{ref.mesh_id}.*"))
        path = matches[0] if matches else None
    if path is not None and path.is_file() and path.suffix.lower().lstrip(".") in MESH_FILE_TYPES:
        try:
            found = _load_textured(path, uploaded=ref.mesh_id is not None)
        except Exception as exc:  # trimesh raises many types; the geometry is drawn instead
            logger.warning(
                "texture not loaded",
                extra={"action": "render_texture", "path": str(path), "error": str(exc)},
            )
        else:
            texture = _texture_rgb(found.image, path.name) if found is not None else None
            if found is not None and texture is not None:
                found.mesh.apply_scale(scale)
                return VisualMesh.textured(found.mesh, found.uv, texture)
    return VisualMesh.flat(fallback, rgba)


# --------------------------------------------------------------------------------------
# Camera
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Camera:
    """A pinhole camera in the world (m, degrees).

    Attributes:
        eye: (3,) camera position.
        target: (3,) the point it looks at.
        up: (3,) the image's up direction (world +z by default).
        fov_deg: vertical field of view.
        width: image width, px.
        height: image height, px.
        near: near clipping distance, m.
        far: far clipping distance, m.
    """

    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    fov_deg: float = 35.0
    width: int = 320
    height: int = 320
    near: float = 0.01
    far: float = 10.0

    @property
    def distance(self) -> float:
        """Distance from the eye to the target, m."""
        return float(np.linalg.norm(np.asarray(self.target) - np.asarray(self.eye)))

    def view_matrix(self) -> np.ndarray:
        """(4, 4) world → camera (OpenGL: the camera looks along its −z)."""
        eye, target = np.asarray(self.eye, float), np.asarray(self.target, float)
        f = target - eye
        f /= np.linalg.norm(f)
        s = np.cross(f, np.asarray(self.up, float))
        if np.linalg.norm(s) < 1e-9:  # looking along up: pick another up
            s = np.cross(f, [0.0, 1.0, 0.0])
        s /= np.linalg.norm(s)
        u = np.cross(s, f)
        m = np.eye(4)
        m[0, :3], m[1, :3], m[2, :3] = s, u, -f
        m[:3, 3] = -m[:3, :3] @ eye
        return m

    def projection_matrix(self) -> np.ndarray:
        """(4, 4) camera → clip coordinates (OpenGL perspective)."""
        t = 1.0 / math.tan(math.radians(self.fov_deg) / 2.0)
        aspect = self.width / self.height
        n, f = self.near, self.far
        m = np.zeros((4, 4))
        m[0, 0] = t / aspect
        m[1, 1] = t
        m[2, 2] = (f + n) / (n - f)
        m[2, 3] = 2.0 * f * n / (n - f)
        m[3, 2] = -1.0
        return m

    @classmethod
    def framing(
        cls,
        bounds: np.ndarray,
        *,
        azimuth_deg: float = -60.0,
        elevation_deg: float = 30.0,
        fov_deg: float = 35.0,
        width: int = 320,
        height: int = 320,
        margin: float = 1.1,
        far: float | None = None,
    ) -> Camera:
        """A camera that sees a world box whole, from a direction.

        Args:
            bounds: (2, 3) world box to frame, m.
            azimuth_deg: direction of the camera around world z, from +x.
            elevation_deg: height of the camera above the box's horizontal plane.
            fov_deg: vertical field of view.
            width: px.
            height: px.
            margin: distance factor beyond the box's bounding sphere.
            far: far clipping distance (default: just beyond the box), m.
        """
        b = np.asarray(bounds, dtype=np.float64)
        centre = b.mean(axis=0)
        radius = max(float(np.linalg.norm(b[1] - b[0])) / 2.0, 1e-3)
        half = math.radians(min(fov_deg, fov_deg * width / height)) / 2.0
        distance = margin * radius / math.sin(half)
        az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
        direction = np.array(
            [math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)]
        )
        eye = centre + distance * direction
        up = (0.0, 0.0, 1.0) if abs(math.sin(el)) < 0.999 else (0.0, 1.0, 0.0)
        return cls(
            eye=tuple(eye.tolist()),
            target=tuple(centre.tolist()),
            up=up,
            fov_deg=fov_deg,
            width=width,
            height=height,
            near=distance * 0.02,
            far=max(distance + 4.0 * radius, far or 0.0),
        )


def project_points(camera: Camera, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where world points land in the camera's image.

    Args:
        camera: the camera.
        points: (n, 3) world points, m.

    Returns:
        ``pixels`` (n, 2) as (column, row), continuous, with (0, 0) the top-left
        corner of the top-left pixel (pixel (i, j) spans [j, j+1) × [i, i+1)), and
        ``depth`` (n,) distance in front of the camera along its axis, m (≤ 0: behind).
    """
    p = np.column_stack([np.asarray(points, dtype=np.float64), np.ones(len(points))])
    cam = p @ camera.view_matrix().T
    clip = cam @ camera.projection_matrix().T
    with np.errstate(divide="ignore", invalid="ignore"):
        ndc = clip[:, :3] / clip[:, 3:4]
    cols = (ndc[:, 0] + 1.0) / 2.0 * camera.width
    rows = (1.0 - ndc[:, 1]) / 2.0 * camera.height
    return np.column_stack([cols, rows]), -cam[:, 2]


# --------------------------------------------------------------------------------------
# Rendering
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Render:
    """One rendered image.

    Attributes:
        rgb: (H, W, 3) uint8.
        depth: (H, W) distance along the camera axis, m (inf on the background).
        mask: (H, W) int8: ``BACKGROUND``, ``OBJECT``, ``SUPPORT`` or ``OTHER``.
    """

    rgb: np.ndarray
    depth: np.ndarray
    mask: np.ndarray


class SceneRenderer:
    """A PyBullet DIRECT client with visual bodies of a support and an object.

    Other bodies (an arm, a table) can be drawn too: create them in :attr:`client` and
    declare them with :meth:`add_bodies` (or use :meth:`add_box`).

    Args:
        object_visual: the object's mesh (object frame).
        support_visual: the support's mesh (support frame), or None for the object alone.
        support_position: (3,) the support frame's position in the world, m.
        support_quat: (4,) its orientation, x, y, z, w.
    """

    def __init__(
        self,
        object_visual: VisualMesh,
        support_visual: VisualMesh | None,
        *,
        support_position: Sequence[float] = (0.0, 0.0, 0.0),
        support_quat: Sequence[float] = (0.0, 0.0, 0.0, 1.0),
    ) -> None:
        self.client = connect_direct()
        self.support_position = np.asarray(support_position, dtype=np.float64)
        self.support_rotation = Rotation.from_quat(support_quat)
        self.object_visual = object_visual
        self.support_visual = support_visual
        #: Bodies declared with :meth:`add_bodies`, drawn as they are posed.
        self.other_ids: list[int] = []
        try:
            with tempfile.TemporaryDirectory(prefix="placeit-render-") as tmp:
                self.object_id = self._body(object_visual, Path(tmp) / "object.png")
                self.support_id = (
                    self._body(support_visual, Path(tmp) / "support.png")
                    if support_visual is not None
                    else -1
                )
        except Exception:
            pybullet.disconnect(self.client)
            raise
        points = [np.linalg.norm(object_visual.vertices, axis=1).max()]
        if support_visual is not None:
            sup = self.world_from_support(support_visual.vertices)
            points.append(float(np.linalg.norm(sup, axis=1).max()) + points[0])
        #: Radius of a world sphere about the origin holding the scene, m.
        self.scene_radius = float(max(points))
        #: Distance of TinyRenderer's shadow-casting light from the world origin, m.
        self.light_distance = 3.0 * self.scene_radius
        if self.support_id >= 0:
            pybullet.resetBasePositionAndOrientation(
                self.support_id,
                self.support_position.tolist(),
                self.support_rotation.as_quat().tolist(),
                physicsClientId=self.client,
            )

    def _body(self, visual: VisualMesh, texture_path: Path) -> int:
        c = self.client
        kwargs: dict[str, object] = {
            "vertices": visual.vertices.tolist(),
            "indices": visual.faces.astype(np.int64).ravel().tolist(),
            "normals": visual.normals.tolist(),
        }
        if visual.uvs is not None:
            kwargs["uvs"] = visual.uvs.tolist()
        shape = pybullet.createVisualShape(
            pybullet.GEOM_MESH, rgbaColor=list(visual.rgba), physicsClientId=c, **kwargs
        )
        if shape < 0:
            raise RuntimeError("PyBullet rejected a visual mesh")
        body = pybullet.createMultiBody(baseMass=0.0, baseVisualShapeIndex=shape, physicsClientId=c)
        if visual.texture is not None:
            write_png(texture_path, visual.texture)
            tex = pybullet.loadTexture(str(texture_path), physicsClientId=c)
            pybullet.changeVisualShape(
                body, -1, textureUniqueId=tex, rgbaColor=list(visual.rgba), physicsClientId=c
            )
        return body

    def add_bodies(self, bodies: Sequence[int], radius: float) -> None:
        """Declare bodies created in :attr:`client` by the caller: they are drawn too.

        Args:
            bodies: their body ids.
            radius: m, radius of a world sphere about the origin that holds them in
                every pose they will be drawn in (the scene's extent grows to it, so
                that the shadow-casting light stays outside the scene).
        """
        self.other_ids.extend(int(b) for b in bodies)
        self.scene_radius = max(self.scene_radius, float(radius))
        self.light_distance = 3.0 * self.scene_radius

    def add_box(
        self,
        half_extents: Sequence[float],
        position: Sequence[float],
        quat: Sequence[float] = (0.0, 0.0, 0.0, 1.0),
        rgba: tuple[float, float, float, float] = SUPPORT_RGBA,
    ) -> int:
        """A static visual box (drawn, mask ``OTHER``).

        Args:
            half_extents: (3,) m.
            position: (3,) m, its centre in the world.
            quat: (4,) x, y, z, w.
            rgba: its colour.

        Returns:
            Its body id.
        """
        c = self.client
        shape = pybullet.createVisualShape(
            pybullet.GEOM_BOX,
            halfExtents=[float(v) for v in half_extents],
            rgbaColor=list(rgba),
            physicsClientId=c,
        )
        body = pybullet.createMultiBody(
            baseMass=0.0,
            baseVisualShapeIndex=shape,
            basePosition=[float(v) for v in position],
            baseOrientation=[float(v) for v in quat],
            physicsClientId=c,
        )
        if body < 0:
            raise RuntimeError("PyBullet rejected a visual box")
        corner = float(np.linalg.norm(position) + np.linalg.norm(half_extents))
        self.add_bodies([body], corner)
        return body

    # -- geometry --------------------------------------------------------------------

    def world_from_support(self, points: np.ndarray) -> np.ndarray:
        """Support-frame points (n, 3) in the world, m."""
        return (
            self.support_rotation.apply(np.asarray(points, dtype=np.float64))
            + self.support_position
        )

    def object_world_pose(
        self, position: Sequence[float], quat: Sequence[float]
    ) -> tuple[np.ndarray, Rotation]:
        """The object frame's world pose for a placement (object frame in the support frame)."""
        pos = self.world_from_support(np.asarray(position, dtype=np.float64)[None])[0]
        return pos, self.support_rotation * Rotation.from_quat(quat)

    def object_points(
        self, position: Sequence[float], quat: Sequence[float], points: np.ndarray | None = None
    ) -> np.ndarray:
        """Object-frame points (default: the visual mesh's vertices) in the world, (n, 3) m."""
        pos, rot = self.object_world_pose(position, quat)
        pts = (
            self.object_visual.vertices if points is None else np.asarray(points, dtype=np.float64)
        )
        return rot.apply(pts) + pos

    def world_bounds(
        self, position: Sequence[float] | None = None, quat: Sequence[float] | None = None
    ) -> dict[str, np.ndarray]:
        """(2, 3) world boxes of the support and (at a placement) of the object."""
        out: dict[str, np.ndarray] = {}
        if self.support_visual is not None:
            sv = self.world_from_support(self.support_visual.vertices)
            out["support"] = np.stack([sv.min(axis=0), sv.max(axis=0)])
        if position is not None and quat is not None:
            ov = self.object_points(position, quat)
            out["object"] = np.stack([ov.min(axis=0), ov.max(axis=0)])
        return out

    def placement_camera(
        self,
        position: Sequence[float],
        quat: Sequence[float],
        *,
        framing: Framing = "auto",
        width: int = 320,
        height: int = 320,
        azimuth_deg: float = -60.0,
        elevation_deg: float = 40.0,
        close_up: float = 3.0,
        context: float = 1.2,
    ) -> Camera:
        """A camera for a placement, framed on the support.

        ``"support"`` frames the whole support (and the object); ``"object"`` frames a
        cube ``context`` × the object's size (bounding-box diagonal) around the object,
        reaching down to the support's top so its surface shows; ``"auto"`` is
        ``"support"`` unless the support is more than ``close_up`` × larger than the
        object (a table top under a mug).
        """
        boxes = self.world_bounds(position, quat)
        obj = boxes["object"]
        if "support" not in boxes:
            box = obj
        else:
            sup = boxes["support"]
            size_o = float(np.linalg.norm(obj[1] - obj[0]))
            size_s = float(np.linalg.norm(sup[1] - sup[0]))
            mode = framing
            if mode == "auto":
                mode = "support" if size_s <= close_up * size_o else "object"
            if mode == "support":
                box = np.stack([np.minimum(sup[0], obj[0]), np.maximum(sup[1], obj[1])])
            else:
                centre = obj.mean(axis=0)
                half = context * size_o / 2.0
                box = np.stack([centre - half, centre + half])
                box[0, 2] = max(box[0, 2], min(obj[0, 2], sup[1, 2]) - 0.25 * size_o)
                box[1, 2] = max(obj[1, 2], box[0, 2] + size_o)
                box = np.stack([np.minimum(box[0], obj[0]), np.maximum(box[1], obj[1])])
        return Camera.framing(
            box,
            azimuth_deg=azimuth_deg,
            elevation_deg=elevation_deg,
            width=width,
            height=height,
            far=self.light_distance + 2.0 * self.scene_radius,
        )

    # -- images ----------------------------------------------------------------------

    def render(
        self,
        camera: Camera,
        position: Sequence[float] | None = None,
        quat: Sequence[float] | None = None,
        *,
        shadow: bool = True,
        light_direction: Sequence[float] = (0.8, 0.6, 1.4),
        background: tuple[int, int, int] = (244, 244, 244),
    ) -> Render:
        """Render the scene with the object at a placement (support frame).

        Args:
            camera: the camera.
            position: (3,) object frame in the support frame, m (None: the object is
                drawn at the world origin with the identity rotation).
            quat: (4,) x, y, z, w.
            shadow: cast shadows (when the camera's depth range allows it: see
                :meth:`placement_camera`).
            light_direction: direction towards the light, world.
            background: colour of the pixels that show nothing.
        """
        c = self.client
        if position is None or quat is None:
            pos, rot = np.zeros(3), Rotation.identity()
        else:
            pos, rot = self.object_world_pose(position, quat)
        pybullet.resetBasePositionAndOrientation(
            self.object_id, pos.tolist(), rot.as_quat().tolist(), physicsClientId=c
        )
        # TinyRenderer draws the shadow map from the light (light_distance from the world
        # origin) through the camera's projection: its depth range must hold the scene.
        shadow = (
            shadow
            and camera.near < self.light_distance - self.scene_radius
            and camera.far > self.light_distance + self.scene_radius
        )
        view = camera.view_matrix().T.ravel().tolist()  # column-major, as OpenGL
        proj = camera.projection_matrix().T.ravel().tolist()
        _, _, rgba_px, depth_buf, seg = pybullet.getCameraImage(
            camera.width,
            camera.height,
            viewMatrix=view,
            projectionMatrix=proj,
            renderer=pybullet.ER_TINY_RENDERER,
            shadow=1 if shadow else 0,
            lightDirection=list(light_direction),
            lightDistance=self.light_distance,
            lightAmbientCoeff=0.55,
            lightDiffuseCoeff=0.55,
            lightSpecularCoeff=0.05,
            physicsClientId=c,
        )
        h, w = camera.height, camera.width
        rgb = np.asarray(rgba_px, dtype=np.uint8).reshape(h, w, 4)[:, :, :3].copy()
        zb = np.asarray(depth_buf, dtype=np.float64).reshape(h, w)
        seg = np.asarray(seg, dtype=np.int64).reshape(h, w)
        mask = np.zeros((h, w), dtype=np.int8)
        mask[seg == self.object_id] = OBJECT
        if self.support_id >= 0:
            mask[seg == self.support_id] = SUPPORT
        if self.other_ids:
            mask[np.isin(seg, self.other_ids)] = OTHER
        rgb[mask == BACKGROUND] = background
        n, f = camera.near, camera.far
        depth = f * n / (f - (f - n) * zb)
        depth[mask == BACKGROUND] = np.inf
        return Render(rgb=rgb, depth=depth, mask=mask)

    def close(self) -> None:
        """Release the PyBullet client."""
        if self.client >= 0:
            pybullet.disconnect(self.client)
            self.client = -1

    def __enter__(self) -> SceneRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def scene_renderer(
    resolved: ResolvedScenario,
    *,
    mesh_dir: Path | None = None,
    object_visual: VisualMesh | None = None,
    with_support: bool = True,
) -> SceneRenderer:
    """A renderer of a scenario: its visual meshes (textured where the files are).

    Args:
        resolved: the scenario.
        mesh_dir: uploaded-mesh store (for ``mesh_id`` textures).
        object_visual: draw this instead of the object's mesh (e.g. a heatmap).
        with_support: draw the support.
    """
    spec = resolved.spec
    obj = object_visual or visual_mesh(
        spec.object.mesh, spec.object.scale, resolved.object.mesh, mesh_dir=mesh_dir
    )
    sup = (
        visual_mesh(
            spec.support.mesh,
            spec.support.scale,
            resolved.support.mesh,
            mesh_dir=mesh_dir,
            rgba=SUPPORT_RGBA,
        )
        if with_support
        else None
    )
    return SceneRenderer(
        obj,
        sup,
        support_position=spec.support.pose.position,
        support_quat=spec.support.pose.quaternion,
    )


# --------------------------------------------------------------------------------------
# PNG (for textures; no imaging library needed)
# --------------------------------------------------------------------------------------


def png_bytes(image: np.ndarray) -> bytes:
    """Encode an (H, W, 3) or (H, W, 4) uint8 image as PNG."""
    img = np.ascontiguousarray(image, dtype=np.uint8)
    if img.ndim != 3 or img.shape[2] not in (3, 4):
        raise ValueError(f"expected an (H, W, 3|4) image, got shape {img.shape}")
    h, w, ch = img.shape
    raw = b"".join(b"\x00" + img[y].tobytes() for y in range(h))

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data))

    header = struct.pack(">IIBBBBB", w, h, 8, 6 if ch == 4 else 2, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", header)
        + chunk(b"IDAT", zlib.compress(raw, 6))
        + chunk(b"IEND", b"")
    )


def write_png(path: str | Path, image: np.ndarray) -> Path:
    """Write an (H, W, 3|4) uint8 image as a PNG file."""
    path = Path(path)
    path.write_bytes(png_bytes(image))
    return path
