"""Repair of the meshes users actually have: holes, flipped triangles, split vertices.

A scan or an exported CAD surface is often not a closed solid: a missing triangle, a
seam whose vertices are duplicated, triangles wound the wrong way. Such a mesh has no
volume, so its mass properties come from its convex decomposition, CoACD works hard on
it (minutes, many parts) and renders show the holes. :func:`repair_mesh` does what can
be done without changing the shape:

1. merge duplicate vertices (the seams of a triangle soup) and drop degenerate and
   duplicate triangles (trimesh);
2. close every boundary loop with a fan of triangles around the loop's centroid
   (``trimesh.repair.stitch``, one new vertex per hole);
3. make the winding consistent and the normals point outwards (trimesh);
4. check the result is a closed 2-manifold solid with manifold3d (the kernel the
   boolean unions of convex parts use), which also gives its volume.

It never moves a vertex: a hole is closed by a flat-ish fan, which is right for the
small holes of scans and exports and visible for large ones (the report says how many
faces were added). The mesh's frame and units are kept.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import trimesh

from placeit.engine.meshes import MeshError

__all__ = ["RepairReport", "RepairedMesh", "repair_mesh"]

logger = logging.getLogger(__name__)

#: Vertices closer than this (in the mesh's units) are merged.
MERGE_DIGITS = 8


@dataclass(frozen=True)
class RepairReport:
    """What :func:`repair_mesh` changed (volumes in the mesh's units cubed).

    Attributes:
        vertices_before, vertices_after: vertex counts.
        faces_before, faces_after: triangle counts.
        faces_added: triangles added to close holes.
        faces_removed: degenerate or duplicate triangles dropped.
        vertices_merged: duplicate vertices merged away.
        holes_filled: boundary loops closed.
        faces_flipped: triangles whose winding was reversed (consistent, outward).
        watertight_before, watertight_after: closed with consistent winding (trimesh).
        manifold_after: manifold3d accepts the result as a solid.
        volume_before, volume_after: enclosed volume when watertight, else None.
    """

    vertices_before: int
    vertices_after: int
    faces_before: int
    faces_after: int
    faces_added: int
    faces_removed: int
    vertices_merged: int
    holes_filled: int
    faces_flipped: int
    watertight_before: bool
    watertight_after: bool
    manifold_after: bool
    volume_before: float | None
    volume_after: float | None

    @property
    def changed(self) -> bool:
        """Whether the repair changed anything."""
        return bool(
            self.faces_added or self.faces_removed or self.vertices_merged or self.faces_flipped
        )

    def to_dict(self) -> dict[str, object]:
        """A JSON-ready dict (field name → value)."""
        return {**self.__dict__, "changed": self.changed}

    def summary(self) -> str:
        """One sentence for logs and the command line."""
        if not self.changed:
            return "nothing to repair" + (" (watertight)" if self.watertight_after else "")
        volume = "" if self.volume_after is None else f", volume {self.volume_after:.6g}"
        return (
            f"merged {self.vertices_merged} vertices, removed {self.faces_removed} and "
            f"added {self.faces_added} faces ({self.holes_filled} holes), flipped "
            f"{self.faces_flipped}; watertight {self.watertight_before} -> "
            f"{self.watertight_after}{volume}"
        )


@dataclass(frozen=True)
class RepairedMesh:
    """A repaired mesh and what was done to it."""

    mesh: trimesh.Trimesh
    report: RepairReport


def _volume(mesh: trimesh.Trimesh) -> float | None:
    return float(abs(mesh.volume)) if mesh.is_watertight else None


def _is_manifold_solid(mesh: trimesh.Trimesh) -> tuple[bool, float | None]:
    """manifold3d's verdict on ``mesh`` and its volume (None when not a solid)."""
    import manifold3d

    solid = manifold3d.Manifold(
        manifold3d.Mesh(
            vert_properties=np.asarray(mesh.vertices, dtype=np.float32),
            tri_verts=np.asarray(mesh.faces, dtype=np.uint32),
        )
    )
    ok = solid.status() == manifold3d.Error.NoError and not solid.is_empty()
    return ok, (float(solid.volume()) if ok else None)


def repair_mesh(mesh: trimesh.Trimesh) -> RepairedMesh:
    """Merge vertices, drop bad triangles, fill holes and orient a mesh outwards.

    Args:
        mesh: the mesh, (V, 3) vertices and (F, 3) faces, any units; not modified.

    Returns:
        The repaired copy and a :class:`RepairReport`.

    Raises:
        MeshError: the mesh has no triangles left after dropping degenerate ones.
    """
    before_v, before_f = len(mesh.vertices), len(mesh.faces)
    watertight_before = bool(mesh.is_watertight)
    volume_before = _volume(mesh)

    work = trimesh.Trimesh(
        np.asarray(mesh.vertices, dtype=np.float64).copy(),
        np.asarray(mesh.faces, dtype=np.int64).copy(),
        process=False,
    )
    work.merge_vertices(digits_vertex=MERGE_DIGITS)
    merged = before_v - len(work.vertices)
    work.update_faces(work.nondegenerate_faces())
    work.update_faces(work.unique_faces())
    work.remove_unreferenced_vertices()
    removed = before_f - len(work.faces)
    if len(work.faces) == 0:
        raise MeshError("the mesh has no triangles left once its degenerate ones are removed")

    cleaned = np.asarray(work.faces).copy()
    holes = 0
    added = 0
    if not work.is_watertight:
        trimesh.repair.fix_winding(work)  # stitched fans follow their boundary's winding
        loops = len(trimesh.graph.connected_components(_boundary_edges(work)))
        fan, new_vertices = trimesh.repair.stitch(work, insert_vertices=True)
        if len(fan):
            holes, added = loops, len(fan)
            work = trimesh.Trimesh(
                np.vstack([work.vertices, new_vertices]),
                np.vstack([work.faces, fan]),
                process=False,
            )
    trimesh.repair.fix_winding(work)
    trimesh.repair.fix_normals(work)
    flipped = int(np.count_nonzero(~_same_cycles(cleaned, np.asarray(work.faces)[: len(cleaned)])))
    watertight_after = bool(work.is_watertight)
    manifold_after, manifold_volume = _is_manifold_solid(work)
    volume_after = _volume(work) if watertight_after else manifold_volume
    report = RepairReport(
        vertices_before=before_v,
        vertices_after=len(work.vertices),
        faces_before=before_f,
        faces_after=len(work.faces),
        faces_added=added,
        faces_removed=removed,
        vertices_merged=merged,
        holes_filled=holes,
        faces_flipped=flipped,
        watertight_before=watertight_before,
        watertight_after=watertight_after,
        manifold_after=manifold_after,
        volume_before=volume_before,
        volume_after=volume_after,
    )
    logger.info(report.summary(), extra={"action": "mesh_repair", **report.to_dict()})
    return RepairedMesh(mesh=work, report=report)


def _boundary_edges(mesh: trimesh.Trimesh) -> np.ndarray:
    """(E, 2) vertex pairs of the edges used by one triangle only."""
    edges = np.sort(np.asarray(mesh.edges), axis=1)
    unique, counts = np.unique(edges, axis=0, return_counts=True)
    return unique[counts == 1]


def _same_cycles(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(F,) bool: row ``i`` of ``a`` and ``b`` lists one triangle in the same cyclic order."""
    return np.any([np.all(np.roll(a, k, axis=1) == b, axis=1) for k in range(3)], axis=0)
