"""A worker never decodes an unbounded texture (issue 32, item 2).

The attack: a 452 KB GLB whose texture is a 12 000 × 12 000 PNG. Rendering it for the
report decoded it (trimesh merges a scene's textures when it concatenates the
geometry, then the renderer converted and re-encoded it): the render step's peak
memory was 3.1 GiB, against 0.14 GiB with a 64 px texture. A mesh stored before the
upload check refused such files (or a local file) must still be drawn in bounded
memory: its texture is measured from its header and left undecoded.
"""

from __future__ import annotations

import hashlib
import io
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image

from placeit.engine.render import RENDER_TEXTURE_SIDE, VisualMesh, visual_mesh
from placeit.engine.textures import (
    MAX_TEXTURE_PIXELS,
    MAX_TEXTURE_SIDE,
    TextureError,
    check_textures,
    read_image_header,
)
from placeit.schemas.scenario import MeshRef
from tests.texture_testing import BOMB_SIDE_PX, bomb_glb, flat_png, textured_glb, worker_step_peak

GIB = 1 << 30
MIB = 1 << 20


def _store(mesh_dir: Path, data: bytes) -> str:
    """Puts ``data`` in the mesh store as an upload would (``<sha256>.glb``)."""
    mesh_dir.mkdir(parents=True, exist_ok=True)
    sha = hashlib.sha256(data).hexdigest()
    (mesh_dir / f"{sha}.glb").write_bytes(data)
    return sha


@pytest.fixture(scope="module")
def bomb() -> bytes:
    return bomb_glb()


def test_the_bomb_is_small_and_its_size_is_read_from_the_header_alone() -> None:
    png = flat_png(BOMB_SIDE_PX, BOMB_SIDE_PX)
    assert len(png) < 1 * MIB  # 432 MB of pixels in under a megabyte
    header = read_image_header(png, "images[0]")
    assert (header.format, header.width, header.height) == ("PNG", BOMB_SIDE_PX, BOMB_SIDE_PX)
    with pytest.raises(TextureError, match=r"12000 × 12000 px.*4096 × 4096.*Resize") as caught:
        check_textures([header])
    assert caught.value.code == "texture_too_large"


def test_a_stored_texture_bomb_is_rendered_in_bounded_memory(tmp_path: Path, bomb: bytes) -> None:
    mesh_dir = tmp_path / "meshes"
    small_peak, small_textured = worker_step_peak(
        mesh_dir, _store(mesh_dir, textured_glb([flat_png(64, 64)]))
    )
    bomb_peak, bomb_textured = worker_step_peak(mesh_dir, _store(mesh_dir, bomb))
    # Before the fix: 3.1 GiB for the bomb, 0.14 GiB for the 64 px texture.
    assert bomb_peak < 1 * GIB, bomb_peak / MIB
    assert bomb_peak < small_peak + 128 * MIB, (bomb_peak / MIB, small_peak / MIB)
    assert small_textured and not bomb_textured


def test_a_texture_at_the_limit_is_drawn_at_the_render_size(tmp_path: Path) -> None:
    mesh_dir = tmp_path / "meshes"
    sha = _store(mesh_dir, textured_glb([flat_png(MAX_TEXTURE_SIDE, MAX_TEXTURE_SIDE)]))
    box = trimesh.creation.box((0.05,) * 3)
    visual = visual_mesh(MeshRef(mesh_id=sha), 1.0, box, mesh_dir=mesh_dir)
    assert visual.texture is not None and visual.uvs is not None
    assert visual.texture.shape == (RENDER_TEXTURE_SIDE, RENDER_TEXTURE_SIDE, 3)
    assert np.all(visual.texture == (200, 60, 40))


def test_a_texture_over_the_limit_in_a_local_file_is_not_decoded(tmp_path: Path) -> None:
    side = MAX_TEXTURE_SIDE + 1
    path = tmp_path / "big.glb"
    path.write_bytes(textured_glb([flat_png(side, MAX_TEXTURE_SIDE)]))
    box = trimesh.creation.box((0.05,) * 3)
    visual = visual_mesh(MeshRef(mesh=str(path)), 1.0, box)
    assert visual.texture is None and visual.uvs is None
    assert len(visual.faces) == len(box.faces)  # drawn from the scenario's geometry


def test_an_in_memory_texture_over_the_limit_is_not_converted() -> None:
    box = trimesh.creation.box((0.05,) * 3)
    side = int(MAX_TEXTURE_PIXELS**0.5) + 1
    image = Image.new("L", (side, side))  # 16.8 MP of 1 byte; RGB would be three times that
    box.visual = trimesh.visual.TextureVisuals(uv=np.zeros((len(box.vertices), 2)), image=image)
    assert VisualMesh.from_trimesh(box).texture is None


def test_an_unreadable_format_is_not_drawn(tmp_path: Path) -> None:
    buffer = io.BytesIO()
    Image.new("RGB", (8, 8), (0, 200, 0)).save(buffer, format="BMP")
    path = tmp_path / "bmp.glb"
    path.write_bytes(textured_glb([buffer.getvalue()], mime_type="image/bmp"))
    visual = visual_mesh(MeshRef(mesh=str(path)), 1.0, trimesh.creation.box((0.05,) * 3))
    assert visual.texture is None
