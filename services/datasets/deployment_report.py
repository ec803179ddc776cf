"""The report's deployment section: outcome rates per world and a strip of episodes.

Read back from a dataset folder's ``deployments.parquet`` (so ``placeit report`` of a
folder gives it too): per world, the episodes, the share of each outcome class and the
median costs; and a PNG strip with one episode per outcome class (the first of each,
in the first world that has it), the object rendered where it came to rest (at its
target when the episode was not executed) with the project's renderer.
"""

from __future__ import annotations

import html
import logging
from pathlib import Path
from typing import cast

import numpy as np
import pyarrow as pa

from placeit.datasets.analysis.reading import scenario_of
from placeit.datasets.deployments import outcome_rates, read_deployments
from placeit.datasets.report import ReportSection, figure_uri
from placeit.engine.deploy.contracts import OUTCOMES
from placeit.engine.render import png_bytes, scene_renderer
from placeit.engine.scene import resolve_scenario

__all__ = ["STRIP_TILE", "deployment_sections", "outcome_examples"]

logger = logging.getLogger(__name__)

STRIP_TILE = 240
"""px, the side of one tile of the strip."""


def outcome_examples(table: pa.Table) -> list[int]:
    """Rows of one episode per outcome class present (the first of each), OUTCOMES order."""
    outcomes = table["outcome"].to_pylist()
    return [outcomes.index(name) for name in OUTCOMES if name in outcomes]


def _pose(table: pa.Table, row: int) -> tuple[list[float], list[float]]:
    """The object at rest (support frame), or the target when not executed."""
    final = [table[f"final_pos_{a}"][row].as_py() for a in "xyz"]
    quat = [table[f"final_quat_{a}"][row].as_py() for a in "xyzw"]
    if None not in final and None not in quat:
        return [float(v) for v in final], [float(v) for v in quat]
    return [], []


def _strip(dataset_dir: Path, table: pa.Table, rows: list[int], targets: pa.Table) -> bytes:
    """The tiles side by side (PNG)."""
    spec = scenario_of(dataset_dir)
    resolved = resolve_scenario(spec)
    index = targets["eval_index"].to_pylist()
    tiles = []
    with scene_renderer(resolved) as renderer:
        for row in rows:
            pos, quat = _pose(table, row)
            if not pos:  # not executed: the target placement
                at = index.index(table["eval_index"][row].as_py())
                pos = [float(targets[f"pos_{a}"][at].as_py()) for a in "xyz"]
                quat = [float(targets[f"quat_{a}"][at].as_py()) for a in "xyzw"]
            cam = renderer.placement_camera(pos, quat, width=STRIP_TILE, height=STRIP_TILE)
            tiles.append(renderer.render(cam, pos, quat).rgb)
    return png_bytes(np.concatenate(tiles, axis=1))


def deployment_sections(dataset_dir: Path) -> list[ReportSection]:
    """The deployment section of a dataset folder (none without ``deployments.parquet``)."""
    import pyarrow.parquet as pq

    dataset_dir = Path(dataset_dir)
    table = read_deployments(dataset_dir)
    if table is None or len(table) == 0:
        return []
    rates = outcome_rates(table)
    head = "".join(f"<th>{html.escape(n)}</th>" for n in OUTCOMES)
    body = []
    for world, r in rates.items():
        counts = cast(dict[str, int], r["outcomes"])
        cells = "".join(f"<td>{counts[n]}</td>" for n in OUTCOMES)
        secs = {
            step: "–" if value is None else f"{value:.3f}"
            for step, value in cast(dict[str, float | None], r["median_seconds"]).items()
        }
        body.append(
            f"<tr><td>{html.escape(world)}</td><td>{r['episodes']}</td>"
            f"<td>{float(r['success_rate'] or 0.0):.2f}</td>{cells}"
            f"<td>{secs['ik']} / {secs['planning']} / {secs['execution']}</td></tr>"
        )
    select = html.escape(str(table["select"][0].as_py()))
    text = (
        f"<p>Simulated pick-and-place of the QDGP pairs (targets: <code>{select}</code>): "
        "a Franka Panda picks the object from the pick table and puts it at the target "
        "placement; success is the object at rest within the tolerance of the target in "
        "the support frame. <code>ik_failed</code> and <code>plan_failed</code> are "
        "planning failures, not placement failures.</p>"
        f"<table><tr><th>world</th><th>episodes</th><th>success</th>{head}"
        "<th>median s (IK / planning / execution)</th></tr>" + "".join(body) + "</table>"
    )
    figures: dict[str, bytes] = {}
    rows = outcome_examples(table)
    try:
        targets = pq.read_table(dataset_dir / "placements.parquet")
        png = _strip(dataset_dir, table, rows, targets)
    except (OSError, ValueError, KeyError) as exc:  # the meshes are not at hand
        logger.warning(
            "deployment strip not rendered: %s", exc, extra={"action": "deploy_strip_skipped"}
        )
    else:
        figures["deployment_outcomes"] = png
        captions = ", ".join(
            f"{html.escape(str(table['outcome'][r].as_py()))} "
            f"({html.escape(str(table['world'][r].as_py()))}, episode "
            f"{table['episode'][r].as_py()})"
            for r in rows
        )
        text += (
            f'<figure><img alt="one episode per outcome" src="{figure_uri(png)}">'
            f"<figcaption>Left to right: {captions}; the object where it came to rest (at "
            "its target when the episode was not executed).</figcaption></figure>"
        )
    return [
        ReportSection(
            "deployment", "Pick-and-place (simulated)", text, nav="Deployment",
            figures=figures, numbers={"worlds": rates},
        )
    ]  # fmt: skip
