"""Arrow schemas of the dataset files (DESIGN.md §6, §6b). Extend them; never rename.

Poses are the object mesh frame in the support mesh frame, metres, quaternions
``x, y, z, w`` normalised with ``w ≥ 0``.
"""

from __future__ import annotations

import pyarrow as pa

SCHEMA_VERSION = "1.0"
METADATA_KEY = b"placeit"

PLACEMENTS_FILE = "placements.parquet"
EVALUATIONS_FILE = "evaluations.parquet"
GRASP_PLACE_PAIRS_FILE = "grasp_place_pairs.parquet"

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


def _pose_fields(prefix: str, doc: str) -> list[pa.Field]:
    fields = [pa.field(f"{prefix}pos_{a}", pa.float64(), nullable=False) for a in "xyz"]
    fields += [pa.field(f"{prefix}quat_{a}", pa.float64(), nullable=False) for a in "xyzw"]
    return [f.with_metadata({"doc": doc}) for f in fields]


_COMMON: list[pa.Field] = [
    pa.field("scenario", pa.string(), nullable=False),
    pa.field("method", pa.string(), nullable=False),
    pa.field("seed", pa.int64(), nullable=False),
    pa.field("eval_index", pa.int64(), nullable=False).with_metadata(
        {"doc": "0-based index of the evaluation in the job (ask order)"}
    ),
    *_pose_fields("", "final pose (m; quaternion x, y, z, w)"),
    *_pose_fields("init_", "initial (dropped) pose"),
    pa.field("fitness", pa.float64()).with_metadata({"doc": "-variance (null if not simulated)"}),
    pa.field("variance", pa.float64()).with_metadata(
        {"doc": "pose variance over the last window, m^2 + rad^2"}
    ),
    pa.field("cell", pa.int64()).with_metadata(
        {"doc": "cell of the scenario's fixed measurement archive (null if not simulated)"}
    ),
    *[pa.field(f"m{i}", pa.float64()) for i in range(6)],
    pa.field("genome", pa.list_(pa.float64())),
    pa.field("steps", pa.int32(), nullable=False).with_metadata(
        {"doc": "simulated steps, verification included"}
    ),
    pa.field("robust", pa.bool_()).with_metadata(
        {"doc": "DR label: mean DR variance < sigma_DR; null when DR did not run"}
    ),
    pa.field("dr_variance_mean", pa.float64()),
    pa.field("dr_variance_max", pa.float64()),
    pa.field("dr_returned", pa.float64()).with_metadata(
        {"doc": "fraction of DR trials after which the object came back to its pose"}
    ),
]

#: One row per elite: the dataset's placements.
PLACEMENTS_SCHEMA = pa.schema(_COMMON)

#: One row per evaluation, whatever its status (negative examples matter).
EVALUATIONS_SCHEMA = pa.schema([*_COMMON, pa.field("status", pa.string(), nullable=False)])
