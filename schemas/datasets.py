"""Arrow schemas of the dataset files (docs/design.md §6, §6b). Extend them; never rename.

Poses are the object mesh frame in the support mesh frame, metres, quaternions
``x, y, z, w`` normalised with ``w ≥ 0``.
"""

from __future__ import annotations

import pyarrow as pa

SCHEMA_VERSION = "1.6"
"""1.1 (2026-12-16): placements gain dr_trials_run, dr_steps_run, mj_* and engines_agree
(additive). 1.2 (2026-12-16): QDGP — grasps.parquet, grasp_place_pairs.parquet and
placements' valid_grasps (additive). 1.3 (2026-12-24): placements gain the labels
edge, mode and com_height (:data:`LABEL_FIELDS`) and the metadata ``resting_poses``;
deployments.parquet, simulated pick-and-place episodes (additive). 1.4 (2026-12-24):
deployments.parquet gains grasps_tried (an episode tries up to deploy.grasp_tries
(grasp, pick pose) alternatives) and the keyframes keyframes_q and keyframes_object
(the arm and the object at the :data:`KEYFRAMES` instants; additive). 1.5 (2026-12-25):
placements gain bt_*, the Bullet cross-check of a job searched in MuJoCo (the columns
of mj_*, which stay the MuJoCo cross-check of a Bullet job; additive). 1.6 (2026-12-25):
placements gain robust_search_engine, the DR label in the search's engine alone (what
robust held before); robust is, by default, robust in both engines (robust_search_engine
and the cross-check's mj_robust / bt_robust; the metadata's robust_in says which)."""
METADATA_KEY = b"placeit"

PLACEMENTS_FILE = "placements.parquet"
EVALUATIONS_FILE = "evaluations.parquet"
GRASP_PLACE_PAIRS_FILE = "grasp_place_pairs.parquet"
GRASPS_FILE = "grasps.parquet"
DEPLOYMENTS_FILE = "deployments.parquet"

KEYFRAMES: tuple[str, ...] = (
    "start", "approach", "grasp", "lift", "move", "place", "release", "retreat",
)  # fmt: skip
"""The K = 8 instants of a deployment episode's keyframes, in order: ``start`` (the arm
at HOME, the object at rest at its pick pose, before the first segment), then the end
of each segment: ``approach`` (the hand at the grasp, fingers open), ``grasp`` (fingers
closed), ``lift`` (10 cm up), ``move`` (at the pre-place), ``place`` (the object at its
target, still held), ``release`` (fingers open), ``retreat`` (the hand 10 cm back)."""

FRAMES_DOC = {
    "pose": "transform of the object mesh frame in the support mesh frame (both after scale)",
    "support_frame": "the support mesh file's own frame; gravity is -z of the world, and the "
    "support frame's pose in the world is scenario.support.pose",
    "object_frame": "the object mesh file's own frame (not the centre of mass)",
    "measures": "m0-m2: centre of mass in the support frame normalised to measure_box "
    "(to [-1, 1]); m3-m5: rotation vector of the pose / pi",
    "quaternion_order": "x, y, z, w (scipy / PyBullet), normalised, w >= 0",
    "units": "SI: metres, kilograms, seconds, radians; variance in m^2 + rad^2",
}


_AXES = {"x": "x", "y": "y", "z": "z", "w": "w (scalar part)"}


def _doc(field: pa.Field, doc: str) -> pa.Field:
    return field.with_metadata({"doc": doc})


def _pose_fields(prefix: str, what: str) -> list[pa.Field]:
    fields = [
        _doc(
            pa.field(f"{prefix}pos_{a}", pa.float64(), nullable=False),
            f"{a} of the object mesh frame's origin in the support mesh frame, m ({what})",
        )
        for a in "xyz"
    ]
    fields += [
        _doc(
            pa.field(f"{prefix}quat_{a}", pa.float64(), nullable=False),
            f"quaternion {_AXES[a]} of the object mesh frame's orientation in the support "
            f"mesh frame, order x, y, z, w, normalised, w >= 0 ({what})",
        )
        for a in "xyzw"
    ]
    return fields


_MEASURE_DOCS = (
    "measure 0: x of the object's centre of mass in the support frame, normalised to "
    "the measure box (meta measure_box) to [-1, 1] (null if not simulated)",
    "measure 1: y of the centre of mass, normalised to the measure box, [-1, 1]",
    "measure 2: z of the centre of mass, normalised to the measure box, [-1, 1]",
    "measure 3: x of the final orientation's rotation vector / pi, [-1, 1]",
    "measure 4: y of the final orientation's rotation vector / pi, [-1, 1]",
    "measure 5: z of the final orientation's rotation vector / pi, [-1, 1]",
)

_COMMON: list[pa.Field] = [
    _doc(
        pa.field("scenario", pa.string(), nullable=False),
        "scenario name (the scenario file or built-in that was simulated)",
    ),
    _doc(
        pa.field("method", pa.string(), nullable=False),
        "search method that proposed the drop (rand_sample, cma_mae, me_scs, ...)",
    ),
    _doc(pa.field("seed", pa.int64(), nullable=False), "the job's seed"),
    _doc(
        pa.field("eval_index", pa.int64(), nullable=False),
        "0-based index of the evaluation in the job (ask order); joins placements to evaluations",
    ),
    *_pose_fields("", "final resting pose; the initial pose when not simulated"),
    *_pose_fields("init_", "initial pose, where the object was dropped from"),
    _doc(
        pa.field("fitness", pa.float64()),
        "-variance, the search's objective (null if not simulated)",
    ),
    _doc(
        pa.field("variance", pa.float64()),
        "pose variance over the last window of the drop, m^2 + rad^2 (null if not "
        "simulated); a success has variance < sim.sigma_stable",
    ),
    _doc(
        pa.field("cell", pa.int64()),
        "flat cell index of the final pose in the scenario's fixed measurement archive "
        "(grid measure_resolution over m0..m5; null if not simulated)",
    ),
    *[_doc(pa.field(f"m{i}", pa.float64()), _MEASURE_DOCS[i]) for i in range(6)],
    _doc(
        pa.field("genome", pa.list_(pa.float64())),
        "the genome in [-1, 1]^d the search proposed; its meaning depends on the search "
        "space (meta search.space; naive: centre-of-mass position in the release box, "
        "then rotation vector / pi)",
    ),
    _doc(
        pa.field("steps", pa.int32(), nullable=False),
        "simulated steps of the drop (dt = sim.dt s), verification included; 0 when not simulated",
    ),
    _doc(
        pa.field("robust", pa.bool_()),
        "DR label: mean DR variance < dr.sigma_robust. With the job's robust_in "
        "both_engines (metadata; the default when the cross-check runs) in both engines: "
        "robust_search_engine and the cross-check's mj_robust / bt_robust; with "
        "search_engine, robust_search_engine alone; null when DR did not run (and always "
        "null in evaluations.parquet)",
    ),
    _doc(
        pa.field("dr_variance_mean", pa.float64()),
        "mean over the DR trials of the pose variance after a perturbation, m^2 + rad^2 "
        "(null when DR did not run)",
    ),
    _doc(
        pa.field("dr_variance_max", pa.float64()),
        "largest pose variance over the DR trials, m^2 + rad^2 (null when DR did not run)",
    ),
    _doc(
        pa.field("dr_returned", pa.float64()),
        "fraction of DR trials after which the object came back to its pose (within "
        "dr.return_position m and dr.return_angle rad; null when DR did not run)",
    ),
]

_STATUS_DOC = (
    "outcome of the drop: success (at rest and touching the support), unstable "
    "(touching but still moving), no_contact, fell (below the support), overlap (the "
    "initial pose penetrates the support; not simulated), error (non-finite state)"
)

CROSSCHECK_PREFIX: dict[str, str] = {"mujoco": "mj", "bullet": "bt"}
"""The prefix of the cross-check's placement columns, by the engine that checked."""

CROSSCHECK_SUFFIXES: tuple[str, ...] = (
    "stays", "pos_drift", "rot_drift", "robust",
    "dr_variance_mean", "dr_variance_max", "dr_returned",
)  # fmt: skip
"""The cross-check's placement columns without their engine prefix, in order."""

_ENGINE_NAME = {"mujoco": "MuJoCo", "bullet": "Bullet"}


def _crosscheck_fields(engine: str) -> list[pa.Field]:
    """The placement columns of a cross-check in ``engine`` (``mj_*`` or ``bt_*``).

    A job searched in Bullet is cross-checked in MuJoCo, one searched in MuJoCo in
    Bullet: one of the two sets is filled, the other null.
    """
    p, name = CROSSCHECK_PREFIX[engine], _ENGINE_NAME[engine]
    searched = _ENGINE_NAME["bullet" if engine == "mujoco" else "mujoco"]
    docs = (
        (pa.bool_(), f"cross-check in {name} (of a job searched in {searched}): the object, "
         "put at rest at this pose, moved at most 5 mm and 5 degrees in 1 s; null when "
         "the cross-check did not run in this engine"),
        (pa.float64(), f"{name}: displacement of the object frame's origin after 1 s at "
         "rest, m"),
        (pa.float64(), f"{name}: rotation of the object after 1 s at rest, rad"),
        (pa.bool_(), f"{name}'s DR label with the same perturbation draws as robust; null "
         "without DR"),
        (pa.float64(), f"{name}: mean pose variance over the DR trials, m^2 + rad^2 (as "
         "dr_variance_mean)"),
        (pa.float64(), f"{name}: largest pose variance over the DR trials, m^2 + rad^2"),
        (pa.float64(), f"{name}: fraction of DR trials after which the object came back "
         "to its pose"),
    )  # fmt: skip
    return [
        _doc(pa.field(f"{p}_{suffix}", type_), doc)
        for suffix, (type_, doc) in zip(CROSSCHECK_SUFFIXES, docs, strict=True)
    ]


_PLACEMENT_ONLY: list[pa.Field] = [
    _doc(
        pa.field("dr_trials_run", pa.int32()),
        "DR trials run for this placement: dr.trials, unless the sequential decision "
        "stopped a non-robust one early (then dr_variance_mean is a lower bound, already "
        "above dr.sigma_robust); null when DR did not run",
    ),
    _doc(
        pa.field("dr_steps_run", pa.int64()),
        "simulation steps the DR test of this placement cost (trials stop early at rest "
        "or after a fall; repeated trials run once); null when DR did not run",
    ),
    *_crosscheck_fields("mujoco"),
    _doc(
        pa.field("engines_agree", pa.bool_()),
        "robust in both engines: robust and the cross-check's label (mj_robust for a "
        "job searched in Bullet, bt_robust for one searched in MuJoCo); null when either "
        "did not run",
    ),
    _doc(
        pa.field("valid_grasps", pa.int64()),
        "QDGP: valid grasp-place pairs of this placement (rows of "
        "grasp_place_pairs.parquet with valid true); null when QDGP did not run or did "
        "not pair this placement (qdgp.max_placements)",
    ),
    *_crosscheck_fields("bullet"),
    _doc(
        pa.field("robust_search_engine", pa.bool_()),
        "the DR label in the engine the job searched in (metadata searched_in) alone, "
        "whatever the cross-check says: mean DR variance < dr.sigma_robust; robust is "
        "this label when robust_in is search_engine; null when DR did not run",
    ),
]

#: The placements' labels (the ``labels`` stage; docs/design.md §6e), appended after
#: the columns of :data:`PLACEMENTS_SCHEMA` and the other stages'.
LABEL_FIELDS: tuple[pa.Field, ...] = (
    _doc(
        pa.field("edge", pa.bool_(), nullable=False),
        "edge pose: held by the support's edge rather than resting on its top. On a "
        "convex support (a table-top) a placement is an edge pose when the vertical line "
        "through its centre of mass misses the support's convex hull or meets it above "
        "the COM, or when a vertex of the object's hull is beside the hull's footprint "
        "and more than 1 % of the object's bounding-box diagonal below the top under the "
        "COM; always false on a non-convex support (a rack, a mug tree, a hole), where "
        "resting beside or below the top is the scenario's point",
    ),
    _doc(
        pa.field("mode", pa.int32(), nullable=False),
        "pose mode: how the object rests, as the report's 'Placement modes' number them "
        "(0 = the most populated; the edge poses are the last mode), found by splitting "
        "the placements at the minima of kernel densities of the tilt of the object's "
        "+z from the support's up, the roll about it and com_height; -1 for none",
    ),
    _doc(
        pa.field("com_height", pa.float64(), nullable=False),
        "height along the support's up (against gravity) of the object's centre of mass "
        "above the support surface under it, m: the upper face of the support's convex "
        "hull on the vertical line through the COM (a table's top; the top of the object "
        "stacked on; the rim plane of a block with a hole, so an inserted peg is below 0; "
        "the top of a mug tree's hull for a mug hanging inside it, below 0), or the "
        "support frame's origin where that line misses the hull (beside the support)",
    ),
)

#: One row per elite: the dataset's placements.
PLACEMENTS_SCHEMA = pa.schema([*_COMMON, *_PLACEMENT_ONLY])

#: One row per evaluation, whatever its status (negative examples matter).
EVALUATIONS_SCHEMA = pa.schema(
    [*_COMMON, _doc(pa.field("status", pa.string(), nullable=False), _STATUS_DOC)]
)


# --------------------------------------------------------------------------- QDGP

_HAND_FRAME = "the hand frame (meta qdgp.hand_frame)"


def _frame_fields(prefix: str, what: str, parent: str) -> list[pa.Field]:
    fields = [
        _doc(
            pa.field(f"{prefix}_{a}", pa.float64(), nullable=False),
            f"{a} of the origin of {what} in {parent}, m",
        )
        for a in "xyz"
    ]
    fields += [
        _doc(
            pa.field(f"{prefix.replace('pos', 'quat')}_{a}", pa.float64(), nullable=False),
            f"quaternion {_AXES[a]} of the orientation of {what} in {parent}, order x, y, "
            "z, w, normalised, w >= 0",
        )
        for a in "xyzw"
    ]
    return fields


_GRASP_MEASURE_DOCS = (
    "grasp measure 0: x of the grasp centre in the object frame, normalised to the "
    "object's axis-aligned box, [-1, 1]",
    "grasp measure 1: y of the grasp centre, normalised to the object's box, [-1, 1]",
    "grasp measure 2: z of the grasp centre, normalised to the object's box, [-1, 1]",
    "grasp measure 3: azimuth of the approach direction (hand +z) in the object frame, "
    "atan2(a_y, a_x) / pi, [-1, 1]",
    "grasp measure 4: z component of the approach direction in the object frame, [-1, 1] "
    "(with measure 3 an equal-area map of the sphere)",
)

#: One row per grasp paired with the placements: the grasp search's elites. The hand
#: frame (metadata ``qdgp.hand_frame``): the panda_hand link frame, +z the approach axis
#: towards the fingertips, the fingers closing along y, the grasp centre at z = 0.105 m.
GRASPS_SCHEMA = pa.schema(
    [
        _doc(
            pa.field("grasp_id", pa.int64(), nullable=False),
            "index of the grasp's evaluation in the grasp search (ask order); joins "
            "grasp_place_pairs.parquet",
        ),
        *_frame_fields("hand_pos", _HAND_FRAME, "the object mesh frame, once the fingers closed"),
        _doc(
            pa.field("finger_width", pa.float64(), nullable=False),
            "distance between the finger pads once closed on the object, m",
        ),
        _doc(
            pa.field("fitness", pa.float64(), nullable=False),
            "the grasp search's objective: the robustness",
        ),
        _doc(
            pa.field("robustness", pa.float64(), nullable=False),
            "share of the K pose perturbations of the grasp (meta qdgp.options.grasp_eval) "
            "whose whole test (close, lift, shake) also holds, [0, 1]",
        ),
        *[
            _doc(pa.field(f"m{i}", pa.float64(), nullable=False), _GRASP_MEASURE_DOCS[i])
            for i in range(5)
        ],
        _doc(
            pa.field("method", pa.string(), nullable=False),
            "optimiser of the grasp search (qdgp.grasp_method)",
        ),
        _doc(pa.field("seed", pa.int64(), nullable=False), "the job's seed"),
    ]
)

#: One row per (placement, grasp) pair checked, geometric rejects included.
GRASP_PLACE_PAIRS_SCHEMA = pa.schema(
    [
        _doc(
            pa.field("eval_index", pa.int64(), nullable=False),
            "the placement: eval_index of its row in placements.parquet",
        ),
        _doc(
            pa.field("grasp_id", pa.int64(), nullable=False),
            "the grasp: grasp_id of its row in grasps.parquet",
        ),
        *_frame_fields(
            "hand_pos",
            _HAND_FRAME + " at the placement (placement pose x grasp pose)",
            "the support mesh frame",
        ),
        *_frame_fields(
            "preplace_pos",
            "the hand frame at the start of the carrying-in path (the pair's hand pose "
            "moved back by qdgp.pairing.retract_distance along the hand's -z, or raised "
            "with carry_axis up)",
            "the support mesh frame",
        ),
        _doc(
            pa.field("finger_width", pa.float64(), nullable=False),
            "the grasp's finger opening, m",
        ),
        _doc(
            pa.field("collision_free", pa.bool_(), nullable=False),
            "the hand at the placement, fingers at finger_width, does not penetrate the "
            "support (deeper than qdgp.pairing.collision_tolerance)",
        ),
        _doc(
            pa.field("approach_free", pa.bool_(), nullable=False),
            "the straight approach path (hand holding the object, from the pre-place pose) "
            "and the retract of the opened hand are free of the support; false when not "
            "checked",
        ),
        _doc(
            pa.field("release_ok", pa.bool_(), nullable=False),
            "release simulation: the object held slightly above the placement, fingers "
            "opened, hand retracted along -z, came to rest within position_tolerance and "
            "angle_tolerance of the placement; false when not simulated",
        ),
        _doc(
            pa.field("release_pos_error", pa.float64()),
            "after the release, distance of the object frame from the placement, m (null "
            "when not simulated)",
        ),
        _doc(
            pa.field("release_rot_error", pa.float64()),
            "after the release, angle from the placement's orientation, rad (null when "
            "not simulated)",
        ),
        _doc(
            pa.field("valid", pa.bool_(), nullable=False),
            "collision_free and approach_free and release_ok",
        ),
        _doc(
            pa.field("robust", pa.bool_()),
            "the placement's DR label (placements.parquet robust); null when DR did not run",
        ),
    ]
)


def _final_pose_fields() -> list[pa.Field]:
    """The object at rest after an episode, in the support frame (null: not executed)."""
    what = "of the object mesh frame at rest after the episode, in the support frame"
    none = "(null when the episode was not executed)"
    fields = [
        _doc(pa.field(f"final_pos_{a}", pa.float64()), f"{a} {what}, m {none}") for a in "xyz"
    ]
    fields += [
        _doc(
            pa.field(f"final_quat_{a}", pa.float64()),
            f"quaternion {_AXES[a]} of the orientation {what}, order x, y, z, w, w >= 0 {none}",
        )
        for a in "xyzw"
    ]
    return fields


def _keyframe_fields() -> list[pa.Field]:
    """The arm's joints and the object's pose at the :data:`KEYFRAMES` instants."""
    k = len(KEYFRAMES)
    at = (
        f"at the {k} keyframe instants start, {', '.join(KEYFRAMES[1:])} (the start, then "
        "each segment's end), instant-major"
    )
    none = "null when the episode was not executed; NaN for an instant the world did not report"
    return [
        _doc(
            pa.field("keyframes_q", pa.list_(pa.float64(), k * 7)),
            f"the arm's 7 joint angles (panda_joint1-7), rad, {at}: element 7 i + j is "
            f"joint j + 1 at instant i ({none})",
        ),
        _doc(
            pa.field("keyframes_object", pa.list_(pa.float64(), k * 7)),
            f"the object mesh frame's pose in the support frame {at}: element 7 i to "
            f"7 i + 6 is x, y, z (m) and quaternion x, y, z, w (w >= 0) at instant i ({none})",
        ),
    ]


#: One row per simulated pick-and-place episode (the deploy stage, ``placeit deploy``).
DEPLOYMENTS_SCHEMA = pa.schema(
    [
        _doc(
            pa.field("world", pa.string(), nullable=False),
            "the world that executed the episode: mujoco (MuJoCo, the same arm compiled "
            "from the URDF) or bullet-dr (Bullet, randomised friction, mass, pick pose "
            "and tracking error); report each world on its own",
        ),
        _doc(
            pa.field("episode", pa.int64(), nullable=False),
            "the episode's number within its world, from 0",
        ),
        _doc(
            pa.field("select", pa.string(), nullable=False),
            "how the target placements were chosen: robust, random or all",
        ),
        _doc(
            pa.field("eval_index", pa.int64(), nullable=False),
            "the target placement: eval_index of its row in placements.parquet",
        ),
        _doc(
            pa.field("grasp_id", pa.int64(), nullable=False),
            "the grasp executed (or, when none was, the last one tried): grasp_id of its "
            "row in grasps.parquet (valid at the target and at the pick pose)",
        ),
        _doc(
            pa.field("robust", pa.bool_()),
            "the target placement's DR label (null when DR did not run)",
        ),
        _doc(
            pa.field("pick_eval_index", pa.int64(), nullable=False),
            "the pick pose: eval_index of the robust placement of the pick-side table-top "
            "job it was drawn from (meta deploy.pick_job)",
        ),
        *_frame_fields(
            "pick_pos", "the object mesh frame at the pick pose", "the pick table's frame"
        ),
        _doc(
            pa.field("seed", pa.int64(), nullable=False),
            "the episode's own seed (numpy default_rng(seed)): its world's draws; the same "
            "seed gives the same episode",
        ),
        _doc(
            pa.field("outcome", pa.string(), nullable=False),
            "success, ik_failed, plan_failed, grasp_slipped, collision or placement_failed "
            "(ik_failed and plan_failed are planning failures, never placement failures)",
        ),
        _doc(
            pa.field("position_error", pa.float64()),
            "distance of the object frame at rest from the target placement, in the "
            "support frame, m (null when the episode was not executed)",
        ),
        _doc(
            pa.field("rotation_error", pa.float64()),
            "angle between the object's orientation at rest and the target's, rad (null "
            "when the episode was not executed)",
        ),
        *_final_pose_fields(),
        _doc(
            pa.field("ik_seconds", pa.float64(), nullable=False),
            "wall time of the episode's inverse kinematics, s",
        ),
        _doc(
            pa.field("planning_seconds", pa.float64(), nullable=False),
            "wall time of motion planning and time parameterisation, s",
        ),
        _doc(
            pa.field("execution_seconds", pa.float64(), nullable=False),
            "wall time of the world's execution, s (0 when not executed)",
        ),
        _doc(
            pa.field("planned_length", pa.float64()),
            "joint-space length of the planned trajectories, rad (null when planning failed)",
        ),
        _doc(
            pa.field("trajectory_length", pa.float64()),
            "joint-space length of the path the arm really followed, rad (null when not executed)",
        ),
        _doc(
            pa.field("grasps_tried", pa.int32(), nullable=False),
            "(grasp, pick pose) alternatives tried until one was reachable and planned "
            "(deploy.grasp_tries at most); grasp_id and the pick pose are the last one "
            "tried; ik_seconds and planning_seconds add up all of them",
        ),
        *_keyframe_fields(),
    ]
)


def field_doc(schema: pa.Schema, name: str) -> str:
    """The ``doc`` of a field of ``schema`` ("" when it has none).

    Raises:
        KeyError: ``schema`` has no field ``name``.
    """
    metadata = schema.field(name).metadata or {}
    return metadata.get(b"doc", b"").decode()
