"""Self-contained dataset bundles: the data, its card, and the meshes the poses are on.

:func:`export_bundle` turns a dataset folder (``placeit sample``/``run`` output, a
worker's published folder, or another bundle) into a folder that stands alone::

    bundle/
      README.md                    card with Hugging Face front matter (placeit.datasets.card)
      meta/info.json               schema, parameters, mesh manifest, catalogue rows
      data/placements.parquet      byte copies of the dataset files (sha256 checked)
      data/evaluations.parquet
      scenario.yaml                the scenario, mesh paths relative to this file
      meshes/object/<name>.<ext>   the object's surface (the original file's bytes, or
                                   an OBJ for a procedural built-in), before scale
      meshes/object/collision/part_NN.obj   its convex parts as simulated, before scale
      meshes/support/...           the same for the support
      meshes/ATTRIBUTION-YCB.md    when a YCB mesh is used
      report/report.html           the dataset's report (and report.json, figures/, the
                                   heatmap files) when the dataset has one

``placeit.engine.scenarios.load_scenario("bundle/scenario.yaml")`` gives a scenario that
simulates exactly what the dataset's job simulated: the collision parts are the convex
pieces Bullet was given (placeit's vertex simplification leaves them unchanged), and
the mass, friction, support pose and simulation parameters are written out in full.

The scenario comes from the dataset's metadata: ``scenario_spec`` (the full
ScenarioSpec) when present, else it is rebuilt from ``scenario`` (exact for built-in
meshes; a file mesh is looked for at its recorded path). Each mesh's sha256 must match
what the dataset recorded; a mesh that cannot be found or has changed is left out with
a warning (or an error with ``require_meshes``), because poses on a different mesh
would be wrong.
"""

from __future__ import annotations

import re
import shutil
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
import yaml

from placeit.datasets.card import INFO_FILE, data_files, placeit_meta, write_card
from placeit.datasets.files import replace_folder, sha256_file
from placeit.engine.library import (
    load_builtin,
    repaired_sha256,
    visual_file,
    ycb_attribution_file,
)
from placeit.engine.meshes import BodyGeometry, MeshError
from placeit.engine.scene import ResolvedScenario, resolve_scenario
from placeit.schemas.layout import REPORT_FOLDER, REPORT_HTML
from placeit.schemas.scenario import MeshRef, ScenarioSpec

__all__ = [
    "SCENARIO_FILE",
    "BundleError",
    "BundleResult",
    "export_bundle",
    "scenario_spec_of",
]

SCENARIO_FILE = "scenario.yaml"
YCB_ATTRIBUTION_FILE = "meshes/ATTRIBUTION-YCB.md"
_ROLES = ("object", "support")


class BundleError(ValueError):
    """A dataset that cannot be bundled as asked; the message says why and what to do."""


@dataclass(frozen=True)
class BundleResult:
    """What :func:`export_bundle` wrote.

    Attributes:
        folder: the bundle folder.
        files: every file in it, relative to ``folder`` (POSIX paths, sorted).
        meshes_included: the meshes and ``scenario.yaml`` are in the bundle.
        warnings: what the user should know (e.g. why the meshes are missing).
    """

    folder: Path
    files: tuple[str, ...]
    meshes_included: bool
    warnings: tuple[str, ...] = field(default_factory=tuple)


# ------------------------------------------------------------------ the scenario


def _ref_from_source(source: str) -> dict[str, str]:
    """A MeshRef dict from a recorded ``source`` (``builtin:mug (YCB …)``, ``file:…``)."""
    if source.startswith("builtin:"):
        return {"builtin": source.removeprefix("builtin:").split(" ", 1)[0]}
    if source.startswith("file:"):
        return {"mesh": source.removeprefix("file:")}
    if source.startswith("mesh_id:"):
        return {"mesh_id": source.removeprefix("mesh_id:")}
    raise BundleError(f"unknown mesh source {source!r} in the dataset's metadata")


def scenario_spec_of(meta: Mapping[str, Any]) -> tuple[ScenarioSpec, tuple[str, ...]]:
    """The scenario a dataset was made with, from its ``placeit`` metadata.

    Args:
        meta: the metadata (:func:`placeit.datasets.files.read_metadata`).

    Returns:
        The spec and warnings about what the metadata did not record.

    Raises:
        BundleError: the metadata describes no usable scenario.
    """
    if meta.get("scenario_spec"):
        try:
            return ScenarioSpec.model_validate(meta["scenario_spec"]), ()
        except ValueError as exc:
            raise BundleError(f"the dataset's scenario_spec does not validate: {exc}") from exc
    scenario = meta.get("scenario")
    if not isinstance(scenario, Mapping) or not all(
        isinstance(scenario.get(r), Mapping) and scenario[r].get("source") for r in _ROLES
    ):
        raise BundleError(
            "the dataset's metadata names no object and support meshes (no scenario_spec, "
            "no scenario.object/support.source)"
        )
    obj, sup = scenario["object"], scenario["support"]
    doc: dict[str, Any] = {
        "name": scenario.get("name", "dataset"),
        "object": {
            "mesh": _ref_from_source(str(obj["source"])),
            "scale": obj.get("scale", 1.0),
            "mass": obj.get("mass_kg"),
            "friction": obj.get("friction"),
        },
        "support": {
            "mesh": _ref_from_source(str(sup["source"])),
            "scale": sup.get("scale", 1.0),
            "friction": sup.get("friction"),
            **({"pose": sup["pose"]} if sup.get("pose") else {}),
        },
        **({"sim": meta["sim"]} if meta.get("sim") else {}),
        **({"dr": meta["dr"]} if meta.get("dr") else {}),
    }
    if scenario.get("measure_resolution"):
        doc["measure_resolution"] = scenario["measure_resolution"]
    try:
        spec = ScenarioSpec.model_validate(doc)
    except ValueError as exc:
        raise BundleError(f"cannot rebuild the scenario from the metadata: {exc}") from exc
    warnings = ()
    if any(not _ref_from_source(str(b["source"])).get("builtin") for b in (obj, sup)):
        warnings = (
            "the dataset records no scenario_spec: a file mesh's given convex parts (hulls) "
            "and release_height are not known, so its parts are the cached convex "
            "decomposition",
        )
    return spec, warnings


# ------------------------------------------------------------------ the meshes


@dataclass(frozen=True)
class _BodyPlan:
    role: str
    body: BodyGeometry
    ref: MeshRef
    scale: float
    source_file: Path | None  # None: a procedural built-in, exported as OBJ


def _safe_name(name: str) -> str:
    cleaned = re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("._")
    return cleaned or "mesh"


def _plan(
    meta: Mapping[str, Any], mesh_dir: Path | None, cache_dir: Path | None
) -> tuple[ResolvedScenario, list[_BodyPlan], list[str]]:
    """Resolve the dataset's scenario and check its meshes against the metadata."""
    spec, notes = scenario_spec_of(meta)
    warnings = list(notes)
    resolved = resolve_scenario(spec, mesh_dir=mesh_dir, cache_dir=cache_dir)
    recorded_all = meta.get("scenario") if isinstance(meta.get("scenario"), Mapping) else {}
    plans = []
    for role in _ROLES:
        body: BodyGeometry = getattr(resolved, role)
        recorded = (recorded_all or {}).get(role) or {}
        want = recorded.get("sha256")
        if want and want != body.sha256:
            raise BundleError(
                f"the {role} mesh {body.source} has changed since the dataset was made "
                f"(sha256 {body.sha256[:12]}…, the dataset recorded {str(want)[:12]}…); its "
                "poses would not match it. Restore the original mesh to export it"
            )
        ref = getattr(spec, role).mesh
        plans.append(
            _BodyPlan(
                role=role,
                body=body,
                ref=ref,
                scale=float(getattr(spec, role).scale),
                source_file=visual_file(ref, mesh_dir=mesh_dir),
            )
        )
    return resolved, plans, warnings


def _write_body(plan: _BodyPlan, root: Path) -> dict[str, Any]:
    """Write one body's visual mesh and convex parts; return its manifest entry."""
    folder = root / "meshes" / plan.role
    (folder / "collision").mkdir(parents=True, exist_ok=True)
    name = _safe_name(plan.body.name)
    if plan.source_file is not None:
        visual = folder / f"{name}{plan.source_file.suffix.lower()}"
        shutil.copyfile(plan.source_file, visual)
        origin = "copy of the source file"
        copied = sha256_file(visual)
        if plan.ref.repair:  # the body is the file's repair (repair: true in scenario.yaml)
            copied = repaired_sha256(copied)
            origin = "copy of the source file (repaired on load: repair: true)"
        if copied != plan.body.sha256:
            raise BundleError(f"{plan.source_file} changed while it was copied; export again")
    else:
        visual = folder / f"{name}.obj"
        load_builtin(str(plan.ref.builtin)).mesh.export(visual, file_type="obj")
        origin = "generated by placeit (procedural built-in), written as OBJ"
    parts = []
    for i, hull in enumerate(plan.body.hulls):
        path = folder / "collision" / f"part_{i:02d}.obj"
        vertices = np.asarray(hull.vertices, dtype=np.float64) / plan.scale
        trimesh.Trimesh(vertices, np.asarray(hull.faces), process=False).export(
            path, file_type="obj"
        )
        parts.append({"path": path.relative_to(root).as_posix(), "sha256": sha256_file(path)})
    return {
        "source": plan.body.source,
        "sha256": plan.body.sha256,
        "scale": plan.scale,
        "licence": plan.body.licence,
        "visual": {
            "path": visual.relative_to(root).as_posix(),
            "sha256": sha256_file(visual),
            "origin": origin,
            "faces": len(plan.body.mesh.faces),
        },
        "collision": parts,
        "frame": f"the {plan.role} mesh file's own frame, before scale (x scale = metres)",
    }


def _bundle_scenario(
    resolved: ResolvedScenario, manifest: Mapping[str, Mapping[str, Any]]
) -> dict[str, Any]:
    """The scenario document with mesh paths relative to the bundle (validated)."""
    spec = resolved.spec

    def mesh_ref(role: str) -> dict[str, Any]:
        entry = manifest[role]
        parts = [p["path"] for p in entry["collision"]]
        repair = {"repair": True} if getattr(spec, role).mesh.repair else {}
        return {"mesh": entry["visual"]["path"], **({"hulls": parts} if parts else {}), **repair}

    rest = spec.model_dump(mode="json", exclude={"name", "description", "object", "support"})
    doc: dict[str, Any] = {"name": spec.name, "description": spec.description}
    doc["object"] = {
        **mesh_ref("object"),
        "scale": spec.object.scale,
        "mass": resolved.mass,
        "friction": resolved.object_friction.model_dump(mode="json"),
    }
    doc["support"] = {
        **mesh_ref("support"),
        "scale": spec.support.scale,
        "friction": resolved.support_friction.model_dump(mode="json"),
        "pose": spec.support.pose.model_dump(mode="json"),
    }
    doc.update(rest)
    ScenarioSpec.model_validate(doc)  # raises if the document is not a valid scenario
    return doc


_SCENARIO_HEADER = """\
# The scenario of this dataset bundle; mesh paths are relative to this file.
# Load it:   from placeit.engine.scenarios import load_scenario
#            spec = load_scenario("scenario.yaml")
# or run it: placeit sample scenario.yaml --n 1000
# Mesh files are in their own frame before `scale`; collision parts are the convex
# pieces the dataset's job simulated.
"""


# ------------------------------------------------------------------ export


def _parquet_meta(files: Mapping[str, Path]) -> dict[str, Any]:
    meta = placeit_meta(files)
    if not meta:
        raise BundleError("no dataset file carries placeit metadata: not a placeit dataset")
    return meta


def export_bundle(
    source: Path,
    dest: Path,
    *,
    overwrite: bool = False,
    files: Mapping[str, Path] | None = None,
    expected_sha256: Mapping[str, str] | None = None,
    dataset_id: str | None = None,
    catalogue: Mapping[str, Any] | None = None,
    mesh_dir: Path | None = None,
    cache_dir: Path | None = None,
    require_meshes: bool = False,
    licence: str | None = None,
) -> BundleResult:
    """Export a dataset folder as a self-contained bundle (layout in the module doc).

    The bundle is written beside ``dest`` and swapped in whole
    (:func:`placeit.datasets.files.replace_folder`): ``dest`` is complete or as it was.

    Args:
        source: the dataset folder (its Parquet files at the top level or in ``data/``).
        dest: the bundle folder: new, empty, or (with ``overwrite``) a dataset to replace.
        overwrite: replace a non-empty ``dest`` that holds a placeit dataset.
        files: the data files to bundle (``{name: path}``; default: every Parquet file
            of ``source``) — a catalogued dataset passes its catalogued files.
        expected_sha256: ``{name: sha256}`` the copies must match (the catalogue's).
        dataset_id: the catalogue id, if any (in the card and info.json).
        catalogue: catalogue rows for info.json (``{"dataset": …, "job": …}``).
        mesh_dir: the server's uploaded-mesh store (for ``mesh_id`` meshes).
        cache_dir: convex-decomposition cache (default: the engine's).
        require_meshes: fail instead of bundling without meshes.
        licence: Hugging Face licence id of the data (default from the meshes).

    Returns:
        What was written, with warnings (e.g. why the meshes are not included).

    Raises:
        FileNotFoundError: ``source`` holds no dataset files.
        OutputFolderError: ``dest`` may not be (re)placed (its message names ``--overwrite``).
        BundleError: a data file does not match ``expected_sha256``, the files carry no
            placeit metadata, or (with ``require_meshes``) the meshes cannot be bundled.
        OSError: a file could not be read or written (``dest`` unchanged).
    """
    source = Path(source)
    chosen = dict(files) if files is not None else data_files(source)
    meta = _parquet_meta(chosen)
    warnings: list[str] = []
    plans: list[_BodyPlan] = []
    resolved: ResolvedScenario | None = None
    try:
        resolved, plans, notes = _plan(meta, mesh_dir, cache_dir)
        warnings += notes
    except (MeshError, BundleError, KeyError, TypeError) as exc:
        if require_meshes:
            raise BundleError(f"cannot bundle the meshes: {exc}") from exc
        warnings.append(f"the bundle carries no meshes: {exc}")
    with replace_folder(dest, overwrite=overwrite) as tmp:
        (tmp / "data").mkdir()
        for name, path in chosen.items():
            target = tmp / "data" / name
            shutil.copyfile(path, target)
            want = (expected_sha256 or {}).get(name)
            if want is not None and (got := sha256_file(target)) != want:
                raise BundleError(
                    f"{name} does not match the catalogue (sha256 {got}, catalogue {want})"
                )
        manifest: dict[str, Any] | None = None
        if resolved is not None:
            manifest = {plan.role: _write_body(plan, tmp) for plan in plans}
            manifest["object"]["mass_kg"] = resolved.mass
            doc = _bundle_scenario(resolved, manifest)
            text = _SCENARIO_HEADER + yaml.safe_dump(doc, sort_keys=False, allow_unicode=True)
            (tmp / SCENARIO_FILE).write_text(text, encoding="utf-8")
            if any("YCB" in (m.get("licence") or "") for m in manifest.values()):
                shutil.copyfile(ycb_attribution_file(), tmp / YCB_ATTRIBUTION_FILE)
                manifest["attribution"] = YCB_ATTRIBUTION_FILE
        report_file: str | None = None
        if (source / REPORT_FOLDER / REPORT_HTML).is_file():
            shutil.copytree(source / REPORT_FOLDER, tmp / REPORT_FOLDER)
            report_file = f"{REPORT_FOLDER}/{REPORT_HTML}"
        write_card(
            tmp,
            report_file=report_file,
            dataset_id=dataset_id,
            catalogue=catalogue,
            meshes=manifest,
            scenario_file=SCENARIO_FILE if manifest is not None else None,
            licence=licence,
            bundle=True,
            notes=warnings,
        )
    folder = Path(dest).absolute()
    listed = sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file())
    if INFO_FILE not in listed:  # pragma: no cover - write_card always writes it
        raise BundleError(f"{folder}: the card was not written")
    return BundleResult(
        folder=folder,
        files=tuple(listed),
        meshes_included=manifest is not None,
        warnings=tuple(warnings),
    )
