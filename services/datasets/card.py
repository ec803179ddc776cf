"""The README.md dataset card of an exported bundle.

Rendered from the bundle's ``meta/info.json`` (see
:func:`placeit.datasets.catalogue.export_dataset`) so the card and the machine-readable
metadata never disagree. It states the conventions a user needs to reuse the poses in
another engine (frames, units, quaternion order), the parameters that produced the
data, where the meshes came from (with their sha256) and under which licence.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

YCB_ATTRIBUTION = (
    "Object meshes from the YCB Object and Model Set: B. Calli, A. Walsman, A. Singh, "
    'S. Srinivasa, P. Abbeel, A. M. Dollar, "The YCB Object and Model Set: Towards '
    'Common Benchmarks for Manipulation Research", ICAR 2015 '
    "(https://www.ycbbenchmarks.com/). The YCB set is distributed for research and "
    "education; credit it wherever these meshes or data derived from them are used."
)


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
    return text.replace("|", "\\|")


def _table(rows: list[tuple[str, Any]]) -> list[str]:
    lines = ["| key | value |", "|---|---|"]
    lines += [f"| {k} | {_escape(_fmt(v))} |" for k, v in rows]
    return lines


def _mesh_rows(scenario: Mapping[str, Any]) -> list[str]:
    lines = ["| role | source | sha256 | scale | licence |", "|---|---|---|---|---|"]
    for role in ("object", "support"):
        body = scenario.get(role) or {}
        licence = body.get("licence") or "as provided by the submitter (not recorded)"
        lines.append(
            f"| {role} | {body.get('source', '?')} | `{body.get('sha256', '?')}` | "
            f"{_fmt(body.get('scale', '?'))} | {licence} |"
        )
    return lines


def render_card(info: Mapping[str, Any]) -> str:
    """The dataset card (Markdown) of a bundle.

    Args:
        info: The bundle's ``meta/info.json`` content.

    Returns:
        The README text.
    """
    dataset = info.get("dataset", {})
    params = info.get("parameters", {}) or {}
    scenario = params.get("scenario", {}) or {}
    conventions = _get(info, "schema", "conventions", default={}) or {}
    summary = _get(dataset, "meta", "summary", default={}) or {}
    name = scenario.get("name", "?")
    method = params.get("method", "?")
    lines: list[str] = [
        f"# Placeit dataset `{dataset.get('id', '?')}`",
        "",
        f"Diverse, physically validated placements of the object on the support of "
        f"scenario **{name}**, found by quality-diversity search (**{method}**, "
        f"{params.get('budget', '?')} evaluations, seed {params.get('seed', '?')}) in "
        "PyBullet and labelled by a domain-randomisation stability test.",
        "",
        "## Files",
        "",
        "| file | rows | bytes | sha256 |",
        "|---|---|---|---|",
    ]
    for f in dataset.get("files", []):
        lines.append(f"| `{f['path']}` | {f['rows']} | {f['bytes']} | `{f['sha256']}` |")
    lines += [
        "",
        "- `placements.parquet`: one row per elite of the search (the placements), with "
        "the final pose, the dropped pose, fitness, variance, measures, archive cell and "
        "the DR statistics (`robust` is null when DR did not run).",
        "- `evaluations.parquet`: every evaluation with its `status` (`success`, "
        "`unstable`, `no_contact`, `fell`, `overlap`, `error`); negative examples are kept "
        "on purpose.",
        "- `meta/info.json`: the catalogue rows, the schema (every column with its type "
        "and doc) and all parameters; the same parameters are in each Parquet file's "
        "schema metadata under the key `placeit`.",
        "",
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
                ("object mass (kg)", _get(scenario, "object", "mass_kg")),
                ("object friction", _get(scenario, "object", "friction")),
                ("support friction", _get(scenario, "support", "friction")),
                ("support pose", _get(scenario, "support", "pose")),
                ("coverage", params.get("coverage")),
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
        lines += [
            "Outcome:",
            "",
            *_table(
                [
                    (k, summary[k])
                    for k in ("evaluations", "statuses", "success_rate", "coverage",
                              "filled_cells", "placements", "robust")
                    if k in summary
                ]
            ),
            "",
        ]  # fmt: skip
    lines += ["## Meshes: sources and licences", "", *_mesh_rows(scenario), ""]
    licences = " ".join(
        str(_get(scenario, role, "licence", default="")) for role in ("object", "support")
    )
    if "YCB" in licences:
        lines += ["### Attribution", "", YCB_ATTRIBUTION, ""]
    versions = params.get("versions") or {}
    if versions:
        lines += ["## Software", "", *_table(sorted(versions.items())), ""]
    lines += [
        "## Citation",
        "",
        "Generated with Placeit (quality-diversity search for robot object placement). "
        "Cite the YCB set when YCB meshes are listed above.",
        "",
    ]
    return "\n".join(lines)
