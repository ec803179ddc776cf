"""The scenario's scene in MuJoCo: the same convex parts, masses and frames as the Bullet scene.

The model is built in memory (``mujoco.MjSpec``, MuJoCo's programmatic MJCF) from a
:class:`~placeit.engine.scene.ResolvedScenario`, the resolution both engines share:

- the object is one free body whose frame is its *body frame* — origin at the centre
  of mass, axes along the principal axes of inertia — with one ``mesh`` geom per
  convex part (the scenario's hulls), the scenario's mass and the principal moments of
  the solid's inertia: the body of :mod:`placeit.engine.body`
  (:func:`~placeit.engine.body.object_body`), the one the Bullet scene simulates;
- the support is static (geoms of the world body) at its pose: its convex hull when it
  is convex, else one ``mesh`` geom per convex part (``sim.support_collision ==
  "hulls"``; MuJoCo collides meshes as convex hulls, so ``"trimesh"`` has no
  counterpart and is refused);
- friction is the pair's coefficients combined by Bullet's rule
  (:func:`combined_friction`), set on the object's geoms with a higher ``priority``
  so that MuJoCo uses them as they are; ``condim`` 6 gives every contact its
  torsional and rolling friction;
- gravity ``sim.gravity`` along world -z; time step ``sim.dt / settings.substeps``.

Frames (docs/design.md §3): a stored pose is the object mesh frame in the support frame.
MuJoCo's free joint holds the body frame in the world: ``qpos = [x, y, z, qw, qx, qy,
qz]`` (MuJoCo orders quaternions ``w, x, y, z``; this module is the only place that
reorders them) and ``qvel = [v, ω]`` with the linear velocity of the centre of mass
in the world and the angular velocity in the *body* frame.

This module does not import PyBullet, directly or through another module.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Literal

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from placeit.engine.body import (
    ObjectFrames,
    SceneGeometry,
    canonical_quat,
    object_mass_properties,
    rotate,
)
from placeit.engine.meshes import BodyGeometry
from placeit.engine.scene import ResolvedScenario
from placeit.schemas.scenario import Friction, SimParams

logger = logging.getLogger(__name__)

#: The body frame's name of old (one dataclass for both engines now).
BodyFrames = ObjectFrames

__all__ = [
    "CONTACT_SENSOR",
    "OBJECT_BODY",
    "BodyFrames",
    "MujocoScene",
    "MujocoSettings",
    "canonical_quat",
    "combined_friction",
    "object_mass_properties",
    "rotate",
    "wxyz_to_xyzw",
    "xyzw_to_wxyz",
]

#: Name of the object's body (and its free joint) in the model.
OBJECT_BODY = "object"
#: Name of the contact sensor between the object and the support.
CONTACT_SENSOR = "support_contact"
#: Bullet clamps every combined friction coefficient to this (btManifoldResult).
_BULLET_MAX_FRICTION = 10.0
#: Contact sensor settings: data = found | dist, reduce = mindist, one slot.
_SENSOR_DATA = (1 << int(mujoco.mjtConDataField.mjCONDATA_FOUND)) | (
    1 << int(mujoco.mjtConDataField.mjCONDATA_DIST)
)
_SENSOR_REDUCE_MINDIST = 1

_CONES = {"elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC, "pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL}
_INTEGRATORS = {
    "euler": mujoco.mjtIntegrator.mjINT_EULER,
    "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
}


@dataclass(frozen=True)
class MujocoSettings:
    """Solver and contact settings of the MuJoCo scene (RESULTS.md, issue 19 §1).

    The defaults were chosen for contact accuracy at rest — resting objects must not
    creep, sink or rock — at less CPU per evaluation than Bullet; the study that picked them
    (drift of resting boxes and mugs, creep on a slope, per setting) is
    ``benchmarks/engines.py --study``.

    Attributes:
        substeps: MuJoCo steps per ``SimParams.dt`` (the time step is
            ``dt / substeps``); step counts of ``SimParams``/``DRParams`` stay in
            units of ``dt``.
        integrator: ``implicitfast`` (MuJoCo's recommended default; implicit in the
            velocity-dependent forces) or ``euler``.
        cone: friction cone; ``elliptic`` is the physical (and MuJoCo's recommended)
            one, ``pyramidal`` its linearisation.
        impratio: ratio of frictional to normal constraint impedance; above 1 it
            makes friction harder, which reduces MuJoCo's slow slip under a static
            tangential load (elliptic cones only).
        noslip_iterations: iterations of the no-slip post-processing solver (0: off);
            it removes the residual slip of soft friction.
        iterations: main solver iterations at most.
        tolerance: main solver tolerance.
        solref: contact reference ``(timeconst s, dampratio)``; timeconst must be at
            least twice the time step (MuJoCo enforces it).
        solimp: contact impedance ``(d0, dwidth, width m, midpoint, power)``; higher
            impedance means less penetration at rest.
        condim: contact dimensionality: 6 = normal, 2 sliding, torsional, 2 rolling.
        touch_distance: contacts are also reported (without force: MuJoCo's ``gap``)
            up to this distance, m; the object "touches" the support when one is. 0:
            touching means a contact (MuJoCo's soft contacts penetrate at rest); a gap
            costs a third more collision time.
        warmstart: warm-start the solver from the previous step's accelerations.
    """

    substeps: int = 1
    integrator: Literal["euler", "implicitfast"] = "implicitfast"
    cone: Literal["elliptic", "pyramidal"] = "elliptic"
    impratio: float = 10.0
    noslip_iterations: int = 3
    iterations: int = 100
    tolerance: float = 1e-8
    solref: tuple[float, float] = (0.01, 1.0)
    solimp: tuple[float, float, float, float, float] = (0.95, 0.99, 0.001, 0.5, 2.0)
    condim: Literal[1, 3, 4, 6] = 6
    touch_distance: float = 0.0
    warmstart: bool = True

    def __post_init__(self) -> None:
        if self.substeps < 1:
            raise ValueError(f"substeps must be at least 1, got {self.substeps}")
        if self.cone not in _CONES:
            raise ValueError(f"cone must be one of {sorted(_CONES)}, got {self.cone!r}")
        if self.integrator not in _INTEGRATORS:
            raise ValueError(
                f"integrator must be one of {sorted(_INTEGRATORS)}, got {self.integrator!r}"
            )
        if self.condim not in (1, 3, 4, 6):
            raise ValueError(f"condim must be 1, 3, 4 or 6, got {self.condim}")
        if self.impratio < 1.0 or self.noslip_iterations < 0 or self.iterations < 1:
            raise ValueError(
                "impratio must be ≥ 1, noslip_iterations ≥ 0 and iterations ≥ 1; got "
                f"{self.impratio}, {self.noslip_iterations}, {self.iterations}"
            )
        if self.touch_distance < 0.0:
            raise ValueError(f"touch_distance must be ≥ 0 m, got {self.touch_distance}")


def combined_friction(obj: Friction, support: Friction) -> np.ndarray:
    """The contact's friction coefficients, combined as Bullet combines them.

    Bullet (``btManifoldResult``): sliding μ = μ_o·μ_s; torsional = s_o·μ_s + s_s·μ_o;
    rolling = r_o·μ_s + r_s·μ_o; each clamped to 10. Torsional and rolling
    coefficients are lengths (m) in both engines (torque limit = coefficient × normal
    force), so they carry over as they are.

    Returns:
        (3,) [sliding, torsional (m), rolling (m)].
    """
    sliding = obj.lateral * support.lateral
    torsional = obj.spinning * support.lateral + support.spinning * obj.lateral
    rolling = obj.rolling * support.lateral + support.rolling * obj.lateral
    return np.minimum(np.array([sliding, torsional, rolling]), _BULLET_MAX_FRICTION)


def xyzw_to_wxyz(quat: np.ndarray) -> np.ndarray:
    """(…, 4) quaternions ``x, y, z, w`` → MuJoCo's ``w, x, y, z`` (a reordering)."""
    q = np.asarray(quat, dtype=np.float64)
    return np.concatenate([q[..., 3:4], q[..., :3]], axis=-1)


def wxyz_to_xyzw(quat: np.ndarray) -> np.ndarray:
    """(…, 4) MuJoCo quaternions ``w, x, y, z`` → ``x, y, z, w`` (a reordering)."""
    q = np.asarray(quat, dtype=np.float64)
    return np.concatenate([q[..., 1:4], q[..., 0:1]], axis=-1)


class MujocoScene(SceneGeometry):
    """A compiled MuJoCo model of a scenario, with its frame conversions.

    Args:
        scenario: the resolved scenario (the same object the Bullet scene is built from).
        settings: solver and contact settings (default: :class:`MujocoSettings`).

    Raises:
        ValueError: the support has no convex parts to simulate (a concave support
            needs ``sim.support_collision == "hulls"``), or MuJoCo rejected the model.
    """

    def __init__(self, scenario: ResolvedScenario, settings: MujocoSettings | None = None) -> None:
        self.scenario = scenario
        self.sim: SimParams = scenario.spec.sim
        self.settings = settings or MujocoSettings()
        self._set_geometry(
            scenario.object, scenario.mass, scenario.support, scenario.spec.support.pose
        )
        #: Convex parts of the object: vertices (k, 3) in the body frame.
        self.object_parts = self.body.parts
        #: Convex parts of the support: vertices (k, 3) in the support frame, and faces.
        self.support_parts, self._support_faces = _support_parts(scenario.support, self.sim)
        #: (3,) [sliding, torsional, rolling] of every object-support contact.
        self.friction = combined_friction(scenario.object_friction, scenario.support_friction)
        self.timestep = self.sim.dt / self.settings.substeps
        self.spec = self._build_spec()
        try:
            self.model = self.spec.compile()
        except ValueError as exc:
            raise ValueError(f"MuJoCo rejected the scene of {scenario.spec.name!r}: {exc}") from exc
        self.object_body = self.model.body(OBJECT_BODY).id
        sensor = self.model.sensor(CONTACT_SENSOR)
        #: Offset of the contact sensor's [found, dist] in ``sensordata``.
        self.contact_address = int(sensor.adr[0])

        logger.debug(
            "mujoco scene built",
            extra={
                "action": "mujoco_scene",
                "scenario": scenario.spec.name,
                "object_parts": len(self.object_parts),
                "support_parts": len(self.support_parts),
            },
        )

    # -- construction -------------------------------------------------------------

    def _build_spec(self) -> mujoco.MjSpec:
        st, sim = self.settings, self.sim
        spec = mujoco.MjSpec()
        spec.modelname = f"placeit-{self.scenario.spec.name}"
        opt = spec.option
        opt.timestep = self.timestep
        opt.gravity = [0.0, 0.0, -sim.gravity]
        opt.integrator = _INTEGRATORS[st.integrator]
        opt.cone = _CONES[st.cone]
        opt.impratio = st.impratio
        opt.noslip_iterations = st.noslip_iterations
        opt.iterations = st.iterations
        opt.tolerance = st.tolerance
        opt.solver = mujoco.mjtSolver.mjSOL_NEWTON
        # A diverging simulation must show as non-finite states (status "error"), not be
        # silently reset to the model's initial pose.
        opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_AUTORESET)
        if not st.warmstart:
            opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_WARMSTART)
        # The body's inertia is given; geoms carry no mass of their own.
        spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE

        mp = self.mass_properties
        body = spec.worldbody.add_body(name=OBJECT_BODY)
        body.add_freejoint(name=OBJECT_BODY)
        body.explicitinertial = True
        body.mass = mp.mass
        body.ipos = [0.0, 0.0, 0.0]
        body.iquat = [1.0, 0.0, 0.0, 0.0]
        body.inertia = mp.principal_inertia.tolist()
        for i, (vertices, faces) in enumerate(zip(self.body.parts, self.body.faces, strict=True)):
            mesh = spec.add_mesh(name=f"object_part_{i}")
            mesh.uservert = vertices.ravel().tolist()
            mesh.userface = faces.ravel().tolist()
            body.add_geom(
                name=f"object_part_{i}",
                type=mujoco.mjtGeom.mjGEOM_MESH,
                meshname=f"object_part_{i}",
                condim=st.condim,
                friction=self.friction.tolist(),
                priority=1,  # its friction and solver parameters are the contact's
                solref=list(st.solref),
                solimp=list(st.solimp),
                margin=0.0,
                gap=st.touch_distance,
            )
        support_pos = self.support_position.tolist()
        support_quat = xyzw_to_wxyz(self.support_rotation.as_quat()).tolist()
        for i, (vertices, faces) in enumerate(
            zip(self.support_parts, self._support_faces, strict=True)
        ):
            mesh = spec.add_mesh(name=f"support_part_{i}")
            mesh.uservert = vertices.ravel().tolist()
            mesh.userface = faces.ravel().tolist()
            # MuJoCo computes a mesh's inertia even for a static geom; a shell inertia
            # accepts the thin or open parts a support may have.
            mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL
            spec.worldbody.add_geom(
                name=f"support_part_{i}",
                type=mujoco.mjtGeom.mjGEOM_MESH,
                meshname=f"support_part_{i}",
                pos=support_pos,
                quat=support_quat,
                condim=st.condim,
                margin=0.0,
                gap=0.0,
            )
        spec.add_sensor(
            name=CONTACT_SENSOR,
            type=mujoco.mjtSensor.mjSENS_CONTACT,
            objtype=mujoco.mjtObj.mjOBJ_BODY,
            objname=OBJECT_BODY,
            reftype=mujoco.mjtObj.mjOBJ_BODY,
            refname="world",
            intprm=[_SENSOR_DATA, _SENSOR_REDUCE_MINDIST, 1],
        )
        return spec

    def to_xml(self) -> str:
        """The model as MJCF text (for inspection, or to open it in MuJoCo's viewer)."""
        return self.spec.to_xml()

    # -- frame conversion ---------------------------------------------------------

    def body_world_from_object(
        self, position: np.ndarray, quat: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Body frame in the world, from the object frame in the support frame.

        Args:
            position: (n, 3) object-frame origins in the support frame, m.
            quat: (n, 4) object-frame orientations in the support frame, ``x, y, z, w``.

        Returns:
            (n, 3) body (COM) positions in the world, m, and (n, 4) orientations
            ``x, y, z, w`` with ``w ≥ 0``.
        """
        body = self.body_transform_from_object(position, quat)
        return body.position, body.quat()

    def object_from_body_world(
        self, position: np.ndarray, quat: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Object frame in the support frame, from the body frame in the world.

        Args:
            position: (n, 3) body (COM) positions in the world, m.
            quat: (n, 4) body orientations in the world, ``x, y, z, w``.

        Returns:
            (n, 3) positions, m, and (n, 4) quaternions ``x, y, z, w`` with ``w ≥ 0``.
        """
        obj = self.object_transform_from_body(position, quat)
        return obj.position, obj.quat()

    def qpos_from_object(self, position: np.ndarray, quat: np.ndarray) -> np.ndarray:
        """(n, 7) free-joint ``qpos`` for object-frame poses (n, 3), (n, 4) in the support frame."""
        p, q = self.body_world_from_object(position, quat)
        return np.concatenate([p, xyzw_to_wxyz(q)], axis=1)

    def object_from_qpos(self, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Object-frame poses (n, 3), (n, 4) ``x, y, z, w`` in the support frame from ``qpos``."""
        qpos = np.atleast_2d(np.asarray(qpos, dtype=np.float64))
        return self.object_from_body_world(qpos[:, :3], wxyz_to_xyzw(qpos[:, 3:7]))

    def qvel_from_world(
        self, qpos: np.ndarray, linear: np.ndarray, angular: np.ndarray
    ) -> np.ndarray:
        """(n, 6) free-joint ``qvel`` from world-frame velocities of the body.

        Args:
            qpos: (n, 7) the body's poses.
            linear: (n, 3) velocity of the centre of mass in the world, m/s.
            angular: (n, 3) angular velocity in the world, rad/s.
        """
        r_wb = Rotation.from_quat(wxyz_to_xyzw(np.atleast_2d(qpos)[:, 3:7]))
        return np.concatenate([np.atleast_2d(linear), rotate(r_wb.inv(), angular)], axis=1)

    def com_inside_support(self, com: np.ndarray) -> np.ndarray:
        """(n,) bool: centres of mass (n, 3, support frame) inside a concave support's solid.

        A body entirely inside a concave support touches none of its surface; the
        Bullet scene counts it as an overlap by this same test (always False for a
        convex support, whose parts see such a body).
        """
        return self.support.inside_solid(com)

    # -- state --------------------------------------------------------------------

    def new_data(self) -> mujoco.MjData:
        """A fresh ``MjData`` of the model."""
        return mujoco.MjData(self.model)

    def state_size(self, spec: int = int(mujoco.mjtState.mjSTATE_INTEGRATION)) -> int:
        """Length of a state vector of the given ``mjtState`` specification."""
        return int(mujoco.mj_stateSize(self.model, spec))


def _support_parts(
    support: BodyGeometry, sim: SimParams
) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]:
    """The support's convex parts (vertices, faces) in the support frame, as Bullet sees them."""
    if support.is_convex:
        hull = support.mesh.convex_hull
        return (np.asarray(hull.vertices, dtype=np.float64),), (np.asarray(hull.faces),)
    if sim.support_collision != "hulls" or not support.hulls:
        raise ValueError(
            f"support {support.source} is concave: MuJoCo collides meshes as their convex "
            "hulls, so it needs its convex parts. Use sim.support_collision: hulls (the "
            "default) and resolve the scenario with resolve_scenario, which decomposes it"
        )
    vertices = tuple(np.asarray(h.vertices, dtype=np.float64) for h in support.hulls)
    faces = tuple(np.asarray(h.faces) for h in support.hulls)
    return vertices, faces
