"""Resolve a scenario spec into simulation-ready geometry and physical parameters."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from placeit.engine.library import (
    MeshEventFn,
    body_geometry,
    default_cache_dir,
    default_decomposition_timeout_s,
    load_unscaled,
)
from placeit.engine.meshes import MAX_OBJECT_HULLS, BodyGeometry, MeshError
from placeit.schemas.scenario import Friction, ScenarioSpec


@dataclass(frozen=True)
class ResolvedScenario:
    """A scenario with its meshes loaded, validated and scaled.

    Attributes:
        spec: the scenario.
        object: the dynamic object's geometry (with convex hulls).
        support: the static support's geometry.
        mass: object mass, kg.
        object_friction: object friction coefficients.
        support_friction: support friction coefficients.
    """

    spec: ScenarioSpec
    object: BodyGeometry
    support: BodyGeometry
    mass: float
    object_friction: Friction
    support_friction: Friction

    def metadata(self) -> dict[str, object]:
        """What a dataset records about its scenario (mesh identities, scale, physics)."""
        return {
            "name": self.spec.name,
            "object": {
                "source": self.object.source,
                "sha256": self.object.sha256,
                "scale": self.spec.object.scale,
                "mass_kg": self.mass,
                "friction": self.object_friction.model_dump(),
                "licence": self.object.licence,
            },
            "support": {
                "source": self.support.source,
                "sha256": self.support.sha256,
                "scale": self.spec.support.scale,
                "friction": self.support_friction.model_dump(),
                "pose": self.spec.support.pose.model_dump(),
                "licence": self.support.licence,
            },
            "measure_resolution": list(self.spec.measure_resolution),
        }


def resolve_scenario(
    spec: ScenarioSpec,
    *,
    mesh_dir: Path | None = None,
    cache_dir: Path | None = None,
    on_mesh_event: MeshEventFn | None = None,
    decomposition_timeout_s: float | None = None,
) -> ResolvedScenario:
    """Load the meshes of ``spec``.

    Args:
        spec: the scenario.
        mesh_dir: store of uploaded meshes (for ``mesh_id`` references).
        cache_dir: cache of convex decompositions (default: ``default_cache_dir()``).
        on_mesh_event: told when a convex decomposition starts and ends (seconds to
            minutes on a mesh's first use) and of every validation warning.
        decomposition_timeout_s: time limit of each convex decomposition, s (default:
            ``default_decomposition_timeout_s()``, 600 s or
            ``PLACEIT_DECOMPOSITION_TIMEOUT_S``).

    Raises:
        MeshError: a mesh is missing, malformed or unusable, or a mass is missing.
    """
    cache = cache_dir if cache_dir is not None else default_cache_dir()
    timeout_s = (
        decomposition_timeout_s
        if decomposition_timeout_s is not None
        else default_decomposition_timeout_s()
    )
    obj_raw = load_unscaled(spec.object.mesh, mesh_dir=mesh_dir)
    sup_raw = load_unscaled(spec.support.mesh, mesh_dir=mesh_dir)
    mass = spec.object.mass if spec.object.mass is not None else obj_raw.mass
    if mass is None:
        raise MeshError(
            f"scenario {spec.name!r}: give the object's mass in kg (object.mass); only "
            "built-in YCB meshes have a default mass"
        )
    obj = body_geometry(
        obj_raw,
        spec.object.scale,
        need_hulls=True,
        cache_dir=cache,
        max_hulls=MAX_OBJECT_HULLS,
        on_event=on_mesh_event,
        role="object",
        decomposition_timeout_s=timeout_s,
    )
    sup = body_geometry(
        sup_raw,
        spec.support.scale,
        need_hulls=spec.sim.support_collision == "hulls",
        cache_dir=cache,
        simplify_hulls=False,  # static: its parts' vertex count costs little
        on_event=on_mesh_event,
        role="support",
        decomposition_timeout_s=timeout_s,
    )
    return ResolvedScenario(
        spec=spec,
        object=obj,
        support=sup,
        mass=float(mass),
        object_friction=spec.object.friction or obj_raw.friction or Friction(),
        support_friction=spec.support.friction or sup_raw.friction or Friction(),
    )
