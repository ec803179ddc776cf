"""The dataset card (``README.md``) and ``meta/info.json`` of a dataset folder or bundle.

Every dataset — written by ``placeit sample``/``run``, published by a worker, or
exported as a bundle — gets the same two files, made by :func:`write_card` from the
folder's own Parquet files and their ``placeit`` metadata (catalogue rows are added
when there are some). The card

- starts with Hugging Face YAML front matter: one config per Parquet file
  (``placements`` is the default), a licence, tags and task categories, so that
  ``datasets.load_dataset(folder)`` and the Hub viewer find the files by themselves;
- states the conventions a user needs to reuse the poses in another engine (frames,
  units, quaternion order), the parameters that produced the data, the outcome, the
  meshes with their sha256, scale and licence, and the YCB attribution when YCB meshes
  were used;
- documents every column, generated from the files' Arrow field metadata (key
  ``doc``, set in :mod:`placeit.schemas.datasets`), so the card cannot drift from the
  schema.

The card is rendered from ``meta/info.json`` (:func:`render_card`), so the two never
disagree.
"""

from __future__ import annotations

import json
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypedDict, Unpack

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import yaml

from placeit.datasets.files import read_metadata, sha256_file
from placeit.engine.atomic_files import write_atomic
from placeit.schemas.datasets import (
    DEPLOYMENTS_FILE,
    DEPLOYMENTS_SCHEMA,
    EVALUATIONS_FILE,
    EVALUATIONS_SCHEMA,
    FRAMES_DOC,
    GRASP_PLACE_PAIRS_FILE,
    GRASP_PLACE_PAIRS_SCHEMA,
    GRASPS_FILE,
    GRASPS_SCHEMA,
    PLACEMENTS_FILE,
    PLACEMENTS_SCHEMA,
    SCHEMA_VERSION,
)

__all__ = [
    "CARD_FILE",
    "DATA_FILE_ORDER",
    "INFO_FILE",
    "YCB_ATTRIBUTION",
    "CardFacts",
    "CardFiles",
    "build_info",
    "data_files",
    "front_matter",
    "placeit_meta",
    "render_card",
    "write_card",
]

CARD_FILE = "README.md"
INFO_FILE = "meta/info.json"

#: Known data files, in config order (``placements`` is the default config).
DATA_FILE_ORDER: tuple[str, ...] = (
    PLACEMENTS_FILE,
    EVALUATIONS_FILE,
    GRASPS_FILE,
    GRASP_PLACE_PAIRS_FILE,
    DEPLOYMENTS_FILE,
)

_FILE_ROLES = {
    PLACEMENTS_FILE: "one row per placement (elites of the search, or every success of "
    "`placeit sample`): final pose, dropped pose, fitness, variance, measures, archive "
    "cell and the DR statistics (`robust` is null when DR did not run)",
    EVALUATIONS_FILE: "every evaluation with its `status` (`success`, `unstable`, "
    "`no_contact`, `fell`, `overlap`, `error`); negative examples are kept on purpose",
    GRASPS_FILE: "QDGP: the grasps paired with the placements, the grasp search's elites "
    "(best successful grasp per grasp cell): the hand frame in the object mesh frame once "
    "the fingers closed, `finger_width`, `robustness` and the grasp measures; the hand "
    "frame convention is in the metadata (`qdgp.hand_frame`)",
    GRASP_PLACE_PAIRS_FILE: "QDGP: every (placement, grasp) pair checked, robust placements "
    "first: the hand and pre-place poses in the support frame, the geometric checks "
    "(`collision_free`, `approach_free`), the release simulation (`release_ok`, errors) and "
    "`valid`; join `eval_index` to placements and `grasp_id` to grasps",
    DEPLOYMENTS_FILE: "simulated pick-and-place: one row per episode of a Franka Panda "
    "picking the object from a pick table and placing it at a target placement with one of "
    "its valid grasps, in a world that differs from the data's (`world`: mujoco or "
    "bullet-dr); `outcome` (success, ik_failed, plan_failed, grasp_slipped, collision, "
    "placement_failed), the final errors and the costs; join `eval_index` to placements "
    "and `grasp_id` to grasps",
}

_KNOWN_SCHEMAS = {
    PLACEMENTS_FILE: PLACEMENTS_SCHEMA,
    EVALUATIONS_FILE: EVALUATIONS_SCHEMA,
    GRASPS_FILE: GRASPS_SCHEMA,
    GRASP_PLACE_PAIRS_FILE: GRASP_PLACE_PAIRS_SCHEMA,
    DEPLOYMENTS_FILE: DEPLOYMENTS_SCHEMA,
}

YCB_ATTRIBUTION = (
    "Object meshes from the YCB Object and Model Set: B. Calli, A. Walsman, A. Singh, "
    'S. Srinivasa, P. Abbeel, A. M. Dollar, "The YCB Object and Model Set: Towards '
    'Common Benchmarks for Manipulation Research", ICAR 2015 '
    "(https://www.ycbbenchmarks.com/). The YCB set is distributed for research and "
    "education; credit it wherever these meshes or data derived from them are used."
)

PLACEIT_CITATION = (
    'A. Ferrad, J. Huber, F. Hélénon, J. Gleyze, M. Khoramshahi, S. Doncieux, "Placeit! '
    'A Framework for Learning Robot Object Placement Skills", Sorbonne Université, '
    "CNRS, ISIR."
)
"""The paper of the Placeit method (authors, title and affiliation only: no venue,
year or identifier is given here that the project has not been told)."""

_TAGS = ["robotics", "placement", "physics-simulation", "pybullet", "quality-diversity"]


@dataclass(frozen=True)
class CardFiles:
    """What :func:`write_card` wrote.

    Attributes:
        readme: the card, ``<folder>/README.md``.
        info: the machine-readable metadata, ``<folder>/meta/info.json``.
    """

    readme: Path
    info: Path


# ----------------------------------------------------------------------- discovery


def data_files(folder: Path) -> dict[str, Path]:
    """The Parquet files of a dataset folder (top level) or bundle (``data/``).

    Returns:
        ``{file name: path}``, known files first (:data:`DATA_FILE_ORDER`), then any
        other Parquet file by name.

    Raises:
        FileNotFoundError: the folder holds no Parquet file.
    """
    folder = Path(folder)
    found: dict[str, Path] = {}
    for where in (folder / "data", folder):
        if where.is_dir():
            for path in sorted(where.glob("*.parquet")):
                if not path.name.startswith("."):
                    found.setdefault(path.name, path)
    if not found:
        raise FileNotFoundError(
            f"{folder} holds no dataset files (placements.parquet, evaluations.parquet, "
            "at its top level or under data/)"
        )
    known = [n for n in DATA_FILE_ORDER if n in found]
    return {n: found[n] for n in known + sorted(set(found) - set(known))}


def placeit_meta(files: Mapping[str, Path]) -> dict[str, Any]:
    """The ``placeit`` metadata of a dataset's files (placements first), else ``{}``."""
    for name in (PLACEMENTS_FILE, EVALUATIONS_FILE, *files):
        if name in files:
            try:
                return dict(read_metadata(files[name]))
            except ValueError:
                continue
    return {}


def _columns(schema: pa.Schema, name: str) -> list[dict[str, Any]]:
    reference = _KNOWN_SCHEMAS.get(name)
    out = []
    for f in schema:
        doc = (f.metadata or {}).get(b"doc", b"").decode()
        if not doc and reference is not None and f.name in reference.names:
            doc = (reference.field(f.name).metadata or {}).get(b"doc", b"").decode()
        out.append({"name": f.name, "type": str(f.type), "nullable": f.nullable, "doc": doc})
    return out


def _summary(files: Mapping[str, Path], meta: Mapping[str, Any]) -> dict[str, Any]:
    """Outcome figures computed from the files themselves."""
    summary: dict[str, Any] = {}
    if EVALUATIONS_FILE in files:
        table = pq.read_table(files[EVALUATIONS_FILE], columns=["status", "cell"])
        counts = pc.value_counts(table["status"]).to_pylist()
        statuses = {
            c["values"]: int(c["counts"]) for c in sorted(counts, key=lambda c: c["values"])
        }
        n = table.num_rows
        summary["evaluations"] = n
        summary["statuses"] = statuses
        summary["success_rate"] = statuses.get("success", 0) / n if n else 0.0
        success = table.filter(pc.equal(table["status"], "success"))
        summary["filled_cells"] = len(pc.unique(success["cell"].drop_null()))
    if "coverage" in meta:
        summary["coverage"] = meta["coverage"]
    resting = meta.get("resting_poses")
    if isinstance(resting, Mapping) and "count" in resting:
        summary["resting_poses"] = resting["count"]
    if PLACEMENTS_FILE in files:
        placements = pq.read_table(files[PLACEMENTS_FILE], columns=["robust"])
        summary["placements"] = placements.num_rows
        robust = placements["robust"]
        if placements.num_rows and robust.null_count < placements.num_rows:
            summary["robust"] = int(pc.sum(robust.cast(pa.int64())).as_py() or 0)
    return summary


# ----------------------------------------------------------------------- info.json


class CardFacts(TypedDict, total=False):
    """What a card says beyond the folder's own files; every key is optional.

    Attributes:
        dataset_id: the catalogue id, if the dataset has one.
        catalogue: catalogue rows to record (``{"dataset": {...}, "job": {...}}``:
            the dataset row's ``meta``, ``created_at``, ``owner`` … and the job row).
        meshes: the bundle's mesh manifest (``{"object": {...}, "support": {...}}``).
        scenario_file: the bundle's scenario YAML (relative to the folder).
        licence: Hugging Face licence id of the data (default: from the meshes — see
            :func:`front_matter`).
        bundle: the folder is an exported bundle (``placeit.bundle/2``) rather than a
            dataset folder (``placeit.dataset/1``; the default).
        notes: warnings for the reader (e.g. why a bundle carries no meshes).
        report_file: the bundle's report page (relative to the folder), if it has one.
    """

    dataset_id: str | None
    catalogue: Mapping[str, Any] | None
    meshes: Mapping[str, Any] | None
    scenario_file: str | None
    licence: str | None
    bundle: bool
    notes: Sequence[str]
    report_file: str | None


def build_info(folder: Path, **facts: Unpack[CardFacts]) -> dict[str, Any]:
    """The ``meta/info.json`` content of a dataset folder, from its own files.

    Args:
        folder: the dataset folder or bundle.
        **facts: what else the card says (:class:`CardFacts`).

    Raises:
        FileNotFoundError: the folder holds no Parquet file.
        TypeError: a fact that :class:`CardFacts` does not have.
    """
    unknown = sorted(set(facts) - CardFacts.__optional_keys__)
    if unknown:
        raise TypeError(f"unexpected card facts {unknown}")
    dataset_id = facts.get("dataset_id")
    meshes = facts.get("meshes")
    scenario_file = facts.get("scenario_file")
    licence = facts.get("licence")
    notes = facts.get("notes", ())
    folder = Path(folder)
    files = data_files(folder)
    meta = placeit_meta(files)
    catalogue = dict(facts.get("catalogue") or {})
    cat_dataset = dict(catalogue.get("dataset") or {})
    file_rows = []
    schema: dict[str, Any] = {"version": meta.get("schema_version", SCHEMA_VERSION)}
    schema["conventions"] = meta.get("conventions", FRAMES_DOC)
    for name, path in files.items():
        parquet = pq.ParquetFile(path)
        file_rows.append(
            {
                "name": name,
                "path": path.relative_to(folder).as_posix(),
                "rows": parquet.metadata.num_rows,
                "bytes": path.stat().st_size,
                "sha256": sha256_file(path),
            }
        )
        schema[name] = _columns(parquet.schema_arrow, name)
    summary = _summary(files, meta)
    dataset = {
        **cat_dataset,
        "id": dataset_id if dataset_id is not None else cat_dataset.get("id"),
        "files": file_rows,
        "summary": summary,
    }
    info: dict[str, Any] = {
        "bundle_format": "placeit.bundle/2" if facts.get("bundle") else "placeit.dataset/1",
        "exported_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "dataset": dataset,
        "job": catalogue.get("job"),
        "schema": schema,
        "parameters": meta,
    }
    if meshes is not None:
        info["meshes"] = dict(meshes)
    if scenario_file is not None:
        info["scenario_file"] = scenario_file
    report_file = facts.get("report_file")
    if report_file is not None:
        info["report_file"] = report_file
    if licence is not None:
        info["licence"] = licence
    if notes:
        info["notes"] = list(notes)
    return info


# ----------------------------------------------------------------------- the card


def _get(mapping: Any, *keys: str, default: Any = None) -> Any:
    for key in keys:
        if not isinstance(mapping, Mapping) or key not in mapping:
            return default
        mapping = mapping[key]
    return mapping


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, dict | list):
        return "`" + json.dumps(value, sort_keys=True) + "`"
    return str(value)


def _escape(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _table(rows: Sequence[tuple[str, Any]]) -> list[str]:
    lines = ["| key | value |", "|---|---|"]
    lines += [f"| {k} | {_escape(_fmt(v))} |" for k, v in rows]
    return lines


def _uses_ycb(info: Mapping[str, Any]) -> bool:
    scenario = _get(info, "parameters", "scenario", default={}) or {}
    texts = [str(_get(scenario, r, "licence", default="")) for r in ("object", "support")]
    texts += [str(_get(scenario, r, "source", default="")) for r in ("object", "support")]
    return any("YCB" in t for t in texts)


def _default_licence(info: Mapping[str, Any]) -> dict[str, str]:
    """Hugging Face licence fields from the meshes' sources (our choice, documented)."""
    if info.get("licence"):
        return {"license": str(info["licence"])}
    if _uses_ycb(info):
        return {
            "license": "other",
            "license_name": "ycb-research-and-education",
            "license_link": "https://www.ycbbenchmarks.com/",
        }
    scenario = _get(info, "parameters", "scenario", default={}) or {}
    sources = [str(_get(scenario, r, "source", default="")) for r in ("object", "support")]
    if sources and all(s.startswith("builtin:") for s in sources):
        return {"license": "mit"}  # meshes generated by placeit (MIT), poses derived
    return {"license": "unknown"}  # the user's own meshes: their licence decides


def _size_category(rows: int) -> str:
    for limit, label in ((1_000, "n<1K"), (10_000, "1K<n<10K"), (100_000, "10K<n<100K")):
        if rows < limit:
            return label
    return "100K<n<1M" if rows < 1_000_000 else "1M<n<10M"


def front_matter(info: Mapping[str, Any]) -> dict[str, Any]:
    """The Hugging Face dataset-card metadata (YAML front matter) of ``info``.

    One config per Parquet file (named after it; ``placements`` is the default), each
    a single ``train`` split, so ``datasets.load_dataset(folder)`` loads the
    placements and ``load_dataset(folder, "evaluations")`` every evaluation.

    Licence (our choice): YCB meshes → ``other`` (YCB's research-and-education terms,
    attribution required); only placeit's procedural meshes → ``mit``; a user's own
    mesh → ``unknown`` (give ``licence`` to :func:`write_card`).
    """
    files = _get(info, "dataset", "files", default=[]) or []
    configs = []
    for f in files:
        name = str(f["name"])
        config: dict[str, Any] = {
            "config_name": name.removesuffix(".parquet"),
            "data_files": [{"split": "train", "path": f["path"]}],
        }
        if name == PLACEMENTS_FILE:
            config["default"] = True
        configs.append(config)
    if configs and not any(c.get("default") for c in configs):
        configs[0]["default"] = True
    scenario = str(_get(info, "parameters", "scenario", "name", default="placeit"))
    largest = max((int(f.get("rows", 0)) for f in files), default=0)
    tags = [*_TAGS, "placeit"]
    if info.get("meshes"):
        tags.append("meshes-included")
    return {
        **_default_licence(info),
        "pretty_name": f"Placeit placements: {scenario}",
        "tags": tags,
        "task_categories": ["robotics"],
        "size_categories": [_size_category(largest)],
        "configs": configs,
    }


def _column_table(columns: Sequence[Mapping[str, Any]]) -> list[str]:
    lines = ["| column | type | description |", "|---|---|---|"]
    for c in columns:
        nullable = "" if c.get("nullable", True) else ", not null"
        lines.append(
            f"| `{c['name']}` | {_escape(str(c['type']))}{nullable} | {_escape(str(c['doc']))} |"
        )
    return lines


def _mesh_section(info: Mapping[str, Any]) -> list[str]:
    scenario = _get(info, "parameters", "scenario", default={}) or {}
    meshes = info.get("meshes") or {}
    lines = [
        "| role | source | sha256 | scale | licence |",
        "|---|---|---|---|---|",
    ]
    for role in ("object", "support"):
        body = scenario.get(role) or {}
        licence = body.get("licence") or "as provided by the submitter (not recorded)"
        lines.append(
            f"| {role} | {_escape(str(body.get('source', '?')))} | `{body.get('sha256', '?')}` "
            f"| {_fmt(body.get('scale', '?'))} | {_escape(licence)} |"
        )
    lines.append("")
    if meshes:
        lines += [
            "The meshes travel with the data. Paths are relative to this folder; each file "
            "is in its own frame **before** `scale` (multiply vertices by `scale` to get "
            "metres). The collision parts are the convex pieces PyBullet simulated (an "
            "object's have at most 64 vertices each); the visual mesh is the full surface.",
            "",
            "| role | visual mesh | collision parts | scale | mass (kg) |",
            "|---|---|---|---|---|",
        ]
        for role in ("object", "support"):
            m = meshes.get(role) or {}
            parts = m.get("collision") or []
            first = f"`{parts[0]['path']}`" + (f" … ({len(parts)} files)" if len(parts) > 1 else "")
            lines.append(
                f"| {role} | `{_get(m, 'visual', 'path', default='?')}` | "
                f"{first if parts else '(the visual mesh)'} | {_fmt(m.get('scale', '?'))} | "
                f"{_fmt(m.get('mass_kg', '—'))} |"
            )
        lines.append("")
    return lines


def _usage(info: Mapping[str, Any]) -> list[str]:
    bundle = bool(info.get("meshes"))
    lines = [
        "## Loading",
        "",
        "```python",
        "import datasets",
        'placements = datasets.load_dataset("path/to/this/folder")["train"]',
        'evaluations = datasets.load_dataset("path/to/this/folder", "evaluations")["train"]',
        "",
        "import pyarrow.parquet as pq  # or pandas.read_parquet, duckdb",
    ]
    first = (_get(info, "dataset", "files", default=[]) or [{"path": PLACEMENTS_FILE}])[0]
    lines += [f'table = pq.read_table("{first["path"]}")', "```", ""]
    if bundle:
        scenario_file = info.get("scenario_file", "scenario.yaml")
        lines += [
            "Re-simulate a placement with placeit, from this folder alone:",
            "",
            "```python",
            "from placeit.engine.evaluator import Evaluator",
            "from placeit.engine.scenarios import load_scenario",
            "",
            f'spec = load_scenario("{scenario_file}")  # mesh paths are relative to it',
            "row = placements[0]",
            "with Evaluator.from_spec(spec) as ev:",
            "    result = ev.evaluate_poses(",
            '        [[row["pos_x"], row["pos_y"], row["pos_z"]]],',
            '        [[row["quat_x"], row["quat_y"], row["quat_z"], row["quat_w"]]],',
            "    )",
            "print(result.status_names())  # ['success']: it stays where it was placed",
            "```",
            "",
        ]
    return lines


def render_card(info: Mapping[str, Any]) -> str:
    """The dataset card (Markdown with Hugging Face YAML front matter).

    Args:
        info: the folder's ``meta/info.json`` content (:func:`build_info`).

    Returns:
        The README text.
    """
    dataset = info.get("dataset", {}) or {}
    params = info.get("parameters", {}) or {}
    scenario = params.get("scenario", {}) or {}
    conventions = _get(info, "schema", "conventions", default={}) or {}
    summary = dataset.get("summary") or _get(dataset, "meta", "summary", default={}) or {}
    name = scenario.get("name", "?")
    method = params.get("method", "?")
    title = f"`{dataset['id']}`" if dataset.get("id") else f"**{name}**"
    meta_yaml = yaml.safe_dump(front_matter(info), sort_keys=False, allow_unicode=True)
    lines: list[str] = [
        "---",
        meta_yaml.rstrip("\n"),
        "---",
        "",
        f"# Placeit dataset {title}",
        "",
        f"Diverse, physically validated placements of the object on the support of "
        f"scenario **{name}**, found by quality-diversity search (**{method}**, "
        f"{params.get('budget', '?')} evaluations, seed {params.get('seed', '?')}) in "
        + (
            "PyBullet (the domain-randomisation stability test was not run: `robust` is null)."
            if params.get("dr_applied") is False
            else "PyBullet and labelled by a domain-randomisation stability test."
        ),
        "",
        "## Files",
        "",
        "| file | rows | bytes | sha256 |",
        "|---|---|---|---|",
    ]
    for f in dataset.get("files", []):
        lines.append(f"| `{f['path']}` | {f['rows']} | {f['bytes']} | `{f['sha256']}` |")
    lines.append("")
    for f in dataset.get("files", []):
        role = _FILE_ROLES.get(f["name"])
        if role:
            lines.append(f"- `{f['path']}`: {role}.")
    lines.append(
        "- `meta/info.json`: the schema (every column with its type and description), all "
        "parameters and, for a catalogued dataset, the catalogue rows; the parameters are "
        "also in each Parquet file's schema metadata under the key `placeit`."
    )
    if info.get("scenario_file"):
        lines.append(
            f"- `{info['scenario_file']}`: the scenario, with mesh paths relative to it "
            "(`placeit run` / `placeit sample` accept it as it is)."
        )
    if info.get("report_file"):
        lines.append(
            f"- `{info['report_file']}`: the dataset's report (coverage, contact heatmap, "
            "perturbation histogram, pose modes, renders), one self-contained page; the "
            "numbers behind it are in `report.json` beside it."
        )
    lines += [
        "",
        *_usage(info),
        "## Conventions",
        "",
        "- Units: SI — metres, kilograms, seconds, radians; variances in m² + rad².",
        "- Quaternions: `quat_x, quat_y, quat_z, quat_w` (scipy / PyBullet order), "
        "normalised, `w ≥ 0`.",
        "- A pose `(pos_*, quat_*)` is the transform of the **object mesh frame** in the "
        "**support mesh frame** (both after scale): put the object mesh at that transform "
        "next to the support mesh at identity to reproduce the placement in any engine.",
    ]
    lines += [f"- {k}: {v}" for k, v in sorted(conventions.items())]
    lines += [
        "",
        "## Parameters",
        "",
        *_table(
            [
                ("scenario", name),
                ("method", method),
                ("budget (evaluations)", params.get("budget")),
                ("seed", params.get("seed")),
                ("schema version", params.get("schema_version")),
                ("measure resolution", scenario.get("measure_resolution")),
                ("measure box (m)", params.get("measure_box")),
                ("object mass (kg)", _get(scenario, "object", "mass_kg")),
                ("object friction", _get(scenario, "object", "friction")),
                ("support friction", _get(scenario, "support", "friction")),
                ("support pose", _get(scenario, "support", "pose")),
                ("DR applied", params.get("dr_applied")),
            ]
        ),
        "",
        "Search parameters:",
        "",
        *_table(sorted((params.get("search") or {}).items())),
        "",
        "Simulation parameters:",
        "",
        *_table(sorted((params.get("sim") or {}).items())),
        "",
        "Domain-randomisation parameters:",
        "",
        *_table(sorted((params.get("dr") or {}).items())),
        "",
    ]
    if summary:
        keys = ("evaluations", "statuses", "success_rate", "coverage", "resting_poses",
                "filled_cells", "placements", "robust")  # fmt: skip
        lines += ["Outcome:", "", *_table([(k, summary[k]) for k in keys if k in summary]), ""]
        resting = params.get("resting_poses")
        if "resting_poses" in summary and isinstance(resting, Mapping):
            lines += [
                f'`resting_poses` answers "in how many different ways does the object rest": '
                f"{_escape(str(resting.get('definition', '')))}. `coverage` (the paper's "
                "measure) counts cells of the 6-D measurement archive, position and yaw "
                "included.",
                "",
            ]
    lines += ["## Meshes: sources and licences", "", *_mesh_section(info)]
    if _uses_ycb(info):
        lines += ["### Attribution", "", YCB_ATTRIBUTION, ""]
    lines += ["## Columns", ""]
    for f in dataset.get("files", []):
        columns = _get(info, "schema", f["name"], default=None)
        if columns:
            lines += [f"### `{f['name']}`", "", *_column_table(columns), ""]
    versions = params.get("versions") or {}
    if versions:
        lines += ["## Software", "", *_table(sorted(versions.items())), ""]
    if info.get("notes"):
        lines += ["## Notes", "", *[f"- {n}" for n in info["notes"]], ""]
    lines += [
        "## Citation",
        "",
        "Generated with Placeit (quality-diversity search for robot object placement). "
        "When you use this dataset, cite the Placeit paper:",
        "",
        f"> {PLACEIT_CITATION}",
        "",
        "and, when YCB meshes are listed above, the YCB Object and Model Set (Calli et "
        "al., ICAR 2015; the reference is under Attribution).",
        "",
    ]
    return "\n".join(lines)


def write_card(dataset_dir: Path, **facts: Unpack[CardFacts]) -> CardFiles:
    """Write ``README.md`` and ``meta/info.json`` into a dataset folder or bundle.

    Works from the folder's own Parquet files and their ``placeit`` metadata; every
    fact beyond the folder is optional (:class:`CardFacts`). Call it on the staging
    folder before it is swapped in or published, so the card appears with the data
    (a job's dataset gets its card from :func:`placeit.datasets.publish.write_job_dataset`).
    Existing card files are replaced.

    Returns:
        The two files.

    Raises:
        FileNotFoundError: the folder holds no Parquet file.
        TypeError: a fact that :class:`CardFacts` does not have.
        OSError: a file could not be written.
    """
    folder = Path(dataset_dir)
    info = build_info(folder, **facts)
    info_path = folder / INFO_FILE
    text = json.dumps(info, indent=2, sort_keys=True, default=str) + "\n"
    write_atomic(info_path, (text.encode("utf-8"),))
    readme = folder / CARD_FILE
    write_atomic(readme, (render_card(info).encode("utf-8"),))
    return CardFiles(readme=readme, info=info_path)
