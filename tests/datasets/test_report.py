"""The report: a self-contained HTML page and a JSON file holding the numbers behind it."""

from __future__ import annotations

import base64
import io
import json
import re
import shutil
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from PIL import Image

from placeit.datasets import analysis
from placeit.datasets.report import (
    ReportSection,
    figure_uri,
    gather_report,
    render_grid,
    render_report,
    write_rendered,
    write_report,
)
from placeit.schemas.datasets import GRASP_PLACE_PAIRS_FILE, METADATA_KEY
from tests.datasets.test_analysis import make_dataset

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def datasets(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("report")
    return {
        "mug": make_dataset(root / "mug", "mug-on-table", budget=1000, trials=3),
        "random": make_dataset(
            root / "random", "mug-on-table", method="rand_sample", budget=300, trials=None
        ),
    }


@pytest.fixture(scope="module")
def report(datasets: dict[str, Path], tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp("out")
    paths = write_report(
        datasets["mug"],
        out,
        references=[datasets["random"]],
        examples=3,
        samples_per_mode=2,
        tile=140,
    )
    return paths, json.loads(paths.json.read_text())


class _References(HTMLParser):
    """Every attribute that makes a browser fetch something, and the inline text."""

    def __init__(self) -> None:
        super().__init__()
        self.fetched: list[tuple[str, str, str]] = []
        self.tags: list[str] = []
        self.text: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.append(tag)
        for name, value in attrs:
            if name in {"src", "href", "srcset", "poster", "data", "action", "background"}:
                self.fetched.append((tag, name, value or ""))

    def handle_data(self, data: str) -> None:
        self.text.append(data)


def test_html_has_no_external_reference(report) -> None:
    paths, _ = report
    page = paths.html.read_text(encoding="utf-8")
    parser = _References()
    parser.feed(page)
    assert "link" not in parser.tags  # no stylesheet, font or icon
    assert "iframe" not in parser.tags
    images = [v for t, n, v in parser.fetched if t == "img"]
    assert len(images) >= 6
    for tag, name, value in parser.fetched:
        assert value.startswith(("data:", "#")), (tag, name, value[:80])
    assert "<script src" not in page
    code = "".join(re.findall(r"<(?:script|style)[^>]*>(.*?)</(?:script|style)>", page, re.S))
    for banned in ("url(", "@import", "fetch(", "XMLHttpRequest", "import(", "http:", "https:"):
        assert banned not in code, banned
    # Every embedded image is a real PNG.
    for uri in images:
        data = base64.b64decode(uri.split(",", 1)[1])
        assert data[:8] == b"\x89PNG\r\n\x1a\n"


def test_report_json_holds_the_numbers(report, datasets: dict[str, Path]) -> None:
    paths, numbers = report
    table = pq.read_table(datasets["mug"] / "placements.parquet")
    robust = np.asarray(table.column("robust").to_numpy(zero_copy_only=False), dtype=bool)
    meta = json.loads(table.schema.metadata[METADATA_KEY])
    stats = numbers["statistics"]
    assert stats["placements"] == table.num_rows
    assert stats["robust"] == int(robust.sum())
    # Coverage: the curve of the search, and the random-sampling reference.
    assert numbers["coverage"]["final"] == pytest.approx(meta["coverage"])
    assert numbers["coverage"]["evaluations"][-1] == meta["budget"]
    assert len(numbers["coverage"]["evaluations"]) == len(numbers["coverage"]["coverage"])
    [ref] = numbers["coverage_references"]
    assert ref["method"] == "rand_sample" and ref["total_evaluations"] == 300
    # Heatmap: the scores in the JSON are those of heatmap.parquet.
    heat = pq.read_table(paths.heatmap["parquet"])
    np.testing.assert_allclose(
        numbers["heatmap"]["score"], heat.column("score").to_numpy(), atol=5e-5
    )
    assert max(numbers["heatmap"]["score"]) == 1.0
    # Histogram: counts over the placements, modes partition them.
    hist = numbers["variance_histogram"]
    assert sum(hist["counts"]) == table.num_rows
    assert sum(hist["robust_counts"]) == int(robust.sum())
    assert len(hist["log10_sigma_edges"]) == len(hist["counts"]) + 1
    assert sum(m["count"] for m in hist["modes"]) == table.num_rows
    logs = np.log10(table.column("dr_variance_mean").to_numpy())
    for k, m in enumerate(hist["modes"]):
        lo, hi = m["log10_sigma_range"]
        last = k == len(hist["modes"]) - 1
        inside = (logs >= lo) & ((logs <= hi) if last else (logs < hi))
        assert inside.sum() == m["count"]
        assert m["robust_share"] == pytest.approx(robust[inside].mean())
        assert all(lo <= np.log10(s["dr_variance_mean"]) <= hi for s in m["samples"])
    # Pose modes partition the placements; the edge mode holds the edge poses.
    modes = numbers["pose_modes"]["modes"]
    assert sum(m["count"] for m in modes) == table.num_rows
    assert sum(m["count"] for m in modes if m["edge"]) == stats["edge_poses"]
    # Examples: the robust row shows robust placements, with their stored poses.
    assert all(p["robust"] for p in numbers["examples"]["robust"])
    eval_index = table.column("eval_index").to_numpy()
    for p in numbers["examples"]["random"] + numbers["examples"]["robust"]:
        row = int(np.flatnonzero(eval_index == p["eval_index"])[0])
        assert p["position"] == pytest.approx(
            [table.column(f"pos_{a}")[row].as_py() for a in "xyz"]
        )
    # Every figure listed exists; QDGP and cross-check did not run.
    for rel in numbers["files"]["figures"].values():
        assert (paths.html.parent / rel).is_file()
    assert numbers["qdgp"] == {"present": False}
    assert numbers["cross_check"] == {"present": False}
    page = paths.html.read_text(encoding="utf-8")
    assert "QDGP did not run" in page and "No cross-check in the other engine" in page


def test_report_shows_qdgp_and_cross_check_when_present(
    datasets: dict[str, Path], tmp_path: Path
) -> None:
    ds = tmp_path / "ds"
    shutil.copytree(datasets["mug"], ds)
    table = pq.read_table(ds / "placements.parquet")
    n = table.num_rows
    robust = np.asarray(table.column("robust").to_numpy(zero_copy_only=False), dtype=bool)
    rng = np.random.default_rng(0)
    mj_robust = robust.copy()
    flip = rng.choice(n, size=n // 10, replace=False)
    mj_robust[flip] = ~mj_robust[flip]
    valid = rng.integers(0, 4, size=n)
    meta = dict(table.schema.metadata)
    record = json.loads(meta[METADATA_KEY])
    record["qdgp"] = {"options": {"pairs_per_placement": 3}}  # what the pairs stage records
    meta[METADATA_KEY] = json.dumps(record).encode()
    for name, values in (
        ("valid_grasps", pa.array(valid, pa.int64())),
        ("mj_stays", pa.array(np.ones(n, dtype=bool))),
        ("mj_robust", pa.array(mj_robust)),
        ("engines_agree", pa.array(mj_robust & robust)),
    ):
        if name in table.column_names:
            table = table.set_column(table.schema.get_field_index(name), name, values)
        else:
            table = table.append_column(name, values)
    table = table.replace_schema_metadata(meta)
    pq.write_table(table, ds / "placements.parquet")
    pairs = pa.table(
        {
            "eval_index": pa.array(np.repeat(table.column("eval_index").to_numpy(), valid)),
            "valid": pa.array(np.ones(int(valid.sum()), dtype=bool)),
        }
    )
    pq.write_table(pairs, ds / GRASP_PLACE_PAIRS_FILE)
    paths = write_report(ds, tmp_path / "out", examples=2, samples_per_mode=1, tile=100)
    numbers = json.loads(paths.json.read_text())
    cross = numbers["cross_check"]
    assert cross["present"]
    assert cross["mj_robust"]["true"] == int(mj_robust.sum())
    assert cross["engines_agree"]["true"] == int((mj_robust & robust).sum())
    confusion = cross["robust_confusion"]
    assert confusion["bullet_robust_mujoco_robust"] == int((robust & mj_robust).sum())
    assert confusion["bullet_robust_mujoco_not"] == int((robust & ~mj_robust).sum())
    assert sum(confusion.values()) == n
    qdgp = numbers["qdgp"]
    assert qdgp["pairs"] == int(valid.sum())
    assert qdgp["valid_grasps"]["placements_with_a_grasp"] == int((valid > 0).sum())
    assert qdgp["pairs_per_placement"] == {
        str(k): int((valid == k).sum()) for k in np.unique(valid)
    }
    assert qdgp["pairs_per_placement_cap"] == 3
    assert "qdgp" in paths.figures and "cross_check" in paths.figures
    page = paths.html.read_text(encoding="utf-8")
    assert "QDGP did not run" not in page and "MuJoCo robust" in page


def _texts(fig) -> list[str]:
    return [t.get_text() for ax in fig.axes for t in ax.texts]


def test_the_qdgp_histogram_says_its_pile_at_the_cap_is_the_cap() -> None:
    from placeit.datasets.report import _qdgp_figure

    section = {"valid_grasps": {"histogram": {"0": 5, "3": 9, "20": 40}}}
    assert not any("pairs_per_placement" in t for t in _texts(_qdgp_figure(section)))
    fig = _qdgp_figure({**section, "pairs_per_placement_cap": 20})
    (note,) = [t for t in _texts(fig) if "cap" in t]
    assert "pairs_per_placement = 20" in note and "at most 20 grasps" in note


def test_a_mujoco_jobs_bullet_cross_check_is_reported_with_the_engines_named() -> None:
    from placeit.datasets.analysis.placements import PlacementSet
    from placeit.datasets.report import _cross_check_figure, _cross_check_section

    robust = np.array([1, 1, 1, 0, 0, 1], dtype=bool)  # MuJoCo's label (the search engine)
    bt_robust = np.array([1, 0, 1, 0, 1, 1], dtype=bool)
    n = len(robust)
    placements = PlacementSet(
        position=np.zeros((n, 3)),
        quat=np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)),
        fitness=np.zeros(n),
        variance=np.zeros(n),
        robust=robust,
        dr_ran=np.ones(n, dtype=bool),
        dr_variance_mean=np.zeros(n),
        eval_index=np.arange(n),
        seed=np.zeros(n, dtype=int),
        dataset=np.zeros(n, dtype=int),
        sources=("d",),
        extra={
            "mj_stays": np.full(n, None, dtype=object),
            "mj_robust": np.full(n, None, dtype=object),
            "bt_stays": np.ones(n, dtype=bool).astype(object),
            "bt_robust": bt_robust.astype(object),
            "engines_agree": (robust & bt_robust).astype(object),
        },
    )
    section = _cross_check_section(placements)
    assert (section["engine"], section["searched_in"]) == ("Bullet", "MuJoCo")
    assert section["columns"] == ["bt_stays", "bt_robust", "engines_agree"]
    assert section["bt_robust"]["true"] == int(bt_robust.sum())
    confusion = section["robust_confusion"]
    assert confusion["bullet_robust_mujoco_robust"] == int((bt_robust & robust).sum())
    assert confusion["bullet_robust_mujoco_not"] == int((bt_robust & ~robust).sum())
    assert confusion["bullet_not_mujoco_robust"] == int((~bt_robust & robust).sum())
    fig = _cross_check_figure(section)
    assert fig.axes[0].get_title() == "Cross-check in Bullet (searched in MuJoCo)"


def test_every_bar_colour_of_the_modes_figure_is_in_its_legend() -> None:
    from types import SimpleNamespace

    from matplotlib.colors import to_hex

    from placeit.datasets.report import _modes_figure

    modes = [
        SimpleNamespace(index=0, name="upright", count=50, robust_share=0.6, edge=False),
        SimpleNamespace(index=1, name="on its side", count=20, robust_share=0.2, edge=False),
        SimpleNamespace(index=2, name="edge", count=8, robust_share=0.0, edge=True),
    ]
    for shown in (modes, modes[:2]):
        analysis = SimpleNamespace(pose_modes=SimpleNamespace(modes=shown))
        ax = _modes_figure(analysis).axes[0]  # type: ignore[arg-type]
        bars = {to_hex(p.get_facecolor(), keep_alpha=False) for p in ax.patches}
        legend = ax.get_legend()
        keyed = {to_hex(h.get_facecolor(), keep_alpha=False) for h in legend.legend_handles}
        assert bars == keyed, (bars, keyed)
        labels = [t.get_text() for t in legend.get_texts()]
        assert any("edge" in label for label in labels) == (shown is modes)


def test_report_of_a_dataset_without_dr(datasets: dict[str, Path], tmp_path: Path) -> None:
    paths = write_report(datasets["random"], tmp_path, examples=2, samples_per_mode=1, tile=96)
    numbers = json.loads(paths.json.read_text())
    table = pq.read_table(datasets["random"] / "placements.parquet")
    assert numbers["statistics"]["placements"] == table.num_rows  # every success of the drops
    assert numbers["statistics"]["with_dr"] == 0
    assert numbers["variance_histogram"]["modes"] == []
    assert all(m["robust_share"] is None for m in numbers["pose_modes"]["modes"])
    assert "histogram" not in paths.figures
    assert "DR did not run on this dataset" in paths.html.read_text(encoding="utf-8")


def test_a_report_written_in_a_staging_folder_names_the_final_folder(
    datasets: dict[str, Path], tmp_path: Path
) -> None:
    # `placeit run --out` and the worker both write a dataset (and its report) into a
    # hidden folder renamed once complete: the header must name the folder that stays.
    for staged, final in (
        (f".mug-run.partial-{'a1' * 16}", "mug-run"),
        (f".partial-{'b2' * 16}-1-{'c3' * 16}", "c3" * 16),
    ):
        folder = tmp_path / staged
        shutil.copytree(datasets["random"], folder)
        data = gather_report(folder, examples=1, samples_per_mode=1)
        rendered = render_report(data, interactive=False, tile=48)
        header = re.search(r'<p class="sub">Dataset <code>([^<]+)</code>', rendered.html)
        assert header is not None
        assert header[1] == str(tmp_path / final)
        assert ".partial-" not in rendered.html
        assert rendered.numbers["dataset"] == str(tmp_path / final)


def _png(colour: tuple[int, int, int]) -> bytes:
    buffer = io.BytesIO()
    Image.new("RGB", (8, 6), colour).save(buffer, format="PNG")
    return buffer.getvalue()


def test_a_section_from_outside_joins_the_page_the_json_and_the_figures(
    datasets: dict[str, Path], tmp_path: Path
) -> None:
    data = gather_report(datasets["random"], examples=1, samples_per_mode=1)
    plain = render_report(data, tile=48, interactive=False)
    png = _png((200, 30, 30))
    toy = ReportSection(
        anchor="toy",
        title="Toy stage <5>",
        nav="Toy",
        html=f'<p>toy</p><img src="{figure_uri(png)}" alt="toy">',
        figures={"toy_stage": png},
        numbers={"placements_seen": 7},
    )
    data.extra_sections.append(toy)
    rendered = render_report(data, tile=48, interactive=False)
    link = '<a href="#toy">Toy</a>'
    block = f'\n\n<h2 id="toy">Toy stage &lt;5&gt;</h2>\n{toy.html}'
    assert link in rendered.html and block in rendered.html
    # The report's own sections are untouched: the toy's link and block are all that differ.
    assert rendered.html.replace(link, "").replace(block, "") == plain.html
    assert list(rendered.figures) == [*plain.figures, "toy_stage"]
    paths = write_rendered(rendered, tmp_path / "out")
    assert paths.figures["toy_stage"].read_bytes() == png
    numbers = json.loads(paths.json.read_text())
    assert numbers["sections"] == {"toy": {"placements_seen": 7}}
    assert numbers["files"]["figures"]["toy_stage"] == "figures/toy_stage.png"
    assert "sections" not in plain.numbers  # a report without extra sections is as before


@pytest.mark.parametrize(
    "section",
    [
        ReportSection(anchor="coverage", title="Mine", html=""),  # the report's own anchor
        ReportSection(anchor="a b", title="Spaces", html=""),
        ReportSection(anchor="ok", title="Bad figure", html="", figures={"../x": b""}),
    ],
)
def test_a_bad_extra_section_is_refused_before_anything_is_written(
    datasets: dict[str, Path], tmp_path: Path, section: ReportSection
) -> None:
    with pytest.raises(ValueError, match="report section"):
        write_report(datasets["random"], tmp_path / "out", extra_sections=[section])
    assert not (tmp_path / "out").exists()


def test_a_misspelt_option_is_refused_before_anything_is_written(
    datasets: dict[str, Path], tmp_path: Path
) -> None:
    with pytest.raises(TypeError, match="sample_per_mode"):
        write_report(datasets["random"], tmp_path / "out", sample_per_mode=1)  # type: ignore[call-arg]
    assert not (tmp_path / "out").exists()


def test_render_grid_selects_what_it_is_asked(datasets: dict[str, Path], tmp_path: Path) -> None:
    ds = datasets["mug"]
    p = analysis.load_placements(ds)
    grid = render_grid(ds, tmp_path / "robust.png", n=4, robust_only=True, seed=1, tile=96)
    assert len(grid.rows) == 4 and grid.robust.all()
    assert all(p.robust[grid.rows])
    assert np.array_equal(p.eval_index[grid.rows], grid.eval_index)
    grid_rows = grid.rows
    width, height = Image.open(grid.path).size
    assert width > 2 * 96 and height > 2 * 96
    scene = analysis.scene_geometry(ds)
    modes = analysis.placement_modes(p, scene)
    upright = modes.names().index("upright")
    grid = render_grid(ds, tmp_path / "mode.png", n=1000, mode=upright, tile=64)
    assert len(grid.rows) == modes.modes[upright].count  # all of them, as fewer than n
    assert np.all(modes.labels[grid.rows] == upright)
    with pytest.raises(analysis.AnalysisError, match="no pose mode 99"):
        render_grid(ds, tmp_path / "x.png", mode=99)
    same_seed = render_grid(ds, tmp_path / "again.png", n=4, robust_only=True, seed=1, tile=96)
    assert np.array_equal(same_seed.rows, grid_rows)


CONCURRENT_REPORTS = """
import concurrent.futures, sys
from pathlib import Path
from placeit.datasets.report import write_report
dataset, out = Path(sys.argv[1]), Path(sys.argv[2])
with concurrent.futures.ThreadPoolExecutor(4) as pool:
    futures = [
        pool.submit(write_report, dataset, out / str(i), examples=1, samples_per_mode=1, tile=64)
        for i in range(4)
    ]
    failed = [repr(f.exception()) for f in futures if f.exception() is not None]
print(failed)
sys.exit(1 if failed else 0)
"""
"""Four reports drawn at once by threads of a fresh process, as ``placeit batch`` does:
matplotlib is first used by all of them at the same time."""


def test_reports_drawn_at_once_in_threads_of_a_fresh_process_all_succeed(
    datasets: dict[str, Path], tmp_path: Path
) -> None:
    """matplotlib is not thread-safe: without the report's lock, one of four reports
    drawn at once failed about one run in three (a ValueError from its font parser),
    and a batch job failed with it."""
    for run in range(3):
        done = subprocess.run(
            [sys.executable, "-c", CONCURRENT_REPORTS, str(datasets["random"]),
             str(tmp_path / str(run))],
            capture_output=True, text=True, timeout=600, check=False,
        )  # fmt: skip
        assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
