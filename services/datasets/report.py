"""A dataset's report: figures, renders and numbers in one self-contained HTML page.

:func:`write_report` runs :func:`placeit.datasets.analysis.analyse_dataset`, draws the
paper's figures with matplotlib (coverage curve — Fig. 5; contact heatmap — Fig. 6;
DR-variance histogram with its modes — Fig. 7; random vs robust examples — Fig. 4),
renders placements with :mod:`placeit.engine.render`, and writes

* ``report.html`` — every figure embedded as a ``data:`` URI, no external reference
  (readable offline, attachable to an e-mail), with an interactive 3-D view of the
  heatmap drawn by a few lines of inline WebGL;
* ``report.json`` — every number behind every figure;
* ``heatmap.parquet`` / ``.ply`` / ``.glb`` and the figures as PNG files.

:func:`render_grid` is the ``placeit render`` command's function: a grid of sample
placements, robust ones marked.

matplotlib and jinja2 are needed (the ``plot`` and ``service`` extras).
"""

from __future__ import annotations

import base64
import io
import json
import logging
import math
import re
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any, TypedDict, Unpack

import numpy as np
import pyarrow.parquet as pq

from placeit.datasets.analysis import (
    AnalysisError,
    DatasetAnalysis,
    Heatmap,
    PlacementSet,
    analyse_dataset,
    colormap,
    dataset_labels,
    load_placements,
    scenario_of,
    scene_geometry,
    write_heatmap,
)
from placeit.datasets.analysis.heatmap import HeatmapWeight
from placeit.datasets.files import published_folder
from placeit.engine.atomic_files import write_atomic
from placeit.engine.render import Camera, SceneRenderer, VisualMesh, scene_renderer
from placeit.engine.scene import resolve_scenario
from placeit.schemas.datasets import GRASP_PLACE_PAIRS_FILE, GRASPS_FILE
from placeit.schemas.layout import REPORT_HTML, REPORT_JSON

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from placeit.engine.scene import ResolvedScenario

logger = logging.getLogger(__name__)

MATPLOTLIB_LOCK = threading.Lock()
"""matplotlib is not thread-safe (its font-pattern parser shares pyparsing state across
threads): jobs that run in threads of one process (``placeit batch``, a worker with
several jobs at once) draw their reports one at a time. Without it, two reports at once
failed one job with a ``ParseException`` from the font parser."""

_ROBUST = "#1a9850"
_FRAGILE = "#9e9e9e"
_EDGE = "#d73027"
_ALL_BAR = "#bdbdbd"


# --------------------------------------------------------------------------------------
# Grids of renders
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class GridResult:
    """A rendered grid of placements.

    Attributes:
        path: the PNG written.
        rows: rows of the placements shown (in :func:`load_placements` order).
        eval_index: their evaluation indices.
        robust: whether each is robust.
        title: what the grid shows.
    """

    path: Path
    rows: np.ndarray
    eval_index: np.ndarray
    robust: np.ndarray
    title: str

    def to_dict(self, placements: PlacementSet) -> dict[str, Any]:
        """JSON-ready, with the poses shown."""
        return {
            "file": self.path.name,
            "title": self.title,
            "placements": placements.pose_dicts(self.rows),
        }


def _figure(width: float, height: float) -> Figure:
    try:
        from matplotlib.figure import Figure
    except ImportError as exc:  # pragma: no cover - matplotlib is in the dev and plot extras
        raise RuntimeError(
            "figures need matplotlib: pip install 'placeit[plot]' (or matplotlib)"
        ) from exc
    return Figure(figsize=(width, height), dpi=100)


def _png(fig: Figure) -> bytes:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    png = io.BytesIO()
    fig.savefig(png, format="png", dpi=100)
    return png.getvalue()


def _save(fig: Figure, path: Path) -> Path:
    write_atomic(path, (_png(fig),))
    return path


def _tiles_figure(
    images: Sequence[np.ndarray],
    captions: Sequence[str],
    colours: Sequence[str],
    *,
    columns: int,
    title: str,
    row_titles: Sequence[str] | None = None,
) -> Figure:
    rows = max(1, math.ceil(len(images) / columns))
    left = 0.5 if row_titles else 0.1
    tile_w, tile_h, top = 2.2, 2.5, 0.45
    fig = _figure(tile_w * columns + left + 0.1, tile_h * rows + top)
    fig.suptitle(title, fontsize=11, y=1.0 - 0.12 / (tile_h * rows + top))
    fig.subplots_adjust(
        left=left / (tile_w * columns + left + 0.1),
        right=0.995,
        bottom=0.01,
        top=1.0 - top / (tile_h * rows + top),
        wspace=0.06,
        hspace=0.16,
    )
    for k in range(rows * columns):
        ax = fig.add_subplot(rows, columns, k + 1)
        ax.set_xticks([])
        ax.set_yticks([])
        if k < len(images):
            ax.imshow(images[k])
            ax.set_title(captions[k], fontsize=7.5, color="black", pad=3)
            for spine in ax.spines.values():
                spine.set_edgecolor(colours[k])
                spine.set_linewidth(3.5)
        else:
            ax.axis("off")
        if row_titles and k % columns == 0 and k // columns < len(row_titles):
            ax.set_ylabel(row_titles[k // columns], fontsize=10)
    return fig


def _caption(placements: PlacementSet, row: int, edge: bool) -> tuple[str, str]:
    sigma = placements.dr_variance_mean[row]
    parts = [f"#{int(placements.eval_index[row])}"]
    if placements.dr_ran[row]:
        parts.append(f"σDR {sigma:.1e}")
        parts.append("robust" if placements.robust[row] else "not robust")
        colour = _ROBUST if placements.robust[row] else _FRAGILE
    else:
        colour = _FRAGILE
    if edge:
        parts.append("edge")
        colour = _EDGE if not placements.robust[row] else colour
    return "  ".join(parts), colour


def _render_rows(
    renderer: SceneRenderer,
    placements: PlacementSet,
    rows: Sequence[int],
    *,
    tile: int,
    framing: str = "auto",
) -> list[np.ndarray]:
    images = []
    for i in rows:
        cam = renderer.placement_camera(
            placements.position[i], placements.quat[i], framing=framing, width=tile, height=tile
        )
        images.append(renderer.render(cam, placements.position[i], placements.quat[i]).rgb)
    return images


def render_grid(
    dataset_dir: str | Path,
    out_png: str | Path,
    n: int = 16,
    robust_only: bool = False,
    mode: int | None = None,
    seed: int = 0,
    *,
    exclude_edges: bool = False,
    mesh_dir: Path | None = None,
    tile: int = 256,
    columns: int | None = None,
    framing: str = "auto",
) -> GridResult:
    """Render ``n`` random placements of a dataset in a grid (``placeit render``).

    Robust placements have a green frame, the others grey (red: edge poses that are
    not robust); each tile is captioned with its evaluation index and σ_DR.

    Args:
        dataset_dir: the dataset folder.
        out_png: the PNG to write.
        n: placements to show (fewer if the selection is smaller).
        robust_only: only robust placements.
        mode: only the placements of this pose mode (its index in the report's pose
            modes, 0 = the most populated; see :func:`placement_modes`).
        seed: seeds the choice of placements.
        exclude_edges: leave edge poses out.
        mesh_dir: uploaded-mesh store.
        tile: tile size, px.
        columns: tiles per row (default: about √n).
        framing: camera framing (see :meth:`SceneRenderer.placement_camera`).

    Raises:
        AnalysisError: not a dataset, no placement matches, or no such mode.
        ValueError: ``n`` < 1.
    """
    if n < 1:
        raise ValueError(f"n must be at least 1, got {n}")
    dataset_dir = Path(dataset_dir)
    spec = scenario_of(dataset_dir, mesh_dir)
    resolved = resolve_scenario(spec, mesh_dir=mesh_dir)
    scene = scene_geometry(dataset_dir, mesh_dir=mesh_dir, scenario=spec)
    placements = load_placements(dataset_dir)
    labels = dataset_labels(dataset_dir, placements, scene)
    edge = labels.edge
    keep = np.ones(len(placements), dtype=bool)
    what = []
    if robust_only:
        keep &= placements.robust & placements.dr_ran
        what.append("robust")
    if exclude_edges:
        keep &= ~edge
        what.append("no edge poses")
    if mode is not None:
        modes = labels.modes(placements, scene, rng=np.random.default_rng(0))
        if not 0 <= mode < len(modes.modes):
            raise AnalysisError(
                f"no pose mode {mode}: the dataset has {len(modes.modes)} "
                f"({', '.join(f'{m.index}: {m.name}' for m in modes.modes)})"
            )
        keep &= modes.labels == mode
        what.append(f"mode {mode}: {modes.modes[mode].name}")
    candidates = np.flatnonzero(keep)
    if len(candidates) == 0:
        raise AnalysisError(f"{dataset_dir}: no placement matches ({', '.join(what) or 'any'})")
    rng = np.random.default_rng(seed)
    rows = np.sort(rng.choice(candidates, size=min(n, len(candidates)), replace=False))
    title = f"{spec.name}: {len(rows)} of {len(candidates)} placements" + (
        f" ({', '.join(what)})" if what else ""
    )
    with scene_renderer(resolved, mesh_dir=mesh_dir) as renderer:
        images = _render_rows(renderer, placements, rows.tolist(), tile=tile, framing=framing)
    caps = [_caption(placements, int(i), bool(edge[i])) for i in rows]
    cols = columns or max(1, math.ceil(math.sqrt(len(rows))))
    fig = _tiles_figure(
        images, [c[0] for c in caps], [c[1] for c in caps], columns=cols, title=title
    )
    path = _save(fig, Path(out_png))
    logger.info(
        "render grid", extra={"action": "render_grid", "path": str(path), "placements": len(rows)}
    )
    return GridResult(
        path=path,
        rows=rows,
        eval_index=placements.eval_index[rows],
        robust=placements.robust[rows],
        title=title,
    )


# --------------------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------------------


def heatmap_views(heatmap: Heatmap, *, size: int = 300) -> tuple[list[np.ndarray], list[str]]:
    """Renders of the heatmap on the object alone from four directions.

    Returns:
        Four (size, size, 3) images and their captions.
    """
    lut = colormap(np.linspace(0.0, 1.0, 256))
    visual = VisualMesh.with_scalars(heatmap.vertices, heatmap.faces, heatmap.score, lut)
    bounds = np.stack([heatmap.vertices.min(axis=0), heatmap.vertices.max(axis=0)])
    views = [
        (-90.0, 20.0, "front (−y)"),
        (90.0, 20.0, "back (+y)"),
        (30.0, -60.0, "from below"),
        (-150.0, 65.0, "from above"),
    ]
    images = []
    with SceneRenderer(visual, None) as renderer:
        for az, el, _ in views:
            cam = Camera.framing(bounds, azimuth_deg=az, elevation_deg=el, width=size, height=size)
            light = np.asarray(cam.eye) - np.asarray(cam.target)
            images.append(renderer.render(cam, shadow=False, light_direction=light.tolist()).rgb)
    return images, [v[2] for v in views]


#: How the heatmap's caption names its weight (``placeit.datasets.analysis.heatmap``).
HEATMAP_WEIGHT_NOTE: dict[str, str] = {
    "robustness": "−log σ_DR, so the colour shows how robust the contacts are",
    "paper": "appendix A's fitness − f_min, ≈ a contact frequency",
    "frequency": "contact frequency, quality not shown",
}


def _heatmap_figure(images: list[np.ndarray], captions: list[str], heatmap: Heatmap) -> Figure:
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import ListedColormap, Normalize

    fig = _figure(11.0, 3.2)
    for k, (img, cap) in enumerate(zip(images, captions, strict=True)):
        ax = fig.add_axes((0.01 + k * 0.225, 0.02, 0.22, 0.86))
        ax.imshow(img)
        ax.set_title(cap, fontsize=9)
        ax.axis("off")
    cax = fig.add_axes((0.925, 0.1, 0.015, 0.75))
    cmap = ListedColormap(colormap(np.linspace(0, 1, 256)) / 255.0)
    fig.colorbar(ScalarMappable(Normalize(0, 1), cmap), cax=cax, label="relative contact quality")
    fig.suptitle(
        f"Contact heatmap ({heatmap.placements} placements, chunk "
        f"{heatmap.params['height_fraction']:.0%} of the object's height, "
        f"{heatmap.params['criterion']}, weight: {HEATMAP_WEIGHT_NOTE[heatmap.params['weight']]})",
        fontsize=10,
    )
    return fig


def _coverage_figure(analysis: DatasetAnalysis) -> Figure:
    fig = _figure(6.5, 3.6)
    ax = fig.add_subplot(1, 1, 1)
    curves = [(analysis.coverage, "-")] + [(r, "--") for r in analysis.references]
    for curve, style in curves:
        suffix = " (reference)" if style == "--" else ""
        ax.plot(curve.evaluations, curve.coverage, style, label=f"{curve.label}{suffix}")
    ax.set_xlabel("evaluations")
    ax.set_ylabel("coverage cvg(Φˢ)")
    ax.set_title(f"Coverage of the {analysis.coverage.cells}-cell measurement archive", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


_MODE_MARKS = ("*", "**", "***", "****", "*****", "******")


def _mode_mark(k: int) -> str:
    return _MODE_MARKS[k] if k < len(_MODE_MARKS) else f"({k + 1})"


def _histogram_figure(analysis: DatasetAnalysis) -> Figure:
    h = analysis.histogram
    fig = _figure(7.5, 3.8)
    ax = fig.add_subplot(1, 1, 1)
    widths = np.diff(h.edges)
    ax.bar(h.edges[:-1], h.counts, widths, align="edge", color="#bdbdbd", label="all")
    ax.bar(
        h.edges[:-1],
        h.robust_counts,
        widths,
        align="edge",
        color=_ROBUST,
        alpha=0.8,
        label="robust",
    )
    ax.plot(h.grid, h.density, color="black", lw=1.2, label=f"KDE ({h.bandwidth:g} decades)")
    top = max(float(h.counts.max()) if len(h.counts) else 1.0, 1.0)
    span = float(h.edges[-1] - h.edges[0]) if len(h.edges) > 1 else 1.0
    level, last_peak = 0, -math.inf
    for m in h.modes:
        if m.index > 0:
            ax.axvline(m.lo, color="#555", lw=0.6, ls=":")
        # Stagger labels whose peaks are closer than a label's width.
        level = level + 1 if m.peak - last_peak < 0.18 * span else 0
        last_peak = m.peak
        ax.annotate(
            f"{_mode_mark(m.index)}\n{m.count}, {m.robust_share:.0%} robust",
            (m.peak, top * (1.02 + 0.16 * level)),
            ha="center",
            va="bottom",
            fontsize=7.5,
        )
    if math.isfinite(h.sigma_robust):
        ax.axvline(
            math.log10(h.sigma_robust), color=_EDGE, lw=1.0, label=r"robust threshold $\sigma^{DR}$"
        )
    ax.set_ylim(0, top * (1.3 + 0.16 * max(1, len(h.modes) - 1)))
    ax.set_xlabel(r"$\log_{10}\,\sigma_{DR}$ (mean pose variance after a perturbation, m² + rad²)")
    ax.set_ylabel("placements")
    pooled = f", {len(analysis.pooled) + 1} datasets pooled" if analysis.pooled else ""
    ax.set_title(
        f"Resistance to local perturbations ({h.placements} placements{pooled})", fontsize=10
    )
    ax.legend(fontsize=7.5, loc="upper left")
    fig.tight_layout()
    return fig


def _modes_figure(analysis: DatasetAnalysis) -> Figure:
    modes = analysis.pose_modes.modes
    fig = _figure(7.5, 0.9 + 0.32 * max(1, len(modes)))
    ax = fig.add_subplot(1, 1, 1)
    y = np.arange(len(modes))[::-1]
    counts = np.array([m.count for m in modes], dtype=float)
    robust = np.array(
        [m.count * (m.robust_share if math.isfinite(m.robust_share) else 0.0) for m in modes]
    )
    from matplotlib.patches import Patch

    ax.barh(y, counts, color=[_EDGE if m.edge else _ALL_BAR for m in modes])
    ax.barh(y, robust, color=_ROBUST, alpha=0.85)
    ax.set_yticks(y, [f"{m.index}: {m.name}" for m in modes], fontsize=8)
    ax.set_xlabel("placements")
    ax.set_title("Placement modes", fontsize=10)
    # Explicit entries: one per bar colour drawn (an edge mode's bar has its own colour).
    handles = [Patch(color=_ALL_BAR, label="all")]
    if any(m.edge for m in modes):
        handles.append(Patch(color=_EDGE, label="all, edge poses (held by the support's edge)"))
    handles.append(Patch(color=_ROBUST, alpha=0.85, label="robust"))
    ax.legend(handles=handles, fontsize=8)
    fig.tight_layout()
    return fig


# --------------------------------------------------------------------------------------
# QDGP and cross-check sections (present when the files / columns exist)
# --------------------------------------------------------------------------------------


def _qdgp_section(
    dataset_dir: Path, placements: PlacementSet, metadata: Mapping[str, Any]
) -> dict[str, Any]:
    out: dict[str, Any] = {"present": False}
    options = (metadata.get("qdgp") or {}).get("options") or {}
    if isinstance(options.get("pairs_per_placement"), int):
        out["pairs_per_placement_cap"] = options["pairs_per_placement"]
    grasps = dataset_dir / GRASPS_FILE
    pairs = dataset_dir / GRASP_PLACE_PAIRS_FILE
    if grasps.is_file():
        out["present"] = True
        out["grasps"] = pq.read_metadata(grasps).num_rows
    if pairs.is_file():
        out["present"] = True
        table = pq.read_table(pairs)
        out["pairs"] = table.num_rows
        out["pair_columns"] = table.column_names
        if "eval_index" in table.column_names:
            per = np.bincount(
                np.searchsorted(
                    np.sort(placements.eval_index), table.column("eval_index").to_numpy()
                ),
                minlength=len(placements),
            )
            out["pairs_per_placement"] = _counts_dict(per)
        for name in ("valid", "success", "released"):
            if name in table.column_names:
                col = np.asarray(table.column(name).fill_null(False).to_numpy(zero_copy_only=False))
                out[f"{name}_share"] = float(np.mean(col)) if len(col) else None
    column = placements.extra.get("valid_grasps")
    # Null (QDGP did not run, or did not pair the placement) reads as None or NaN.
    paired = np.array([_known(v) for v in column], dtype=bool) if column is not None else None
    if column is not None and paired is not None and paired.any():
        out["present"] = True
        valid = np.asarray([v if k else 0 for v, k in zip(column, paired, strict=True)], float)
        robust = np.asarray(placements.robust, dtype=bool)
        out["valid_grasps"] = {
            "placements_paired": int(paired.sum()),
            "placements_with_a_grasp": int((valid > 0).sum()),
            "share_with_a_grasp": float(np.mean(valid[paired] > 0)),
            "robust_with_a_grasp": int(((valid > 0) & robust).sum()),
            "histogram": _counts_dict(valid[paired].astype(int)),
        }
    return out


def _known(value: object) -> bool:
    """Not null: neither None nor NaN (an integer column with nulls reads as floats)."""
    return value is not None and not (isinstance(value, float) and np.isnan(value))


def _counts_dict(values: np.ndarray) -> dict[str, int]:
    keys, counts = np.unique(np.asarray(values, dtype=int), return_counts=True)
    return {str(int(k)): int(c) for k, c in zip(keys, counts, strict=True)}


_CHECKERS = (("mj", "MuJoCo", "Bullet"), ("bt", "Bullet", "MuJoCo"))
"""The cross-check columns' prefix, the engine that checked, the engine searched in."""


def _known_any(placements: PlacementSet, name: str) -> bool:
    return name in placements.extra and any(v is not None for v in placements.extra[name])


def _cross_check_section(placements: PlacementSet) -> dict[str, Any]:
    """The cross-check's shares and the two engines' DR confusion (``present`` false without).

    A Bullet job is checked in MuJoCo (``mj_*``), a MuJoCo job in Bullet (``bt_*``);
    the confusion's keys name the engines, whichever searched.
    """
    checker = next((c for c in _CHECKERS if _known_any(placements, f"{c[0]}_stays")), None)
    if checker is None:  # no column, or only nulls: the cross-check did not run
        return {"present": False}
    prefix, engine, searched = checker
    names = (f"{prefix}_stays", f"{prefix}_robust", "engines_agree")
    cols = {k: placements.extra[k] for k in names if _known_any(placements, k)}
    out: dict[str, Any] = {
        "present": True,
        "engine": engine,
        "searched_in": searched,
        "columns": list(cols),
        "placements": len(placements),
    }
    for name, values in cols.items():
        arr = np.asarray(values, dtype=object)
        known = np.array([v is not None for v in arr], dtype=bool)
        truth = np.array([bool(v) for v in arr[known]], dtype=bool)
        out[name] = {
            "known": int(known.sum()),
            "true": int(truth.sum()),
            "share": float(truth.mean()) if len(truth) else None,
        }
    if f"{prefix}_robust" in cols:
        arr = np.asarray(cols[f"{prefix}_robust"], dtype=object)
        known = np.array([v is not None for v in arr], dtype=bool) & placements.dr_ran
        own = np.asarray(placements.robust[known], dtype=bool)
        check = np.array([bool(v) for v in arr[known]], dtype=bool)
        bullet, mujoco = (own, check) if prefix == "mj" else (check, own)
        out["robust_confusion"] = {
            "bullet_robust_mujoco_robust": int((bullet & mujoco).sum()),
            "bullet_robust_mujoco_not": int((bullet & ~mujoco).sum()),
            "bullet_not_mujoco_robust": int((~bullet & mujoco).sum()),
            "bullet_not_mujoco_not": int((~bullet & ~mujoco).sum()),
        }
    return out


def _cross_check_figure(section: dict[str, Any]) -> Figure:
    fig = _figure(5.5, 3.0)
    ax = fig.add_subplot(1, 1, 1)
    names = section["columns"]
    shares = [section[k]["share"] or 0.0 for k in names]
    ax.bar(names, shares, color=["#4575b4", _ROBUST, "#fdae61"][: len(names)])
    for k, s in enumerate(shares):
        ax.annotate(f"{s:.1%}", (k, s), ha="center", va="bottom", fontsize=8)
    ax.set_ylim(0, 1.1)
    ax.set_ylabel("share of placements")
    ax.set_title(
        f"Cross-check in {section['engine']} (searched in {section['searched_in']})",
        fontsize=10,
    )
    fig.tight_layout()
    return fig


def _qdgp_figure(section: dict[str, Any]) -> Figure:
    fig = _figure(5.5, 3.0)
    ax = fig.add_subplot(1, 1, 1)
    hist = section.get("valid_grasps", {}).get("histogram") or section.get(
        "pairs_per_placement", {}
    )
    keys = sorted(int(k) for k in hist)
    ax.bar(keys, [hist[str(k)] for k in keys], color="#4575b4")
    cap = section.get("pairs_per_placement_cap")
    if cap is not None:
        # Placements with every grasp tried valid pile up at the cap: not a natural mode.
        ax.axvline(cap + 0.5, color="#555", lw=0.8, ls="--")
        ax.annotate(
            f"cap: pairs_per_placement = {cap}\n(at most {cap} grasps tried per placement)",
            (cap - 0.7, 0.97),
            xycoords=("data", "axes fraction"),
            ha="right",
            va="top",
            fontsize=7.5,
            color="#333",
        )
    ax.set_xlabel(
        "valid grasps per placement" if "valid_grasps" in section else "pairs per placement"
    )
    ax.set_ylabel("placements")
    ax.set_title("QDGP: grasps that can carry the object to each placement", fontsize=10)
    fig.tight_layout()
    return fig


# --------------------------------------------------------------------------------------
# The report
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ReportSection:
    """One section of the report page: a heading, a navigation link and its HTML.

    The report's own sections are built by :func:`render_report`; a caller (e.g. a job
    stage) adds its own by appending one to :attr:`ReportData.extra_sections` or by
    passing it to :func:`write_report` as ``extra_sections``; they follow the report's
    own sections, in order.

    Attributes:
        anchor: the heading's ``id`` (letters, digits, ``-``, ``_``), unique in the page.
        title: the heading's text (escaped).
        html: the section's body after its heading, trusted HTML (escape what it quotes;
            embed a figure with :func:`figure_uri`).
        nav: the navigation link's text (default: ``title``).
        figures: figure name → PNG bytes, written to ``figures/<name>.png`` and listed in
            ``report.json`` (names unique in the report).
        numbers: JSON-ready numbers of the section, in ``report.json`` under
            ``sections.<anchor>``.
    """

    anchor: str
    title: str
    html: str
    nav: str = ""
    figures: Mapping[str, bytes] = field(default_factory=dict)
    numbers: Mapping[str, Any] | None = None


_BUILTIN_SECTIONS = (
    ("scenario", "Scenario", "Scenario"),
    ("statistics", "Statistics", "Statistics"),
    ("coverage", "Coverage", "Coverage"),
    ("heatmap", "Contact heatmap", "Heatmap"),
    ("histogram", "Resistance to local perturbations", "Perturbations"),
    ("modes", "Placement modes", "Pose modes"),
    ("examples", "Example solutions", "Examples"),
    ("qdgp", "Grasp and place (QDGP)", "QDGP"),
    ("crosscheck", "Cross-check in the other engine", "Cross-check"),
)
"""The report's own sections, in page order: anchor (and template
``templates/report_<anchor>.html.j2``), title, navigation text."""

_NAME = re.compile(r"^[A-Za-z0-9_-]+$")
_FIGURE_FOLDER = "figures"


@dataclass(frozen=True)
class ModeSamples:
    """The placements of one pose or variance mode the report renders.

    Attributes:
        key: figure name, ``pose_mode_<k>`` or ``variance_mode_<k>``.
        title: the figure's title.
        placements: the placements the rows refer to.
        rows: rows rendered.
        edge: whether each row is marked as an edge pose.
    """

    key: str
    title: str
    placements: PlacementSet
    rows: list[int]
    edge: list[bool]


@dataclass(frozen=True)
class ReportData:
    """What a report shows, read and computed from the dataset (:func:`gather_report`).

    Attributes:
        dataset_dir: the dataset.
        analysis: every analysis of it.
        resolved: its scenario, meshes loaded (for the renders).
        mesh_dir: uploaded-mesh store.
        examples: ``{"random": rows, "robust": rows}`` of the examples figure (Fig. 4);
            empty without placements.
        examples_per_row: tiles per row of the examples figure.
        mode_samples: the render strips, pose modes first.
        samples_per_mode: tiles per row of a mode strip.
        qdgp: the QDGP section's numbers (``present`` False when QDGP did not run).
        cross: the cross-check section's numbers (``present`` False when absent).
        extra_sections: sections added after the report's own (append to it).
    """

    dataset_dir: Path
    analysis: DatasetAnalysis
    resolved: ResolvedScenario
    mesh_dir: Path | None
    examples: dict[str, list[int]]
    examples_per_row: int
    mode_samples: tuple[ModeSamples, ...]
    samples_per_mode: int
    qdgp: dict[str, Any]
    cross: dict[str, Any]
    extra_sections: list[ReportSection] = field(default_factory=list)

    def renders(self) -> int:
        """Placements to render: examples and mode strips."""
        return sum(len(r) for r in self.examples.values()) + sum(
            len(m.rows) for m in self.mode_samples
        )


@dataclass(frozen=True)
class RenderedReport:
    """A report ready to be written (:func:`render_report`).

    Attributes:
        figures: figure name → PNG bytes, in ``report.json`` order.
        heatmap: the heatmap, written as ``heatmap.parquet`` / ``.ply`` / ``.glb``.
        numbers: ``report.json`` but for its ``files`` key.
        html: ``report.html``.
    """

    figures: dict[str, bytes]
    heatmap: Heatmap
    numbers: dict[str, Any]
    html: str


@dataclass(frozen=True)
class ReportPaths:
    """What :func:`write_report` wrote.

    Attributes:
        html: ``report.html`` (self-contained).
        json: ``report.json`` (every number behind every figure).
        figures: figure name → PNG.
        heatmap: ``{"parquet", "ply", "glb"}`` → path.
    """

    html: Path
    json: Path
    figures: dict[str, Path] = field(default_factory=dict)
    heatmap: dict[str, Path] = field(default_factory=dict)

    def all(self) -> list[Path]:
        """Every file written."""
        return [self.html, self.json, *self.figures.values(), *self.heatmap.values()]


def figure_uri(png: bytes) -> str:
    """A PNG as a ``data:`` URI, for an ``<img src>`` of a self-contained page."""
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def _viewer_payload(heatmap: Heatmap) -> dict[str, Any]:
    """The heatmap mesh for the inline WebGL viewer (base64 little-endian arrays)."""
    import trimesh

    v = heatmap.vertices.astype(np.float32)
    f = heatmap.faces
    idx = f.astype(np.uint16 if len(v) < 65536 else np.uint32)
    normals = trimesh.Trimesh(heatmap.vertices, f, process=False).vertex_normals.astype(np.float32)
    centre = (v.min(axis=0) + v.max(axis=0)) / 2.0

    def b64(a: np.ndarray) -> str:
        return base64.b64encode(
            np.ascontiguousarray(a).astype(a.dtype.newbyteorder("<")).tobytes()
        ).decode("ascii")

    return {
        "positions": b64(v - centre),
        "normals": b64(normals),
        "colors": b64(colormap(heatmap.score)),
        "indices": b64(idx),
        "index_bits": 16 if idx.dtype == np.uint16 else 32,
        "radius": float(np.linalg.norm(v.max(axis=0) - v.min(axis=0)) / 2.0),
    }


def _jinja() -> ModuleType:
    """The ``jinja2`` module, or a RuntimeError that says how to install it."""
    try:
        import jinja2
    except ImportError as exc:  # pragma: no cover - jinja2 is in the service extra
        raise RuntimeError("the report needs jinja2: pip install 'placeit[service]'") from exc
    return jinja2


def _template(name: str) -> str:
    path = resources.files("placeit.datasets") / "templates" / name
    return path.read_text(encoding="utf-8")


def _parameters(meta: dict[str, Any]) -> dict[str, Any]:
    return {
        k: meta.get(k) for k in ("method", "seed", "budget", "search", "sim", "dr") if k in meta
    }


def _check_sections(sections: Sequence[ReportSection]) -> None:
    """Raises ValueError for an extra section whose anchor or figure names clash or are bad."""
    anchors = {a for a, _, _ in _BUILTIN_SECTIONS}
    figures: set[str] = set()
    for s in sections:
        if not _NAME.match(s.anchor) or s.anchor in anchors:
            raise ValueError(
                f"report section {s.title!r}: anchor {s.anchor!r} must be letters, digits, "
                f"'-' or '_' and not one of {sorted(anchors)}"
            )
        anchors.add(s.anchor)
        for name in s.figures:
            if not _NAME.match(name) or name in figures:
                raise ValueError(
                    f"report section {s.anchor!r}: figure name {name!r} must be letters, "
                    "digits, '-' or '_' and unique in the report's extra sections"
                )
            figures.add(name)


class ReportOptions(TypedDict, total=False):
    """What a report reads and shows; every key is optional.

    Attributes:
        pooled: other seeds of the scenario pooled into the DR-variance histogram
            (default none).
        references: datasets drawn as reference coverage curves (random sampling;
            default none).
        mesh_dir: uploaded-mesh store (default none).
        examples: placements per row of the random-vs-robust figure (default 6).
        samples_per_mode: renders per pose mode and per variance mode (default 4).
        exclude_edges: leave edge poses out of the heatmap and histogram (default no).
        heatmap_weight: the heatmap's weight, ``"robustness"``, ``"paper"`` or
            ``"frequency"`` (default: robustness when the placements have DR labels,
            which shows quality, else frequency; see :func:`analyse_dataset`).
        seed: seeds every random choice of placements (default 0).
        extra_sections: sections added after the report's own (:class:`ReportSection`;
            default none).
    """

    pooled: Sequence[str | Path]
    references: Sequence[str | Path]
    mesh_dir: Path | None
    examples: int
    samples_per_mode: int
    exclude_edges: bool
    heatmap_weight: HeatmapWeight | None
    seed: int
    extra_sections: Sequence[ReportSection]


def gather_report(
    dataset_dir: str | Path,
    *,
    on_progress: Callable[[str, int, int], None] | None = None,
    **options: Unpack[ReportOptions],
) -> ReportData:
    """Read a dataset and compute what its report shows (no file is written).

    Args:
        dataset_dir: the dataset folder.
        on_progress: called as ``(stage, done, total)`` with the stage ``analysis``.
        **options: see :class:`ReportOptions`.

    Raises:
        AnalysisError: not a dataset, or its scenario cannot be found.
        MeshError: a mesh cannot be loaded.
        TypeError: an option that :class:`ReportOptions` does not have.
        ValueError: an extra section's anchor or figure names clash or are malformed.
    """
    unknown = sorted(set(options) - ReportOptions.__optional_keys__)
    if unknown:
        raise TypeError(f"gather_report() got unexpected options {unknown}")
    pooled = options.get("pooled", ())
    references = options.get("references", ())
    mesh_dir = options.get("mesh_dir")
    examples = options.get("examples", 6)
    samples_per_mode = options.get("samples_per_mode", 4)
    seed = options.get("seed", 0)
    extra_sections = options.get("extra_sections", ())
    _check_sections(extra_sections)
    progress = on_progress or (lambda stage, done, total: None)
    dataset_dir = Path(dataset_dir)
    seeds = np.random.SeedSequence(seed).spawn(3)
    progress("analysis", 0, 1)
    analysis = analyse_dataset(
        dataset_dir,
        pooled=pooled,
        references=references,
        mesh_dir=mesh_dir,
        exclude_edges=options.get("exclude_edges", False),
        heatmap_weight=options.get("heatmap_weight"),
        seed=int(seeds[0].generate_state(1)[0]),
    )
    progress("analysis", 1, 1)
    p = analysis.placements
    spec = scenario_of(dataset_dir, mesh_dir)
    resolved = resolve_scenario(spec, mesh_dir=mesh_dir)
    rng = np.random.default_rng(seeds[1])
    example_rows: dict[str, list[int]] = {}
    if len(p):
        # Fig. 4: random placements (top) and robust ones (bottom).
        rand = np.sort(rng.choice(len(p), size=min(examples, len(p)), replace=False))
        robust_rows = np.flatnonzero(p.robust & p.dr_ran)
        rob = (
            np.sort(rng.choice(robust_rows, size=min(examples, len(robust_rows)), replace=False))
            if len(robust_rows)
            else np.zeros(0, dtype=np.int64)
        )
        example_rows = {"random": rand.tolist(), "robust": rob.tolist()}
    strips: list[ModeSamples] = []
    for kind, modes in (
        ("pose", analysis.pose_modes.modes),
        ("variance", analysis.histogram.modes),
    ):
        hist_set = p if kind == "pose" else analysis.histogram_placements
        for m in modes:
            rows = [int(r) for r in m.samples[:samples_per_mode]]
            if not rows:
                continue
            label = (
                m.name
                if kind == "pose"
                else f"{_mode_mark(m.index)} σ_DR ≈ 10^{m.peak:.1f} m² + rad²"
            )
            strips.append(
                ModeSamples(
                    key=f"{kind}_mode_{m.index}",
                    title=f"{'pose' if kind == 'pose' else 'variance'} mode {m.index}: {label}",
                    placements=hist_set,
                    rows=rows,
                    edge=[kind == "pose" and bool(analysis.edge[r]) for r in rows],
                )
            )
    return ReportData(
        dataset_dir=dataset_dir,
        analysis=analysis,
        resolved=resolved,
        mesh_dir=mesh_dir,
        examples=example_rows,
        examples_per_row=examples,
        mode_samples=tuple(strips),
        samples_per_mode=samples_per_mode,
        qdgp=_qdgp_section(dataset_dir, p, analysis.metadata),
        cross=_cross_check_section(p),
        extra_sections=list(extra_sections),
    )


def _render_figures(
    data: ReportData, *, tile: int, progress: Callable[[str, int, int], None]
) -> dict[str, bytes]:
    """Every figure of the report's own sections, PNG, in ``report.json`` order."""
    analysis = data.analysis
    p = analysis.placements
    figures: dict[str, bytes] = {"coverage": _png(_coverage_figure(analysis))}
    if len(analysis.heatmap.vertices):
        images, captions = heatmap_views(analysis.heatmap)
        figures["heatmap"] = _png(_heatmap_figure(images, captions, analysis.heatmap))
    if analysis.histogram.placements:
        figures["histogram"] = _png(_histogram_figure(analysis))
    if analysis.pose_modes.modes:
        figures["modes"] = _png(_modes_figure(analysis))
    total = data.renders()
    done = 0

    def rendered(k: int) -> None:
        nonlocal done
        done += k
        progress("renders", done, total)

    progress("renders", 0, total)
    with scene_renderer(data.resolved, mesh_dir=data.mesh_dir) as renderer:
        if data.examples:
            rand, rob = data.examples["random"], data.examples["robust"]
            rows = [*rand, *rob]
            imgs = _render_rows(renderer, p, rows, tile=tile)
            rendered(len(rows))
            caps = [_caption(p, i, bool(analysis.edge[i])) for i in rows]
            padded_imgs, padded_caps = _pad_rows(
                [imgs[: len(rand)], imgs[len(rand) :]],
                [caps[: len(rand)], caps[len(rand) :]],
                data.examples_per_row,
            )
            figures["examples"] = _png(
                _tiles_figure(
                    padded_imgs,
                    [c[0] for c in padded_caps],
                    [c[1] for c in padded_caps],
                    columns=data.examples_per_row,
                    title="Example solutions: random (top) and robust (bottom) placements",
                    row_titles=["random"] + (["robust"] if rob else []),
                )
            )
        # A render strip per pose mode and per variance mode.
        for strip in data.mode_samples:
            imgs = _render_rows(renderer, strip.placements, strip.rows, tile=tile)
            rendered(len(strip.rows))
            caps = [
                _caption(strip.placements, r, e)
                for r, e in zip(strip.rows, strip.edge, strict=True)
            ]
            figures[strip.key] = _png(
                _tiles_figure(
                    imgs,
                    [c[0] for c in caps],
                    [c[1] for c in caps],
                    columns=data.samples_per_mode,
                    title=strip.title,
                )
            )
    qdgp = data.qdgp
    if qdgp["present"] and ("valid_grasps" in qdgp or "pairs_per_placement" in qdgp):
        figures["qdgp"] = _png(_qdgp_figure(qdgp))
    if data.cross["present"]:
        figures["cross_check"] = _png(_cross_check_figure(data.cross))
    return figures


def _numbers(data: ReportData) -> dict[str, Any]:
    """``report.json`` but for its ``files`` key."""
    p = data.analysis.placements
    meta = data.analysis.metadata
    numbers = data.analysis.to_dict()
    numbers["scenario_record"] = meta.get("scenario")
    numbers["parameters"] = _parameters(meta)
    numbers["examples"] = {k: p.pose_dicts(v) for k, v in data.examples.items()}
    numbers["mode_renders"] = {m.key: m.rows for m in data.mode_samples}
    numbers["qdgp"] = data.qdgp
    numbers["cross_check"] = data.cross
    extra = {s.anchor: dict(s.numbers) for s in data.extra_sections if s.numbers is not None}
    if extra:
        numbers["sections"] = extra
    return numbers


def render_report(
    data: ReportData,
    *,
    interactive: bool = True,
    tile: int = 220,
    on_progress: Callable[[str, int, int], None] | None = None,
) -> RenderedReport:
    """Draw the figures and renders and build ``report.json`` and ``report.html``.

    Args: as :func:`write_report`; ``on_progress`` sees the stage ``renders``.

    Raises:
        ValueError: an extra section's anchor or figure names clash or are malformed.
    """
    from markupsafe import Markup

    jinja2 = _jinja()
    _check_sections(data.extra_sections)
    progress = on_progress or (lambda stage, done, total: None)
    analysis = data.analysis
    meta = analysis.metadata
    figures = _render_figures(data, tile=tile, progress=progress)
    numbers = _numbers(data)
    env = jinja2.Environment(
        autoescape=jinja2.select_autoescape(default=True), undefined=jinja2.StrictUndefined
    )
    context: dict[str, Any] = {
        "title": f"Placeit report: {analysis.scene.name}",
        "dataset": str(published_folder(data.dataset_dir)),  # not the staging folder
        "meta": meta,
        "scenario": meta.get("scenario", {}),
        "parameters_json": json.dumps(_parameters(meta), indent=1, default=_json_default),
        "stats": numbers["statistics"],
        "coverage": analysis.coverage,
        "references": analysis.references,
        "heatmap": analysis.heatmap,
        "histogram": analysis.histogram,
        "pose_modes": analysis.pose_modes.modes,
        "resting": analysis.resting_poses,
        "figures": {k: figure_uri(v) for k, v in figures.items()},
        "mode_mark": _mode_mark,
        "qdgp": data.qdgp,
        "cross": data.cross,
        "viewer": json.dumps(_viewer_payload(analysis.heatmap))
        if interactive and len(analysis.heatmap.vertices)
        else "",
        "fmt_pct": _pct,
    }
    sections = [
        ReportSection(
            anchor=anchor,
            title=title,
            nav=nav,
            html=env.from_string(_template(f"report_{anchor}.html.j2")).render(context),
        )
        for anchor, title, nav in _BUILTIN_SECTIONS
    ]
    sections += data.extra_sections
    for s in data.extra_sections:
        figures.update(s.figures)
    page = env.from_string(_template("report.html.j2")).render(
        context,
        sections=[
            {"anchor": s.anchor, "title": s.title, "nav": s.nav or s.title, "html": Markup(s.html)}
            for s in sections
        ],
    )
    return RenderedReport(figures=figures, heatmap=analysis.heatmap, numbers=numbers, html=page)


def write_rendered(rendered: RenderedReport, out_dir: str | Path) -> ReportPaths:
    """Write a rendered report: figures, heatmap files, ``report.json``, ``report.html``.

    Each file is written atomically (:func:`~placeit.engine.atomic_files.write_atomic`),
    the page last.

    Returns:
        The files written, under ``out_dir`` as given.

    Raises:
        OSError: a file could not be written (no partial file is visible).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figures: dict[str, Path] = {}
    for name, png in rendered.figures.items():
        figures[name] = out / _FIGURE_FOLDER / f"{name}.png"
        write_atomic(figures[name], (png,))
    heat_paths = write_heatmap(rendered.heatmap, out)
    numbers = {
        **rendered.numbers,
        "files": {
            "figures": {k: str(v.relative_to(out)) for k, v in figures.items()},
            "heatmap": {k: str(v.relative_to(out)) for k, v in heat_paths.items()},
        },
    }
    json_path = out / REPORT_JSON
    text = json.dumps(numbers, indent=1, allow_nan=False, default=_json_default)
    write_atomic(json_path, (text.encode("utf-8"),))
    html_path = out / REPORT_HTML
    write_atomic(html_path, (rendered.html.encode("utf-8"),))
    return ReportPaths(html=html_path, json=json_path, figures=figures, heatmap=heat_paths)


def write_report(
    dataset_dir: str | Path,
    out_dir: str | Path,
    *,
    interactive: bool = True,
    tile: int = 220,
    on_progress: Callable[[str, int, int], None] | None = None,
    **options: Unpack[ReportOptions],
) -> ReportPaths:
    """Write a dataset's report (``placeit report DATASET --out DIR``).

    Three steps: :func:`gather_report` (read and compute), :func:`render_report`
    (figures, renders, HTML), :func:`write_rendered` (the files).

    Args:
        dataset_dir: the dataset folder.
        out_dir: where to write (created).
        interactive: add the inline WebGL view of the heatmap.
        tile: render size, px.
        on_progress: called as ``(stage, done, total)`` with the stages
            ``analysis``, ``renders`` (one step per placement rendered) and ``write``
            (for a progress bar).
        **options: what the report reads and shows (:class:`ReportOptions`: pooled,
            references, mesh_dir, examples, samples_per_mode, exclude_edges, seed,
            extra_sections).

    Returns:
        The files written.

    Raises:
        AnalysisError: not a dataset, or its scenario cannot be found.
        MeshError: a mesh cannot be loaded.
        TypeError: an option that :class:`ReportOptions` does not have.
        ValueError: an extra section's anchor or figure names clash or are malformed.
        OSError: a file could not be written.
    """
    _jinja()  # before the work, not after it
    progress = on_progress or (lambda stage, done, total: None)
    data = gather_report(dataset_dir, on_progress=progress, **options)
    with MATPLOTLIB_LOCK:
        rendered = render_report(data, interactive=interactive, tile=tile, on_progress=progress)
    progress("write", 0, 1)
    paths = write_rendered(rendered, out_dir)
    progress("write", 1, 1)
    logger.info(
        "report written",
        extra={"action": "report", "path": str(paths.html), "figures": len(paths.figures)},
    )
    return paths


def _pad_rows(
    images: list[list[np.ndarray]], captions: list[list[tuple[str, str]]], width: int
) -> tuple[list[np.ndarray], list[tuple[str, str]]]:
    blank = (
        np.full_like(images[0][0], 255)
        if images and images[0]
        else np.full((8, 8, 3), 255, np.uint8)
    )
    out_i: list[np.ndarray] = []
    out_c: list[tuple[str, str]] = []
    for imgs, caps in zip(images, captions, strict=True):
        if not imgs:
            continue
        out_i += imgs + [blank] * (width - len(imgs))
        out_c += caps + [("", "white")] * (width - len(caps))
    return out_i, out_c


def _pct(value: float | None) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    return f"{100.0 * value:.1f}\u00a0%"


def _json_default(value: object) -> object:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


__all__ = [
    "GRASPS_FILE",
    "GridResult",
    "ModeSamples",
    "RenderedReport",
    "ReportData",
    "ReportOptions",
    "ReportPaths",
    "ReportSection",
    "figure_uri",
    "gather_report",
    "heatmap_views",
    "render_grid",
    "render_report",
    "write_rendered",
    "write_report",
]
