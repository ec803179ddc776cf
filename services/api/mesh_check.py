"""Checking an uploaded mesh safely: header limits first, then a sandboxed parse.

An upload is untrusted bytes. It goes through three gates, each of which refuses with
a stable code and a message that says how to fix the file:

1. :func:`sniff_format` — the file type comes from the file name's extension and must be
   one the engine reads; archives (zip, gzip…) are refused (415), so there is no
   decompression bomb to defuse.
2. :func:`precheck_header` — in the API process, from the first bytes and the size
   only: a binary STL's triangle count must match its size, a PLY or OFF header may not
   claim more vertices or faces than the limits (a PLY header claiming 10⁹ vertices is
   refused before any parsing), a binary PLY must be long enough for what its header
   declares.
3. :func:`inspect_and_validate` — run by :mod:`placeit.api.mesh_sandbox` in a child
   process with an address-space limit (``RLIMIT_AS``), a CPU-time limit and a
   wall-clock timeout after which it is killed. The child parses from bytes with
   no file resolver (:func:`placeit.engine.meshes.load_mesh_bytes`): an OBJ ``mtllib``
   or a glTF ``uri`` can never read the server's disk; references that point outside
   the file (``mtllib ../../etc/passwd``, a glTF buffer ``uri`` that is not a
   ``data:`` URI) are refused outright. A glTF's embedded images are held to the
   texture limits of :mod:`placeit.engine.textures` from their headers (a
   12 000 × 12 000 PNG of 450 KB is refused, code ``texture_too_large``, before anything
   decompresses it; only PNG and JPEG are accepted), and only then decoded, one at a
   time, to prove they are whole; so every texture a worker later draws is bounded and
   readable. Then it validates the geometry
   (:func:`placeit.engine.meshes.validate_mesh`: finite, not flat, not millimetres…).

This module imports neither FastAPI nor the engine at import time (the sandbox server
imports it), and raises :class:`MeshRejected`, which the API maps to its error
envelope with ``field: "file"``.
"""

from __future__ import annotations

import base64
import json
import re
import struct
from collections.abc import Mapping
from typing import Any

MESH_FORMATS = ("obj", "stl", "ply", "off", "glb", "gltf")
"""File types accepted for upload (the engine's loader reads them all)."""

ARCHIVE_MAGIC = {
    b"PK\x03\x04": "zip",
    b"PK\x05\x06": "zip",
    b"PK\x07\x08": "zip",
    b"\x1f\x8b": "gzip",
    b"BZh": "bzip2",
    b"\xfd7zXZ\x00": "xz",
    b"7z\xbc\xaf\x27\x1c": "7z",
    b"Rar!": "rar",
    b"(\xb5/\xfd": "zstd",
}
ARCHIVE_EXTENSIONS = ("zip", "gz", "tgz", "tar", "bz2", "xz", "7z", "rar", "zst")

HEADER_BYTES = 64 * 1024
"""How much of a file the header checks read."""

_PLY_SIZES = {
    "char": 1, "int8": 1, "uchar": 1, "uint8": 1,
    "short": 2, "int16": 2, "ushort": 2, "uint16": 2,
    "int": 4, "int32": 4, "uint": 4, "uint32": 4, "float": 4, "float32": 4,
    "double": 8, "float64": 8,
}  # fmt: skip

_UNSAFE_REFERENCE = re.compile(r"(^[~/\\])|(\.\.)|[/\\:]")


class MeshRejected(Exception):  # noqa: N818 - reads better than MeshRejectedError
    """An upload refused by a check, with an HTTP status, a stable code and a message.

    Attributes:
        status: The HTTP status (415 or 422).
        code: Stable code, e.g. ``mesh_too_large``.
        message: What is wrong and how to fix it.
    """

    def __init__(self, status: int, code: str, message: str) -> None:
        super().__init__(message)
        self.status = status
        self.code = code
        self.message = message


def _reject(code: str, message: str, status: int = 422) -> MeshRejected:
    return MeshRejected(status, code, message)


# ----------------------------------------------------------------- gate 1: type


def sniff_format(filename: str, head: bytes) -> str:
    """The mesh file type of an upload, from its name, refusing archives.

    Args:
        filename: The (already validated) base name the client sent.
        head: The first bytes of the file.

    Returns:
        One of :data:`MESH_FORMATS`.

    Raises:
        MeshRejected: 415 for an archive or an unsupported extension.
    """
    for magic, kind in ARCHIVE_MAGIC.items():
        if head.startswith(magic):
            raise _reject(
                "archive_not_supported",
                f"the upload is a {kind} archive; archives are not accepted — upload one "
                f"mesh file ({', '.join(MESH_FORMATS)}) per request",
                415,
            )
    suffix = filename.rsplit(".", 1)[-1].lower() if "." in filename else ""
    if suffix in ARCHIVE_EXTENSIONS:
        raise _reject(
            "archive_not_supported",
            f"{filename!r} is an archive; upload one mesh file ({', '.join(MESH_FORMATS)}) "
            "per request",
            415,
        )
    if suffix not in MESH_FORMATS:
        raise _reject(
            "unsupported_file_type",
            f"cannot tell the mesh type of {filename!r}: name the file with one of the "
            f"extensions {', '.join('.' + f for f in MESH_FORMATS)}",
            415,
        )
    return suffix


# ------------------------------------------------------------- gate 2: headers


def precheck_header(fmt: str, head: bytes, size: int, *, max_vertices: int, max_faces: int) -> None:
    """Refuses files whose header is inconsistent or claims too much, without parsing.

    Args:
        fmt: The file type.
        head: The first :data:`HEADER_BYTES` bytes (or the whole file if shorter).
        size: The file's size in bytes.
        max_vertices: Largest vertex count accepted.
        max_faces: Largest face count accepted.

    Raises:
        MeshRejected: 422 ``empty_file``, ``truncated_mesh``, ``malformed_mesh`` or
            ``mesh_too_large``.
    """
    if size == 0:
        raise _reject("empty_file", "the uploaded file is empty")
    if fmt == "stl":
        _precheck_stl(head, size, max_faces)
    elif fmt == "ply":
        _precheck_ply(head, size, max_vertices, max_faces)
    elif fmt == "off":
        _precheck_off(head, max_vertices, max_faces)
    elif fmt == "glb":
        _precheck_glb(head, size)


def _too_large(what: str, claimed: int, limit: int) -> MeshRejected:
    return _reject(
        "mesh_too_large",
        f"the file declares {claimed} {what}; the limit is {limit}. Simplify the mesh "
        "(e.g. quadric decimation) before uploading it",
    )


def _precheck_stl(head: bytes, size: int, max_faces: int) -> None:
    ascii_like = head[:5].lower() == b"solid"
    if size >= 84:
        (count,) = struct.unpack_from("<I", head, 80)
        expected = 84 + 50 * count
        if expected == size:
            if count > max_faces:
                raise _too_large("triangles", count, max_faces)
            if count == 0:
                raise _reject("empty_mesh", "the binary STL holds no triangles")
            return
        if not ascii_like:
            raise _reject(
                "truncated_mesh",
                f"binary STL declares {count} triangles ({expected} bytes) but the file has "
                f"{size} bytes: it is truncated or not an STL file",
            )
    elif not ascii_like:
        raise _reject("truncated_mesh", f"a binary STL has at least 84 bytes; this file has {size}")


def _ply_header(head: bytes) -> tuple[list[str], int]:
    if not (head.startswith(b"ply\n") or head.startswith(b"ply\r\n")):
        raise _reject("malformed_mesh", "a PLY file must start with the line 'ply'")
    end = head.find(b"end_header")
    if end < 0:
        raise _reject(
            "malformed_mesh",
            f"no 'end_header' in the first {HEADER_BYTES} bytes: the PLY header is "
            "malformed or absurdly long",
        )
    newline = head.find(b"\n", end)
    header_len = (newline + 1) if newline >= 0 else len(head)
    try:
        text = head[:end].decode("ascii")
    except UnicodeDecodeError:
        raise _reject("malformed_mesh", "the PLY header is not ASCII text") from None
    return [line.strip() for line in text.splitlines() if line.strip()], header_len


def _precheck_ply(head: bytes, size: int, max_vertices: int, max_faces: int) -> None:
    lines, header_len = _ply_header(head)
    fmt = "ascii"
    elements: list[dict[str, Any]] = []
    for line in lines[1:]:
        words = line.split()
        if words[0] == "format" and len(words) >= 2:
            fmt = words[1]
        elif words[0] == "element":
            if len(words) != 3 or not words[2].isdigit():
                raise _reject("malformed_mesh", f"bad PLY header line {line!r}")
            elements.append({"name": words[1], "count": int(words[2]), "props": []})
        elif words[0] == "property":
            if not elements:
                raise _reject("malformed_mesh", f"PLY property before any element: {line!r}")
            elements[-1]["props"].append(words[1:])
    limits = {"vertex": (max_vertices, "vertices"), "face": (max_faces, "faces")}
    for element in elements:
        name, count = element["name"], element["count"]
        if name in limits and count > limits[name][0]:
            raise _too_large(limits[name][1], count, limits[name][0])
        if count > max(max_vertices, max_faces) * 4:
            raise _too_large(f"'{name}' elements", count, max(max_vertices, max_faces) * 4)
    if fmt.startswith("binary"):
        needed = header_len + sum(_ply_min_bytes(e) for e in elements)
        if size < needed:
            raise _reject(
                "truncated_mesh",
                f"the PLY header declares data of at least {needed} bytes but the file has "
                f"{size}: it is truncated",
            )


def _ply_min_bytes(element: Mapping[str, Any]) -> int:
    """Smallest possible byte size of a binary PLY element (lists of length 3)."""
    per_row = 0
    for prop in element["props"]:
        if prop and prop[0] == "list" and len(prop) >= 3:
            per_row += _PLY_SIZES.get(prop[1], 1) + 3 * _PLY_SIZES.get(prop[2], 1)
        elif prop:
            per_row += _PLY_SIZES.get(prop[0], 1)
    return int(element["count"]) * per_row


def _precheck_off(head: bytes, max_vertices: int, max_faces: int) -> None:
    text = head.decode("ascii", errors="replace")
    tokens: list[str] = []
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if line:
            tokens.extend(line.split())
        if len(tokens) >= 4:
            break
    if not tokens or not tokens[0].endswith("OFF"):
        raise _reject("malformed_mesh", "an OFF file must start with 'OFF'")
    counts = tokens[1:4]
    if len(counts) < 2 or not all(t.isdigit() for t in counts[:2]):
        raise _reject("malformed_mesh", "the OFF header must give the vertex and face counts")
    vertices, faces = int(counts[0]), int(counts[1])
    if vertices > max_vertices:
        raise _too_large("vertices", vertices, max_vertices)
    if faces > max_faces:
        raise _too_large("faces", faces, max_faces)


def _precheck_glb(head: bytes, size: int) -> None:
    if len(head) < 20 or head[:4] != b"glTF":
        raise _reject("malformed_mesh", "a GLB file must start with the 'glTF' magic")
    _, length = struct.unpack_from("<II", head, 4)
    if length != size:
        raise _reject(
            "truncated_mesh",
            f"the GLB header declares {length} bytes but the file has {size}",
        )


# --------------------------------------------------------- gate 3: the sandbox


def _safe_reference(ref: str) -> bool:
    """Whether a file reference inside a mesh stays inside the file's own folder."""
    return bool(ref) and _UNSAFE_REFERENCE.search(ref) is None


def _inspect_obj(data: bytes, max_vertices: int, max_faces: int) -> list[str]:
    warnings: list[str] = []
    vertices = data.count(b"\nv ") + data.startswith(b"v ")
    faces = data.count(b"\nf ") + data.startswith(b"f ")
    if vertices > max_vertices:
        raise _too_large("vertices", vertices, max_vertices)
    if faces > max_faces:
        raise _too_large("faces", faces, max_faces)
    for match in re.finditer(rb"(?m)^[ \t]*mtllib[ \t]+([^\r\n]*)", data):
        ref = match.group(1).decode("utf-8", errors="replace").strip()
        if not _safe_reference(ref):
            raise _reject(
                "external_reference",
                f"the OBJ references the material file {ref!r} outside itself; the server "
                "never reads referenced files — remove the 'mtllib' line (materials are "
                "ignored anyway)",
            )
        warnings.append(f"material library {ref!r} ignored (only geometry is used)")
    return warnings


def _gltf_json(data: bytes, fmt: str) -> dict[str, Any]:
    if fmt == "glb":
        if len(data) < 20:
            raise _reject("truncated_mesh", "the GLB file is too short")
        chunk_len, chunk_type = struct.unpack_from("<II", data, 12)
        if chunk_type != 0x4E4F534A or 20 + chunk_len > len(data):
            raise _reject("malformed_mesh", "the GLB file's first chunk is not valid JSON")
        raw = data[20 : 20 + chunk_len]
    else:
        raw = data
    try:
        doc = json.loads(raw)
    except (ValueError, UnicodeDecodeError) as exc:
        raise _reject("malformed_mesh", f"the glTF JSON is not valid: {exc}") from None
    if not isinstance(doc, dict):
        raise _reject("malformed_mesh", "the glTF JSON must be an object")
    return doc


def _inspect_gltf(data: bytes, fmt: str, max_vertices: int) -> list[str]:
    doc = _gltf_json(data, fmt)
    for kind in ("buffers", "images"):
        entries = doc.get(kind) or []
        if not isinstance(entries, list):
            raise _reject("malformed_mesh", f"glTF '{kind}' must be a list")
        for i, entry in enumerate(entries):
            uri = entry.get("uri") if isinstance(entry, dict) else None
            if uri is not None and not (isinstance(uri, str) and uri.startswith("data:")):
                raise _reject(
                    "external_reference",
                    f"glTF {kind}[{i}] references the external file {str(uri)[:80]!r}; the "
                    "server never reads referenced files — upload a self-contained .glb (or "
                    "a .gltf with data: URIs)",
                )
    for accessor in doc.get("accessors") or []:
        count = accessor.get("count") if isinstance(accessor, dict) else None
        if isinstance(count, int) and count > 3 * max_vertices:
            raise _too_large("accessor elements", count, 3 * max_vertices)
    _check_gltf_textures(doc, data, fmt)
    return []


def _check_gltf_textures(doc: Mapping[str, Any], data: bytes, fmt: str) -> None:
    """Holds every embedded image to the texture limits, then decodes each (in the child).

    The sizes come from the image headers (nothing is decompressed until every image
    has passed), so a 12 000 × 12 000 PNG of 450 KB is refused without allocating it.
    """
    from placeit.engine.textures import (
        TextureError,
        check_textures,
        decode_image,
        read_image_header,
    )

    blobs = _gltf_image_blobs(doc, data, fmt)
    try:
        headers = [read_image_header(blob, name) for name, blob in blobs]
        check_textures(headers)
        for (_, blob), header in zip(blobs, headers, strict=True):
            decode_image(blob, header)
    except TextureError as exc:
        raise _reject(exc.code, str(exc)) from None


def _data_uri_bytes(uri: str, where: str) -> bytes:
    head, sep, payload = uri.partition(",")
    if not sep or not head.endswith(";base64"):
        raise _reject("malformed_mesh", f"glTF {where} has a data: URI that is not base64")
    try:
        return base64.b64decode(payload, validate=True)
    except ValueError:
        raise _reject("malformed_mesh", f"glTF {where} has invalid base64 data") from None


def _glb_binary_chunk(data: bytes) -> bytes:
    """The BIN chunk of a GLB (empty when it has none)."""
    (json_len,) = struct.unpack_from("<I", data, 12)
    start = 20 + json_len
    if len(data) < start + 8:
        return b""
    length, kind = struct.unpack_from("<II", data, start)
    if kind != 0x004E4942 or start + 8 + length > len(data):
        raise _reject("malformed_mesh", "the GLB file's second chunk is not a valid BIN chunk")
    return data[start + 8 : start + 8 + length]


def _gltf_image_blobs(doc: Mapping[str, Any], data: bytes, fmt: str) -> list[tuple[str, bytes]]:
    """``(name, encoded bytes)`` of every image of a glTF.

    Runs after :func:`_inspect_gltf`'s reference check: every ``uri`` left is a
    ``data:`` URI, and a buffer without one is the GLB's own binary chunk.
    """
    images = doc.get("images") or []
    if not images:
        return []
    buffers: list[bytes | None] = []
    for i, buffer in enumerate(doc.get("buffers") or []):
        uri = buffer.get("uri") if isinstance(buffer, dict) else None
        if isinstance(uri, str):
            buffers.append(_data_uri_bytes(uri, f"buffers[{i}]"))
        else:
            buffers.append(_glb_binary_chunk(data) if fmt == "glb" and i == 0 else None)
    views = doc.get("bufferViews") or []
    out: list[tuple[str, bytes]] = []
    for i, image in enumerate(images):
        name = f"images[{i}]"
        if not isinstance(image, dict):
            raise _reject("malformed_mesh", f"glTF {name} must be an object")
        if isinstance(image.get("uri"), str):
            out.append((name, _data_uri_bytes(image["uri"], name)))
            continue
        index = image.get("bufferView")
        view = views[index] if isinstance(index, int) and 0 <= index < len(views) else None
        if not isinstance(view, dict):
            raise _reject("malformed_mesh", f"glTF {name} has neither a uri nor a valid bufferView")
        source = view.get("buffer")
        buffer = buffers[source] if isinstance(source, int) and 0 <= source < len(buffers) else None
        offset, length = view.get("byteOffset", 0), view.get("byteLength")
        if (
            buffer is None
            or not isinstance(offset, int)
            or not isinstance(length, int)
            or offset < 0
            or length < 0
            or offset + length > len(buffer)
        ):
            raise _reject("malformed_mesh", f"glTF {name}'s bufferView {index} is out of range")
        out.append((name, buffer[offset : offset + length]))
    return out


def _mesh_error_code(message: str) -> str:
    text = message.lower()
    if "unable to allocate" in text or "memoryerror" in text or "cannot allocate" in text:
        return "mesh_too_complex"
    if "millimetres" in text or "across (limit" in text:
        return "mesh_out_of_scale"
    if "non-finite" in text:
        return "mesh_non_finite"
    if "flat" in text or "degenerate" in text or "volume" in text:
        return "mesh_degenerate"
    if "limits are" in text:
        return "mesh_too_large"
    if "no triangles" in text or "empty" in text:
        return "empty_mesh"
    return "invalid_mesh"


def inspect_and_validate(
    data: bytes, fmt: str, sha256: str, scale: float, *, max_vertices: int, max_faces: int
) -> dict[str, Any]:
    """Checks references and counts, parses from bytes and validates (runs in the child).

    Returns:
        The mesh report (``MeshReport.to_dict()`` plus ``scale``).

    Raises:
        MeshRejected: The file is refused (422).
    """
    from placeit.engine.meshes import MeshError, load_mesh_bytes, validate_mesh

    warnings: list[str] = []
    if fmt == "obj":
        warnings += _inspect_obj(data, max_vertices, max_faces)
    elif fmt in ("gltf", "glb"):
        warnings += _inspect_gltf(data, fmt, max_vertices)
    try:
        mesh = load_mesh_bytes(data, fmt)
        if len(mesh.vertices) > max_vertices or len(mesh.faces) > max_faces:
            raise _too_large("vertices/faces", max(len(mesh.vertices), len(mesh.faces)), max_faces)
        report = validate_mesh(mesh, sha256, scale=scale).to_dict()
    except MeshError as exc:
        message = str(exc)
        code = _mesh_error_code(message)
        if code == "mesh_out_of_scale":
            message += (
                f" — upload it again with ?scale=0.001 (the scale the report is computed "
                f"at; this upload used scale={scale:g}) and use the same scale in the scenario"
            )
        raise _reject(code, message) from None
    report["warnings"] = [*report.get("warnings", []), *warnings]
    report["scale"] = scale
    return report
