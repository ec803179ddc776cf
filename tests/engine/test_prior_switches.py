"""The paper's variants of the two prior-based spaces: ``face_support`` and ``pca_offset``.

Analytic supports whose triangles' shares are known: a box has one sixth of its area
facing up, one sixth facing down and four sixths sideways.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from pydantic import ValidationError
from scipy.spatial.transform import Rotation

from placeit.engine.scenarios import builtin_scenario
from placeit.engine.search_spaces import (
    PCA_OFFSET_SHARE,
    FaceAlignmentSpace,
    PcaAlignmentSpace,
    SpaceGeometry,
    make_search_space,
)
from placeit.schemas.jobs import JobSpec
from placeit.schemas.search import DEFAULT_OMITTED, SearchParams
from placeit.workers.checkpoints import job_identity
from tests.engine.test_search_spaces import _geometry as space_geometry

N = 6000  # genomes; the standard error of a share of 1/6 is 0.005


def _geometry(support: trimesh.Trimesh) -> SpaceGeometry:
    """A 2 × 4 × 8 cm brick over ``support`` (meshes only, no physics)."""
    return space_geometry(trimesh.creation.box((0.02, 0.04, 0.08)), support)


@pytest.fixture(scope="module")
def cube_support() -> SpaceGeometry:
    """A 0.5 m cube support: its six faces have equal areas."""
    return _geometry(trimesh.creation.box((0.5, 0.5, 0.5)))


def _genomes(n: int, d: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1.0, 1.0, size=(n, d))


def _support_normals(space: FaceAlignmentSpace, genomes: np.ndarray) -> np.ndarray:
    """(n, 3) normals of the support triangles the genomes pick."""
    _, support_face, _ = space.faces(genomes)
    return np.asarray(space.geometry.support_mesh.face_normals)[support_face]


def test_upward_samples_only_the_top_of_a_box(cube_support: SpaceGeometry) -> None:
    space = make_search_space("face_alignment", cube_support)
    normals = _support_normals(space, _genomes(N, 5))
    np.testing.assert_allclose(normals[:, 2], 1.0, atol=1e-12)


def test_any_samples_every_face_of_a_box_by_area(cube_support: SpaceGeometry) -> None:
    params = SearchParams(face_support="any")
    space = make_search_space("face_alignment", cube_support, params=params)
    assert isinstance(space, FaceAlignmentSpace) and space.support_faces == "any"
    nz = _support_normals(space, _genomes(N, 5))[:, 2]
    up, down = np.mean(nz > 0.5), np.mean(nz < -0.5)
    side = np.mean(np.abs(nz) < 1e-9)
    assert up == pytest.approx(1 / 6, abs=0.025)
    assert down == pytest.approx(1 / 6, abs=0.025)
    assert side == pytest.approx(4 / 6, abs=0.03)
    # The starts lie against the picked faces: the object triangle's centroid is the
    # support point plus the 2 mm gap along the support normal, also under the box.
    position, quat = space.initial_poses(_genomes(200, 5, seed=1))
    assert np.all(np.isfinite(position)) and np.all(quat[:, 3] >= 0.0)
    below = position[:, 2] < -0.25
    assert below.any()


def test_any_follows_the_areas_of_an_elongated_box() -> None:
    """A 1 × 1 × 0.1 slab: the top holds 1 / (2 + 0.4) of half its area."""
    geo = _geometry(trimesh.creation.box((1.0, 1.0, 0.1)))
    space = FaceAlignmentSpace(geo, support_faces="any")
    nz = _support_normals(space, _genomes(N, 5, seed=2))[:, 2]
    total = 2 * (1.0 + 0.1 + 0.1)
    assert np.mean(nz > 0.5) == pytest.approx(1.0 / total, abs=0.025)
    assert np.mean(np.abs(nz) < 1e-9) == pytest.approx(0.4 / total, abs=0.025)


def test_face_support_default_is_todays_space_bit_for_bit(cube_support: SpaceGeometry) -> None:
    genomes = _genomes(300, 5, seed=3)
    today = FaceAlignmentSpace(cube_support).initial_poses(genomes)
    default = make_search_space("face_alignment", cube_support, params=SearchParams())
    for a, b in zip(today, default.initial_poses(genomes), strict=True):
        assert np.array_equal(a, b)
    with pytest.raises(ValueError, match="support_faces"):
        FaceAlignmentSpace(cube_support, support_faces="down")  # type: ignore[arg-type]


def _horizontal_com(space: PcaAlignmentSpace, genomes: np.ndarray) -> np.ndarray:
    """(n, 2) COM x, y of the starts (up = +z, support centred on the z axis)."""
    position, quat = space.initial_poses(genomes)
    com = position + Rotation.from_quat(quat).apply(space.geometry.object_com)
    return com[:, :2] - space.support_centroid[:2]


def test_pca_offset_capped_and_paper() -> None:
    """On a 1 m plate (half-extent 0.5 m): capped reaches ±5 cm, paper ±0.5 m."""
    plate = trimesh.creation.box((1.0, 1.0, 0.02))
    geo = _geometry(plate)
    capped = make_search_space("pca_alignment", geo)
    paper = make_search_space("pca_alignment", geo, params=SearchParams(pca_offset="paper"))
    assert isinstance(capped, PcaAlignmentSpace) and isinstance(paper, PcaAlignmentSpace)
    assert capped.max_offset == pytest.approx(0.05, rel=1e-12)
    assert paper.max_offset == pytest.approx(0.5, rel=1e-12)
    assert PCA_OFFSET_SHARE == {"capped": 0.1, "paper": 1.0}
    genomes = _genomes(2000, 7, seed=4)
    small, large = _horizontal_com(capped, genomes), _horizontal_com(paper, genomes)
    assert np.max(np.abs(small)) <= 0.05 + 1e-9
    assert np.max(np.abs(large)) <= 0.5 + 1e-9
    # Uniform genes: the offsets fill their square, so the paper's reach far out.
    assert np.max(np.abs(large)) > 0.45 and np.mean(np.abs(large) > 0.05) > 0.8
    # The same genomes, scaled: the offset is the gene times the bound.
    np.testing.assert_allclose(large, small * 10.0, atol=1e-9)


def test_pca_offset_default_is_todays_space_bit_for_bit() -> None:
    geo = _geometry(trimesh.creation.box((0.6, 0.4, 0.05)))
    genomes = _genomes(300, 7, seed=5)
    today = PcaAlignmentSpace(geo)
    default = make_search_space("pca_alignment", geo, params=SearchParams())
    assert isinstance(default, PcaAlignmentSpace)
    assert default.max_offset == today.max_offset
    for a, b in zip(today.initial_poses(genomes), default.initial_poses(genomes), strict=True):
        assert np.array_equal(a, b)
    with pytest.raises(ValueError, match="offset_share"):
        PcaAlignmentSpace(geo, offset_share=-0.1)


def test_switches_validate_and_stay_out_of_the_dump_at_their_default() -> None:
    """Job identities hash the dump: a default switch leaves it as it was before."""
    default = SearchParams().model_dump(mode="json")
    assert set(DEFAULT_OMITTED) == {"face_support", "pca_offset"}
    assert not set(DEFAULT_OMITTED) & set(default)
    explicit = SearchParams(face_support="upward", pca_offset="capped")
    assert explicit.model_dump(mode="json") == default
    paper = SearchParams(face_support="any", pca_offset="paper").model_dump(mode="json")
    assert paper == {**default, "face_support": "any", "pca_offset": "paper"}
    assert SearchParams.model_validate(paper) == SearchParams(
        face_support="any", pca_offset="paper"
    )
    with pytest.raises(ValidationError, match="face_support"):
        SearchParams(face_support="down")  # type: ignore[arg-type]
    with pytest.raises(ValidationError, match="pca_offset"):
        SearchParams(pca_offset=0.5)  # type: ignore[arg-type]


def test_job_identity_keeps_without_the_switches_and_changes_with_them() -> None:
    base = JobSpec(scenario=builtin_scenario("mug-on-table"), method="face_alignment", budget=9)
    explicit = base.model_copy(update={"search": SearchParams(face_support="upward")})
    assert "face_support" not in base.to_catalogue()["search"]
    assert job_identity(explicit) == job_identity(base)
    for change in ({"face_support": "any"}, {"pca_offset": "paper"}):
        other = base.model_copy(update={"search": SearchParams(**change)})
        assert job_identity(other) != job_identity(base), change
