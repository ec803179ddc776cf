"""Mesh repair and the convex decomposition's time limit.

- :func:`repair_mesh` closes a holed cube given as a triangle soup with a flipped
  triangle (the issue's 10-triangle mesh) into the watertight 10 cm cube of 1 litre,
  and says what it changed; a closed mesh is left alone; an inside-out one is turned;
- ``repair: true`` on a scenario's mesh loads the repaired mesh under its own identity,
  and the non-watertight warning suggests the repair;
- CoACD past its time limit is stopped with an error that says what to do, and
  nothing is cached.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from placeit.engine.library import (
    Unscaled,
    body_geometry,
    default_decomposition_timeout_s,
    load_unscaled,
)
from placeit.engine.meshes import (
    DecompositionTimeoutError,
    convex_decomposition,
    sha256_bytes,
    validate_mesh,
)
from placeit.engine.repair import repair_mesh
from placeit.schemas.scenario import MeshRef

SIDE_M = 0.1


def holed_cube_soup() -> trimesh.Trimesh:
    """A 10 cm cube without its top (10 triangles), unshared vertices, one triangle flipped."""
    box = trimesh.creation.box(extents=(SIDE_M, SIDE_M, SIDE_M))
    faces = np.asarray(box.faces)[np.asarray(box.face_normals)[:, 2] < 0.5].copy()
    faces[3] = faces[3][::-1]
    vertices = np.asarray(box.vertices)[faces].reshape(-1, 3)
    return trimesh.Trimesh(vertices, np.arange(faces.size).reshape(-1, 3), process=False)


def _l_shape() -> trimesh.Trimesh:
    a = trimesh.creation.box(extents=(0.06, 0.02, 0.02))
    b = trimesh.creation.box(extents=(0.02, 0.06, 0.02))
    b.apply_translation((0.02, 0.02, 0.0))
    return trimesh.boolean.union([a, b], engine="manifold")


def test_a_holed_cube_is_repaired_watertight() -> None:
    soup = holed_cube_soup()
    assert len(soup.faces) == 10 and not soup.is_watertight
    result = repair_mesh(soup)
    mesh, report = result.mesh, result.report
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume == pytest.approx(SIDE_M**3, rel=1e-9)  # positive: normals outwards
    assert np.allclose(mesh.bounds, [[-SIDE_M / 2] * 3, [SIDE_M / 2] * 3])  # shape kept
    assert (report.watertight_before, report.watertight_after) == (False, True)
    assert report.manifold_after
    assert (report.vertices_before, report.vertices_after) == (30, 9)  # 8 corners + 1 fan
    assert report.vertices_merged == 22
    assert (report.holes_filled, report.faces_added) == (1, 4)
    assert (report.faces_before, report.faces_after) == (10, 14)
    assert report.faces_flipped == 1
    assert report.volume_before is None
    assert report.volume_after == pytest.approx(SIDE_M**3, rel=1e-9)
    assert validate_mesh(mesh, "x").warnings == ()
    assert "watertight False -> True" in report.summary()


def test_a_large_hole_is_closed_near_the_true_volume() -> None:
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    cap = np.asarray(sphere.triangles_center)[:, 2] > 0.045
    holed = trimesh.Trimesh(sphere.vertices, np.asarray(sphere.faces)[~cap])
    assert not holed.is_watertight
    result = repair_mesh(holed)
    assert result.mesh.is_watertight
    assert result.report.holes_filled == 1
    assert result.report.faces_added > 0
    # the cap cut off near z = 0.045 m holds ~1 % of the volume: the fan misses only it
    assert result.mesh.volume == pytest.approx(sphere.volume, rel=0.03)
    assert result.mesh.volume < sphere.volume


def test_a_closed_mesh_is_left_alone_and_an_inside_out_one_turned() -> None:
    box = trimesh.creation.box(extents=(SIDE_M, SIDE_M, SIDE_M))
    same = repair_mesh(box)
    assert not same.report.changed
    assert np.array_equal(same.mesh.faces, box.faces)
    assert same.report.summary() == "nothing to repair (watertight)"
    inside_out = box.copy()
    inside_out.invert()
    assert inside_out.volume < 0
    turned = repair_mesh(inside_out)
    assert turned.report.faces_flipped == len(box.faces)
    assert turned.mesh.volume == pytest.approx(SIDE_M**3)


def test_repair_true_on_a_scenario_mesh_loads_the_repaired_mesh(tmp_path: Path) -> None:
    path = tmp_path / "open_cube.stl"
    path.write_bytes(holed_cube_soup().export(file_type="stl"))
    plain = load_unscaled(MeshRef(mesh=str(path)))
    assert not plain.mesh.is_watertight
    (warning,) = validate_mesh(plain.mesh, plain.sha256).warnings
    assert "not watertight" in warning
    assert "placeit mesh repair" in warning and "repair: true" in warning
    fixed = load_unscaled(MeshRef(mesh=str(path), repair=True))
    assert fixed.mesh.is_watertight
    assert (
        fixed.sha256 != plain.sha256
        and fixed.sha256 == load_unscaled(MeshRef(mesh=str(path), repair=True)).sha256
    )
    assert fixed.repair is not None and fixed.repair.faces_added > 0
    assert fixed.source.endswith("(repaired)")
    assert validate_mesh(fixed.mesh, fixed.sha256).warnings == ()
    assert MeshRef(mesh="a.obj").model_dump() == {  # old scenarios keep their dump
        "mesh": "a.obj",
        "builtin": None,
        "mesh_id": None,
        "hulls": None,
    }


def test_a_decomposition_over_its_time_limit_gives_a_clear_error(tmp_path: Path) -> None:
    mesh = _l_shape()
    with pytest.raises(DecompositionTimeoutError) as caught:
        convex_decomposition(mesh, "l-shape", tmp_path, timeout_s=0.05)
    message = str(caught.value)
    assert "did not finish in 0.05 s" in message
    assert "placeit mesh repair" in message and "PLACEIT_DECOMPOSITION_TIMEOUT_S" in message
    assert list(tmp_path.iterdir()) == []  # nothing cached
    unscaled = Unscaled(
        name="l",
        sha256=sha256_bytes(b"l-shape"),
        mesh=mesh,
        hulls=None,
        source="file:/meshes/l.obj",
        licence="",
        mass=None,
        friction=None,
    )
    with pytest.raises(DecompositionTimeoutError, match=r"the object mesh l \(file:/meshes/l"):
        body_geometry(
            unscaled,
            1.0,
            need_hulls=True,
            cache_dir=tmp_path,
            role="object",
            decomposition_timeout_s=0.05,
        )
    # within a real limit the same decomposition finishes (in the child process)
    hulls = convex_decomposition(mesh, "l-shape", tmp_path, timeout_s=120.0)
    assert len(hulls) >= 2
    assert all(h.is_convex for h in hulls)
    assert len(list(tmp_path.glob("l-shape-coacd-*.npz"))) == 1


def test_a_time_limit_must_be_positive(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(ValueError, match="must be positive"):
        convex_decomposition(_l_shape(), "l-shape", tmp_path, timeout_s=0.0)
    monkeypatch.delenv("PLACEIT_DECOMPOSITION_TIMEOUT_S", raising=False)
    assert default_decomposition_timeout_s() == 600.0
    monkeypatch.setenv("PLACEIT_DECOMPOSITION_TIMEOUT_S", "30")
    assert default_decomposition_timeout_s() == 30.0
    monkeypatch.setenv("PLACEIT_DECOMPOSITION_TIMEOUT_S", "soon")
    with pytest.raises(ValueError, match="PLACEIT_DECOMPOSITION_TIMEOUT_S"):
        default_decomposition_timeout_s()
