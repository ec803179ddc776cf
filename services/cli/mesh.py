"""Meshes as users have them: ``placeit mesh repair FILE [--out OUT]``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from placeit.cli.app import app
from placeit.cli.output import fail, print_json, stdout
from placeit.engine.meshes import MESH_FILE_TYPES, MeshError

mesh_app = typer.Typer(
    help="Repair mesh files (holes, winding, duplicate vertices).", no_args_is_help=True
)
app.add_typer(mesh_app, name="mesh")


def default_repaired_path(path: Path) -> Path:
    """``mug.obj`` → ``mug.repaired.obj`` beside it."""
    return path.with_name(f"{path.stem}.repaired{path.suffix}")


@mesh_app.command("repair")
def mesh_repair(
    file: Annotated[
        Path,
        typer.Argument(metavar="FILE", help="The mesh file (obj, stl, ply, off, glb, gltf)."),
    ],
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            "-o",
            help="Where to write the repaired mesh (its suffix picks the format); default: "
            "FILE's name with .repaired before the suffix.",
        ),
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the report as JSON.")] = False,
) -> None:
    """Fill holes, fix winding and normals, merge vertices; report what changed.

    The repaired mesh keeps the file's frame and units. Use it in a scenario, or set
    `repair: true` on the scenario's mesh to have it repaired on load.

    Example: placeit mesh repair scan.obj --out scan_fixed.obj
    """
    from placeit.engine.atomic_files import write_atomic
    from placeit.engine.meshes import load_mesh_file
    from placeit.engine.repair import repair_mesh

    target = out if out is not None else default_repaired_path(file)
    file_type = target.suffix.lower().lstrip(".")
    if file_type not in MESH_FILE_TYPES:
        raise fail(
            f"cannot write {target}: its suffix must be one of "
            f"{', '.join('.' + t for t in MESH_FILE_TYPES)}"
        )
    if target.resolve() == file.resolve():
        raise fail(f"--out {target} is the input file: give another path")
    try:
        mesh, _ = load_mesh_file(file)
        result = repair_mesh(mesh)
    except MeshError as exc:
        raise fail(f"{file}: {exc}") from exc
    data = result.mesh.export(file_type=file_type)
    write_atomic(target, (data if isinstance(data, bytes) else data.encode(),))
    report = result.report
    if as_json:
        print_json({"file": str(file), "out": str(target), **report.to_dict()})
        return
    volume = (
        "none (open)" if report.volume_before is None else f"{report.volume_before:.6g}",
        "none (open)" if report.volume_after is None else f"{report.volume_after:.6g}",
    )
    stdout.print(f"repaired {file} -> {target}", soft_wrap=True, highlight=False)
    stdout.print(
        f"  faces: {report.faces_before} -> {report.faces_after} (added {report.faces_added} "
        f"in {report.holes_filled} holes, removed {report.faces_removed} degenerate or "
        f"duplicate, flipped {report.faces_flipped})\n"
        f"  vertices: {report.vertices_before} -> {report.vertices_after} (merged "
        f"{report.vertices_merged})\n"
        f"  watertight: {report.watertight_before} -> {report.watertight_after}\n"
        f"  volume (file units³): {volume[0]} -> {volume[1]}",
        highlight=False,
    )
    if not report.watertight_after:
        raise fail(
            f"{target} is still not watertight (holes that are not simple loops, or "
            "edges shared by more than two triangles): fix it in a mesh editor, or give "
            "its convex parts as hulls"
        )
