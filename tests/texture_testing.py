"""Textured meshes for the memory-bound tests: flat-colour PNGs of any size, textured GLBs.

A texture bomb is a small file that decodes to a huge image: a 12 000 × 12 000 flat-colour
PNG compresses ~1 000:1 (432 MB of RGB in ~450 KB). :func:`flat_png` writes one row at a
time through ``zlib``, so making it never holds the image in the test process.

Named uniquely (like ``tests/process_testing.py``) so it imports unambiguously.
"""

from __future__ import annotations

import json
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import trimesh

BOMB_SIDE_PX = 12_000
"""Side of the attack's texture (12 000 × 12 000 px, 432 MB as RGB)."""


def _png_chunk(tag: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data))


def flat_png(width: int, height: int, rgb: tuple[int, int, int] = (200, 60, 40)) -> bytes:
    """An 8-bit RGB PNG of one colour, compressed row by row (never the whole image).

    Args:
        width: px.
        height: px.
        rgb: the colour.

    Returns:
        The PNG file's bytes.
    """
    compressor = zlib.compressobj(6)
    first = b"\x00" + bytes(rgb) * width  # filter None
    same = b"\x02" + bytes(3 * width)  # filter Up: each row repeats the one above
    parts = [compressor.compress(first)]
    parts += [compressor.compress(same) for _ in range(height - 1)]
    parts.append(compressor.flush())
    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + _png_chunk(b"IHDR", header)
        + _png_chunk(b"IDAT", b"".join(parts))
        + _png_chunk(b"IEND", b"")
    )


def _pad4(data: bytes, fill: bytes) -> bytes:
    return data + fill * (-len(data) % 4)


def textured_glb(images: list[bytes], *, side: float = 0.05, mime_type: str = "image/png") -> bytes:
    """A GLB box with texture coordinates whose material uses ``images[0]``.

    Every image is embedded (a buffer view of the binary chunk); the ones after the
    first are listed in ``images`` but used by no material.

    Args:
        images: encoded image files (PNG or JPEG bytes).
        side: the box's edge, m.
        mime_type: the images' declared type.

    Returns:
        The GLB file's bytes.
    """
    box = trimesh.creation.box((side, side, side))
    box.unmerge_vertices()
    positions = np.asarray(box.vertices, dtype=np.float32)
    uv = (positions[:, :2] / side + 0.5).astype(np.float32)
    indices = np.asarray(box.faces, dtype=np.uint32).ravel()
    blobs = [positions.tobytes(), uv.tobytes(), indices.tobytes(), *images]
    views, binary = [], b""
    for blob in blobs:
        views.append({"buffer": 0, "byteOffset": len(binary), "byteLength": len(blob)})
        binary = _pad4(binary + blob, b"\x00")
    views[0]["target"], views[1]["target"], views[2]["target"] = 34962, 34962, 34963
    doc = {
        "asset": {"version": "2.0"},
        "buffers": [{"byteLength": len(binary)}],
        "bufferViews": views,
        "accessors": [
            {
                "bufferView": 0,
                "componentType": 5126,
                "count": len(positions),
                "type": "VEC3",
                "min": positions.min(axis=0).tolist(),
                "max": positions.max(axis=0).tolist(),
            },
            {"bufferView": 1, "componentType": 5126, "count": len(uv), "type": "VEC2"},
            {"bufferView": 2, "componentType": 5125, "count": len(indices), "type": "SCALAR"},
        ],
        "images": [{"bufferView": 3 + i, "mimeType": mime_type} for i in range(len(images))],
        "textures": [{"source": 0}],
        "materials": [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}],
        "meshes": [
            {
                "primitives": [
                    {"attributes": {"POSITION": 0, "TEXCOORD_0": 1}, "indices": 2, "material": 0}
                ]
            }
        ],
        "nodes": [{"mesh": 0}],
        "scenes": [{"nodes": [0]}],
        "scene": 0,
    }
    text = _pad4(json.dumps(doc).encode(), b" ")
    body = (
        struct.pack("<II", len(text), 0x4E4F534A)
        + text
        + struct.pack("<II", len(binary), 0x004E4942)
        + binary
    )
    return struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body


def bomb_glb() -> bytes:
    """The attack: a box whose embedded texture is a 12 000 × 12 000 flat-colour PNG."""
    return textured_glb([flat_png(BOMB_SIDE_PX, BOMB_SIDE_PX)])


WORKER_STEP = """
import resource, sys
from pathlib import Path
from placeit.engine.library import load_unscaled
from placeit.engine.render import Camera, SceneRenderer, visual_mesh
from placeit.schemas.scenario import MeshRef

mesh_dir, mesh_id = Path(sys.argv[1]), sys.argv[2]
ref = MeshRef(mesh_id=mesh_id)
geometry = load_unscaled(ref, mesh_dir=mesh_dir).mesh
visual = visual_mesh(ref, 1.0, geometry, mesh_dir=mesh_dir)
with SceneRenderer(visual, None) as renderer:
    renderer.render(Camera.framing(geometry.bounds))
# VmHWM is this program's own peak: ru_maxrss would carry over the peak of the process
# it was forked from (Linux keeps it across exec), e.g. a busy pytest-xdist worker.
status = Path("/proc/self/status")
lines = status.read_text().splitlines() if status.exists() else []
hwm = [int(line.split()[1]) for line in lines if line.startswith("VmHWM:")]
peak_kib = hwm[0] if hwm else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(peak_kib, int(visual.texture is not None))
"""
"""What a worker does with an uploaded object mesh for a report, alone in a process:
the geometry load of ``resolve_scenario`` (which the heatmap and the analysis use too),
then ``scene_renderer``'s ``visual_mesh`` and one render. It prints its peak RSS (KiB)
and whether the texture was drawn (1 or 0)."""


def worker_step_peak(mesh_dir: Path, mesh_id: str) -> tuple[int, bool]:
    """Runs :data:`WORKER_STEP` in a fresh interpreter on an uploaded mesh.

    Returns:
        The child's peak resident set size (bytes) and whether it drew the texture.
    """
    done = subprocess.run(
        [sys.executable, "-c", WORKER_STEP, str(mesh_dir), mesh_id],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    if done.returncode != 0:
        raise RuntimeError(f"the worker step failed ({done.returncode}): {done.stderr[-2000:]}")
    peak_kib, textured = done.stdout.split()[-2:]
    return int(peak_kib) * 1024, textured == "1"
