"""Mesh uploads whose textures would exhaust a worker are refused (issue 32, item 2).

The attack: a 452 KB GLB with an embedded 12 000 × 12 000 PNG (432 MB as RGB) was
accepted (201), and the worker decoded it when rendering the report. The upload check
now reads every embedded image's size from its header in the sandbox, refuses one over
the limit with ``texture_too_large`` (saying the limit and to resize the texture), and
only then decodes the images, one at a time, under the sandbox's memory limit.
"""

from __future__ import annotations

import base64
import io
import json
import struct
from collections.abc import Iterator

import pytest
from PIL import Image

from placeit.engine.textures import MAX_TEXTURE_SIDE
from tests.api.api_testing import Harness, error_of, make_settings, running_app
from tests.texture_testing import BOMB_SIDE_PX, bomb_glb, flat_png, textured_glb

UPLOAD_LIMIT = 2 << 20
"""Large enough for the attack's file (the other API tests use 256 KiB)."""


@pytest.fixture(scope="module")
def api(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Harness]:
    settings = make_settings(tmp_path_factory.mktemp("bomb-data"), max_upload_bytes=UPLOAD_LIMIT)
    with running_app(settings) as harness:
        yield harness


@pytest.fixture(scope="module")
def bomb() -> bytes:
    return bomb_glb()


def _refused(api: Harness, filename: str, data: bytes, code: str) -> dict[str, object]:
    """Uploads ``data``, checks it is refused with ``code`` and that nothing was kept."""
    before = api.counts()
    response = api.upload(filename, data)
    assert response.status_code == 422, (response.status_code, response.text)
    error = error_of(response)
    assert error["code"] == code, error
    assert error["field"] == "file", error
    assert api.counts() == before
    return dict(error)


def _jpeg_claiming(width: int, height: int) -> bytes:
    """A small JPEG whose frame header (SOF0) is rewritten to claim ``width`` × ``height``."""
    buffer = io.BytesIO()
    Image.new("RGB", (8, 8), (200, 60, 40)).save(buffer, format="JPEG")
    data = bytearray(buffer.getvalue())
    sof = data.index(b"\xff\xc0")
    struct.pack_into(">HH", data, sof + 5, height, width)
    return bytes(data)


def _gltf_with_data_uris(glb: bytes) -> bytes:
    """The same model as a ``.gltf`` whose buffer is a base64 ``data:`` URI."""
    (json_len,) = struct.unpack_from("<I", glb, 12)
    doc = json.loads(glb[20 : 20 + json_len])
    (bin_len,) = struct.unpack_from("<I", glb, 20 + json_len)
    binary = glb[28 + json_len : 28 + json_len + bin_len]
    payload = base64.b64encode(binary).decode()
    doc["buffers"] = [
        {"byteLength": len(binary), "uri": f"data:application/octet-stream;base64,{payload}"}
    ]
    return json.dumps(doc).encode()


def test_the_texture_bomb_is_refused_naming_the_limit_and_the_fix(
    api: Harness, bomb: bytes
) -> None:
    assert len(bomb) < 500 * 1024  # the attack's file: ~450 KB
    error = _refused(api, "bomb.glb", bomb, "texture_too_large")
    message = str(error["message"])
    assert f"{BOMB_SIDE_PX} × {BOMB_SIDE_PX} px" in message, message
    assert f"{MAX_TEXTURE_SIDE} × {MAX_TEXTURE_SIDE}" in message, message
    assert "Resize the texture" in message, message


def test_the_texture_bomb_as_a_data_uri_is_refused(api: Harness, bomb: bytes) -> None:
    _refused(api, "bomb.gltf", _gltf_with_data_uris(bomb), "texture_too_large")


def test_a_jpeg_claiming_a_huge_frame_is_refused_from_its_header(api: Harness) -> None:
    glb = textured_glb([_jpeg_claiming(BOMB_SIDE_PX, BOMB_SIDE_PX)], mime_type="image/jpeg")
    error = _refused(api, "jpeg.glb", glb, "texture_too_large")
    assert f"{BOMB_SIDE_PX} × {BOMB_SIDE_PX} px" in str(error["message"]), error


def test_a_texture_one_pixel_over_the_limit_is_refused(api: Harness) -> None:
    glb = textured_glb([flat_png(MAX_TEXTURE_SIDE + 1, MAX_TEXTURE_SIDE)])
    _refused(api, "over.glb", glb, "texture_too_large")


def test_textures_over_the_limit_together_are_refused(api: Harness) -> None:
    png = flat_png(MAX_TEXTURE_SIDE, MAX_TEXTURE_SIDE)
    error = _refused(api, "many.glb", textured_glb([png] * 5), "texture_too_large")
    assert "5 textures" in str(error["message"]), error


def test_a_texture_that_is_not_png_or_jpeg_is_refused(api: Harness) -> None:
    buffer = io.BytesIO()
    Image.new("RGB", (8, 8)).save(buffer, format="GIF")
    glb = textured_glb([buffer.getvalue()], mime_type="image/gif")
    error = _refused(api, "gif.glb", glb, "unsupported_texture")
    assert "PNG or JPEG" in str(error["message"]), error


def test_a_truncated_texture_is_refused_when_decoded_in_the_sandbox(api: Harness) -> None:
    png = flat_png(256, 256)
    iend = png.rindex(b"IEND") - 4
    broken = png[: iend - 60] + png[iend:]  # IDAT cut short; its header is intact
    _refused(api, "broken.glb", textured_glb([broken]), "invalid_texture")


def test_textured_meshes_within_the_limit_are_accepted(api: Harness) -> None:
    for side in (64, MAX_TEXTURE_SIDE):
        response = api.upload(f"ok-{side}.glb", textured_glb([flat_png(side, side)]))
        assert response.status_code == 201, response.text
