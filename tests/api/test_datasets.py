"""Dataset routes: listing, detail (schema, counts), streamed and filtered downloads, bundles."""

from __future__ import annotations

import io
import json
import zipfile

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest

from placeit.catalog import Dataset
from placeit.schemas.datasets import EVALUATIONS_FILE, PLACEMENTS_FILE, PLACEMENTS_SCHEMA
from tests.api.api_testing import Harness, error_of


@pytest.fixture(scope="module")
def dataset(api: Harness) -> Dataset:
    return api.register_dataset("alice", placements=80, evaluations=300)


def _table(content: bytes) -> pa.Table:
    return pq.read_table(io.BytesIO(content))


def _stored(dataset: Dataset, name: str) -> pa.Table:
    return pq.read_table(dataset.file(name).path)


def test_list_and_detail(api: Harness, dataset: Dataset) -> None:
    page = api.client.get("/v1/datasets", headers=api.auth()).json()
    assert [d["id"] for d in page["items"]] == [dataset.id]
    item = page["items"][0]
    assert item["job_id"] == dataset.job_id and item["method"] == "rand_sample"
    assert {f["name"]: f["rows"] for f in item["files"]} == {
        PLACEMENTS_FILE: 80,
        EVALUATIONS_FILE: 300,
    }
    assert item["files"][0]["url"].startswith(f"/v1/datasets/{dataset.id}/files/")
    assert "path" not in json.dumps(item)

    detail = api.client.get(f"/v1/datasets/{dataset.id}", headers=api.auth()).json()
    columns = [c["name"] for c in detail["schema"][PLACEMENTS_FILE]]
    assert columns == PLACEMENTS_SCHEMA.names
    robust = int(pc.sum(_stored(dataset, PLACEMENTS_FILE)["robust"]).as_py())
    assert detail["counts"]["robust"] == robust
    assert detail["counts"]["placements"] == 80
    assert sum(detail["counts"]["statuses"].values()) == 300
    assert str(api.ctx.layout.root) not in json.dumps(detail)


def test_other_tenant_sees_nothing(api: Harness, dataset: Dataset) -> None:
    assert api.client.get("/v1/datasets", headers=api.auth("bob")).json()["items"] == []
    for path in (
        f"/v1/datasets/{dataset.id}",
        f"/v1/datasets/{dataset.id}/files/{PLACEMENTS_FILE}",
        f"/v1/datasets/{dataset.id}/bundle.zip",
    ):
        r = api.client.get(path, headers=api.auth("bob"))
        assert r.status_code == 404, path
        assert error_of(r)["code"] == "dataset_not_found"


def test_download_streams_the_stored_file(api: Harness, dataset: Dataset) -> None:
    r = api.client.get(f"/v1/datasets/{dataset.id}/files/{PLACEMENTS_FILE}", headers=api.auth())
    assert r.status_code == 200
    assert r.headers["content-type"] == "application/vnd.apache.parquet"
    record = dataset.file(PLACEMENTS_FILE)
    assert r.headers["etag"] == f'"{record.sha256}"'
    with open(record.path, "rb") as fh:
        assert r.content == fh.read()
    part = api.client.get(
        f"/v1/datasets/{dataset.id}/files/{PLACEMENTS_FILE}",
        headers={**api.auth(), "Range": "bytes=0-3"},
    )
    assert part.status_code == 206 and part.content == b"PAR1"


def test_robust_filter_is_done_by_pyarrow(api: Harness, dataset: Dataset) -> None:
    r = api.client.get(
        f"/v1/datasets/{dataset.id}/files/{PLACEMENTS_FILE}",
        headers=api.auth(),
        params={"robust": "true"},
    )
    assert r.status_code == 200, r.text
    got = _table(r.content)
    stored = _stored(dataset, PLACEMENTS_FILE)
    expected = stored.filter(pc.field("robust") == True)  # noqa: E712 - an Arrow expression
    assert got.num_rows == expected.num_rows == int(r.headers["x-placeit-rows"])
    assert got.column("eval_index").to_pylist() == expected.column("eval_index").to_pylist()
    assert got.schema.metadata[b"placeit"] == stored.schema.metadata[b"placeit"]
    assert json.loads(got.schema.metadata[b"placeit_filter"])["filters"] == {"robust": True}
    assert list(api.ctx.scratch_dir.iterdir()) == []  # the temporary file is gone


def test_status_filter_and_projection(api: Harness, dataset: Dataset) -> None:
    r = api.client.get(
        f"/v1/datasets/{dataset.id}/files/{EVALUATIONS_FILE}",
        headers=api.auth(),
        params={"status": "success", "columns": "eval_index,status,pos_x"},
    )
    assert r.status_code == 200, r.text
    got = _table(r.content)
    assert got.column_names == ["eval_index", "status", "pos_x"]
    stored = _stored(dataset, EVALUATIONS_FILE)
    assert got.num_rows == sum(s == "success" for s in stored.column("status").to_pylist())
    assert set(got.column("status").to_pylist()) <= {"success"}


@pytest.mark.parametrize(
    ("name", "params", "status", "code"),
    [
        (PLACEMENTS_FILE, {"status": "success"}, 422, "invalid_filter"),
        (PLACEMENTS_FILE, {"columns": "pos_x,../../etc"}, 422, "invalid_filter"),
        (PLACEMENTS_FILE, {"status": "bogus"}, 422, "validation_error"),
        (PLACEMENTS_FILE, {"robust": "maybe"}, 422, "validation_error"),
        ("../../catalog.sqlite", {}, 404, "dataset_not_found"),  # the client resolves '..'
        ("..%2F..%2Fcatalog.sqlite", {}, 404, "not_found"),
        ("catalog.sqlite", {}, 404, "file_not_found"),
    ],
)
def test_bad_downloads(
    api: Harness, dataset: Dataset, name: str, params: dict[str, str], status: int, code: str
) -> None:
    r = api.client.get(f"/v1/datasets/{dataset.id}/files/{name}", headers=api.auth(), params=params)
    assert r.status_code == status, r.text
    assert error_of(r)["code"] == code


def test_bundle_zip_holds_the_card(api: Harness, dataset: Dataset) -> None:
    r = api.client.get(f"/v1/datasets/{dataset.id}/bundle.zip", headers=api.auth())
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "application/zip"
    with zipfile.ZipFile(io.BytesIO(r.content)) as zf:
        names = zf.namelist()
        prefix = f"placeit-{dataset.id}/"
        expected = {
            "README.md",
            "meta/info.json",
            f"data/{PLACEMENTS_FILE}",
            f"data/{EVALUATIONS_FILE}",
        }
        assert {prefix + e for e in expected} <= set(names)
        card = zf.read(f"{prefix}README.md").decode()
        info = zf.read(f"{prefix}meta/info.json").decode()
        data = zf.read(f"{prefix}data/{PLACEMENTS_FILE}")
    assert "Conventions" in card and "quat_w" in card
    assert str(api.ctx.layout.root) not in info and str(api.ctx.layout.root) not in card
    with open(dataset.file(PLACEMENTS_FILE).path, "rb") as fh:
        assert data == fh.read()
    assert list(api.ctx.scratch_dir.iterdir()) == []


def test_cancelling_a_succeeded_job_is_409(api: Harness, dataset: Dataset) -> None:
    r = api.client.post(f"/v1/jobs/{dataset.job_id}/cancel", headers=api.auth())
    assert r.status_code == 409
    assert error_of(r)["code"] == "job_finished"
    job = api.client.get(f"/v1/jobs/{dataset.job_id}", headers=api.auth()).json()
    assert job["status"] == "succeeded" and job["dataset_id"] == dataset.id


STABLE_HEADERS = ("content-type", "content-length", "content-disposition", "x-placeit-rows")
"""Headers a repeated answer repeats (a built file's ETag/Last-Modified are its own)."""


@pytest.mark.parametrize(
    ("path", "params", "same_etag"),
    [
        (f"files/{PLACEMENTS_FILE}", {}, True),
        (f"files/{EVALUATIONS_FILE}", {"status": "success", "columns": "eval_index,status"}, False),
        ("bundle.zip", {}, False),
    ],
    ids=["file", "filtered-file", "bundle"],
)
def test_head_answers_the_get_headers_without_a_body(
    api: Harness, dataset: Dataset, path: str, params: dict[str, str], same_etag: bool
) -> None:
    url = f"/v1/datasets/{dataset.id}/{path}"
    got = api.client.get(url, headers=api.auth(), params=params)
    head = api.client.head(url, headers=api.auth(), params=params)
    assert got.status_code == 200, got.text
    assert head.status_code == 200, head.text
    assert head.content == b""
    assert int(head.headers["content-length"]) == len(got.content) > 0
    for name in STABLE_HEADERS:
        assert head.headers.get(name) == got.headers.get(name), name
    assert (head.headers["etag"] == got.headers["etag"]) is same_etag
    assert head.headers["accept-ranges"] == "bytes"
    assert list(api.ctx.scratch_dir.iterdir()) == []


def test_head_of_another_tenants_file_is_404(api: Harness, dataset: Dataset) -> None:
    for path in (f"files/{PLACEMENTS_FILE}", "bundle.zip"):
        r = api.client.head(f"/v1/datasets/{dataset.id}/{path}", headers=api.auth("bob"))
        assert r.status_code == 404, path
        assert r.content == b""
