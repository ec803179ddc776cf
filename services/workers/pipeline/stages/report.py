"""The ``report`` stage: ``report/`` (report.html, report.json, heatmap) in the dataset.

It runs once the dataset's files are written, and is a pure function of them and the
meshes; its random choices (which placements are rendered) come from the job seed.
Every stage that declares a ``report`` adds its sections (:class:`ReportSection`).
"""

from __future__ import annotations

from pathlib import Path

from placeit.schemas.layout import REPORT_FOLDER
from placeit.workers.pipeline.stage import Stage, StageContext

__all__ = ["STAGE"]

_STEPS = {"analysis": 1, "renders": 2, "write": 3}
"""The report's own steps, as progress units of the stage."""


def _run(ctx: StageContext, options: bool) -> Path:
    from placeit.datasets.report import write_report

    clock = ctx.clock
    clock.enter("report", total=len(_STEPS))

    def on_report(step: str, done: int, total: int) -> None:
        if done == total:
            clock.report(done=_STEPS.get(step, 0), total=len(_STEPS))

    out_dir = Path(ctx.job.out_dir)
    sections = ctx.registry.report_sections(ctx.spec, out_dir)
    write_report(
        out_dir, out_dir / REPORT_FOLDER, mesh_dir=ctx.job.mesh_dir, seed=ctx.spec.seed,
        on_progress=on_report, extra_sections=sections,
    )  # fmt: skip
    return out_dir / REPORT_FOLDER


STAGE = Stage(
    name="report", label="report", run=_run, order=100, after_dataset=True,
    options=lambda spec: spec.report, reads=("report",), enabled=lambda spec: spec.report,
)  # fmt: skip
