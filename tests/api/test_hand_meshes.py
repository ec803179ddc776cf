"""A job names a QDGP hand's meshes by an upload id it owns or a built-in name (issue 32).

The attack: tenant B named tenant A's uploaded mesh by its data-folder path in
``qdgp.hand.palm_mesh``; the job succeeded and B's dataset recorded A's mesh. And
``"palm_mesh": "/etc/passwd"`` was read by the worker. Both are now a 422 at
submission naming the field, with one message for every path (existing or not) that
repeats no server path.
"""

from __future__ import annotations

from typing import Any

from placeit.schemas.grasping import HandSpec, QdgpOptions
from tests.api.api_testing import Harness, cube_obj, error_of

BUILTIN_PALM = "pybullet_data:franka_panda/meshes/collision/hand.obj"


def _job(hand: dict[str, Any]) -> dict[str, Any]:
    return {
        "scenario": "mug-on-table",
        "method": "rand_sample",
        "budget": 100,
        "qdgp": {"grasp_budget": 10, "hand": hand},
    }


def _stored_spec(api: Harness, job_id: str) -> dict[str, Any]:
    return dict(api.ctx.catalogue.queue.get(job_id).spec)


def _alices_mesh(api: Harness) -> str:
    r = api.upload("palm.obj", cube_obj(0.06))
    assert r.status_code in (200, 201), r.text
    return str(r.json()["id"])


def test_another_tenants_mesh_by_its_server_path_is_refused(api: Harness) -> None:
    mesh_id = _alices_mesh(api)
    (stored,) = [p for p in api.ctx.layout.meshes.iterdir() if p.name.startswith(mesh_id)]
    root = str(api.ctx.layout.root)
    messages = set()
    for path in (str(stored), "/etc/passwd", str(stored.with_name("missing.obj"))):
        before = api.counts()
        r = api.client.post("/v1/jobs", headers=api.auth("bob"), json=_job({"palm_mesh": path}))
        assert r.status_code == 422, r.text
        error = error_of(r)
        assert error["code"] == "validation_error"
        assert error["field"] == "qdgp.hand.palm_mesh", error
        assert root not in r.text and "/etc" not in r.text and "Traceback" not in r.text
        messages.add(error["message"])
        assert api.counts() == before
    assert len(messages) == 1, "an existing and a missing path must read alike"


def test_another_tenants_upload_id_is_not_found(api: Harness) -> None:
    mesh_id = _alices_mesh(api)
    before = api.counts()
    body = _job({"palm_mesh": BUILTIN_PALM, "finger_mesh": f"mesh_id:{mesh_id}"})
    r = api.client.post("/v1/jobs", headers=api.auth("bob"), json=body)
    assert r.status_code == 404, r.text
    error = error_of(r)
    assert error["code"] == "mesh_not_found"
    assert error["field"] == "qdgp.hand.finger_mesh"
    assert api.counts() == before


def test_an_owned_upload_id_is_accepted_and_stored_as_an_id(api: Harness) -> None:
    mesh_id = _alices_mesh(api)
    r = api.client.post(
        "/v1/jobs", headers=api.auth(), json=_job({"palm_mesh": f"mesh_id:{mesh_id}"})
    )
    assert r.status_code == 202, r.text
    spec = _stored_spec(api, r.json()["id"])
    hand = spec["qdgp"]["hand"]
    assert hand["palm_mesh"] == f"mesh_id:{mesh_id}"
    assert hand["finger_mesh"] == "pybullet_data:franka_panda/meshes/collision/finger.obj"
    assert str(api.ctx.layout.root) not in str(spec["qdgp"])


def test_api_qdgp_options_are_stored_as_the_local_ones_are(api: Harness) -> None:
    """``qdgp: true`` and a built-in hand: the stored options equal a local spec's."""
    local = QdgpOptions().model_dump(mode="json")
    for qdgp in (True, {"hand": "panda"}, {"hand": {}}):
        body = {"scenario": "mug-on-table", "method": "rand_sample", "budget": 100, "qdgp": qdgp}
        r = api.client.post("/v1/jobs", headers=api.auth(), json=body)
        assert r.status_code == 202, r.text
        stored = _stored_spec(api, r.json()["id"])["qdgp"]
        if isinstance(qdgp, dict) and isinstance(qdgp["hand"], dict):
            assert stored == {**local, "hand": HandSpec().model_dump(mode="json")}
        else:
            assert stored == local
