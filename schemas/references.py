"""How a field names a mesh: the marker every mesh-valued field carries, and the upload id.

The rule (issue 32): through the REST API a mesh is named only by the id of a mesh the
caller uploaded, or by a built-in name — never by a server file path, which would let
one tenant read another's upload or any file the server can read. Local specs
(``placeit run FILE``, ``placeit submit FILE``) keep file paths.

Every field whose value names a mesh carries a :class:`MeshReference` in its
``Annotated`` metadata, saying whether it accepts a file path. The request models
of the API (:mod:`placeit.schemas.api`) reach only fields marked
``accepts_paths=False``; a test walks them (``tests/schemas/test_mesh_references.py``)
and also fails on any unmarked string field whose name or description speaks of a
path or a mesh, so a mesh field added later cannot reach the API unmarked.

A hand mesh names an upload as ``mesh_id:<sha256>`` (:data:`MESH_ID_PREFIX`), the
way it names a file of the ``pybullet_data`` package as ``pybullet_data:<path>``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

__all__ = ["MESH_ID_PREFIX", "SHA256_PATTERN", "MeshReference", "uploaded_mesh_id"]

SHA256_PATTERN = r"^[0-9a-f]{64}$"
"""An uploaded mesh's id: the lowercase sha256 hex digest of its bytes."""

MESH_ID_PREFIX = "mesh_id:"
"""Prefix of a string mesh reference that names an uploaded mesh (``mesh_id:<sha256>``)."""

_MESH_ID_REF = re.compile(r"mesh_id:([0-9a-f]{64})")


@dataclass(frozen=True)
class MeshReference:
    """Metadata of a field whose value names a mesh.

    Attributes:
        accepts_paths: whether the field accepts a file path. Only fields of local
            specs do; no field reachable from an API request model may.
    """

    accepts_paths: bool


def uploaded_mesh_id(reference: str) -> str | None:
    """The upload id a string mesh reference names (``mesh_id:<sha256>``), if it names one.

    Args:
        reference: a mesh reference, e.g. ``"mesh_id:9f2c…"`` or
            ``"pybullet_data:franka_panda/meshes/collision/hand.obj"``.

    Returns:
        The 64-character upload id, or ``None`` when the reference is not an upload id.
    """
    match = _MESH_ID_REF.fullmatch(reference)
    return match.group(1) if match else None
