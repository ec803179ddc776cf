"""The stage registry: a new stage is one module, and everything else follows from it.

A toy stage is written as one new module (outside the package, named in
``PLACEIT_STAGE_MODULES``: no file of the project is edited) and run through the
in-process, pool and Ray executors. Its progress shows in the CLI, its column lands in
``placements.parquet`` with its doc, its figure in the summary and its section in the
report. ARCHITECTURE.md's "Adding a stage" walks through the same module.
"""

from __future__ import annotations

import inspect
import json
import textwrap
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from placeit.schemas.jobs import JobSpec
from placeit.workers.executors import EXECUTOR_NAMES, LocalExecutor, RayExecutor, make_executor
from placeit.workers.jobs import resolve_job_spec
from placeit.workers.pipeline import (
    Executor,
    JobContext,
    JobProgress,
    StageRegistry,
    default_registry,
)
from placeit.workers.pipeline.registry import STAGE_MODULES_ENV, discover
from tests.workers.jobs_testing import job_spec

TOY_MODULE = '''
"""A toy stage: each placement's height above the support, plus a seeded jitter."""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from placeit.datasets.report import ReportSection
from placeit.workers.pipeline import DatasetPart, Stage, StageContext

FIELD = pa.field("toy_height", pa.float64(), metadata={"doc": "toy: z of the placement, m"})


def _run(ctx: StageContext, options: None) -> np.ndarray:
    pos, _ = ctx.search.poses()
    n = len(pos)
    ctx.clock.enter("toy", total=n)
    jitter = np.random.default_rng(ctx.seed()).normal(0.0, 1e-9, n)
    out = np.empty(n)
    for start in range(0, n, 8):
        stop = min(start + 8, n)
        out[start:stop] = pos[start:stop, 2] + jitter[start:stop]
        ctx.clock.report(done=stop, total=n)
    return out


def _report(dataset_dir):
    import pyarrow.parquet as pq

    table = pq.read_table(dataset_dir / "placements.parquet")
    if "toy_height" not in table.column_names:  # a dataset made without this stage
        return []
    top = max(table.column("toy_height").to_pylist(), default=0.0)
    return [ReportSection("toy", "Toy heights", f"<p>highest placement: {top:.4f} m</p>",
                          numbers={"highest": top})]


STAGE = Stage(
    name="toy",
    label="toy heights",
    run=_run,
    order=5,
    seed_key=90,
    dataset=lambda result, ctx: DatasetPart(columns=((FIELD, pa.array(result)),)),
    summary=lambda result, ctx: {"highest": float(np.max(result, initial=0.0))},
    report=_report,
    adds_columns=("toy_height",),
)
'''


@pytest.fixture(scope="module")
def toy_stage(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """The toy stage module on ``sys.path`` and in ``PLACEIT_STAGE_MODULES``."""
    folder = tmp_path_factory.mktemp("stages")
    (folder / "placeit_toy_stage.py").write_text(textwrap.dedent(TOY_MODULE), encoding="utf-8")
    with pytest.MonkeyPatch.context() as mp:
        mp.syspath_prepend(str(folder))
        mp.setenv(STAGE_MODULES_ENV, "placeit_toy_stage")
        mp.setenv("PYTHONPATH", str(folder))  # for the CLI's subprocess-free runner too
        yield "placeit_toy_stage"


@pytest.fixture(scope="module")
def spec() -> JobSpec:
    return resolve_job_spec(JobSpec.model_validate(job_spec(dr={"trials": 2}, crosscheck=False)))


@pytest.fixture(scope="module")
def ray_session() -> Iterator[None]:
    ray = pytest.importorskip("ray")
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def test_the_built_in_registry_derives_keys_labels_and_order() -> None:
    registry = discover()
    assert registry.names() == (
        "prepare", "search", "dr", "crosscheck", "grasps", "pairs", "deploy", "labels",
        "dataset", "report",
    )  # fmt: skip
    # robust (robust_in both_engines) needs the cross-check before the stages that read it.
    assert registry.seed_keys() == {
        "search": 0, "dr": 1, "grasps": 2, "pairs": 3, "crosscheck": 4, "labels": 5,
        "deploy": 6,
    }  # fmt: skip
    labels = registry.labels()
    assert set(labels) == set(registry.names()) and all(labels.values())
    assert "crosscheck" in registry.counted()  # it had drifted out of the CLI's list
    fields = set(JobSpec.model_fields)
    for stage in registry.stages:
        assert set(stage.reads) <= fields, stage.name


def test_a_registry_refuses_clashing_stages() -> None:
    search = discover().get("search")
    with pytest.raises(ValueError, match="unique"):
        StageRegistry((search, search))
    dr = discover().get("dr")
    import dataclasses

    with pytest.raises(ValueError, match="seed keys"):
        StageRegistry((search, dataclasses.replace(dr, seed_key=0)))
    with pytest.raises(ValueError, match="first stage"):
        StageRegistry((dr,))


def test_every_executor_implements_the_one_protocol() -> None:
    names = [n for n in EXECUTOR_NAMES if n != "auto"]
    assert names == ["local", "ray", "ray-task"]
    for name in names:
        executor = make_executor(name)
        assert isinstance(executor, Executor), name
        params = list(inspect.signature(executor.run).parameters)
        assert params == ["job"], (name, params)
    assert list(inspect.signature(Executor.run).parameters) == ["self", "job"]


def test_a_toy_stage_is_one_module_on_every_executor(
    toy_stage: str, spec: JobSpec, ray_session: None, tmp_path: Path
) -> None:
    registry = default_registry()
    assert registry.names()[-3:] == ("toy", "dataset", "report")
    assert registry.seed_keys()["toy"] == 90
    columns = {}
    for name, executor in (
        ("in-process", LocalExecutor()),
        ("pool", LocalExecutor(processes=2)),
        ("ray", RayExecutor(num_evaluators=2)),
    ):
        progress: list[JobProgress] = []
        summary = executor.run(JobContext(spec, tmp_path / name, on_progress=progress.append))
        toy = [p for p in progress if p.stage == "toy"]
        assert toy and toy[-1].stage_done == toy[-1].stage_total == summary.placements
        table = pq.read_table(tmp_path / name / "placements.parquet")
        assert table.schema.field("toy_height").metadata[b"doc"].startswith(b"toy:")
        columns[name] = table.column("toy_height").to_numpy()
        np.testing.assert_allclose(columns[name], table.column("pos_z").to_numpy(), atol=1e-7)
        assert summary.stages["toy"]["highest"] == pytest.approx(float(columns[name].max()))
        meta = json.loads(table.schema.metadata[b"placeit"])
        assert meta["stage_seed_keys"]["toy"] == 90
    assert np.array_equal(columns["in-process"], columns["pool"])
    assert np.array_equal(columns["in-process"], columns["ray"])


def test_the_toy_stage_shows_in_the_cli_and_the_report(toy_stage: str, tmp_path: Path) -> None:
    from placeit.cli import app

    out = tmp_path / "mug"
    result = CliRunner().invoke(
        app,
        ["run", "mug-on-table", "--method", "me_rand", "--budget", "200", "--dr-trials", "2",
         "--out", str(out)],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "toy heights" in result.output
    html = (out / "report" / "report.html").read_text(encoding="utf-8")
    assert "Toy heights" in html and "highest placement" in html
    report = json.loads((out / "report" / "report.json").read_text(encoding="utf-8"))
    heights = pq.read_table(out / "placements.parquet").column("toy_height").to_numpy()
    assert report["sections"]["toy"] == {"highest": pytest.approx(float(heights.max()))}


def test_a_stage_adds_only_the_columns_and_files_it_declares() -> None:
    import dataclasses

    import pyarrow as pa

    from placeit.workers.pipeline import DatasetPart
    from placeit.workers.pipeline.run import _as_declared

    stage = dataclasses.replace(discover().get("dr"), adds_columns=("a",), adds_tables=())
    column = (pa.field("a", pa.float64()), pa.array([1.0]))
    part = DatasetPart(columns=(column,))
    assert _as_declared(stage, part) is part
    undeclared = DatasetPart(columns=(column,), tables={"extra.parquet": pa.table({"x": [1]})})
    with pytest.raises(ValueError, match=r"extra\.parquet"):
        _as_declared(stage, undeclared)


def test_a_job_sent_to_another_process_keeps_everything_but_its_hooks(spec: JobSpec) -> None:
    """The ``ray-task`` executor sends ``without_hooks()``: the dataset id (the card's)
    and the folders travel, the callbacks do not."""
    job = JobContext(
        spec, Path("out"), work_dir=Path("w"), mesh_dir=Path("m"), grasp_dir=Path("g"),
        dataset_id="d" * 32, on_progress=print, should_cancel=bool, should_stop=bool,
        on_mesh_event=print,
    )  # fmt: skip
    sent = job.without_hooks()
    assert sent == job  # the hooks are not part of a job's equality
    assert (sent.dataset_id, sent.work_dir, sent.grasp_dir) == ("d" * 32, Path("w"), Path("g"))
    hooks = (sent.on_progress, sent.should_cancel, sent.should_stop, sent.on_mesh_event)
    assert hooks == (None, None, None, None)
