"""An object written out as files: a scenario's ``object`` entry with hulls of one's choice.

Imported by the benchmarks as a sibling module: ``step_cost.py`` (the job's hulls made
coarser) and ``decompositions.py`` (another convex decomposition).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import trimesh

from placeit.schemas.scenario import Friction

__all__ = ["object_with_hulls"]


def object_with_hulls(
    mesh: trimesh.Trimesh,
    hulls: Sequence[trimesh.Trimesh],
    mass: float,
    friction: Friction,
    folder: Path,
    stem: str,
) -> dict[str, Any]:
    """The mesh and its hulls written to ``folder`` as OBJ files; the ``object`` entry.

    Args:
        mesh: the visual mesh, in the frame of the hulls, m.
        hulls: the convex parts the object collides with.
        mass: kg.
        friction: lateral, spinning and rolling friction.
        folder: where the files go (``stem``.obj, ``stem``-hull-i.obj).
        stem: the files' common name.
    """
    mesh_file = folder / f"{stem}.obj"
    mesh.export(mesh_file)
    files = []
    for i, hull in enumerate(hulls):
        path = folder / f"{stem}-hull-{i}.obj"
        hull.export(path)
        files.append(str(path))
    return {
        "mesh": str(mesh_file),
        "hulls": files,
        "mass": float(mass),
        "friction": [friction.lateral, friction.spinning, friction.rolling],
    }
