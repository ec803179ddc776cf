"""Bounds on the texture images of meshes, checked from image headers before any decode.

A mesh file may embed images (a glTF's ``images``, an OBJ's material maps). A small
file can hold an image that decodes to gigabytes: a 12 000 × 12 000 flat-colour PNG is
about 450 KB and 432 MB as RGB, and a mesh library decoding it (trimesh merges a
scene's textures into one when it concatenates the geometry) takes several times that.
Every image is therefore measured from its header (its width and height; nothing is
decompressed) and held to :data:`MAX_TEXTURE_PIXELS` each and
:data:`MAX_TOTAL_TEXTURE_PIXELS` together before anything decodes it:

* the upload check refuses a mesh whose images break a limit
  (:func:`read_image_header` on each embedded image, then :func:`check_textures`);
* the renderer draws a mesh whose images break a limit without its texture
  (:func:`check_textures` on the lazily opened images of the loaded scene).

Only PNG and JPEG (glTF's core image types) are read; both decoders allocate the
declared size, so the header bounds the decode.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from dataclasses import dataclass

from PIL import JpegImagePlugin, PngImagePlugin
from PIL.ImageFile import ImageFile

MAX_TEXTURE_SIDE = 4096
"""Largest texture side the limits are phrased in (px)."""
MAX_TEXTURE_PIXELS = MAX_TEXTURE_SIDE * MAX_TEXTURE_SIDE
"""Pixels of one texture image at most (4096 × 4096; 64 MiB as RGBA)."""
MAX_TOTAL_TEXTURE_PIXELS = 4 * MAX_TEXTURE_PIXELS
"""Pixels of all of a mesh's texture images together at most (four 4096 × 4096)."""
TEXTURE_FORMATS = ("PNG", "JPEG")
"""Image formats read (PIL names)."""

_MAGIC = {b"\x89PNG\r\n\x1a\n": "PNG", b"\xff\xd8\xff": "JPEG"}


class TextureError(ValueError):
    """A texture that breaks a limit or cannot be read, with a stable code.

    Attributes:
        code: ``texture_too_large``, ``unsupported_texture`` or ``invalid_texture``.
    """

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code


@dataclass(frozen=True)
class TextureHeader:
    """What an image's header says.

    Attributes:
        name: where the image is in the mesh file, e.g. ``images[0]``.
        format: ``PNG`` or ``JPEG``.
        width: px.
        height: px.
    """

    name: str
    format: str
    width: int
    height: int

    @property
    def pixels(self) -> int:
        """Width × height."""
        return self.width * self.height


def _open(blob: bytes, kind: str) -> ImageFile:
    """A lazily read PNG or JPEG, through its reader directly (no global bomb check)."""
    if kind == "PNG":
        return PngImagePlugin.PngImageFile(io.BytesIO(blob))
    return JpegImagePlugin.JpegImageFile(io.BytesIO(blob))


def read_image_header(blob: bytes, name: str) -> TextureHeader:
    """The format and size of an encoded image, from its header only (no decode).

    The PNG or JPEG reader is chosen by the file's magic bytes and constructed
    directly, so PIL's global decompression-bomb threshold plays no part: the size is
    known exactly, whatever it is.

    Args:
        blob: the encoded image.
        name: where it is in the mesh file (for messages).

    Raises:
        TextureError: not a PNG or JPEG (``unsupported_texture``), or a header that
            cannot be read (``invalid_texture``).
    """
    kind = next((fmt for magic, fmt in _MAGIC.items() if blob.startswith(magic)), None)
    if kind is None:
        raise TextureError(
            "unsupported_texture",
            f"texture {name} is not a PNG or JPEG image; convert it to PNG or JPEG (the "
            "texture types of glTF's core) before uploading",
        )
    try:
        with _open(blob, kind) as image:
            width, height = image.size
    except Exception as exc:  # PIL raises several types for a bad header
        raise TextureError(
            "invalid_texture", f"texture {name} is not a readable {kind} image: {exc}"
        ) from None
    return TextureHeader(name=name, format=kind, width=int(width), height=int(height))


def check_textures(headers: Sequence[TextureHeader]) -> None:
    """Refuses images over the pixel limits (or in a format that is not read).

    Args:
        headers: every texture image of one mesh.

    Raises:
        TextureError: ``unsupported_texture`` or ``texture_too_large``, saying how to fix it.
    """
    for header in headers:
        if header.format not in TEXTURE_FORMATS:
            raise TextureError(
                "unsupported_texture",
                f"texture {header.name} is a {header.format} image; convert it to PNG or "
                "JPEG (the texture types of glTF's core)",
            )
        if header.pixels > MAX_TEXTURE_PIXELS:
            raise TextureError(
                "texture_too_large",
                f"texture {header.name} is {header.width} × {header.height} px "
                f"({header.pixels:,} pixels); the limit is {MAX_TEXTURE_PIXELS:,} pixels "
                f"per texture ({MAX_TEXTURE_SIDE} × {MAX_TEXTURE_SIDE}). Resize the texture "
                f"to at most {MAX_TEXTURE_SIDE} px on a side (renders are a few hundred "
                "pixels wide; 1024 px is plenty) and export the mesh again",
            )
    total = sum(h.pixels for h in headers)
    if total > MAX_TOTAL_TEXTURE_PIXELS:
        raise TextureError(
            "texture_too_large",
            f"the mesh's {len(headers)} textures hold {total:,} pixels together; the limit "
            f"is {MAX_TOTAL_TEXTURE_PIXELS:,} (four {MAX_TEXTURE_SIDE} × {MAX_TEXTURE_SIDE} "
            "textures). Resize the textures, or drop the ones the object does not need "
            "(only the base colour is drawn)",
        )


def decode_image(blob: bytes, header: TextureHeader) -> None:
    """Decodes an image whose header passed :func:`check_textures`, to prove it is whole.

    The decode allocates what the header declares (at most ``MAX_TEXTURE_PIXELS`` × 4
    bytes) and is released at once; run it where memory is limited (the upload sandbox).

    Raises:
        TextureError: ``invalid_texture`` (truncated or corrupt image data).
    """
    try:
        with _open(blob, header.format) as image:
            image.load()
    except Exception as exc:  # truncated data, bad CRC, bad Huffman tables...
        raise TextureError(
            "invalid_texture",
            f"texture {header.name} ({header.format}, {header.width} × {header.height} px) "
            f"cannot be decoded: {exc}; export the mesh again",
        ) from None
