"""One bundle format: the REST ``bundle.zip`` holds what ``placeit export ID`` writes.

A real dataset of an uploaded mesh (a cube STL on the built-in table: 150 random drops)
with its real report is catalogued as a worker publishes it. The zip and the exported
folder list the same files: data, card, ``meta/info.json``, ``scenario.yaml``, the
meshes (the uploaded one too) and the report; the zip names no server folder, and
its placements load with duckdb as the card says.
"""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from placeit.catalog import Dataset, DatasetRecord
from placeit.cli import app
from placeit.datasets.catalogue import dataset_record
from placeit.datasets.files import WrittenFile, sha256_file
from placeit.datasets.report import write_report
from placeit.schemas.datasets import EVALUATIONS_FILE, PLACEMENTS_FILE
from placeit.schemas.layout import REPORT_FOLDER
from placeit.schemas.scenario import ScenarioSpec
from tests.api.api_testing import Harness, cube_stl
from tests.datasets.dataset_testing import make_dataset

pytestmark = pytest.mark.slow


def _written(folder: Path, name: str) -> WrittenFile:
    path = folder / name
    return WrittenFile(
        name=name,
        path=path,
        rows=pq.read_metadata(path).num_rows,
        bytes=path.stat().st_size,
        sha256=sha256_file(path),
    )


@pytest.fixture(scope="module")
def dataset(api: Harness, tmp_path_factory: pytest.TempPathFactory) -> Dataset:
    ctx = api.ctx
    upload = api.upload("cube.stl", cube_stl())
    assert upload.status_code == 201, upload.text
    mesh_id = upload.json()["id"]
    spec = ScenarioSpec.model_validate(
        {
            "name": "cube-on-table",
            "object": {"mesh_id": mesh_id, "mass": 0.1},
            "support": {"builtin": "table"},
        }
    )
    job = ctx.queue.submit(
        {"scenario": spec.model_dump(mode="json"), "method": "rand_sample", "seed": 0},
        owner=api.key_ids["alice"],
        budget=150,
    )
    claimed = ctx.queue.claim("test-worker", 60.0)
    assert claimed is not None and claimed.id == job.id
    folder = ctx.layout.datasets / f"ds-{job.id}"
    cache = tmp_path_factory.mktemp("coacd")
    make_dataset(spec, folder, n=150, cache_dir=cache, mesh_dir=ctx.layout.meshes)
    write_report(
        folder, folder / REPORT_FOLDER, mesh_dir=ctx.layout.meshes, examples=1,
        samples_per_mode=1, tile=48, interactive=False,
    )  # fmt: skip
    files = [_written(folder, n) for n in (PLACEMENTS_FILE, EVALUATIONS_FILE)]
    record = dataset_record("unused", folder, files, {})
    done = ctx.queue.complete(
        job.id,
        claimed.attempts,
        dataset=DatasetRecord(path=str(folder), files=record.files, meta={"placeit": {}}),
    )
    assert done.dataset_id is not None
    return ctx.repo.get_dataset(done.dataset_id)


def test_the_rest_bundle_and_placeit_export_are_one_format(
    api: Harness, dataset: Dataset, tmp_path: Path
) -> None:
    r = api.client.get(f"/v1/datasets/{dataset.id}/bundle.zip", headers=api.auth())
    assert r.status_code == 200, r.text
    prefix = f"placeit-{dataset.id}/"
    with zipfile.ZipFile(io.BytesIO(r.content)) as zf:
        names = zf.namelist()
        assert all(n.startswith(prefix) for n in names)
        zipped = sorted(n.removeprefix(prefix) for n in names)
        texts = {
            n: zf.read(prefix + n).decode("utf-8")
            for n in ("README.md", "meta/info.json", "report/report.html", "report/report.json")
        }
        zf.extractall(tmp_path / "unzipped")

    settings = api.ctx.settings
    out = tmp_path / "exported"
    result = CliRunner().invoke(
        app,
        [
            "export", dataset.id, str(out), "--json",
            "--data-dir", str(api.ctx.layout.root), "--database-url", settings.catalogue_url(),
        ],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    exported = sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file())

    assert zipped == exported
    for wanted in (
        "README.md",
        "meta/info.json",
        "scenario.yaml",
        f"data/{PLACEMENTS_FILE}",
        f"data/{EVALUATIONS_FILE}",
        "report/report.html",
        "report/report.json",
    ):
        assert wanted in zipped, (wanted, zipped)
    assert any(n.startswith("meshes/object/") and n.endswith(".stl") for n in zipped), zipped
    assert any(n.startswith("meshes/object/collision/") for n in zipped), zipped
    assert any(n.startswith("report/figures/") for n in zipped), zipped

    root = str(api.ctx.layout.root)
    for name, text in texts.items():
        assert root not in text, name
    info = json.loads(texts["meta/info.json"])
    assert info["report_file"] == "report/report.html"
    assert info["meshes"]["object"]["source"].startswith("mesh_id:")
    assert "`report/report.html`" in texts["README.md"]

    duckdb = pytest.importorskip("duckdb")
    placements = tmp_path / "unzipped" / prefix / "data" / PLACEMENTS_FILE
    table = pq.read_table(placements)
    with duckdb.connect() as con:
        ((rows, mean_fitness),) = con.execute(
            "select count(*), avg(fitness) from read_parquet(?)", [str(placements)]
        ).fetchall()
    assert rows == table.num_rows == dataset.file(PLACEMENTS_FILE).rows
    assert mean_fitness == pytest.approx(sum(table["fitness"].to_pylist()) / rows)
