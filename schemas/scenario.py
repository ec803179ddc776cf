"""Scenario contract: which object goes on which support, with which physics.

A scenario file (YAML) loads into :class:`ScenarioSpec`::

    name: apple-on-table
    object:  {mesh: meshes/apple.obj, scale: 1.0, mass: 0.1, friction: [1.0, 0.01, 0.001]}
    support: {builtin: table}

A friction list is ``[lateral, spinning, rolling]``, in that order. All quantities
are SI (metres, kilograms, seconds, radians). Quaternions are ``x, y, z, w``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any, Literal, Self

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    SerializerFunctionWrapHandler,
    field_validator,
    model_serializer,
    model_validator,
)

from placeit.schemas.numbers import JsonBool, JsonFloat, JsonInt
from placeit.schemas.references import MeshReference
from placeit.schemas.yaml_text import load_yaml

_SHA256_HEX_LEN = 64


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class MeshRef(_Frozen):
    """Where a mesh comes from: exactly one of ``mesh`` (a file), ``builtin`` or ``mesh_id``.

    A scenario of a local spec; the REST API builds one from its own request model
    (``ScenarioCreate``), which has no file path field.
    """

    mesh: Annotated[str, MeshReference(accepts_paths=True)] | None = Field(
        default=None,
        description="Path of a mesh file any format trimesh reads; relative paths are "
        "relative to the scenario YAML file.",
    )
    builtin: Annotated[str, MeshReference(accepts_paths=False)] | None = Field(
        default=None, description="Name of a built-in mesh (`placeit scenarios meshes`)."
    )
    mesh_id: Annotated[str, MeshReference(accepts_paths=False)] | None = Field(
        default=None, description="sha256 of an uploaded mesh's bytes (REST API)."
    )
    hulls: tuple[Annotated[str, MeshReference(accepts_paths=True)], ...] | None = Field(
        default=None,
        description="Optional convex decomposition files (paths): what Bullet simulates "
        "for an object (at most 16) and for a concave support with support_collision "
        "'hulls'; computed with CoACD and cached when absent.",
    )
    repair: JsonBool = Field(
        default=False,
        description="Repair the mesh before use: merge duplicate vertices, drop degenerate "
        "triangles, fill holes, make the winding consistent and the normals point outwards "
        "(what `placeit mesh repair FILE` does and reports). For scans and exports that "
        "are not watertight.",
    )

    @model_validator(mode="after")
    def _exactly_one_source(self) -> Self:
        given = [k for k in ("mesh", "builtin", "mesh_id") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(
                "give exactly one of 'mesh' (a file path), 'builtin' (a built-in mesh name) "
                "or 'mesh_id' (the id of a mesh uploaded with POST /v1/meshes); "
                f"got {given or 'none'}"
            )
        if self.mesh_id is not None and (
            len(self.mesh_id) != _SHA256_HEX_LEN
            or any(c not in "0123456789abcdef" for c in self.mesh_id)
        ):
            raise ValueError(
                "'mesh_id' must be the id of a mesh uploaded with POST /v1/meshes "
                "(64 lowercase hex characters)"
            )
        return self

    @model_serializer(mode="wrap")
    def _omit_no_repair(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        # ``repair: false`` is left out, so scenarios written before the key existed keep
        # their dumps, hence their jobs' identities and checkpoints.
        out = dict(handler(self))
        if not self.repair:
            out.pop("repair", None)
        return out

    def describe(self) -> str:
        """A short human-readable name of the source."""
        if self.builtin is not None:
            return f"builtin:{self.builtin}"
        if self.mesh_id is not None:
            return f"mesh_id:{self.mesh_id[:12]}"
        return f"file:{self.mesh}"


class Friction(_Frozen):
    """Coulomb friction coefficients as PyBullet uses them (dimensionless).

    Given as a mapping or as a list ``[lateral, spinning, rolling]``, in that order.
    """

    lateral: JsonFloat = Field(default=1.0, ge=0.0, le=10.0, description="Sliding friction.")
    spinning: JsonFloat = Field(default=0.01, ge=0.0, le=10.0, description="Torsional friction.")
    rolling: JsonFloat = Field(default=0.001, ge=0.0, le=10.0, description="Rolling friction.")

    @model_validator(mode="before")
    @classmethod
    def _from_sequence(cls, value: Any) -> Any:
        if isinstance(value, list | tuple):
            if len(value) != 3:
                raise ValueError(
                    "friction as a list must be [lateral, spinning, rolling], "
                    f"got {len(value)} values"
                )
            return {"lateral": value[0], "spinning": value[1], "rolling": value[2]}
        return value


class Pose(_Frozen):
    """A rigid transform: position (m) and quaternion ``x, y, z, w``."""

    position: tuple[JsonFloat, JsonFloat, JsonFloat] = (0.0, 0.0, 0.0)
    quaternion: tuple[JsonFloat, JsonFloat, JsonFloat, JsonFloat] = (0.0, 0.0, 0.0, 1.0)

    @field_validator("position")
    @classmethod
    def _finite_position(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        if not all(math.isfinite(x) and abs(x) < 100.0 for x in v):
            raise ValueError("position must be finite and within ±100 m")
        return v

    @field_validator("quaternion")
    @classmethod
    def _unit_quaternion(
        cls, v: tuple[float, float, float, float]
    ) -> tuple[float, float, float, float]:
        norm = math.sqrt(sum(x * x for x in v))
        if not math.isfinite(norm) or abs(norm - 1.0) > 1e-3:
            raise ValueError(
                f"quaternion must be a unit quaternion in x, y, z, w order (its norm is {norm:.6g})"
            )
        q = tuple(x / norm for x in v)
        if q[3] < 0:
            q = tuple(-x for x in q)
        return q  # type: ignore[return-value]


def _unit_vector(v: tuple[float, float, float], what: str) -> tuple[float, float, float]:
    norm = math.sqrt(sum(x * x for x in v))
    if not math.isfinite(norm) or norm < 1e-9:
        raise ValueError(f"{what} must be a finite non-zero vector, got {list(v)}")
    return (v[0] / norm, v[1] / norm, v[2] / norm)


class ObjectSymmetry(_Frozen):
    """The object's rotational symmetry, declared (else it is detected from the mesh).

    The rotations are about the object's centre of mass, in the object frame; they
    only merge resting poses into classes (``resting_poses``, docs/design.md §6e), never
    change the simulation. ``{axis: [0, 0, 1], order: 1}`` declares "no symmetry".
    """

    axis: tuple[JsonFloat, JsonFloat, JsonFloat] = Field(
        description="Symmetry axis in the object frame (normalised)."
    )
    order: JsonInt = Field(
        ge=0,
        le=64,
        description="Turns about ``axis`` that leave the object unchanged: n = every 360°/n; "
        "0 = every angle (a body of revolution); 1 = none.",
    )
    flip: tuple[JsonFloat, JsonFloat, JsonFloat] | None = Field(
        default=None,
        description="An axis perpendicular to ``axis`` about which a half turn leaves the "
        "object unchanged (a torus or a cylinder is the same upside down), or none.",
    )

    @field_validator("axis")
    @classmethod
    def _unit_axis(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        return _unit_vector(v, "symmetry.axis")

    @model_validator(mode="after")
    def _flip_perpendicular(self) -> Self:
        if self.flip is not None:
            flip = _unit_vector(self.flip, "symmetry.flip")
            if abs(sum(a * b for a, b in zip(flip, self.axis, strict=True))) > 1e-3:
                raise ValueError("symmetry.flip must be perpendicular to symmetry.axis")
            object.__setattr__(self, "flip", flip)
        return self


class ObjectSpec(_Frozen):
    """The dynamic object ``o`` that is placed."""

    mesh: MeshRef
    scale: JsonFloat = Field(default=1.0, gt=0.0, le=100.0, description="Uniform scale factor.")
    mass: JsonFloat | None = Field(
        default=None,
        gt=0.0,
        le=1000.0,
        description="Mass in kg; defaults to the built-in mesh's mass, required for files.",
    )
    friction: Friction | None = Field(
        default=None,
        description="Friction, [lateral, spinning, rolling] or a mapping; defaults to the "
        "built-in's, else 1.0, 0.01, 0.001.",
    )
    symmetry: ObjectSymmetry | None = Field(
        default=None,
        description="The object's rotational symmetry (resting-pose classes only); "
        "default: detected from the mesh.",
    )

    @model_validator(mode="before")
    @classmethod
    def _flatten(cls, value: Any) -> Any:
        return _lift_mesh_ref(value)

    @model_serializer(mode="wrap")
    def _without_default_symmetry(self, handler: SerializerFunctionWrapHandler) -> Any:
        """Leave ``symmetry`` out when not declared: job identities stay as they were."""
        out = handler(self)
        if isinstance(out, dict) and out.get("symmetry") is None:
            out.pop("symmetry", None)
        return out


class SupportSpec(_Frozen):
    """The static support ``s``. Its frame is the mesh file's own frame after scale."""

    mesh: MeshRef
    scale: JsonFloat = Field(default=1.0, gt=0.0, le=100.0, description="Uniform scale factor.")
    friction: Friction | None = Field(
        default=None,
        description="Friction, [lateral, spinning, rolling] or a mapping; defaults to the "
        "built-in's, else 1.0, 0.01, 0.001.",
    )
    pose: Pose = Field(
        default_factory=Pose,
        description="Pose of the support frame in the world (gravity is -z in the world).",
    )

    @model_validator(mode="before")
    @classmethod
    def _flatten(cls, value: Any) -> Any:
        return _lift_mesh_ref(value)


def _lift_mesh_ref(value: Any) -> Any:
    """Accept ``{mesh: path, scale: 1}`` as well as ``{mesh: {mesh: path}, scale: 1}``."""
    if not isinstance(value, dict):
        return value
    if isinstance(value.get("mesh"), dict | MeshRef):
        return value
    ref_keys = ("mesh", "builtin", "mesh_id", "hulls", "repair")
    ref = {k: value[k] for k in ref_keys if k in value}
    rest = {k: v for k, v in value.items() if k not in ref_keys}
    return {**rest, "mesh": ref}


class SimParams(_Frozen):
    """Drop simulation parameters (docs/design.md §4). Defaults are calibrated in RESULTS.md."""

    dt: JsonFloat = Field(default=1.0 / 240.0, gt=1e-5, le=0.05, description="Time step (s).")
    max_steps: JsonInt = Field(default=480, ge=10, le=100_000, description="T, steps at most.")
    window: JsonInt = Field(
        default=60, ge=2, le=10_000, description="δt: steps over which the pose variance is taken."
    )
    sigma_stable: JsonFloat = Field(
        default=1e-6,
        gt=0.0,
        description="σ_st (m² + rad²): a drop is a success when the pose variance over the "
        "window is below it (and the object touches the support).",
    )
    early_exit: JsonBool = Field(
        default=True, description="Stop as soon as the object is at rest over the window, or fell."
    )
    early_rest_factor: JsonFloat = Field(
        default=0.01,
        gt=0.0,
        le=1.0,
        description="Early exit at rest needs σ < early_rest_factor · σ_st (a margin so that "
        "early decisions agree with the full-length simulation).",
    )
    verify_steps: JsonInt = Field(
        default=30,
        ge=0,
        le=10_000,
        description="A success is re-placed at its final pose with zero velocity and no "
        "contact memory, and simulated this many steps; it must stay within verify_distance "
        "and verify_angle, else it is 'unstable' (0 disables). This rejects poses held only "
        "by the solver's warm start, so stored poses are re-placeable.",
    )
    verify_distance: JsonFloat = Field(default=5e-4, gt=0.0, le=0.1, description="m.")
    verify_angle: JsonFloat = Field(default=math.radians(0.5), gt=0.0, le=1.0, description="rad.")
    check_every: JsonInt = Field(
        default=10, ge=1, le=1000, description="How often (steps) the early-exit test runs."
    )
    solver_iterations: JsonInt = Field(default=50, ge=1, le=1000)
    support_collision: Literal["hulls", "trimesh"] = Field(
        default="hulls",
        description="How Bullet sees a concave support. 'hulls': the compound of its convex "
        "parts, exactly as an object is simulated (the procedural supports' designed "
        "parts are exact; a scanned mesh uses its convex decomposition, given or CoACD) — "
        "4-10x faster than 'trimesh' on the built-in concave scenarios with 96-99.6 % of "
        "drops classified alike (RESULTS.md §2b). 'trimesh': its triangles (decimated to "
        "support_max_faces), exact for scanned supports whose decomposition is coarse. "
        "A convex support is one convex shape either way.",
    )
    support_max_faces: JsonInt = Field(
        default=4000,
        ge=0,
        le=1_000_000,
        description="support_collision='trimesh': a concave support with more triangles "
        "is simulated with a quadric decimation to this many (0: the exact mesh). Contact "
        "cost grows with the triangles under the object; at 4000 faces the YCB bowl and "
        "mug deviate by 0.15 mm on average (1.5 mm at most) from their 16k-face scans.",
    )
    contact_window: Literal["last", "all"] = Field(
        default="last",
        description="Where a success must touch the support: 'last', at the window's last "
        "step (our default); 'all', at every step of the window (eq. 2 of the paper as "
        "written; one contact query per step). RESULTS.md (issue 14) measures both.",
    )
    engine: Literal["bullet", "mujoco"] = Field(
        default="bullet",
        description="The physics engine of the search and the DR filter: 'bullet' "
        "(PyBullet, what the calibration and the method comparison used) or 'mujoco' "
        "(MuJoCo, the same convex parts and rules; RESULTS.md, issue 19). The cross-check "
        "stage checks the placements in the other one (columns mj_* for 'bullet', bt_* "
        "for 'mujoco').",
    )
    gravity: JsonFloat = Field(default=9.81, gt=0.0, le=100.0, description="m/s², along -z.")
    overlap_tolerance: JsonFloat = Field(
        default=1e-4,
        ge=0.0,
        le=0.01,
        description="Initial penetration deeper than this (m) is an overlap.",
    )

    @model_validator(mode="after")
    def _window_fits(self) -> Self:
        if self.window >= self.max_steps:
            raise ValueError(
                f"window ({self.window} steps) must be shorter than max_steps ({self.max_steps})"
            )
        return self


class DRParams(_Frozen):
    """Domain-randomisation stability test (paper §III-B, eq. 4). Our defaults."""

    trials: JsonInt = Field(default=10, ge=1, le=1000, description="M, perturbations per pose.")
    steps: JsonInt = Field(default=240, ge=10, le=100_000, description="δt_DR, steps per trial.")
    linear_speed: JsonFloat = Field(
        default=0.1,
        gt=0.0,
        le=10.0,
        description="Translational kick (m/s). The impulse is mass × this, so every object "
        "receives a comparable perturbation whatever its mass.",
    )
    angular_speed: JsonFloat = Field(
        default=1.0,
        gt=0.0,
        le=100.0,
        description="Rotational kick (rad/s) about a world axis through the centre of mass; the "
        "angular impulse is the inertia about that axis × this.",
    )
    sigma_robust: JsonFloat = Field(
        default=1e-3,
        gt=0.0,
        description="σ^DR (m² + rad²): robust when the mean σ_DR over the trials is below it.",
    )
    return_position: JsonFloat = Field(
        default=0.01, gt=0.0, description="A trial 'came back' within this distance (m)."
    )
    return_angle: JsonFloat = Field(
        default=math.radians(10.0), gt=0.0, description="… and within this angle (rad)."
    )
    perturbation: Literal["kick", "paper"] = Field(
        default="kick",
        description="'kick': a velocity kick of linear_speed or angular_speed along/about "
        "one random world axis (our default). 'paper': the paper's state perturbation "
        "X + ε, a displacement of the pose along one random axis, released at rest: a "
        "translation of paper_translation · (mass / paper_reference_mass)^(1/3) m or a "
        "rotation of paper_rotation rad about the centre of mass (RESULTS.md, issue 14).",
    )
    paper_translation: JsonFloat = Field(
        default=0.002,
        gt=0.0,
        le=0.1,
        description="'paper': translation (m) of an object of paper_reference_mass; it "
        "scales with the cube root of the mass (∝ size at a fixed density).",
    )
    paper_rotation: JsonFloat = Field(
        default=math.radians(2.0),
        gt=0.0,
        le=1.0,
        description="'paper': rotation (rad) about a world axis through the centre of mass, "
        "whatever the mass (an angle moves every point by a distance ∝ the object's size).",
    )
    paper_reference_mass: JsonFloat = Field(
        default=0.1, gt=0.0, le=1000.0, description="'paper': the mass (kg) of the reference."
    )
    early_exit: JsonBool = Field(
        default=True,
        description="The fast test: identical trials simulated once, a trial stopped once "
        "the object is at rest (or fell), and a pose decided non-robust as soon as its "
        "trials so far certainly put the mean above sigma_robust. False: every trial runs "
        "all steps (eq. 4 as written; the benchmark's reference).",
    )
    rest_window: JsonInt = Field(
        default=10,
        ge=2,
        le=10_000,
        description="Fast test: steps over which a trial's object must be still to end it.",
    )
    check_every: JsonInt = Field(
        default=5, ge=1, le=1000, description="Fast test: steps between two exit checks."
    )
    rest_linear_speed: JsonFloat = Field(
        default=3e-3, gt=0.0, le=1.0, description="Fast test: at rest below this speed (m/s)."
    )
    rest_angular_speed: JsonFloat = Field(
        default=3e-2, gt=0.0, le=10.0, description="… and this angular speed (rad/s)."
    )
    rest_variance: JsonFloat = Field(
        default=1e-8,
        gt=0.0,
        description="… and σ over the last rest_window steps below this (m² + rad²).",
    )

    @model_validator(mode="after")
    def _rest_window_fits(self) -> Self:
        if self.rest_window > self.steps:
            raise ValueError(
                f"rest_window ({self.rest_window} steps) must not exceed steps ({self.steps})"
            )
        return self


class ScenarioSpec(_Frozen):
    """A placement scenario: object, support, physics and measurement resolution."""

    name: str = Field(min_length=1, max_length=200, pattern=r"^[A-Za-z0-9][A-Za-z0-9_.\-]*$")
    description: str = ""
    object: ObjectSpec
    support: SupportSpec
    sim: SimParams = Field(default_factory=SimParams)
    dr: DRParams = Field(default_factory=DRParams)
    release_height: JsonFloat = Field(
        default=1.0,
        ge=0.0,
        le=20.0,
        description="How far above the support's box grown by the object's radius the naive "
        "space may release the object, in object radii (0 = the grown box only).",
    )
    measure_resolution: tuple[JsonInt, JsonInt, JsonInt, JsonInt, JsonInt, JsonInt] = Field(
        default=(6, 6, 6, 6, 6, 6),
        description="Cells per measure dimension of the fixed measurement archive "
        "(x, y, z normalised to the support box; rotation vector / π).",
    )

    @field_validator("measure_resolution")
    @classmethod
    def _resolution_bounds(cls, v: tuple[int, ...]) -> tuple[int, ...]:
        total = math.prod(v)
        if min(v) < 1 or total > 5_000_000:
            raise ValueError(
                f"measure_resolution must be ≥ 1 per dimension and ≤ 5e6 cells in all (got {total})"
            )
        return v

    @classmethod
    def from_yaml(cls, path: str | Path) -> ScenarioSpec:
        """Load a scenario file; relative mesh paths become relative to the file.

        Raises:
            ValueError: if the file is not a YAML mapping or does not validate.
            FileNotFoundError: if the file does not exist.
        """
        path = Path(path)
        text = path.read_text(encoding="utf-8")
        try:
            data = load_yaml(text)
        except yaml.YAMLError as exc:
            from placeit.schemas.errors import yaml_error_message

            raise ValueError(yaml_error_message(exc, source=path)) from exc
        if not isinstance(data, dict):
            raise ValueError(f"{path}: a scenario file must be a YAML mapping")
        data.setdefault("name", path.stem)
        spec = cls.model_validate(data)
        return spec.resolve_paths(path.parent)

    def resolve_paths(self, base: Path) -> ScenarioSpec:
        """Return a copy whose relative mesh and hull paths are made absolute against ``base``."""

        def fix(ref: MeshRef) -> MeshRef:
            def absolute(p: str) -> str:
                pp = Path(p).expanduser()
                return str(pp if pp.is_absolute() else (base / pp).resolve())

            return ref.model_copy(
                update={
                    "mesh": absolute(ref.mesh) if ref.mesh else None,
                    "hulls": tuple(absolute(h) for h in ref.hulls) if ref.hulls else None,
                }
            )

        obj = self.object.model_copy(update={"mesh": fix(self.object.mesh)})
        sup = self.support.model_copy(update={"mesh": fix(self.support.mesh)})
        return self.model_copy(update={"object": obj, "support": sup})
