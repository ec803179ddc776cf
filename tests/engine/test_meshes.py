"""Mesh loading and validation: clear errors, no file-system access, analytic inertia."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from placeit.engine.meshes import (
    MeshError,
    convex_decomposition,
    load_mesh_bytes,
    mass_properties,
    sha256_bytes,
    validate_mesh,
)

CUBE_OBJ = b"""v 0 0 0
v 0.05 0 0
v 0.05 0.05 0
v 0 0.05 0
v 0 0 0.05
v 0.05 0 0.05
v 0.05 0.05 0.05
v 0 0.05 0.05
f 1 3 2
f 1 4 3
f 5 6 7
f 5 7 8
f 1 2 6
f 1 6 5
f 2 3 7
f 2 7 6
f 3 4 8
f 3 8 7
f 4 1 5
f 4 5 8
"""


def _report(data: bytes, kind: str = "obj", scale: float = 1.0):
    mesh = load_mesh_bytes(data, kind)
    return validate_mesh(mesh, sha256_bytes(data), scale=scale)


def test_a_closed_cube_validates() -> None:
    report = _report(CUBE_OBJ)
    assert report.watertight
    assert report.volume == pytest.approx(0.05**3, rel=1e-9)
    assert report.faces == 12
    np.testing.assert_allclose(report.extents, [0.05] * 3)


@pytest.mark.parametrize(
    ("data", "kind", "match"),
    [
        (b"\x00\xff garbage \x13" * 20, "stl", "could not parse|no triangles"),
        (b"", "obj", "empty"),
        (b"v 0 0 0\nv 1 0 0\n", "obj", "no triangles|could not parse"),
        (CUBE_OBJ, "exe", "unsupported mesh type"),
    ],
)
def test_unparsable_input_is_a_mesh_error(data: bytes, kind: str, match: str) -> None:
    with pytest.raises(MeshError, match=match):
        _report(data, kind)


def test_nan_vertices_are_rejected() -> None:
    data = CUBE_OBJ.replace(b"v 0.05 0.05 0.05", b"v nan 0.05 0.05")
    with pytest.raises(MeshError, match=r"non-finite|no triangles|could not parse"):
        _report(data)


def test_flat_mesh_is_rejected() -> None:
    flat = b"v 0 0 0\nv 0.1 0 0\nv 0.1 0.1 0\nv 0 0.1 0\nf 1 2 3\nf 1 3 4\n"
    with pytest.raises(MeshError, match=r"degenerate|flat"):
        _report(flat)


def test_mesh_in_millimetres_gets_a_hint() -> None:
    with pytest.raises(MeshError, match="millimetres"):
        _report(CUBE_OBJ, scale=1000.0)


def test_mtllib_is_never_read_from_disk(tmp_path: Path) -> None:
    secret = tmp_path / "secret.mtl"
    secret.write_text("newmtl leaked\nKd 1 0 0\n")
    data = f"mtllib {secret}\nmtllib ../../etc/passwd\nusemtl leaked\n".encode() + CUBE_OBJ
    mesh = load_mesh_bytes(data, "obj")
    assert len(mesh.faces) == 12  # parsed from the bytes alone, no material resolved


def test_open_mesh_is_reported_not_watertight() -> None:
    open_box = b"\n".join(CUBE_OBJ.splitlines()[:-2]) + b"\n"
    report = _report(open_box)
    assert not report.watertight
    assert report.volume is None
    assert any("watertight" in w for w in report.warnings)


def test_box_inertia_matches_the_analytic_value() -> None:
    a, b, c, m = 0.1, 0.2, 0.3, 2.0
    props = mass_properties(trimesh.creation.box((a, b, c)), m)
    expected = sorted(
        [m * (b * b + c * c) / 12, m * (a * a + c * c) / 12, m * (a * a + b * b) / 12]
    )
    np.testing.assert_allclose(sorted(props.principal_inertia), expected, rtol=1e-9)
    np.testing.assert_allclose(props.com, 0.0, atol=1e-12)


def test_inertia_is_invariant_to_rotating_the_input() -> None:
    box = trimesh.creation.box((0.1, 0.2, 0.3))
    turned = box.copy()
    matrix = np.eye(4)
    matrix[:3, :3] = Rotation.random(random_state=0).as_matrix()
    turned.apply_transform(matrix)
    a = mass_properties(box, 1.0).principal_inertia
    b = mass_properties(turned, 1.0).principal_inertia
    np.testing.assert_allclose(sorted(a), sorted(b), rtol=1e-9)


def test_convex_decomposition_is_cached_by_hash(tmp_path: Path) -> None:
    # An L-shaped solid needs at least two hulls.
    l_shape = trimesh.boolean.union(
        [
            trimesh.creation.box((0.1, 0.03, 0.03)),
            _shifted_box((0.03, 0.1, 0.03), (0.035, 0.035, 0)),
        ],
        engine="manifold",
    )
    hulls = convex_decomposition(l_shape, "abc123", tmp_path)
    assert len(hulls) >= 2
    assert all(h.is_convex for h in hulls)
    cached = list(tmp_path.glob("abc123-*.npz"))
    assert len(cached) == 1
    assert [p.name for p in tmp_path.iterdir()] == [cached[0].name]  # no temporary file left
    again = convex_decomposition(l_shape, "abc123", tmp_path)
    assert [len(h.vertices) for h in again] == [len(h.vertices) for h in hulls]


def test_an_unwritable_decomposition_cache_is_skipped_with_a_warning(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """A cache is an optimisation: a file where its folder should be costs a warning only."""
    in_the_way = tmp_path / "cache"
    in_the_way.write_text("not a folder")
    box = trimesh.creation.box((0.05, 0.05, 0.05))
    with caplog.at_level("WARNING", logger="placeit.engine.meshes"):
        hulls = convex_decomposition(box, "def456", in_the_way / "sub")
    assert len(hulls) >= 1 and all(h.is_convex for h in hulls)
    assert "convex decomposition not cached" in caplog.text
    assert [p.name for p in tmp_path.iterdir()] == ["cache"]


def _shifted_box(extents: tuple[float, float, float], offset: tuple[float, float, float]):
    box = trimesh.creation.box(extents)
    box.apply_translation(offset)
    return box
