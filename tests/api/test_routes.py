"""Route tests with the app's TestClient on SQLite: meshes, scenarios, jobs, auth, docs."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from placeit.api.main import app_from_env
from placeit.api.routes.health import ray_endpoint
from tests.api.api_testing import (
    Harness,
    cube_glb,
    cube_obj,
    cube_ply_binary,
    cube_stl,
    error_of,
    make_settings,
    running_app,
)

JOB = {"method": "rand_sample", "budget": 200, "seed": 1, "search": {"batch_size": 50}}


def _scenario(api: Harness, who: str = "alice", side: float = 0.05) -> str:
    mesh = api.upload("cube.stl", cube_stl(side), who=who)
    assert mesh.status_code == 201, mesh.text
    r = api.client.post(
        "/v1/scenarios",
        headers=api.auth(who),
        json={
            "name": "cube-on-table",
            "object": {"mesh_id": mesh.json()["id"], "mass": 0.2, "friction": [1.0, 0.01, 0.001]},
            "support": {"builtin": "table"},
        },
    )
    assert r.status_code == 201, r.text
    return str(r.json()["id"])


# ------------------------------------------------------------------- health


def test_health_needs_no_key(api: Harness) -> None:
    assert api.client.get("/healthz").json() == {"status": "ok"}
    ready = api.client.get("/readyz")
    assert ready.status_code == 200
    body = ready.json()
    assert body["status"] == "ready"
    assert body["checks"]["database"]["ok"] and body["checks"]["ray"]["detail"] == "not configured"


def test_readyz_reports_unreachable_ray(tmp_path: Path) -> None:
    settings = make_settings(tmp_path, ray_address="ray://127.0.0.1:9", readiness_timeout_s=0.5)
    with running_app(settings) as h:
        r = h.client.get("/readyz")
    assert r.status_code == 503
    assert r.json()["status"] == "not_ready" and not r.json()["checks"]["ray"]["ok"]


def test_ray_address_forms() -> None:
    assert ray_endpoint("ray://head:10001") == ("head", 10001)
    assert ray_endpoint("ray://head") == ("head", 10001)
    assert ray_endpoint("10.0.0.2:6379") == ("10.0.0.2", 6379)


def test_ray_dashboard_and_jobs_api_are_not_exposed(api: Harness) -> None:
    for path in ("/api/jobs/", "/dashboard", "/api/version", "/v1/ray", "/api/cluster_status"):
        assert api.client.get(path, headers=api.auth()).status_code == 404
    paths = api.client.get("/openapi.json").json()["paths"]
    assert not [p for p in paths if "ray" in p.lower() or p.startswith("/api")]


# ------------------------------------------------------------------- auth


def test_every_route_but_health_needs_a_key(api: Harness) -> None:
    paths = api.client.get("/openapi.json").json()["paths"]
    for path, ops in paths.items():
        concrete = path.replace("{mesh_id}", "0" * 64).replace("{name}", "placements.parquet")
        for key in ("{scenario_id}", "{job_id}", "{dataset_id}"):
            concrete = concrete.replace(key, "x")
        for method in ops:
            r = api.client.request(method.upper(), concrete)
            if path in ("/healthz", "/readyz"):
                assert r.status_code == 200
                continue
            assert r.status_code == 401, (method, path, r.text)
            assert error_of(r)["code"] == "missing_api_key"
            assert r.headers["www-authenticate"].startswith("Bearer")
            assert ops[method].get("security"), (method, path)


@pytest.mark.parametrize(
    ("header", "code"),
    [
        ("Bearer not-a-key", "invalid_api_key"),
        ("Basic YWxpY2U6cHc=", "missing_api_key"),
        ("Bearer ", "missing_api_key"),
        ("Bearer " + "x" * 5000, "invalid_api_key"),
    ],
)
def test_bad_keys_are_401(api: Harness, header: str, code: str) -> None:
    r = api.client.get("/v1/jobs", headers={"Authorization": header})
    assert r.status_code == 401
    assert error_of(r)["code"] == code


def test_revoked_key_is_401(api: Harness) -> None:
    r = api.client.get("/v1/jobs", headers=api.auth("revoked"))
    assert r.status_code == 401
    assert "revoked" in error_of(r)["message"]


def test_key_cache_forgets_after_its_ttl(tmp_path: Path) -> None:
    with running_app(make_settings(tmp_path, auth_cache_seconds=0.3)) as h:
        assert h.client.get("/v1/jobs", headers=h.auth()).status_code == 200
        h.ctx.repo.revoke_api_key(h.key_ids["alice"])
        time.sleep(0.4)
        assert h.client.get("/v1/jobs", headers=h.auth()).status_code == 401


# ------------------------------------------------------------------- meshes


@pytest.mark.parametrize(
    ("filename", "data"),
    [
        ("cube.stl", cube_stl()),
        ("cube.obj", cube_obj()),
        ("cube.ply", cube_ply_binary()),
        ("cube.glb", cube_glb()),
    ],
    ids=["stl", "obj", "ply", "glb"],
)
def test_upload_mesh_returns_id_and_report(api: Harness, filename: str, data: bytes) -> None:
    r = api.upload(filename, data)
    assert r.status_code == 201, r.text
    body = r.json()
    import hashlib

    assert body["report"]["sha256"] == hashlib.sha256(data).hexdigest()
    assert len(body["id"]) == 64 and body["id"] != body["report"]["sha256"]  # per tenant
    report = body["report"]
    assert report["watertight"] is True
    assert report["volume"] == pytest.approx(0.05**3, rel=1e-3)
    assert report["extents"] == pytest.approx([0.05] * 3, rel=1e-3)
    stored = api.ctx.layout.meshes / f"{body['id']}.{filename.rsplit('.', 1)[1]}"
    assert stored.read_bytes() == data
    got = api.client.get(f"/v1/meshes/{body['id']}", headers=api.auth())
    assert got.status_code == 200 and got.json()["report"] == report


def test_same_bytes_same_id_and_other_tenant_gets_404(api: Harness) -> None:
    data = cube_stl(0.07)
    first = api.upload("a.stl", data).json()
    again = api.upload("b.stl", data)
    assert again.status_code == 201 and again.json()["id"] == first["id"]
    r = api.client.get(f"/v1/meshes/{first['id']}", headers=api.auth("bob"))
    assert r.status_code == 404
    assert error_of(r)["code"] == "mesh_not_found"
    mine = api.upload("c.stl", data, who="bob")
    assert mine.status_code == 201
    # Bob's upload of the same bytes is his own mesh: alice's id stays hers alone.
    assert mine.json()["id"] != first["id"] and mine.json()["filename"] == "c.stl"
    assert api.client.get(f"/v1/meshes/{first['id']}", headers=api.auth("bob")).status_code == 404
    assert len(list(api.ctx.layout.meshes.glob(f"{first['id']}.*"))) == 1


def test_millimetre_mesh_is_accepted_with_its_scale(api: Harness) -> None:
    r = api.upload("mm.stl", cube_stl(50.0), scale=0.001)
    assert r.status_code == 201, r.text
    assert r.json()["report"]["extents"] == pytest.approx([0.05] * 3, rel=1e-3)
    assert r.json()["report"]["scale"] == 0.001


def test_obj_with_local_mtllib_is_parsed_without_reading_it(api: Harness, tmp_path: Path) -> None:
    (api.ctx.layout.meshes / "secret.mtl").write_text("newmtl SECRET-MATERIAL-CANARY\n")
    r = api.upload("m.obj", cube_obj(0.06, header="mtllib secret.mtl\nusemtl x\n"))
    (api.ctx.layout.meshes / "secret.mtl").unlink()
    assert r.status_code == 201, r.text
    assert "SECRET-MATERIAL-CANARY" not in r.text
    assert any("ignored" in w for w in r.json()["report"]["warnings"])


# ---------------------------------------------------------------- scenarios


def test_create_and_get_scenario(api: Harness) -> None:
    sid = _scenario(api)
    r = api.client.get(f"/v1/scenarios/{sid}", headers=api.auth())
    assert r.status_code == 200
    spec = r.json()["spec"]
    assert spec["object"]["mesh"]["mesh_id"] and spec["support"]["mesh"]["builtin"] == "table"
    assert spec["object"]["mass"] == 0.2
    assert api.client.get(f"/v1/scenarios/{sid}", headers=api.auth("bob")).status_code == 404
    listed = api.client.get("/v1/scenarios", headers=api.auth()).json()["items"]
    assert sid in [s["id"] for s in listed]
    other = api.client.get("/v1/scenarios", headers=api.auth("bob")).json()["items"]
    assert sid not in [s["id"] for s in other]


def test_builtin_scenarios_and_meshes_are_listed(api: Harness) -> None:
    r = api.client.get("/v1/scenarios/builtin", headers=api.auth())
    assert r.status_code == 200
    body = r.json()
    assert {"mug-on-table", "peg-in-hole"} <= {s["name"] for s in body["items"]}
    assert "table" in body["meshes"]
    made = api.client.post(
        "/v1/scenarios",
        headers=api.auth(),
        json={"name": "mug-plate", "object": {"builtin": "mug"}, "support": {"builtin": "plate"}},
    )
    assert made.status_code == 201, made.text


def test_scenario_with_another_tenants_mesh_is_404(api: Harness) -> None:
    mesh = api.upload("only-alice.stl", cube_stl(0.045)).json()["id"]
    before = api.counts()
    r = api.client.post(
        "/v1/scenarios",
        headers=api.auth("bob"),
        json={"name": "x", "object": {"mesh_id": mesh, "mass": 1}, "support": {"builtin": "table"}},
    )
    assert r.status_code == 404
    assert error_of(r) == {
        "code": "mesh_not_found",
        "message": error_of(r)["message"],
        "field": "object.mesh_id",
    }
    assert api.counts() == before


# --------------------------------------------------------------------- jobs


def test_submit_get_list_cancel(api: Harness) -> None:
    sid = _scenario(api, who="bob")
    r = api.client.post("/v1/jobs", headers=api.auth("bob"), json={"scenario_id": sid, **JOB})
    assert r.status_code == 202, r.text
    job = r.json()
    assert job["status"] == "queued" and job["budget"] == 200 and job["evaluations"] == 0
    assert job["scenario"] == "cube-on-table" and job["scenario_id"] == sid
    assert r.headers["location"] == f"/v1/jobs/{job['id']}"
    stored = api.ctx.queue.get(job["id"])
    assert stored.owner == api.key_ids["bob"]
    assert stored.spec["scenario"]["object"]["mesh"]["mesh_id"]  # resolved and embedded

    got = api.client.get(f"/v1/jobs/{job['id']}", headers=api.auth("bob")).json()
    assert {"id", "status", "evaluations", "budget", "dataset_id", "coverage", "eta_seconds",
            "last_error"} <= set(got)  # fmt: skip
    assert api.client.get(f"/v1/jobs/{job['id']}", headers=api.auth()).status_code == 404

    second = api.client.post(
        "/v1/jobs", headers=api.auth("bob"), json={"scenario": "mug-on-table", **JOB}
    ).json()
    page = api.client.get("/v1/jobs", headers=api.auth("bob"), params={"limit": 1}).json()
    assert [j["id"] for j in page["items"]] == [second["id"]] and page["next_offset"] == 1
    rest = api.client.get("/v1/jobs", headers=api.auth("bob"), params={"offset": 1}).json()
    assert job["id"] in [j["id"] for j in rest["items"]] and rest["next_offset"] is None

    cancelled = api.client.post(f"/v1/jobs/{job['id']}/cancel", headers=api.auth("bob"))
    assert cancelled.status_code == 202 and cancelled.json()["status"] == "cancelled"
    again = api.client.post(f"/v1/jobs/{job['id']}/cancel", headers=api.auth("bob"))
    assert again.status_code == 200
    only = api.client.get("/v1/jobs", headers=api.auth("bob"), params={"status": "cancelled"})
    assert [j["id"] for j in only.json()["items"]] == [job["id"]]
    assert api.client.post(f"/v1/jobs/{job['id']}/cancel", headers=api.auth()).status_code == 404


def test_idempotency_key_returns_the_same_job(api: Harness) -> None:
    body = {"scenario": "mug-on-table", **JOB, "seed": 7}
    headers = {**api.auth(), "Idempotency-Key": "retry-1"}
    first = api.client.post("/v1/jobs", headers=headers, json=body)
    again = api.client.post("/v1/jobs", headers=headers, json=body)
    assert first.status_code == again.status_code == 202
    assert first.json()["id"] == again.json()["id"]
    before = api.counts()
    conflict = api.client.post("/v1/jobs", headers=headers, json={**body, "seed": 8})
    assert conflict.status_code == 409
    assert error_of(conflict)["code"] == "idempotency_conflict"
    assert api.counts() == before
    # Keys are per tenant: bob's same key is a different job.
    bob = api.client.post(
        "/v1/jobs", headers={**api.auth("bob"), "Idempotency-Key": "retry-1"}, json=body
    )
    assert bob.status_code == 202 and bob.json()["id"] != first.json()["id"]


def test_event_stream_follows_a_job_to_its_end(api: Harness) -> None:
    job = api.client.post(
        "/v1/jobs", headers=api.auth(), json={"scenario": "mug-on-table", **JOB, "seed": 11}
    ).json()
    queue = api.ctx.queue

    def cancel_later() -> None:
        time.sleep(0.3)
        queue.request_cancel(job["id"])

    events: list[tuple[str, dict[str, object]]] = []
    thread = threading.Thread(target=cancel_later)
    with api.client.stream("GET", f"/v1/jobs/{job['id']}/events", headers=api.auth()) as r:
        assert r.status_code == 200
        assert r.headers["content-type"].startswith("text/event-stream")
        thread.start()
        kind = None
        for line in r.iter_lines():
            if line.startswith("event: "):
                kind = line.removeprefix("event: ")
            elif line.startswith("data: ") and kind:
                events.append((kind, json.loads(line.removeprefix("data: "))))
                if kind == "end":
                    break
    thread.join()
    kinds = [k for k, _ in events]
    assert kinds[0] == "progress" and events[0][1]["status"] == "queued"
    assert kinds[-1] == "end" and events[-1][1]["status"] == "cancelled"
    assert (
        api.client.get(f"/v1/jobs/{job['id']}/events", headers=api.auth("bob")).status_code == 404
    )


# -------------------------------------------------------------------- docs


def test_openapi_documents_every_route_with_examples(api: Harness) -> None:
    schema = api.client.get("/openapi.json").json()
    components = schema["components"]["schemas"]

    def has_example(media: dict[str, object]) -> bool:
        if "example" in media or "examples" in media:
            return True
        ref = media.get("schema", {})
        assert isinstance(ref, dict)
        name = str(ref.get("$ref", "")).rsplit("/", 1)[-1]
        return bool(name) and "examples" in components.get(name, {})

    for path, ops in schema["paths"].items():
        for method, op in ops.items():
            assert op.get("summary") and op.get("description"), (method, path)
            ok = [c for c in op["responses"] if c.startswith("2")]
            assert ok, (method, path)
            for media_type, media in op["responses"][ok[0]].get("content", {}).items():
                if media_type == "application/json":
                    assert has_example(media), (method, path)
            if "requestBody" in op and "application/json" in op["requestBody"]["content"]:
                assert has_example(op["requestBody"]["content"]["application/json"]), (method, path)
            for code, response in op["responses"].items():
                if code.startswith("4"):
                    ref = response["content"]["application/json"]["schema"]["$ref"]
                    assert ref.endswith("/ErrorResponse"), (method, path, code)
    assert api.client.get("/docs").status_code == 200


def test_the_docs_page_works_offline(api: Harness) -> None:
    # Swagger UI's files come from the package: no CDN, so /docs is not blank without
    # internet access. Every script and stylesheet the page names is served here.
    import re

    page = api.client.get("/docs")
    assert page.status_code == 200
    assert "cdn.jsdelivr" not in page.text and "unpkg" not in page.text
    assets = re.findall(r'(?:src|href)="([^"]+\.(?:js|css|png))"', page.text)
    assert any(a.endswith("swagger-ui-bundle.js") for a in assets), assets
    for asset in assets:
        assert asset.startswith("/"), asset  # same origin
        response = api.client.get(asset)
        assert response.status_code == 200, asset
        assert len(response.content) > 500, asset
    assert "/openapi.json" in page.text
    assert api.client.get("/redoc").status_code == 404  # no half-working ReDoc


def test_app_from_env_reads_placeit_variables(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("PLACEIT_DATA_DIR", str(tmp_path / "from-env"))
    monkeypatch.setenv("PLACEIT_MAX_BUDGET", "1234")
    app = app_from_env()
    ctx = app.state.placeit
    assert ctx.settings.max_budget == 1234
    assert ctx.layout.root == (tmp_path / "from-env").absolute()
    ctx.close()


def test_importing_the_app_builds_nothing(tmp_path: Path) -> None:
    code = (
        "import placeit.api.main, placeit.api.serve, placeit.api.routes.jobs, os; "
        "print(sorted(os.listdir('.')))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "[]"
