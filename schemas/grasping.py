"""QDGP contracts: the hand, the grasp evaluation, pair validation and the job options.

QDGP (paper §III "Quality-Diversity Grasp-and-Place", Fig. 3) searches grasps of the
object by quality-diversity, then validates every (placement, grasp) pair in the
placement scene. A job asks for it with ``qdgp: true`` (all defaults) or::

    qdgp:
      grasp_method: me_scs        # random | me_rand | me_scs | cma_mae
      grasp_budget: 2000          # grasp evaluations (per object; cached)
      grasp_space: approach       # naive | approach
      pairs_per_placement: 20     # grasps tried per placement at most
      hand: panda                 # a built-in hand name, or a HandSpec mapping

Hand frame (docs/design.md §9): the ``panda_hand`` link frame of
``pybullet_data/franka_panda/panda.urdf``; +z is the approach axis (towards the
fingertips), the fingers close along y, each finger moves 0–0.04 m from the centre
plane y = 0 (opening 0–0.08 m), the finger joints are at z = 0.0584 m and the grasp
centre (between the fingertip pads) is at z = 0.105 m. A :class:`HandSpec` describes
any parallel-jaw hand in that convention. All quantities SI; quaternions ``x, y, z, w``.
"""

from __future__ import annotations

import math
from enum import StrEnum
from types import MappingProxyType
from typing import Annotated, Any, Literal, Self

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    PlainSerializer,
    PlainValidator,
    field_validator,
    model_validator,
)

from placeit.schemas.limits import (
    MAX_GRASP_BUDGET,
    MAX_PAIR_PLACEMENTS,
    MAX_PAIRS_PER_PLACEMENT,
)
from placeit.schemas.numbers import JsonFloat, JsonInt
from placeit.schemas.references import MESH_ID_PREFIX, MeshReference, uploaded_mesh_id
from placeit.schemas.scenario import Friction
from placeit.schemas.search import OptimizerName, SearchParams

__all__ = [
    "BUILTIN_HANDS",
    "BUILTIN_HAND_MESHES",
    "BUILTIN_HAND_NAMES",
    "GRASP_MEASURE_DIM",
    "GRASP_STATUS_CODES",
    "PAIR_STATUS_CODES",
    "GraspEvalParams",
    "GraspSpaceName",
    "GraspStatus",
    "HandMeshName",
    "HandMeshPath",
    "HandRequest",
    "HandSpec",
    "PairParams",
    "PairStatus",
    "QdgpOptions",
    "QdgpRequest",
    "grasp_status_code",
    "pair_status_code",
]

#: Grasp measures: grasp centre x, y, z (normalised to the object's box) and the
#: approach direction (azimuth / π, z component), equal-area on the sphere.
GRASP_MEASURE_DIM = 5

_PYBULLET_DATA = "pybullet_data:"
PANDA_PALM_MESH = _PYBULLET_DATA + "franka_panda/meshes/collision/hand.obj"
PANDA_FINGER_MESH = _PYBULLET_DATA + "franka_panda/meshes/collision/finger.obj"

#: The meshes of the built-in hands: the only hand meshes besides uploads that an API
#: request may name.
BUILTIN_HAND_MESHES: tuple[str, ...] = (PANDA_PALM_MESH, PANDA_FINGER_MESH)

_API_HAND_MESH_RULE = (
    f"a hand mesh is '{MESH_ID_PREFIX}<id>' of a mesh uploaded with this API key "
    f"(POST /v1/meshes) or a built-in hand mesh ({', '.join(BUILTIN_HAND_MESHES)}); "
    "file paths are not accepted"
)


def _api_hand_mesh(value: str) -> str:
    """Refuses every hand mesh but an upload id or a built-in one, with one message.

    The message is the same for every refused value and never repeats it, so it says
    nothing about which server paths exist.
    """
    if uploaded_mesh_id(value) is None and value not in BUILTIN_HAND_MESHES:
        raise ValueError(_API_HAND_MESH_RULE)
    return value


HandMeshPath = Annotated[
    str, MeshReference(accepts_paths=True), Field(min_length=1, max_length=4096)
]
"""A hand mesh of a local spec: a file path, ``pybullet_data:<path>`` or ``mesh_id:<id>``."""

HandMeshName = Annotated[str, MeshReference(accepts_paths=False), AfterValidator(_api_hand_mesh)]
"""A hand mesh of an API request: ``mesh_id:<id>`` or one of :data:`BUILTIN_HAND_MESHES`."""


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


def _unit(v: tuple[float, float, float], name: str) -> tuple[float, float, float]:
    norm = math.sqrt(sum(x * x for x in v))
    if not math.isfinite(norm) or abs(norm - 1.0) > 1e-6:
        raise ValueError(f"{name} must be a unit vector (its norm is {norm:.6g})")
    return v


class GraspStatus(StrEnum):
    """Outcome of one grasp evaluation. Every status costs one evaluation."""

    SUCCESS = "success"
    """Both fingers still hold the object after the lift and the shake."""
    SLIPPED = "slipped"
    """Both fingers held the object after closing, but it was lost in the lift or shake."""
    NO_CONTACT = "no_contact"
    """After closing, not both fingers touch the object (a close on nothing, or a push)."""
    COLLISION_AT_START = "collision_at_start"
    """The open hand overlaps the object at the grasp pose; not simulated."""
    ERROR = "error"
    """The simulation produced a non-finite state."""


#: Stable integer codes of the grasp statuses (array storage); never reorder, only append.
GRASP_STATUS_CODES: tuple[GraspStatus, ...] = tuple(GraspStatus)


def grasp_status_code(status: GraspStatus) -> int:
    """The integer code of a grasp ``status``."""
    return GRASP_STATUS_CODES.index(status)


class PairStatus(StrEnum):
    """Outcome of validating one (placement, grasp) pair; the first check that failed."""

    VALID = "valid"
    """All checks passed; the release left the object at the placement."""
    HAND_COLLISION = "hand_collision"
    """The hand at the grasp's finger opening penetrates the support."""
    APPROACH_BLOCKED = "approach_blocked"
    """The straight path along the approach axis (carrying in, retracting) is not free."""
    RELEASE_START_COLLISION = "release_start_collision"
    """The hand or object overlaps the support at the start of the release."""
    RELEASE_MOVED = "release_moved"
    """After the release the object rests farther than the tolerance from the placement."""
    NOT_TRIED = "not_tried"
    """Not validated (ranking cut, or an unusable grasp)."""
    ERROR = "error"
    """The release simulation produced a non-finite state."""


#: Stable integer codes of the pair statuses; never reorder, only append.
PAIR_STATUS_CODES: tuple[PairStatus, ...] = tuple(PairStatus)


def pair_status_code(status: PairStatus) -> int:
    """The integer code of a pair ``status``."""
    return PAIR_STATUS_CODES.index(status)


class GraspSpaceName(StrEnum):
    """How a grasp genome becomes a hand pose in the object frame (QDG-6DoF).

    ``naive``: the grasp centre anywhere in the object's box grown by the hand's reach,
    any orientation. ``approach``: a point on the object's surface, an approach
    direction in a cone around the inward normal, a spin about it and a stand-off.
    """

    NAIVE = "naive"
    APPROACH = "approach"


class HandSpec(_Frozen):
    """A parallel-jaw hand, described by data (frame convention: module docstring).

    The palm is one rigid body; two fingers slide on prismatic joints at
    ``joint_origin``, the left one along ``+joint_axis`` and the right one along
    ``-joint_axis``, coupled so that they move symmetrically (as the Franka hand's
    mechanism does). The right finger's mesh is the left finger's rotated by
    ``right_finger_rotation`` about the joint origin. Each finger's inner pad is at
    the joint coordinate q from the centre plane, so the opening is 2 q.
    Meshes are file paths; ``pybullet_data:`` prefixes a path inside the
    ``pybullet_data`` package and ``mesh_id:`` names an uploaded mesh (the only form,
    with the built-in hands' meshes, that :class:`HandRequest` of the API takes).
    Defaults: the Franka Emika Panda hand.
    """

    name: str = Field(
        default="panda", min_length=1, max_length=100, pattern=r"^[A-Za-z0-9][A-Za-z0-9_.\-]*$"
    )
    palm_mesh: HandMeshPath = Field(
        default=PANDA_PALM_MESH,
        description="Collision mesh of the palm, in the hand frame, m (simulated as its "
        "convex hull).",
    )
    finger_mesh: HandMeshPath = Field(
        default=PANDA_FINGER_MESH,
        description="Collision mesh of the left finger in its link frame, m (convex hull); "
        "its inner pad faces -joint_axis at the link origin.",
    )
    right_finger_rotation: tuple[JsonFloat, JsonFloat, JsonFloat, JsonFloat] = Field(
        default=(0.0, 0.0, 1.0, 0.0),
        description="Rotation of the finger mesh for the right finger (x, y, z, w); "
        "panda.urdf: rpy (0, 0, π).",
    )
    palm_mass: JsonFloat = Field(
        default=0.81, gt=0.0, le=50.0, description="kg (panda.urdf panda_hand)."
    )
    palm_com: tuple[JsonFloat, JsonFloat, JsonFloat] = Field(
        default=(0.0, 0.0, 0.04), description="Palm centre of mass in the hand frame, m."
    )
    finger_mass: JsonFloat = Field(
        default=0.1, gt=0.0, le=10.0, description="kg per finger (panda.urdf)."
    )
    finger_com: tuple[JsonFloat, JsonFloat, JsonFloat] = Field(
        default=(0.0, 0.01, 0.02),
        description="Left finger's centre of mass in its link frame, m (mirrored for the "
        "right one).",
    )
    joint_origin: tuple[JsonFloat, JsonFloat, JsonFloat] = Field(
        default=(0.0, 0.0, 0.0584),
        description="Origin of both finger joints in the hand frame, m (panda.urdf).",
    )
    joint_axis: tuple[JsonFloat, JsonFloat, JsonFloat] = Field(
        default=(0.0, 1.0, 0.0),
        description="Unit axis along which the left finger opens (hand frame); the right "
        "finger opens along its opposite.",
    )
    finger_travel: JsonFloat = Field(
        default=0.04,
        gt=0.0,
        le=0.5,
        description="Largest joint coordinate of each finger, m (panda.urdf limit 0.04: "
        "an opening of 0–0.08 m).",
    )
    grasp_centre: tuple[JsonFloat, JsonFloat, JsonFloat] = Field(
        default=(0.0, 0.0, 0.105),
        description="Grasp centre (TCP) in the hand frame, m: between the fingertip pads "
        "(panda.urdf panda_grasptarget).",
    )
    finger_force: JsonFloat = Field(
        default=70.0,
        gt=0.0,
        le=10_000.0,
        description="Largest force of each finger's drive, N (Franka Hand datasheet: 70 N "
        "continuous grasping force, 140 N peak).",
    )
    finger_speed: JsonFloat = Field(
        default=0.05,
        gt=0.0,
        le=10.0,
        description="Largest speed of each finger, m/s. Our choice, of the order of the "
        "real Franka Hand's (panda.urdf's 0.2 m/s is a simulation limit, not the hand's).",
    )
    max_force: JsonFloat = Field(
        default=200.0,
        gt=0.0,
        le=100_000.0,
        description="Force limit of the constraint that moves the hand, N (and N·m for "
        "its torque). Our choice: about the force a 7-DoF arm with a 3 kg payload "
        "exerts at the flange; enough to carry the hand and a 1 kg object while shaking.",
    )
    friction: Friction = Field(
        default=Friction(lateral=1.0, spinning=0.1, rolling=0.0),
        description="Friction of the fingers and palm, [lateral, spinning, rolling] or a "
        "mapping (panda.urdf finger contact: lateral 1.0, spinning 0.1). Bullet multiplies "
        "it with the object's.",
    )
    contact_stiffness: JsonFloat = Field(
        default=30_000.0,
        ge=0.0,
        le=1e9,
        description="Finger contact stiffness, N/m (panda.urdf); 0 keeps Bullet's rigid contact.",
    )
    contact_damping: JsonFloat = Field(
        default=1_000.0, ge=0.0, le=1e9, description="Finger contact damping, N·s/m (panda.urdf)."
    )
    source: str = Field(
        default="pybullet_data/franka_panda (panda.urdf, collision meshes), Apache-2.0",
        max_length=500,
        description="Where the description comes from (for the dataset metadata).",
    )

    @field_validator("joint_axis")
    @classmethod
    def _unit_axis(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        return _unit(v, "joint_axis")

    @field_validator("right_finger_rotation")
    @classmethod
    def _unit_quaternion(
        cls, v: tuple[float, float, float, float]
    ) -> tuple[float, float, float, float]:
        norm = math.sqrt(sum(x * x for x in v))
        if not math.isfinite(norm) or abs(norm - 1.0) > 1e-6:
            raise ValueError(f"right_finger_rotation must be a unit quaternion (norm {norm:.6g})")
        return v

    @property
    def max_opening(self) -> float:
        """Largest distance between the finger pads, m."""
        return 2.0 * self.finger_travel

    @property
    def reach(self) -> float:
        """How far from the grasp centre the closing fingers can touch, m (half opening)."""
        return self.finger_travel


class HandRequest(HandSpec):
    """A :class:`HandSpec` as the REST API takes it: no mesh is a file path.

    Each mesh is ``mesh_id:<id>`` of a mesh the caller uploaded (its ownership is
    checked when the job is submitted) or one of :data:`BUILTIN_HAND_MESHES`.
    """

    palm_mesh: HandMeshName = Field(
        default=PANDA_PALM_MESH,
        description="Collision mesh of the palm, in the hand frame, m (its convex hull): "
        "'mesh_id:<id>' of an uploaded mesh, or a built-in hand mesh.",
    )
    finger_mesh: HandMeshName = Field(
        default=PANDA_FINGER_MESH,
        description="Collision mesh of the left finger in its link frame, m (its convex "
        "hull): 'mesh_id:<id>' of an uploaded mesh, or a built-in hand mesh.",
    )

    def uploaded_meshes(self) -> dict[str, str]:
        """``{field: upload id}`` of the meshes that name an upload (``palm_mesh``, …)."""
        out = {}
        for name in ("palm_mesh", "finger_mesh"):
            mesh_id = uploaded_mesh_id(getattr(self, name))
            if mesh_id is not None:
                out[name] = mesh_id
        return out


def _unchanged(value: object) -> object:
    return value


def _hand_choice(spec_type: type[HandSpec]) -> Any:
    """The type of a ``hand`` field: a built-in hand name (a string) or a ``spec_type``.

    Not a plain ``str | HandSpec`` union: pydantic would report the string branch's
    error first (``qdgp.hand.str``) for a bad hand mapping; this names the hand's own
    field (``qdgp.hand.palm_com.0``). It serializes as the union would.
    """

    def validate(value: Any) -> str | HandSpec:
        if isinstance(value, str):
            return value
        return spec_type.model_validate(value)

    return Annotated[
        str | spec_type,
        PlainValidator(validate, json_schema_input_type=str | spec_type),
        PlainSerializer(_unchanged, return_type=str | spec_type),
    ]


HandChoice = _hand_choice(HandSpec)
"""The ``hand`` of :class:`QdgpOptions`: a built-in hand name or a :class:`HandSpec`."""

HandRequestChoice = _hand_choice(HandRequest)
"""The ``hand`` of :class:`QdgpRequest`: a built-in hand name or a :class:`HandRequest`."""


class GraspEvalParams(_Frozen):
    """The grasp test (our defaults): close, gravity on, lift, shake, robustness.

    The object floats without gravity with its mesh frame at the world origin; the hand
    starts open at the grasp pose (refused if it overlaps the object), closes with the
    finger force at the finger speed, then gravity is switched on and the hand lifts
    the object and shakes it (sinusoids of translation along and rotation about the
    three world axes). Success: both fingers still touch the object at the end.
    Robustness: the share of ``trials`` pre-drawn pose perturbations of the grasp
    (about the grasp centre, in the hand frame) whose whole test also succeeds.
    """

    dt: JsonFloat = Field(
        default=1.0 / 240.0,
        gt=1e-5,
        le=0.02,
        description="Time step, s: the placement scene's 1/240 s. Measured (RESULTS, "
        "issue 15): success agrees with 1/480 s on 95–97.5 % of simulated grasps, while "
        "1/120 s agrees with 1/240 s on only 70 % for the 0.9 kg power drill.",
    )
    solver_iterations: JsonInt = Field(default=50, ge=1, le=1000)
    gravity: JsonFloat = Field(default=9.81, gt=0.0, le=100.0, description="m/s², world -z.")
    collision_tolerance: JsonFloat = Field(
        default=2e-4,
        ge=0.0,
        le=0.01,
        description="A start pose overlapping the object deeper than this (m) is a "
        "collision at start.",
    )
    preshape_gap: JsonFloat | None = Field(
        default=0.003,
        ge=0.0,
        le=0.1,
        description="Before closing, the open fingers are pre-shaped to this gap (m) from "
        "the object, as a robot pre-shapes its hand: each finger advances by the "
        "distance from the fingers to the object minus the gap (conservative advancement: "
        "no finger can enter the object), then they close at the finger speed. None "
        "closes from the full opening (slower; the floating object is pushed longer).",
    )
    settle_time: JsonFloat = Field(
        default=0.05,
        ge=0.0,
        le=5.0,
        description="s simulated after the fingers stopped, before gravity is switched on.",
    )
    lift_height: JsonFloat = Field(default=0.1, ge=0.0, le=1.0, description="m, along world +z.")
    lift_time: JsonFloat = Field(default=0.3, gt=0.0, le=10.0, description="s.")
    shake_time: JsonFloat = Field(
        default=0.7, ge=0.0, le=10.0, description="s of shaking after the lift."
    )
    shake_translation: JsonFloat = Field(
        default=0.02, ge=0.0, le=0.5, description="Translation amplitude, m, per world axis."
    )
    shake_rotation: JsonFloat = Field(
        default=math.radians(20.0),
        ge=0.0,
        le=math.pi,
        description="Rotation amplitude, rad, about each world axis through the grasp centre.",
    )
    shake_frequency: JsonFloat = Field(
        default=2.0,
        gt=0.0,
        le=20.0,
        description="Hz of the fastest shake sinusoid (the axes use 1, 0.8, 0.6 × it, "
        "so the motion is not planar). 2 cm at 2 Hz is a peak acceleration of 3 m/s².",
    )
    trials: JsonInt = Field(
        default=5,
        ge=5,
        le=100,
        description="K, pose perturbations of a successful grasp tested for its robustness "
        "(issue 15: K ≥ 5).",
    )
    perturb_translation: JsonFloat = Field(
        default=0.005,
        ge=0.0,
        le=0.05,
        description="Perturbation: translation uniform in ±this per hand axis, m.",
    )
    perturb_rotation: JsonFloat = Field(
        default=math.radians(5.0),
        ge=0.0,
        le=0.5,
        description="Perturbation: rotation vector uniform in ±this per hand axis, rad "
        "(about the grasp centre).",
    )
    lost_distance: JsonFloat = Field(
        default=0.05,
        gt=0.0,
        le=1.0,
        description="The test stops early (slipped) once the object's nearest point is "
        "farther than this from the hand, m.",
    )


class PairParams(_Frozen):
    """Pair validation (our defaults): geometric checks, then the release simulation."""

    collision_tolerance: JsonFloat = Field(
        default=1e-3,
        ge=0.0,
        le=0.02,
        description="The hand (or the carried object) penetrating the support deeper than "
        "this (m) is a collision. Touching is allowed.",
    )
    retract_distance: JsonFloat = Field(
        default=0.10,
        ge=0.0,
        le=1.0,
        description="Length of the approach path: the hand retracted along its -z, m "
        "(issue 15: 10 cm). The pre-place pose is the hand there.",
    )
    carry_axis: Literal["hand", "up"] = Field(
        default="hand",
        description="Direction of the carrying-in path: 'hand' (issue 15: along the "
        "hand's approach axis; the pre-place pose is the hand 10 cm back along its -z) or "
        "'up' (vertical, against gravity; the pre-place pose is the hand 10 cm above). "
        "The retract after the release is along the hand's -z either way. An inserted "
        "peg (1.5 mm clearance, 4 cm deep) with 'hand' needs a grasp whose approach axis "
        "is within ~4° of the hole's (RESULTS, issue 15).",
    )
    path_step: JsonFloat = Field(
        default=0.005, gt=0.0, le=0.1, description="Spacing of the path's checked poses, m."
    )
    release_lift: JsonFloat = Field(
        default=0.003,
        ge=0.0,
        le=0.05,
        description="The release starts with the object this far above the placement "
        "(world +z), m.",
    )
    release_margin: JsonFloat = Field(
        default=0.02,
        ge=0.0,
        le=0.2,
        description="At release the fingers open to the grasp's finger width plus this, m "
        "(at most the hand's largest opening); also the opening checked on the retract "
        "path.",
    )
    hold_time: JsonFloat = Field(
        default=0.05, ge=0.0, le=5.0, description="s held with gravity before opening."
    )
    retract_time: JsonFloat = Field(default=0.5, gt=0.0, le=10.0, description="s to retract.")
    release_clearance: JsonFloat = Field(
        default=0.01,
        ge=0.0,
        le=0.2,
        description="Once the retracting hand is this far from the object (m), it is "
        "taken out of the scene and only the object settles; 0 keeps it to the end of "
        "the retract.",
    )
    settle_time: JsonFloat = Field(
        default=1.0, ge=0.0, le=20.0, description="s at most for the object to come to rest."
    )
    position_tolerance: JsonFloat = Field(
        default=0.01,
        gt=0.0,
        le=1.0,
        description="Valid if the object's frame comes to rest within this of the "
        "placement, m (issue 15: 1 cm).",
    )
    angle_tolerance: JsonFloat = Field(
        default=math.radians(10.0),
        gt=0.0,
        le=math.pi,
        description="… and within this angle, rad (issue 15: 10°).",
    )


_DEFAULT_GRASP_SEARCH = SearchParams(
    batch_size=100, mu=300, lambda_=100, n_emitters=5, emitter_batch=20
)


class QdgpOptions(_Frozen):
    """``qdgp:`` of a job: grasp search, then pairing with every placement."""

    grasp_method: OptimizerName = Field(
        default=OptimizerName.ME_SCS,
        description="Optimiser of the grasp search. Default me_scs: the paper's method of "
        "choice where successes are rare, as they are for grasps.",
    )
    grasp_budget: JsonInt = Field(
        default=2000,
        ge=1,
        le=MAX_GRASP_BUDGET,
        description="Grasp evaluations of the grasp search (once per object and hand; cached).",
    )
    grasp_space: GraspSpaceName = Field(
        default=GraspSpaceName.APPROACH,
        description="Grasp genome space. Default approach (QDG-6DoF's prior: far more "
        "successes per evaluation than naive).",
    )
    pairs_per_placement: JsonInt = Field(
        default=20,
        ge=1,
        le=MAX_PAIRS_PER_PLACEMENT,
        description="Grasps tried per placement at most, ranked by grasp robustness and "
        "by how much the approach points down (against gravity).",
    )
    hand: HandChoice = Field(
        default="panda", description="A built-in hand name (panda) or a HandSpec."
    )
    max_placements: JsonInt | None = Field(
        default=None,
        ge=0,
        le=MAX_PAIR_PLACEMENTS,
        description="Placements paired at most, in pair_order (None: every placement). "
        "A placement not paired has valid_grasps null.",
    )
    pair_order: Literal["robust_first", "uniform"] = Field(
        default="robust_first",
        exclude_if=lambda v: v == "robust_first",
        description="Which placements max_placements keeps. 'robust_first' (default): the "
        "DR-robust ones, then the others, each in the placements' order. 'uniform': a "
        "uniform random sample of all placements (drawn from the pairs stage's seed), so "
        "that robust and non-robust placements are paired in their dataset proportions "
        "(what a deployment's 'random' selection needs, issue 29's Table I). Left out of "
        "the job identity at its default.",
    )
    grasp_measure_resolution: tuple[JsonInt, JsonInt, JsonInt, JsonInt, JsonInt] = Field(
        default=(6, 6, 6, 8, 4),
        description="Cells per grasp measure (centre x, y, z in the object's box; "
        "approach azimuth; approach z): 6912 cells.",
    )
    grasp_search: SearchParams = Field(
        default=_DEFAULT_GRASP_SEARCH,
        description="Optimiser hyper-parameters of the grasp search. Default (our "
        "choice): the placement search's with batches of 100 (lambda = 100, CMA-MAE 5 "
        "emitters × 20, random 100) so that a budget of a few thousand is many "
        "generations, and a first uniform batch mu = 300: ME_scs archives failures, so "
        "until its first success it explores failure cells, which on the mug (1 % of "
        "approach grasps hold) found that success 2–4× later than uniform sampling "
        "(RESULTS, issue 15); 300 uniform draws miss a 1 % success with p = 5 %.",
    )
    grasp_eval: GraspEvalParams = Field(default_factory=GraspEvalParams)
    pairing: PairParams = Field(default_factory=PairParams)

    @field_validator("grasp_measure_resolution")
    @classmethod
    def _resolution_bounds(cls, v: tuple[int, ...]) -> tuple[int, ...]:
        if min(v) < 1 or math.prod(v) > 5_000_000:
            raise ValueError("grasp_measure_resolution must be ≥ 1 per dimension, ≤ 5e6 cells")
        return v

    @model_validator(mode="before")
    @classmethod
    def _from_bool(cls, value: object) -> object:
        if value is True:
            return {}
        return value

    @model_validator(mode="after")
    def _known_hand(self) -> Self:
        if isinstance(self.hand, str) and self.hand not in BUILTIN_HAND_NAMES:
            raise ValueError(
                f"unknown hand {self.hand!r}; built-in hands: {', '.join(BUILTIN_HAND_NAMES)} "
                "(or describe one with a HandSpec mapping)"
            )
        return self

    def hand_spec(self) -> HandSpec:
        """The hand as a :class:`HandSpec` (a built-in name resolved)."""
        if isinstance(self.hand, HandSpec):
            return self.hand
        return BUILTIN_HANDS[self.hand]


class QdgpRequest(QdgpOptions):
    """:class:`QdgpOptions` as the REST API takes them: the hand is a :class:`HandRequest`."""

    hand: HandRequestChoice = Field(
        default="panda",
        description="A built-in hand name (panda) or a HandSpec (HandRequest's rules).",
    )

    def uploaded_meshes(self) -> dict[str, str]:
        """``{dotted field: upload id}`` of the hand meshes that name an upload."""
        if not isinstance(self.hand, HandRequest):
            return {}
        return {f"hand.{name}": mesh_id for name, mesh_id in self.hand.uploaded_meshes().items()}


#: Built-in hands by name (read-only).
BUILTIN_HANDS: MappingProxyType[str, HandSpec] = MappingProxyType({"panda": HandSpec()})
BUILTIN_HAND_NAMES: tuple[str, ...] = tuple(BUILTIN_HANDS)
