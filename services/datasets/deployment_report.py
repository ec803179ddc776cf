"""The report's deployment section: outcome rates per world and a strip of episodes.

Read back from a dataset folder's ``deployments.parquet`` (so ``placeit report`` of a
folder gives it too): per world, the episodes, the share of each outcome class and the
median costs; and a PNG strip (:func:`outcome_strip`) with one episode per outcome
class present (the first of each, in the first world that has it), one row each:
the episode's keyframes (``keyframes_q``, ``keyframes_object``: the start, then each
segment's end) rendered with the project's renderer and the cell
(:class:`~placeit.engine.deploy.cell_render.CellRenderer`: the Panda, the pick table,
the support and the object), under a label with the class, the world and the episode.
An episode that was not executed (``ik_failed``, ``plan_failed``) gets the arm at HOME
with the object at its pick pose and at its target.
"""

from __future__ import annotations

import html
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import cast

import numpy as np
import pyarrow as pa
from PIL import Image, ImageDraw, ImageFont

from placeit.datasets.analysis.reading import scenario_of
from placeit.datasets.deployments import outcome_rates, read_deployments
from placeit.datasets.report import ReportSection, figure_uri
from placeit.engine.deploy.contracts import KEYFRAMES, OUTCOMES
from placeit.engine.render import png_bytes
from placeit.engine.scene import resolve_scenario
from placeit.schemas.datasets import GRASPS_FILE, PLACEMENTS_FILE

__all__ = [
    "STRIP_LABEL",
    "STRIP_TILE",
    "StripRow",
    "deployment_sections",
    "outcome_examples",
    "outcome_strip",
    "strip_rows",
]

logger = logging.getLogger(__name__)

STRIP_TILE = 200
"""px, the side of one tile of the strip (one keyframe): a row is
``len(KEYFRAMES) * STRIP_TILE`` = 1600 px wide."""
STRIP_LABEL = 24
"""px, the height of a row's label band, above its tiles."""

_NOT_EXECUTED = ("ik_failed", "plan_failed")
_WHY = {
    "ik_failed": "no grasp tried was reachable and planned (the last: a hand pose without "
    "an IK solution); the arm did not move",
    "plan_failed": "no grasp tried was reachable and planned (the last: no collision-free "
    "path in time); the arm did not move",
}
_BAND = (52, 58, 70)
_BAND_TEXT = (255, 255, 255)
_TILE_TEXT = (40, 40, 40)
_SEPARATOR = (255, 255, 255)
_CLASS_COLOURS = {
    "success": (46, 160, 67),
    "ik_failed": (150, 150, 150),
    "plan_failed": (150, 150, 150),
    "grasp_slipped": (214, 120, 0),
    "collision": (200, 40, 40),
    "placement_failed": (200, 40, 40),
}


def outcome_examples(table: pa.Table) -> list[int]:
    """Rows of one episode per outcome class present (the first of each), OUTCOMES order."""
    outcomes = table["outcome"].to_pylist()
    return [outcomes.index(name) for name in OUTCOMES if name in outcomes]


@dataclass(frozen=True)
class StripRow:
    """One episode of the strip, read from ``deployments.parquet`` and its dataset.

    Attributes:
        outcome: its class.
        world: the world that executed it.
        episode: its number within its world.
        label: the row's label text.
        keyframes_q: (K, 7) rad, the arm at the keyframes (None: not executed).
        keyframes_object: (K, 7) the object in the support frame (None: not executed).
        pick_position: (3,) m, the pick pose in the pick table's frame.
        pick_quat: (4,) xyzw.
        target_position: (3,) m, the target placement in the support frame.
        target_quat: (4,) xyzw.
        finger_width: m, the grasp's finger width (the fingers are drawn from it).
    """

    outcome: str
    world: str
    episode: int
    label: str
    keyframes_q: np.ndarray | None
    keyframes_object: np.ndarray | None
    pick_position: np.ndarray
    pick_quat: np.ndarray
    target_position: np.ndarray
    target_quat: np.ndarray
    finger_width: float


def _keyframes(table: pa.Table, column: str, row: int) -> np.ndarray | None:
    values = table[column][row].as_py()
    return None if values is None else np.asarray(values, dtype=np.float64).reshape(-1, 7)


def strip_rows(table: pa.Table, targets: pa.Table, grasps: pa.Table) -> list[StripRow]:
    """The strip's episodes: one per outcome class present (:func:`outcome_examples`).

    Args:
        table: ``deployments.parquet``.
        targets: ``placements.parquet`` (the targets, by ``eval_index``).
        grasps: ``grasps.parquet`` (the grasps' ``finger_width``, by ``grasp_id``).

    Raises:
        KeyError: a column is missing.
        ValueError: a target placement or a grasp is not in its table.
    """
    index = targets["eval_index"].to_pylist()
    grasp_ids = grasps["grasp_id"].to_pylist()
    rows = []
    for row in outcome_examples(table):
        outcome = str(table["outcome"][row].as_py())
        world = str(table["world"][row].as_py())
        episode = int(table["episode"][row].as_py())
        at = index.index(table["eval_index"][row].as_py())
        g = grasp_ids.index(table["grasp_id"][row].as_py())
        label = f"{outcome}  ·  {world}, episode {episode}"
        if outcome in _NOT_EXECUTED:
            tried = int(table["grasps_tried"][row].as_py())
            label += f"  ·  not executed ({tried} grasp{'s' if tried != 1 else ''} tried)"
        else:
            err = table["position_error"][row].as_py()
            rot = table["rotation_error"][row].as_py()
            if err is not None and rot is not None:
                label += f"  ·  at rest {1000 * err:.0f} mm, {np.degrees(rot):.0f}° from the target"
        rows.append(
            StripRow(
                outcome=outcome,
                world=world,
                episode=episode,
                label=label,
                keyframes_q=_keyframes(table, "keyframes_q", row),
                keyframes_object=_keyframes(table, "keyframes_object", row),
                pick_position=np.array([table[f"pick_pos_{a}"][row].as_py() for a in "xyz"]),
                pick_quat=np.array([table[f"pick_quat_{a}"][row].as_py() for a in "xyzw"]),
                target_position=np.array([targets[f"pos_{a}"][at].as_py() for a in "xyz"]),
                target_quat=np.array([targets[f"quat_{a}"][at].as_py() for a in "xyzw"]),
                finger_width=float(grasps["finger_width"][g].as_py()),
            )
        )
    return rows


def _font(size: int) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    return ImageFont.load_default(size=size)


def _tile_label(tile: np.ndarray, text: str) -> np.ndarray:
    """A tile with ``text`` in its top-left corner, on a light box, and a left border."""
    image = Image.fromarray(tile)
    draw = ImageDraw.Draw(image)
    draw.line((0, 0, 0, image.height), fill=_SEPARATOR, width=2)
    font = _font(13)
    left, top, right, bottom = draw.textbbox((5, 3), text, font=font)
    draw.rectangle((left - 3, top - 2, right + 3, bottom + 2), fill=(255, 255, 255))
    draw.text((5, 3), text, fill=_TILE_TEXT, font=font)
    return np.asarray(image)


def _band(width: int, row: StripRow) -> np.ndarray:
    """A row's label band: a class swatch and the label text."""
    image = Image.new("RGB", (width, STRIP_LABEL), _BAND)
    draw = ImageDraw.Draw(image)
    draw.rectangle((0, 0, 7, STRIP_LABEL), fill=_CLASS_COLOURS.get(row.outcome, _BAND_TEXT))
    draw.text((14, STRIP_LABEL // 2), row.label, fill=_BAND_TEXT, font=_font(15), anchor="lm")
    return np.asarray(image)


def outcome_strip(dataset_dir: Path, rows: list[StripRow]) -> np.ndarray:
    """The strip: per episode a label band and its keyframes, rows stacked vertically.

    Every tile is :data:`STRIP_TILE` px square, seen by one camera that frames the
    cell and every configuration shown. An executed episode's row has a tile per
    keyframe (``start`` … ``retreat``); one that was not executed has the arm at HOME
    with the object at its pick pose, then at its target, and a note. The fingers are
    drawn at the opening the episode commanded (the keyframes hold the arm's joints:
    :func:`~placeit.engine.deploy.cell_render.keyframe_fingers`).

    Args:
        dataset_dir: the dataset folder (its scenario: the support and object meshes).
        rows: the episodes (:func:`strip_rows`).

    Returns:
        (len(rows) · (STRIP_LABEL + STRIP_TILE), len(KEYFRAMES) · STRIP_TILE, 3) uint8.

    Raises:
        OSError: a mesh is not at hand.
        ValueError: the scenario cannot be resolved.
    """
    from placeit.engine.deploy.arm import HOME
    from placeit.engine.deploy.cell_render import CellRenderer, keyframe_fingers

    k = len(KEYFRAMES)
    width = k * STRIP_TILE
    resolved = resolve_scenario(scenario_of(dataset_dir))
    out = []
    with CellRenderer(resolved) as renderer:
        shown = [r.keyframes_q for r in rows if r.keyframes_q is not None]
        camera = renderer.camera(
            width=STRIP_TILE,
            height=STRIP_TILE,
            configurations=[q for frames in shown for q in frames],
        )
        blank = np.full((STRIP_TILE, STRIP_TILE, 3), 244, dtype=np.uint8)
        for row in rows:
            fingers = keyframe_fingers(row.finger_width)
            tiles: list[np.ndarray] = []
            if row.keyframes_q is None or row.keyframes_object is None:
                pick_p, pick_q = renderer.pick_in_support(row.pick_position, row.pick_quat)
                poses = (("start (pick pose)", pick_p, pick_q),
                         ("target", row.target_position, row.target_quat))  # fmt: skip
                for name, pos, quat in poses:
                    rgb = renderer.render(camera, HOME, fingers[0], pos, quat).rgb
                    tiles.append(_tile_label(rgb, name))
                note = Image.fromarray(np.tile(blank, (1, k - len(tiles), 1)))
                ImageDraw.Draw(note).text(
                    (16, STRIP_TILE // 2),
                    _WHY[row.outcome],
                    fill=_TILE_TEXT,
                    font=_font(15),
                    anchor="lm",
                )
                tiles.append(np.asarray(note))
            else:
                for i, name in enumerate(KEYFRAMES):
                    q, pose = row.keyframes_q[i], row.keyframes_object[i]
                    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(pose))):
                        tiles.append(_tile_label(blank, f"{name}: not reported"))
                        continue
                    rgb = renderer.render(camera, q, fingers[i], pose[:3], pose[3:]).rgb
                    tiles.append(_tile_label(rgb, name))
            out.append(_band(width, row))
            out.append(np.concatenate(tiles, axis=1))
    return np.concatenate(out, axis=0)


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
    try:
        rows = strip_rows(
            table,
            pq.read_table(dataset_dir / PLACEMENTS_FILE),
            pq.read_table(dataset_dir / GRASPS_FILE),
        )
        png = png_bytes(outcome_strip(dataset_dir, rows))
    except (OSError, ValueError, KeyError) as exc:  # the meshes are not at hand
        logger.warning(
            "deployment strip not rendered: %s", exc, extra={"action": "deploy_strip_skipped"}
        )
    else:
        figures["deployment_outcomes"] = png
        captions = ", ".join(
            f"{html.escape(r.outcome)} ({html.escape(r.world)}, episode {r.episode})" for r in rows
        )
        instants = ", ".join(KEYFRAMES[1:])
        text += (
            f'<figure><img alt="one episode per outcome class" src="{figure_uri(png)}">'
            f"<figcaption>One episode per outcome class, top to bottom: {captions}. Each "
            f"row is the simulated Panda at the episode's start and after each segment "
            f"({html.escape(instants)}), the object as the world reported it; an episode "
            "that was not executed shows the arm at HOME with the object at its pick pose "
            "and at its target. The fingers are drawn at the commanded opening."
            "</figcaption></figure>"
        )
    return [
        ReportSection(
            "deployment", "Pick-and-place (simulated)", text, nav="Deployment",
            figures=figures, numbers={"worlds": rates},
        )
    ]  # fmt: skip
