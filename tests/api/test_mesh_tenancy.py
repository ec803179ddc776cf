"""De-duplicated meshes leak nothing across tenants (issue 32 §3).

The attack: bob uploads the very bytes alice uploaded earlier. He used to get alice's
record back — her file name, her upload time, her scale's report — and the shared
content-hash id. Each tenant now gets its own record (its name, its time, its report)
under an id of its own, random, so an id tells nothing about the bytes and no answer
differs with whether someone else holds the same file. The bytes are stored once (the
tenants' files are hard links of one inode), and every use of a mesh id — get,
scenario creation, the worker's resolution of the scenario — goes through the caller's
own record.
"""

from __future__ import annotations

import hashlib
from datetime import datetime
from typing import Any

import pytest

from placeit.catalog import Repository
from placeit.engine.library import load_unscaled
from placeit.schemas.scenario import ScenarioSpec
from tests.api.api_testing import Harness, cube_stl, error_of

ALICE_NAME = "alice-secret-prototype.stl"
BOB_NAME = "bob.stl"


def _time(body: dict[str, Any]) -> datetime:
    return datetime.fromisoformat(body["created_at"].replace("Z", "+00:00"))


def _scenario(api: Harness, who: str, mesh_id: str) -> Any:
    return api.client.post(
        "/v1/scenarios",
        headers=api.auth(who),
        json={
            "name": "cube",
            "object": {"mesh_id": mesh_id, "mass": 0.2},
            "support": {"builtin": "table"},
        },
    )


@pytest.fixture
def shared(api: Harness) -> tuple[dict[str, Any], dict[str, Any], bytes, datetime]:
    """Alice uploads a cube; then bob uploads the same bytes at another scale."""
    data = cube_stl(0.061)
    alice = api.upload(ALICE_NAME, data)
    assert alice.status_code == 201, alice.text
    bob_started = datetime.now(tz=_time(alice.json()).tzinfo)
    bob = api.upload(BOB_NAME, data, who="bob", scale=0.5)
    assert bob.status_code == 201, bob.text
    return alice.json(), bob.json(), data, bob_started


def test_the_second_tenant_gets_its_own_record_not_the_firsts(
    api: Harness, shared: tuple[dict[str, Any], dict[str, Any], bytes, datetime]
) -> None:
    alice, bob, _, bob_started = shared
    assert bob["filename"] == BOB_NAME
    assert ALICE_NAME not in str(bob)
    assert _time(bob) >= bob_started > _time(alice)  # his time, not hers (order only)
    assert bob["id"] != alice["id"]
    assert bob["report"]["scale"] == 0.5
    stored = api.client.get(f"/v1/meshes/{bob['id']}", headers=api.auth("bob"))
    assert stored.status_code == 200
    assert stored.json() == bob  # what he is shown later is his record too
    again = api.client.get(f"/v1/meshes/{alice['id']}", headers=api.auth()).json()
    assert again == alice  # alice's record is untouched by bob's upload
    assert ALICE_NAME not in stored.text


def test_ids_are_per_tenant_and_say_nothing_about_the_bytes(
    api: Harness, shared: tuple[dict[str, Any], dict[str, Any], bytes, datetime]
) -> None:
    alice, bob, data, _ = shared
    sha = hashlib.sha256(data).hexdigest()
    assert sha not in (alice["id"], bob["id"])
    assert alice["report"]["sha256"] == bob["report"]["sha256"] == sha  # their own bytes'
    for who, other in (("bob", alice["id"]), ("alice", bob["id"]), ("bob", sha)):
        r = api.client.get(f"/v1/meshes/{other}", headers=api.auth(who))
        assert r.status_code == 404, (who, other)
        assert error_of(r)["code"] == "mesh_not_found"
    # The same tenant uploading the same bytes again gets the same record.
    repeat = api.upload("renamed.stl", data, who="bob", scale=0.5).json()
    assert repeat["id"] == bob["id"] and repeat["filename"] == BOB_NAME


def test_an_upload_answers_alike_whether_or_not_another_tenant_has_the_bytes(
    api: Harness,
) -> None:
    """Bob cannot probe for alice's files: a known file and a new one look the same."""
    known = cube_stl(0.067)
    assert api.upload("a.stl", known).status_code == 201
    answers = [api.upload("x.stl", data, who="bob") for data in (known, cube_stl(0.068))]
    assert [r.status_code for r in answers] == [201, 201]
    shapes = [{k: type(v).__name__ for k, v in r.json().items()} for r in answers]
    assert shapes[0] == shapes[1]
    assert all(r.json()["filename"] == "x.stl" for r in answers)
    assert {len(r.json()["id"]) for r in answers} == {64}


def test_bytes_are_stored_once_and_each_tenant_uses_its_own_id(
    api: Harness, shared: tuple[dict[str, Any], dict[str, Any], bytes, datetime]
) -> None:
    alice, bob, data, _ = shared
    store = api.ctx.layout.meshes
    files = {who: list(store.glob(f"{body['id']}.*")) for who, body in (("a", alice), ("b", bob))}
    assert [len(f) for f in files.values()] == [1, 1]
    assert files["a"][0].read_bytes() == files["b"][0].read_bytes() == data
    assert files["a"][0].stat().st_ino == files["b"][0].stat().st_ino  # one copy of the bytes
    # Alice's id in bob's scenario is 404; his own id works and is what the spec keeps.
    refused = _scenario(api, "bob", alice["id"])
    assert refused.status_code == 404 and error_of(refused)["field"] == "object.mesh_id"
    made = _scenario(api, "bob", bob["id"])
    assert made.status_code == 201, made.text
    spec = ScenarioSpec.model_validate(made.json()["spec"])
    assert spec.object.mesh.mesh_id == bob["id"]
    # The worker resolves the scenario's reference to bob's own file.
    unscaled = load_unscaled(spec.object.mesh, mesh_dir=store)
    assert unscaled.sha256 == hashlib.sha256(data).hexdigest()


def test_the_catalogue_keeps_one_record_per_tenant(
    api: Harness, shared: tuple[dict[str, Any], dict[str, Any], bytes, datetime]
) -> None:
    alice, bob, _, _ = shared
    repo: Repository = api.ctx.repo
    mine = repo.get_mesh(bob["id"], api.key_ids["bob"])
    hers = repo.get_mesh(alice["id"], api.key_ids["alice"])
    assert (mine.filename, mine.owner, mine.report["scale"]) == (BOB_NAME, api.key_ids["bob"], 0.5)
    assert (hers.filename, hers.owner) == (ALICE_NAME, api.key_ids["alice"])
    assert mine.sha256 == hers.sha256 and mine.stored_path != hers.stored_path
