"""The bad-input suite: every hostile or broken request gets the right 4xx and stores nothing.

Each case sends one request and checks (1) the status, (2) the stable error code in
the JSON envelope, and (3) that nothing was stored: no mesh row or owner row, no file
in the mesh store, no staged upload left behind, no scenario row, no job row.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from tests.api.api_testing import (
    SMALL_UPLOAD_LIMIT,
    Harness,
    big_stl,
    cube_glb,
    cube_obj,
    cube_stl,
    error_of,
    flat_obj,
    gltf_external_uri,
    make_settings,
    multipart_body,
    obj_with_nan,
    ply_header,
    running_app,
    stl_header,
    zip_bomb,
)

PASSWD_CANARY = "root:x:0:0"


@dataclass(frozen=True)
class Case:
    """One bad request: ``send(harness)`` returns the response."""

    id: str
    send: Callable[[Harness], Any]
    status: int
    code: str
    message_contains: str | None = None


def upload(filename: str, data: bytes, **kw: Any) -> Callable[[Harness], Any]:
    return lambda h: h.upload(filename, data, **kw)


def raw_upload(body: bytes, content_type: str, **headers: str) -> Callable[[Harness], Any]:
    def send(h: Harness) -> Any:
        return h.client.post(
            "/v1/meshes",
            headers={**h.auth(), "Content-Type": content_type, **headers},
            content=body,
        )

    return send


def chunked(total: int, chunk: int = 16 * 1024) -> Iterator[bytes]:
    """A multipart body streamed in chunks with no Content-Length."""
    boundary = "bnd"
    yield (
        f'--{boundary}\r\nContent-Disposition: form-data; name="file"; filename="big.stl"\r\n'
        "Content-Type: application/octet-stream\r\n\r\n"
    ).encode()
    sent = 0
    while sent < total:
        yield b"\0" * chunk
        sent += chunk
    yield f"\r\n--{boundary}--\r\n".encode()


def chunked_upload(total: int) -> Callable[[Harness], Any]:
    def send(h: Harness) -> Any:
        return h.client.post(
            "/v1/meshes",
            headers={**h.auth(), "Content-Type": "multipart/form-data; boundary=bnd"},
            content=chunked(total),
        )

    return send


def post_json(path: str, body: Any, who: str = "alice", **headers: str) -> Callable[[Harness], Any]:
    return lambda h: h.client.post(path, headers={**h.auth(who), **headers}, json=body)


def scenario(
    obj: dict[str, Any], support: dict[str, Any] | None = None, **extra: Any
) -> dict[str, Any]:
    return {"name": "bad", "object": obj, "support": support or {"builtin": "table"}, **extra}


def job(**fields: Any) -> dict[str, Any]:
    return {"scenario": "mug-on-table", "method": "rand_sample", "budget": 100, **fields}


def truncated_stl() -> bytes:
    data = cube_stl()
    return data[: len(data) - 30]


def truncated_binary_ply() -> bytes:
    return ply_header(8, 12) + b"\0" * 40


def ply_billion() -> bytes:
    return ply_header(1_000_000_000, 2_000_000_000) + b"\0" * 64


def off_huge() -> bytes:
    return b"OFF\n900000000 900000000 0\n0 0 0\n"


def glb_bad_length() -> bytes:
    data = cube_glb()
    return data[:8] + struct.pack("<I", len(data) + 1000) + data[12:]


def tiny_cube() -> bytes:
    return cube_stl(1e-5)


CASES = [
    Case("garbage-bytes-stl", upload("x.stl", b"\x93\x11garbage" * 3), 422, "truncated_mesh"),
    Case(
        "garbage-bytes-obj", upload("x.obj", b"\x00\xff\xfe garbage \x01" * 50), 422, "empty_mesh"
    ),
    Case("garbage-bytes-ply", upload("x.ply", b"not a ply file at all"), 422, "malformed_mesh"),
    Case("truncated-binary-stl", upload("cube.stl", truncated_stl()), 422, "truncated_mesh"),
    Case("truncated-binary-ply", upload("cube.ply", truncated_binary_ply()), 422, "truncated_mesh"),
    Case(
        "ply-header-claims-1e9-vertices", upload("huge.ply", ply_billion()), 422, "mesh_too_large"
    ),
    Case("off-header-claims-9e8-vertices", upload("huge.off", off_huge()), 422, "mesh_too_large"),
    Case(
        "stl-header-claims-1e9-triangles",
        upload("huge.stl", stl_header(10**9, 100)),
        422,
        "truncated_mesh",
    ),
    Case("glb-length-mismatch", upload("cube.glb", glb_bad_length()), 422, "truncated_mesh"),
    Case("nan-vertices", upload("nan.obj", obj_with_nan()), 422, "mesh_non_finite"),
    Case("flat-zero-volume-mesh", upload("flat.obj", flat_obj()), 422, "mesh_degenerate"),
    Case("tiny-mesh", upload("tiny.stl", tiny_cube()), 422, "mesh_degenerate"),
    Case(
        "mesh-in-millimetres",
        upload("mm.stl", cube_stl(50.0)),
        422,
        "mesh_out_of_scale",
        "scale=0.001",
    ),
    Case("path-traversal-filename", upload("../../x.obj", cube_obj()), 422, "invalid_filename"),
    Case("absolute-filename", upload("/etc/cron.d/x.obj", cube_obj()), 422, "invalid_filename"),
    Case("backslash-filename", upload("..\\..\\x.obj", cube_obj()), 422, "invalid_filename"),
    Case("hidden-filename", upload(".bashrc.obj", cube_obj()), 422, "invalid_filename"),
    Case(
        "mtllib-etc-passwd",
        upload("m.obj", cube_obj(header="mtllib ../../etc/passwd\n")),
        422,
        "external_reference",
    ),
    Case(
        "mtllib-absolute",
        upload("m.obj", cube_obj(header="mtllib /etc/passwd\n")),
        422,
        "external_reference",
    ),
    Case("gltf-external-uri", upload("m.gltf", gltf_external_uri()), 422, "external_reference"),
    Case(
        "gltf-remote-uri",
        upload("m.gltf", gltf_external_uri("http://169.254.169.254/latest")),
        422,
        "external_reference",
    ),
    Case(
        "oversized-chunked-no-content-length",
        chunked_upload(4 * SMALL_UPLOAD_LIMIT),
        413,
        "payload_too_large",
    ),
    Case(
        "oversized-with-content-length",
        upload("big.stl", b"\0" * (SMALL_UPLOAD_LIMIT + 1)),
        413,
        "payload_too_large",
    ),
    Case(
        "wrong-content-type-json",
        raw_upload(b'{"file": "x"}', "application/json"),
        415,
        "unsupported_media_type",
    ),
    Case(
        "wrong-content-type-octet",
        raw_upload(cube_stl(), "application/octet-stream"),
        415,
        "unsupported_media_type",
    ),
    Case("zip-upload", upload("meshes.zip", zip_bomb(1)), 415, "archive_not_supported"),
    Case("zip-bomb-named-obj", upload("bomb.obj", zip_bomb(64)), 415, "archive_not_supported"),
    Case("unknown-extension", upload("cube.txt", cube_obj()), 415, "unsupported_file_type"),
    Case("no-extension", upload("cube", cube_obj()), 415, "unsupported_file_type"),
    Case("empty-file", upload("empty.obj", b""), 422, "empty_file"),
    Case(
        "wrong-field-name",
        raw_upload(
            multipart_body("b1", [("mesh", "c.stl", cube_stl())]),
            "multipart/form-data; boundary=b1",
        ),
        422,
        "unknown_field",
    ),
    Case(
        "two-files",
        raw_upload(
            multipart_body("b1", [("file", "c.stl", cube_stl()), ("file", "d.stl", cube_stl())]),
            "multipart/form-data; boundary=b1",
        ),
        422,
        "duplicate_field",
    ),
    Case(
        "no-filename",
        raw_upload(
            multipart_body("b1", [("file", None, cube_stl())]), "multipart/form-data; boundary=b1"
        ),
        422,
        "missing_filename",
    ),
    Case(
        "truncated-multipart",
        raw_upload(
            multipart_body("b1", [("file", "c.stl", cube_stl())], close=False),
            "multipart/form-data; boundary=b1",
        ),
        400,
        "malformed_multipart",
    ),
    Case("no-boundary", raw_upload(b"x", "multipart/form-data"), 400, "malformed_multipart"),
    Case("upload-scale-absurd", upload("c.stl", cube_stl(), scale=1e9), 422, "validation_error"),
    Case("upload-scale-zero", upload("c.stl", cube_stl(), scale=0), 422, "validation_error"),
    Case("upload-scale-negative", upload("c.stl", cube_stl(), scale=-1), 422, "validation_error"),
    Case(
        "upload-without-key",
        lambda h: h.client.post("/v1/meshes", files={"file": ("c.stl", cube_stl())}),
        401,
        "missing_api_key",
    ),
    Case(
        "upload-invalid-key",
        lambda h: h.client.post(
            "/v1/meshes",
            headers={"Authorization": "Bearer nope"},
            files={"file": ("c.stl", cube_stl())},
        ),
        401,
        "invalid_api_key",
    ),
    Case(
        "upload-revoked-key", upload("c.stl", cube_stl(0.08), who="revoked"), 401, "invalid_api_key"
    ),
    # scenarios
    Case(
        "scenario-scale-absurd",
        post_json("/v1/scenarios", scenario({"builtin": "mug", "scale": 1e9})),
        422,
        "validation_error",
    ),
    Case(
        "scenario-scale-too-big-for-support",
        post_json("/v1/scenarios", scenario({"builtin": "mug"}, {"builtin": "table", "scale": 50})),
        422,
        "mesh_out_of_scale",
    ),
    Case(
        "scenario-scale-too-small",
        post_json("/v1/scenarios", scenario({"builtin": "mug", "scale": 1e-4})),
        422,
        "mesh_degenerate",
    ),
    Case(
        "scenario-unknown-field",
        post_json("/v1/scenarios", scenario({"builtin": "mug"}, evil=True)),
        422,
        "unknown_field",
    ),
    Case(
        "scenario-server-file-path",
        post_json("/v1/scenarios", scenario({"mesh": "/etc/passwd", "mass": 1})),
        422,
        "unknown_field",
    ),
    Case(
        "scenario-unknown-builtin",
        post_json("/v1/scenarios", scenario({"builtin": "no-such-mesh"})),
        422,
        "unknown_builtin",
    ),
    Case(
        "scenario-builtin-path",
        post_json("/v1/scenarios", scenario({"builtin": "../../etc/passwd"})),
        422,
        "validation_error",
    ),
    Case(
        "scenario-uploaded-object-without-mass",
        post_json("/v1/scenarios", scenario({"mesh_id": "a" * 64})),
        422,
        "missing_field",
    ),
    Case(
        "scenario-unknown-mesh-id",
        post_json("/v1/scenarios", scenario({"mesh_id": "a" * 64, "mass": 0.1})),
        404,
        "mesh_not_found",
    ),
    Case(
        "scenario-invalid-mesh-id",
        post_json("/v1/scenarios", scenario({"mesh_id": "../x", "mass": 0.1})),
        422,
        "validation_error",
    ),
    Case(
        "scenario-text-plain",
        lambda h: h.client.post(
            "/v1/scenarios",
            headers={**h.auth(), "Content-Type": "text/plain"},
            content=b'{"name": "x"}',
        ),
        415,
        "unsupported_media_type",
    ),
    Case(
        "scenario-invalid-json",
        lambda h: h.client.post(
            "/v1/scenarios",
            headers={**h.auth(), "Content-Type": "application/json"},
            content=b'{"name": ',
        ),
        422,
        "invalid_json",
    ),
    Case(
        "scenario-huge-json-body",
        lambda h: h.client.post(
            "/v1/scenarios",
            headers={**h.auth(), "Content-Type": "application/json"},
            content=b'{"name": "' + b"x" * (2 << 20) + b'"}',
        ),
        413,
        "payload_too_large",
    ),
    # jobs
    Case("job-absurd-budget", post_json("/v1/jobs", job(budget=10**12)), 422, "budget_too_large"),
    Case("job-zero-budget", post_json("/v1/jobs", job(budget=0)), 422, "validation_error"),
    Case(
        "job-budget-over-server-limit",
        post_json("/v1/jobs", job(budget=5_000_000)),
        422,
        "budget_too_large",
    ),
    # The grasp search counts against the server's limit too (1 000 000 by default).
    Case(
        "job-grasp-budget-over-server-limit",
        post_json("/v1/jobs", job(budget=999_000, qdgp={"grasp_budget": 2000})),
        422,
        "budget_too_large",
    ),
    # So does a deployment's pick-side search (cached per object, counted in full).
    Case(
        "job-pick-budget-over-server-limit",
        post_json(
            "/v1/jobs",
            job(budget=990_000, qdgp={"grasp_budget": 2000}, deploy={"pick_budget": 9000}),
        ),
        422,
        "budget_too_large",
    ),
    Case("job-negative-seed", post_json("/v1/jobs", job(seed=-1)), 422, "validation_error"),
    # Strict integers: a string or a bool is refused, never coerced and stored.
    Case("job-string-budget", post_json("/v1/jobs", job(budget="100")), 422, "validation_error"),
    Case("job-string-seed", post_json("/v1/jobs", job(seed="0")), 422, "validation_error"),
    Case("job-bool-budget", post_json("/v1/jobs", job(budget=True)), 422, "validation_error"),
    Case(
        "job-unknown-method",
        post_json("/v1/jobs", job(method="gradient_descent")),
        422,
        "validation_error",
    ),
    Case("job-unknown-field", post_json("/v1/jobs", job(priority="high")), 422, "unknown_field"),
    Case(
        "job-unknown-search-field",
        post_json("/v1/jobs", job(search={"bogus": 1})),
        422,
        "unknown_field",
    ),
    Case(
        "job-absurd-search",
        post_json("/v1/jobs", job(search={"batch_size": 10**9})),
        422,
        "validation_error",
    ),
    Case(
        "job-absurd-dr-trials",
        post_json("/v1/jobs", job(dr={"trials": 10**6})),
        422,
        "validation_error",
    ),
    Case("job-qdgp", post_json("/v1/jobs", job(qdgp="yes")), 422, "validation_error"),
    Case(
        "job-qdgp-budget",
        post_json("/v1/jobs", job(qdgp={"grasp_budget": 10**9})),
        422,
        "validation_error",
    ),
    # Strict types at every depth (issue 32): nothing nested is converted either.
    Case(
        "job-string-grasp-budget",
        post_json("/v1/jobs", job(qdgp={"grasp_budget": "100"})),
        422,
        "validation_error",
        "qdgp.grasp_budget",
    ),
    Case(
        "job-string-pairs-per-placement",
        post_json("/v1/jobs", job(qdgp={"pairs_per_placement": "5"})),
        422,
        "validation_error",
        "qdgp.pairs_per_placement",
    ),
    Case(
        "job-string-alpha",
        post_json("/v1/jobs", job(search={"alpha": "0.01"})),
        422,
        "validation_error",
        "search.alpha",
    ),
    Case(
        "job-string-batch-size",
        post_json("/v1/jobs", job(search={"batch_size": "36"})),
        422,
        "validation_error",
        "search.batch_size",
    ),
    Case(
        "job-string-crosscheck",
        post_json("/v1/jobs", job(crosscheck="true")),
        422,
        "validation_error",
        "crosscheck",
    ),
    Case(
        "job-number-crosscheck",
        post_json("/v1/jobs", job(crosscheck=1)),
        422,
        "validation_error",
        "crosscheck",
    ),
    Case(
        "job-string-report",
        post_json("/v1/jobs", job(report="no")),
        422,
        "validation_error",
        "report",
    ),
    Case(
        "job-hand-mesh-server-path",
        post_json("/v1/jobs", job(qdgp={"hand": {"palm_mesh": "/etc/passwd"}})),
        422,
        "validation_error",
        "qdgp.hand.palm_mesh",
    ),
    Case(
        "job-hand-mesh-pybullet-traversal",
        post_json(
            "/v1/jobs", job(qdgp={"hand": {"finger_mesh": "pybullet_data:../../../etc/passwd"}})
        ),
        422,
        "validation_error",
        "qdgp.hand.finger_mesh",
    ),
    Case(
        "job-hand-mesh-unknown-upload",
        post_json("/v1/jobs", job(qdgp={"hand": {"palm_mesh": "mesh_id:" + "a" * 64}})),
        404,
        "mesh_not_found",
    ),
    Case(
        "job-scenario-path",
        post_json("/v1/jobs", job(scenario="/etc/passwd")),
        422,
        "unknown_scenario",
    ),
    Case(
        "job-scenario-and-id",
        post_json("/v1/jobs", job(scenario_id="x")),
        422,
        "validation_error",
    ),
    Case(
        "job-unknown-scenario-id",
        post_json("/v1/jobs", {**job(), "scenario": None, "scenario_id": "nope"}),
        404,
        "scenario_not_found",
    ),
    Case(
        "job-bad-idempotency-key",
        post_json("/v1/jobs", job(), **{"Idempotency-Key": "a b"}),
        422,
        "validation_error",
    ),
    Case(
        "job-without-key", lambda h: h.client.post("/v1/jobs", json=job()), 401, "missing_api_key"
    ),
    Case("job-revoked-key", post_json("/v1/jobs", job(), who="revoked"), 401, "invalid_api_key"),
]


def test_there_are_at_least_twenty_cases() -> None:
    assert len(CASES) >= 20
    assert len({c.id for c in CASES}) == len(CASES)


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input_is_refused_and_nothing_is_stored(api: Harness, case: Case) -> None:
    before = api.counts()
    r = case.send(api)
    assert r.status_code == case.status, r.text
    error = error_of(r)
    assert error["code"] == case.code, error
    if case.message_contains:
        assert case.message_contains in error["message"], error
    assert PASSWD_CANARY not in r.text
    assert api.counts() == before


def test_another_tenants_resources_are_404_and_nothing_is_stored(api: Harness) -> None:
    mesh = api.upload("alice.stl", cube_stl(0.055))
    assert mesh.status_code == 201
    made = api.client.post(
        "/v1/scenarios",
        headers=api.auth(),
        json=scenario({"mesh_id": mesh.json()["id"], "mass": 0.2}),
    )
    assert made.status_code == 201
    sid = made.json()["id"]
    before = api.counts()
    r = api.client.post(
        "/v1/jobs",
        headers=api.auth("bob"),
        json={"scenario_id": sid, "method": "rand_sample", "budget": 100},
    )
    assert r.status_code == 404 and error_of(r)["code"] == "scenario_not_found"
    r = api.client.post(
        "/v1/scenarios",
        headers=api.auth("bob"),
        json=scenario({"mesh_id": mesh.json()["id"], "mass": 0.2}),
    )
    assert r.status_code == 404 and error_of(r)["code"] == "mesh_not_found"
    assert api.counts() == before


def test_mtllib_never_reads_the_referenced_file(tmp_path: Path) -> None:
    """Defence in depth: even past the reference check, the parser reads no file."""
    from placeit.api.mesh_check import inspect_and_validate
    from placeit.engine.meshes import sha256_bytes

    canary = tmp_path / "canary.mtl"
    canary.write_text("newmtl CANARY-MATERIAL\nKd 1 0 0\nmap_Kd /etc/passwd\n")
    data = cube_obj(header="mtllib canary.mtl\nusemtl CANARY-MATERIAL\n")
    import os

    cwd = os.getcwd()
    os.chdir(tmp_path)  # a relative reference would resolve here if anything read it
    try:
        opened: list[str] = []
        import builtins

        real_open = builtins.open

        def spy(file: Any, *args: Any, **kwargs: Any) -> Any:
            opened.append(str(file))
            return real_open(file, *args, **kwargs)

        builtins.open = spy
        try:
            report = inspect_and_validate(
                data, "obj", sha256_bytes(data), 1.0, max_vertices=1000, max_faces=1000
            )
        finally:
            builtins.open = real_open
    finally:
        os.chdir(cwd)
    assert not [p for p in opened if "canary" in p or "passwd" in p], opened
    assert report["watertight"] and "CANARY" not in str(report)


@pytest.fixture(scope="module")
def strict_api(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Harness]:
    """An app with tight parse limits: 64 MiB of memory, a 1 s timeout."""
    settings = make_settings(
        tmp_path_factory.mktemp("strict"),
        max_upload_bytes=16 << 20,
        mesh_parse_memory_mb=64,
        mesh_parse_timeout_s=1.0,
    )
    with running_app(settings) as harness:
        yield harness


def test_parse_is_time_and_memory_bounded(strict_api: Harness) -> None:
    warm = strict_api.upload("warm.stl", cube_stl())  # starts the sandbox server
    assert warm.status_code == 201, warm.text
    before = strict_api.counts()
    r = strict_api.upload("sphere.stl", big_stl(7))  # 327 680 faces
    assert r.status_code == 422, r.text
    assert error_of(r)["code"] in {"mesh_too_complex", "mesh_parse_timeout"}, r.text
    assert strict_api.counts() == before
    ok = strict_api.upload("again.stl", cube_stl(0.06))  # the sandbox still works
    assert ok.status_code == 201, ok.text
