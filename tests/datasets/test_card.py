"""Every dataset gets the same card: Hugging Face front matter and every column documented."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import yaml

from placeit.datasets.card import data_files, front_matter, render_card, write_card
from placeit.datasets.files import with_metadata, write_parquet_atomic
from placeit.engine.scenarios import builtin_scenario
from placeit.schemas.datasets import EVALUATIONS_SCHEMA, PLACEMENTS_SCHEMA, field_doc
from tests.datasets.dataset_testing import make_dataset


def _schemas() -> dict[str, pa.Schema]:
    """Every Arrow schema of placeit.schemas.datasets (future ones included)."""
    import placeit.schemas.datasets as module

    return {k: v for k, v in vars(module).items() if isinstance(v, pa.Schema)}


def test_every_field_of_every_dataset_schema_has_a_doc() -> None:
    schemas = _schemas()
    assert {"PLACEMENTS_SCHEMA", "EVALUATIONS_SCHEMA"} <= set(schemas)
    missing = {
        name: [f.name for f in schema if len(field_doc(schema, f.name)) < 10]
        for name, schema in schemas.items()
    }
    assert all(not fields for fields in missing.values()), missing


@pytest.mark.parametrize("schema", [PLACEMENTS_SCHEMA, EVALUATIONS_SCHEMA])
def test_each_component_doc_says_which_one_it_is(schema: pa.Schema) -> None:
    # Each measure and pose component says which one it is.
    docs = [field_doc(schema, f"m{i}") for i in range(6)]
    assert len(set(docs)) == 6
    assert len({field_doc(schema, f"quat_{a}") for a in "xyzw"}) == 4


def test_status_doc_names_every_status() -> None:
    from placeit.schemas.enums import Status

    doc = field_doc(EVALUATIONS_SCHEMA, "status")
    assert all(s.value in doc for s in Status)


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    spec = builtin_scenario("bowl-on-plate")
    return make_dataset(spec, tmp_path_factory.mktemp("bowl") / "bowl", n=60)


def test_written_files_carry_the_column_docs(folder: Path) -> None:
    for name, schema in (
        ("placements.parquet", PLACEMENTS_SCHEMA),
        ("evaluations.parquet", EVALUATIONS_SCHEMA),
    ):
        written = pq.read_schema(folder / name)
        for f in schema:
            assert field_doc(written, f.name) == field_doc(schema, f.name), f.name


def test_a_dataset_folder_gets_its_card_and_info(
    folder: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    cards = write_card(folder)
    assert cards.readme == folder / "README.md" and cards.info == folder / "meta" / "info.json"
    info = json.loads(cards.info.read_text())
    assert info["bundle_format"] == "placeit.dataset/1"
    assert [f["path"] for f in info["dataset"]["files"]] == [
        "placements.parquet",
        "evaluations.parquet",
    ]
    summary = info["dataset"]["summary"]
    assert summary["evaluations"] == 60 and sum(summary["statuses"].values()) == 60
    assert summary["placements"] == summary["statuses"].get("success", 0)
    text = cards.readme.read_text()
    assert text.startswith("---\n")
    front = yaml.safe_load(text.split("---\n")[1])
    assert front == front_matter(info)
    assert front["configs"][0] == {
        "config_name": "placements",
        "data_files": [{"split": "train", "path": "placements.parquet"}],
        "default": True,
    }
    assert [c["config_name"] for c in front["configs"]] == ["placements", "evaluations"]
    assert front["license"] == "other" and "ycb" in front["license_name"]  # YCB bowl
    assert "robotics" in front["task_categories"] and "placeit" in front["tags"]
    assert "YCB Object and Model Set" in text
    citation = text.split("## Citation", 1)[1]
    assert "Placeit! A Framework for Learning Robot Object Placement Skills" in citation
    for author in ("Ferrad", "Huber", "Hélénon", "Gleyze", "Khoramshahi", "Doncieux"):
        assert author in citation
    assert "Sorbonne Université, CNRS, ISIR" in citation
    assert "Calli" in citation  # and the YCB set, whose meshes it uses
    # A card rendered again from info.json is the same card.
    assert render_card(info) == text
    # And the folder itself loads with Hugging Face datasets.
    datasets = pytest.importorskip("datasets")
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("HF_DATASETS_CACHE", str(tmp_path / "hf"))
    loaded = datasets.load_dataset(str(folder))["train"]
    assert loaded.num_rows == summary["placements"]


def test_the_column_table_is_generated_from_the_schema(folder: Path) -> None:
    write_card(folder)
    text = (folder / "README.md").read_text()
    section = text.split("### `evaluations.parquet`")[1].split("\n## ")[0]
    rows = [line for line in section.splitlines() if line.startswith("| `")]
    assert [r.split("`")[1] for r in rows] == EVALUATIONS_SCHEMA.names
    for row, f in zip(rows, EVALUATIONS_SCHEMA, strict=True):
        assert field_doc(EVALUATIONS_SCHEMA, f.name).replace("|", "\\|") in row


def test_extra_parquet_files_get_their_own_config(tmp_path: Path) -> None:
    pairs = pa.table({"pair": [1, 2]}).replace_schema_metadata(None)
    meta = {"scenario": {"name": "x", "object": {"source": "builtin:peg"}}}
    write_parquet_atomic(with_metadata(pairs, meta), tmp_path / "grasp_place_pairs.parquet")
    table = pa.Table.from_pylist([], schema=PLACEMENTS_SCHEMA)
    write_parquet_atomic(with_metadata(table, meta), tmp_path / "placements.parquet")
    assert list(data_files(tmp_path)) == ["placements.parquet", "grasp_place_pairs.parquet"]
    info = json.loads(write_card(tmp_path, licence="cc-by-4.0").info.read_text())
    front = front_matter(info)
    assert [c["config_name"] for c in front["configs"]] == ["placements", "grasp_place_pairs"]
    assert front["license"] == "cc-by-4.0"


def test_licence_follows_the_meshes() -> None:
    def info(obj: str, sup: str) -> dict[str, object]:
        scenario = {"object": {"source": obj}, "support": {"source": sup}}
        return {"parameters": {"scenario": scenario}, "dataset": {"files": []}}

    assert (
        front_matter(info("builtin:peg (procedural)", "builtin:table (procedural)"))["license"]
        == "mit"
    )
    assert (
        front_matter(info("file:/x/torus.obj", "builtin:table (procedural)"))["license"]
        == "unknown"
    )
    ycb = front_matter(info("builtin:mug (YCB 025_mug)", "builtin:table (procedural)"))
    assert ycb["license"] == "other" and ycb["license_link"].startswith("https://www.ycb")


def test_a_folder_without_data_is_refused(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="no dataset files"):
        write_card(tmp_path)
