"""No field reachable from an API request model accepts a server file path (issue 32 item 1).

The walk reads the models' annotations, so a mesh field added later to any model that
``JobCreate`` or ``ScenarioCreate`` reaches is checked too: it must carry a
:class:`MeshReference` that refuses paths, and a string field that speaks of a path or a
mesh without the marker fails the test.
"""

from __future__ import annotations

import re
from typing import Annotated

import pytest
from pydantic import BaseModel, TypeAdapter, ValidationError

from placeit.schemas.api import JobCreate, ScenarioCreate
from placeit.schemas.grasping import BUILTIN_HAND_MESHES, HandRequest, HandSpec
from placeit.schemas.jobs import JobSpec
from placeit.schemas.references import MeshReference
from placeit.schemas.scenario import ScenarioSpec
from tests.schemas.schema_walking import Leaf, leaves

API_ROOTS: tuple[type[BaseModel], ...] = (JobCreate, ScenarioCreate)
SHA = "9f2c4e1b7a3d5f60818293a4b5c6d7e8f90112233445566778899aabbccddeef"
PATHS = [
    "/etc/passwd",
    "../../etc/passwd",
    f"/srv/placeit/data/meshes/{SHA}.obj",
    f"meshes/{SHA}.obj",
    "~/.ssh/id_rsa",
    "file:///etc/passwd",
    "pybullet_data:../../../../etc/passwd",
    "pybullet_data:/etc/passwd",
    f"mesh_id:{SHA}/../../x",
    "C:\\Windows\\win.ini",
]
SUGGESTS_A_PATH = re.compile(r"path|mesh|file|hull|folder|director|url|uri", re.IGNORECASE)


def _str_leaves() -> list[tuple[str, Leaf]]:
    return [
        (root.__name__, leaf) for root in API_ROOTS for leaf in leaves(root) if leaf.kind is str
    ]


STRINGS = _str_leaves()


def _id(case: tuple[str, Leaf]) -> str:
    return f"{case[0]}:{case[1].dotted}"


def _validator(leaf: Leaf) -> TypeAdapter[str]:
    return TypeAdapter(Annotated[str, *leaf.metadata])


def test_the_walk_reaches_every_mesh_field_of_the_api() -> None:
    marked = {f"{root}:{leaf.dotted}" for root, leaf in STRINGS if leaf.marker(MeshReference)}
    assert {
        "JobCreate:qdgp.hand.palm_mesh",
        "JobCreate:qdgp.hand.finger_mesh",
        "ScenarioCreate:object.mesh_id",
        "ScenarioCreate:object.builtin",
        "ScenarioCreate:support.mesh_id",
        "ScenarioCreate:support.builtin",
    } <= marked


def path_problems(leaf: Leaf) -> list[str]:
    """Why a string leaf of an API model could take a server file path (none: it cannot)."""
    marker = leaf.marker(MeshReference)
    where = f"{leaf.owner.__name__}.{leaf.path[-1]} ({leaf.dotted})"
    if marker is None:
        text = f"{leaf.path[-1]} {leaf.field.description or ''}"
        if SUGGESTS_A_PATH.search(text):
            return [
                f"{where} speaks of a path or mesh but has no MeshReference marker: mark "
                "it (accepts_paths=False) with a type that refuses paths"
            ]
        return []
    if marker.accepts_paths:
        return [f"{where} accepts file paths, in a model the API reaches"]
    validator = _validator(leaf)
    accepted = []
    for path in PATHS:
        try:
            validator.validate_python(path)
        except ValidationError:
            continue
        accepted.append(path)
    return [f"{where} is marked API-safe but accepts {p!r}" for p in accepted]


@pytest.mark.parametrize("case", STRINGS, ids=_id)
def test_no_api_string_field_accepts_a_file_path(case: tuple[str, Leaf]) -> None:
    assert path_problems(case[1]) == []


class _Future(BaseModel):
    """A request model as a careless change could write it."""

    hull_mesh: str = ""
    decal: Annotated[str, MeshReference(accepts_paths=True)] = ""
    texture: Annotated[str, MeshReference(accepts_paths=False)] = ""
    note: str = ""


class _FutureRoot(BaseModel):
    parts: list[_Future | None] = []


def test_the_walk_catches_a_future_path_field() -> None:
    """The check is not vacuous: each kind of free path field, nested in a list, fails."""
    problems = {leaf.dotted: path_problems(leaf) for leaf in leaves(_FutureRoot)}
    assert set(problems) == {
        "parts.0.hull_mesh",
        "parts.0.decal",
        "parts.0.texture",
        "parts.0.note",
    }
    assert "no MeshReference marker" in problems["parts.0.hull_mesh"][0]
    assert "accepts file paths" in problems["parts.0.decal"][0]
    assert len(problems["parts.0.texture"]) == len(PATHS)
    assert problems["parts.0.note"] == []


def test_the_refusal_says_the_same_for_every_path_and_repeats_none() -> None:
    """A missing and an existing server path get one message, which names neither."""
    messages = set()
    for path in ["/etc/passwd", "/nonexistent/x.obj", f"/srv/data/meshes/{SHA}.obj"]:
        with pytest.raises(ValidationError) as caught:
            HandRequest.model_validate({"palm_mesh": path})
        (error,) = caught.value.errors()
        assert error["loc"] == ("palm_mesh",)
        assert "/" + path.split("/")[1] not in error["msg"]
        messages.add(error["msg"])
    assert len(messages) == 1, messages


def test_the_api_hand_takes_upload_ids_and_builtin_meshes() -> None:
    hand = HandRequest.model_validate(
        {"palm_mesh": f"mesh_id:{SHA}", "finger_mesh": BUILTIN_HAND_MESHES[1]}
    )
    assert hand.uploaded_meshes() == {"palm_mesh": SHA}
    assert HandRequest().palm_mesh in BUILTIN_HAND_MESHES  # the defaults are built-in


def test_local_specs_keep_paths() -> None:
    """``placeit run FILE`` / ``placeit submit FILE``: hand and scenario meshes are files."""
    hand = HandSpec.model_validate({"palm_mesh": "/data/hands/palm.obj"})
    assert hand.palm_mesh == "/data/hands/palm.obj"
    spec = JobSpec.model_validate(
        {
            "scenario": "mug-on-table",
            "method": "rand_sample",
            "budget": 10,
            "qdgp": {"hand": {"finger_mesh": "meshes/finger.obj"}},
        }
    )
    assert spec.qdgp is not None and isinstance(spec.qdgp.hand, HandSpec)
    assert spec.qdgp.hand.finger_mesh == "meshes/finger.obj"
    scenario = ScenarioSpec.model_validate(
        {"name": "s", "object": {"mesh": "a.obj", "mass": 1}, "support": {"builtin": "table"}}
    )
    assert scenario.object.mesh.mesh == "a.obj"
    local = {leaf.dotted for leaf in leaves(JobSpec) if leaf.marker(MeshReference)}
    assert {"qdgp.hand.palm_mesh", "qdgp.hand.finger_mesh"} <= local
    assert all(
        leaf.marker(MeshReference).accepts_paths
        for leaf in leaves(JobSpec)
        if leaf.dotted in {"qdgp.hand.palm_mesh", "qdgp.hand.finger_mesh"}
    )
