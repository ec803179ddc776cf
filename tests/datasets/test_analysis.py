"""Dataset analysis: contact heatmap, pose modes, DR-variance modes, coverage, edge poses.

Geometry is checked on analytic scenes (a cube on a plate, a peg in a hole); the
paper's findings are checked on the numbers of a real mug-on-table CMA-MAE dataset
made once for the module with the engine (2000 evaluations, DR with 5 trials).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from placeit.datasets import analysis
from placeit.datasets.analysis.heatmap import _SampleVoxels
from placeit.datasets.dataset import dataset_metadata, write_dataset
from placeit.datasets.files import with_metadata
from placeit.engine.drops import MEASURE_DIM
from placeit.engine.evaluator import Evaluator
from placeit.engine.qd import MeasurementArchive, make_optimizer
from placeit.engine.scenarios import builtin_scenario
from placeit.engine.scene import resolve_scenario
from placeit.engine.search import Search
from placeit.engine.search_spaces import make_search_space, space_geometry
from placeit.engine.stability import draw_perturbations
from placeit.schemas.datasets import METADATA_KEY
from placeit.schemas.scenario import ScenarioSpec
from placeit.schemas.search import SearchParams, method_parts


def make_dataset(
    out_dir: Path,
    scenario: str | ScenarioSpec,
    *,
    method: str = "cma_mae",
    budget: int = 2000,
    seed: int = 0,
    trials: int | None = 5,
    record_spec: bool = True,
) -> Path:
    """A dataset made with the engine: search, DR on the elites, write_dataset.

    ``trials=None`` skips DR. With ``record_spec`` the metadata holds the full
    ``scenario_spec`` (as the job pipeline will write it).
    """
    spec = builtin_scenario(scenario) if isinstance(scenario, str) else scenario
    if trials is not None:
        spec = spec.model_copy(update={"dr": spec.dr.model_copy(update={"trials": trials})})
    optimizer_name, space_name = method_parts(method)
    seeds = np.random.SeedSequence(seed).spawn(2)
    params = SearchParams()
    with Evaluator.from_spec(spec) as ev:
        space = make_search_space(space_name, space_geometry(ev))
        optimizer = make_optimizer(
            optimizer_name, space.genome_dim, MEASURE_DIM, spec.measure_resolution, params, seeds[0]
        )
        search = Search(optimizer, MeasurementArchive(spec.measure_resolution, MEASURE_DIM), budget)
        while not search.done:
            search.tell(ev.evaluate(search.ask(), space))
        outcome = search.outcome()
        drops = outcome.log.drops
        idx = (
            np.flatnonzero(drops.success)
            if optimizer_name.value == "random"
            else outcome.optimizer_elites
        )
        stability = None
        if trials is not None:
            perturbations = draw_perturbations(np.random.default_rng(seeds[1]), len(idx), trials)
            stability = ev.stability_test(
                drops.final_pos[idx], drops.final_quat[idx], perturbations
            )
        extra: dict[str, object] = {
            "object_com": ev.simulation.frames.com.tolist(),
            "coverage": outcome.archive.coverage,
        }
        if record_spec:
            extra["scenario_spec"] = spec.model_dump(mode="json")
        meta = dataset_metadata(
            scenario=ev.scenario.metadata(),
            sim=spec.sim.model_dump(),
            dr=spec.dr.model_dump(),
            search={
                "optimizer": optimizer_name.value,
                "space": space_name.value,
                **params.model_dump(),
            },
            method=method,
            seed=seed,
            budget=budget,
            measure_box=ev.box,
            extra=extra,
        )
    write_dataset(
        out_dir,
        scenario_name=spec.name,
        method=method,
        seed=seed,
        log=outcome.log,
        placements=idx,
        stability=stability,
        meta=meta,
    )
    return out_dir


@pytest.fixture(scope="module")
def mug_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_dataset(tmp_path_factory.mktemp("mug") / "ds", "mug-on-table")


@pytest.fixture(scope="module")
def mug(mug_dataset: Path) -> analysis.DatasetAnalysis:
    return analysis.analyse_dataset(mug_dataset)


# ------------------------------------------------------------------ reading datasets


@pytest.mark.slow
def test_scenario_of_reads_the_recorded_spec(mug_dataset: Path) -> None:
    spec = analysis.scenario_of(mug_dataset)
    recorded = analysis.read_metadata(mug_dataset)["scenario_spec"]
    assert spec == ScenarioSpec.model_validate(recorded)
    assert spec.dr.trials == 5


def _rewrite_metadata(src: Path, dst: Path, edit: object) -> Path:
    dst.mkdir(parents=True, exist_ok=True)
    for name in ("placements.parquet", "evaluations.parquet"):
        table = pq.read_table(src / name)
        meta = json.loads(table.schema.metadata[METADATA_KEY])
        edit(meta)  # type: ignore[operator]
        pq.write_table(with_metadata(table, meta), dst / name)
    return dst


@pytest.mark.slow
def test_scenario_of_rebuilds_builtin_scenarios_without_a_spec(
    mug_dataset: Path, tmp_path: Path
) -> None:
    old = _rewrite_metadata(mug_dataset, tmp_path / "old", lambda m: m.pop("scenario_spec"))
    spec = analysis.scenario_of(old)
    assert spec.object.mesh.builtin == "mug"
    assert spec.support.mesh.builtin == "table"
    assert spec.object.mass == pytest.approx(0.118)
    assert spec.dr.trials == 5  # from the metadata's dr record
    original = resolve_scenario(analysis.scenario_of(mug_dataset))
    rebuilt = resolve_scenario(spec)
    assert rebuilt.object.sha256 == original.object.sha256
    assert rebuilt.support.sha256 == original.support.sha256
    assert rebuilt.object_friction == original.object_friction


@pytest.mark.slow
def test_scenario_of_explains_what_to_do_for_file_meshes(mug_dataset: Path, tmp_path: Path) -> None:
    def to_file(meta: dict) -> None:
        meta.pop("scenario_spec")
        meta["scenario"]["object"]["source"] = "file:/somewhere/apple.obj"

    bad = _rewrite_metadata(mug_dataset, tmp_path / "bad", to_file)
    with pytest.raises(analysis.AnalysisError, match=r"not a built-in.*scenario"):
        analysis.scenario_of(bad)
    with pytest.raises(analysis.AnalysisError, match=r"no placements\.parquet"):
        analysis.scenario_of(tmp_path)


@pytest.mark.slow
def test_pooling_needs_one_scenario(mug_dataset: Path, tmp_path: Path) -> None:
    pooled = analysis.load_placements([mug_dataset, mug_dataset])
    single = analysis.load_placements(mug_dataset)
    assert len(pooled) == 2 * len(single)
    assert np.array_equal(pooled.dataset, np.repeat([0, 1], len(single)))

    def other_mesh(meta: dict) -> None:
        meta["scenario"]["object"]["sha256"] = "0" * 64

    other = _rewrite_metadata(mug_dataset, tmp_path / "other", other_mesh)
    with pytest.raises(analysis.AnalysisError, match="one scenario"):
        analysis.load_placements([mug_dataset, other])


# ------------------------------------------------------------------ analytic geometry

SIDE = 0.05


@pytest.fixture(scope="module")
def cube_on_plate() -> analysis.SceneGeometry:
    plate = trimesh.creation.box((1.0, 1.0, 0.02))
    plate.apply_translation((0.0, 0.0, -0.01))  # top face at z = 0, 0.5 m from the centre
    return analysis.SceneGeometry.from_meshes(trimesh.creation.box((SIDE,) * 3), plate)


def _resting(face_down: str, yaw: float = 0.0, xy: tuple[float, float] = (0.0, 0.0)) -> tuple:
    """Pose of the centred cube resting on the plate with ``face_down`` (e.g. '-z') down."""
    to_bottom = {
        "-z": Rotation.identity(),
        "+z": Rotation.from_euler("x", 180, degrees=True),
        "+x": Rotation.from_euler("y", 90, degrees=True),
        "-x": Rotation.from_euler("y", -90, degrees=True),
        "+y": Rotation.from_euler("x", -90, degrees=True),
        "-y": Rotation.from_euler("x", 90, degrees=True),
    }[face_down]
    rot = Rotation.from_euler("z", yaw) * to_bottom
    return np.array([xy[0], xy[1], SIDE / 2]), rot.as_quat()


def test_heatmap_credits_the_bottom_chunk_with_shifted_fitness(
    cube_on_plate: analysis.SceneGeometry,
) -> None:
    p1, q1 = _resting("-z", yaw=0.3)
    p2, q2 = _resting("+x", yaw=-1.0, xy=(0.2, -0.1))
    placements = analysis.PlacementSet.from_poses(
        np.stack([p1, p2]), np.stack([q1, q2]), np.array([-0.5, -0.1])
    )
    heat = analysis.contact_heatmap(placements, cube_on_plate, weight="paper", fitness_offset=-1.0)
    v = heat.vertices
    assert len(v) > 8 * 20  # the 8-vertex cube is densified
    assert heat.params["criterion"] == "height"
    band = 0.1 * SIDE
    near_bottom = v[:, 2] <= -SIDE / 2 + band + 1e-9
    near_px = v[:, 0] >= SIDE / 2 - band - 1e-9
    # weights 0.5 (face -z) and 0.9 (face +x); max at their shared edge: 1.4.
    expected = (0.5 * near_bottom + 0.9 * near_px) / 1.4
    np.testing.assert_allclose(heat.score, expected, atol=1e-12)
    assert np.array_equal(heat.contacts, near_bottom.astype(int) + near_px.astype(int))
    # Invariance: yaw and position on the plate change nothing.
    p3, q3 = _resting("-z", yaw=2.0, xy=(-0.3, 0.3))
    p4, q4 = _resting("+x", yaw=0.5)
    moved = analysis.PlacementSet.from_poses(
        np.stack([p3, p4]), np.stack([q3, q4]), np.array([-0.5, -0.1])
    )
    np.testing.assert_allclose(
        analysis.contact_heatmap(moved, cube_on_plate, weight="paper", fitness_offset=-1.0).score,
        heat.score,
        atol=1e-9,
    )


def test_heatmap_ignores_points_beside_the_support(cube_on_plate: analysis.SceneGeometry) -> None:
    # Half the cube beyond the plate's edge (x = 0.5): its bottom there is not over the plate.
    p, q = _resting("-z", xy=(0.5, 0.0))
    heat = analysis.contact_heatmap(
        analysis.PlacementSet.from_poses(p, q, [-0.5]),
        cube_on_plate,
        weight="paper",
        fitness_offset=-1.0,
    )
    bottom = heat.vertices[:, 2] <= -SIDE / 2 + 1e-9
    over = heat.vertices[:, 0] < -1e-9
    assert np.all(heat.score[bottom & over] == 1.0)
    assert np.all(heat.score[bottom & (heat.vertices[:, 0] > 1e-9)] == 0.0)


def test_heatmap_rejects_fitness_below_the_offset(cube_on_plate: analysis.SceneGeometry) -> None:
    p, q = _resting("-z")
    with pytest.raises(ValueError, match="fitness_offset"):
        analysis.contact_heatmap(
            analysis.PlacementSet.from_poses(p, q, [-2.0]),
            cube_on_plate,
            weight="paper",
            fitness_offset=-1.0,
        )


def test_concave_support_uses_the_distance_to_its_surface() -> None:
    spec = builtin_scenario("peg-in-hole")
    resolved = resolve_scenario(spec)
    scene = analysis.SceneGeometry.from_resolved(resolved)
    assert not scene.support_convex
    # The peg standing on the hole's floor (z = 0.01), 4 of its 8 cm inside the hole.
    placements = analysis.PlacementSet.from_poses([0.0, 0.0, 0.01], [0, 0, 0, 1], [-1e-9])
    heat = analysis.contact_heatmap(placements, scene, weight="paper")
    assert heat.params["criterion"] == "distance"
    v, s = heat.vertices, heat.score
    band = 0.1 * 0.08
    side = np.hypot(v[:, 0], v[:, 1]) > 0.0124
    assert np.all(s[v[:, 2] < 1e-9] == 1.0)  # the bottom face, on the floor
    assert np.all(s[side & (v[:, 2] < 0.039)] == 1.0)  # the side inside the hole (1.5 mm gap)
    assert np.all(s[v[:, 2] > 0.04 + band + 0.003] == 0.0)  # above the block's top, far from it
    # Height above the block's top would miss everything inside the hole.
    by_height = analysis.contact_heatmap(placements, scene, weight="paper", criterion="height")
    assert np.all(by_height.score[v[:, 2] < 0.03] == 0.0)
    assert by_height.score.max() == 1.0  # only the band around the block's top level


def test_the_voxel_filter_keeps_every_point_near_a_sample() -> None:
    rng = np.random.default_rng(0)
    samples = rng.uniform(-0.1, 0.1, size=(3000, 3)) * [1.0, 1.0, 0.1]  # a thin slab
    points = rng.uniform(-0.15, 0.15, size=(20000, 3))
    voxels = _SampleVoxels(samples, 0.01)
    for distance in (0.004, 0.01):
        near = cKDTree(samples).query(points, distance_upper_bound=distance)[0] <= distance
        kept = voxels.may_hold(points, distance)
        assert near.any() and np.all(kept[near])  # never drops a point within reach
        assert kept.mean() < 0.5  # and drops most of the far ones
    assert voxels.may_hold(points, 0.02).all()  # beyond its voxel size it cannot tell


def test_edge_poses(cube_on_plate: analysis.SceneGeometry) -> None:
    inside = _resting("-z", xy=(0.3, 0.0))
    overhang = _resting("-z", xy=(0.49, 0.0))  # COM over the plate, part of the cube beyond
    beyond = _resting("-z", xy=(0.52, 0.0))  # COM beyond the edge: held by the edge
    tilt = Rotation.from_euler("y", 30, degrees=True)  # leaning over the edge, corner below
    leaning = (np.array([0.495, 0.0, 0.01]), tilt.as_quat())
    poses = [inside, overhang, beyond, leaning]
    placements = analysis.PlacementSet.from_poses(
        np.stack([p for p, _ in poses]), np.stack([q for _, q in poses]), np.full(4, -1e-9)
    )
    mask = analysis.edge_mask(placements, cube_on_plate)
    assert mask.tolist() == [False, False, True, True]
    assert len(analysis.exclude_edge_poses(placements, cube_on_plate)) == 2
    assert not analysis.edge_mask(placements, cube_on_plate, detect=False).any()


def test_pose_modes_of_a_cube_are_its_six_faces(cube_on_plate: analysis.SceneGeometry) -> None:
    rng = np.random.default_rng(3)
    faces = ["-z", "+z", "+x", "-x", "+y", "-y"]
    counts = [30, 20, 14, 12, 10, 9]  # a mode holds at least 8 placements
    poses = [
        _resting(f, yaw=float(rng.uniform(-np.pi, np.pi)), xy=tuple(rng.uniform(-0.3, 0.3, 2)))
        for f, c in zip(faces, counts, strict=True)
        for _ in range(c)
    ]
    placements = analysis.PlacementSet.from_poses(
        np.stack([p for p, _ in poses]),
        np.stack([q for _, q in poses]),
        np.full(len(poses), -1e-9),
        robust=np.arange(len(poses)) % 2 == 0,
        dr_variance_mean=np.full(len(poses), 1e-6),
    )
    modes = analysis.placement_modes(placements, cube_on_plate)
    names = {m.name: m.count for m in modes.modes}
    assert names == {
        "upright": 30,
        "upside down": 20,
        "on its side, +x down": 14,
        "on its side, -x down": 12,
        "on its side, +y down": 10,
        "on its side, -y down": 9,
    }
    assert [m.count for m in modes.modes] == sorted(counts, reverse=True)
    for m in modes.modes:
        rows = modes.labels == m.index
        assert m.robust_share == pytest.approx(placements.robust[rows].mean())
        assert m.com_height == pytest.approx(SIDE / 2)


def test_variance_modes_of_a_bimodal_sample() -> None:
    rng = np.random.default_rng(0)
    low, high = 10 ** rng.normal(-7.0, 0.6, 400), 10 ** rng.normal(-2.0, 0.4, 100)
    sigma = np.concatenate([low, high])
    n = len(sigma)
    placements = analysis.PlacementSet.from_poses(
        np.zeros((n, 3)),
        np.tile([0, 0, 0, 1.0], (n, 1)),
        np.full(n, -1e-9),
        robust=sigma < 1e-3,
        dr_variance_mean=sigma,
    )
    hist = analysis.variance_histogram(placements, sigma_robust=1e-3)
    assert [m.count for m in hist.modes] == [400, 100]
    assert hist.modes[0].peak == pytest.approx(-7.0, abs=0.3)
    assert hist.modes[1].peak == pytest.approx(-2.0, abs=0.3)
    assert hist.modes[0].robust_share == 1.0
    assert hist.modes[1].robust_share == pytest.approx(np.mean(high < 1e-3))
    assert hist.counts.sum() == n
    unimodal = placements.subset(np.arange(400))
    assert len(analysis.variance_histogram(unimodal).modes) == 1


# ------------------------------------------------------------------ the mug dataset


def _mug_regions(v: np.ndarray, normals: np.ndarray) -> dict[str, np.ndarray]:
    """Parts of the YCB mug (mesh frame: base at z = 0, axis z, handle towards +x)."""
    r = np.hypot(v[:, 0], v[:, 1])
    radial = (v[:, 0] * normals[:, 0] + v[:, 1] * normals[:, 1]) / np.maximum(r, 1e-9)
    handle = v[:, 0] > 0.052  # the body's outer radius is 4.4 cm, the handle reaches 6.7
    body = ~handle
    return {
        "base rim": body & (v[:, 2] < 0.004) & (r > 0.03),
        "base underside": body & (v[:, 2] < 0.006) & (r <= 0.03) & (normals[:, 2] < -0.5),
        "body side": body & (v[:, 2] >= 0.01) & (v[:, 2] <= 0.07) & (radial > 0.7) & (r > 0.036),
        "top rim": body & (v[:, 2] > 0.075),
        "inner wall": body & (v[:, 2] > 0.01) & (v[:, 2] < 0.075) & (radial < -0.7),
        "inner floor": body & (v[:, 2] < 0.02) & (r < 0.03) & (normals[:, 2] > 0.5),
        "handle inside": handle & (normals[:, 0] < -0.5),
        "handle outside": handle & (normals[:, 0] > 0.5),
    }


@pytest.mark.slow
def test_mug_heatmap_contacts_base_rim_and_body_side_not_the_handle_inside(
    mug: analysis.DatasetAnalysis,
) -> None:
    heat = mug.heatmap
    assert heat.placements == len(mug.placements)
    assert heat.score.max() == pytest.approx(1.0)
    assert heat.score.min() >= 0.0
    normals = trimesh.Trimesh(heat.vertices, heat.faces, process=False).vertex_normals
    regions = _mug_regions(heat.vertices, normals)
    assert all(m.sum() > 100 for m in regions.values())
    # A region's contact is the stripe that touches (a side pose touches the body along
    # one line): rank regions by the score of their hottest tenth.
    hot = {k: float(np.percentile(heat.score[m], 90)) for k, m in regions.items()}
    ranking = sorted(hot, key=hot.get, reverse=True)
    assert ranking.index("base rim") <= 1, hot
    assert ranking.index("body side") <= 2, hot
    assert ranking.index("handle inside") >= len(ranking) - 2, hot
    mean = {k: float(heat.score[m].mean()) for k, m in regions.items()}
    assert mean["base rim"] > np.percentile(heat.score, 75), mean
    assert mean["handle inside"] < np.percentile(heat.score, 30), mean
    assert min(mean, key=mean.get) in {"handle inside", "handle outside", "inner wall"}


@pytest.mark.slow
def test_mug_histogram_has_modes_and_they_separate_robust_from_fragile(
    mug: analysis.DatasetAnalysis,
) -> None:
    hist = mug.histogram
    p = mug.placements
    assert len(hist.modes) >= 2
    assert hist.placements == len(p) == int(hist.counts.sum())
    assert sum(m.count for m in hist.modes) == len(p)
    peaks = [m.peak for m in hist.modes]
    assert peaks == sorted(peaks)
    # The most populated mode is robust, the highest-σ one is not (σ^DR = 1e-3).
    biggest = max(hist.modes, key=lambda m: m.count)
    assert biggest.robust_share > 0.95
    assert hist.modes[-1].robust_share < 0.2
    for m in hist.modes:
        rows = hist.labels == m.index
        assert m.count == rows.sum()
        assert m.robust_share == pytest.approx(p.robust[rows].mean())
        logs = np.log10(p.dr_variance_mean[rows])
        assert m.lo - 1e-9 <= logs.min() and logs.max() <= m.hi + 1e-9
        assert sum(m.pose_modes.values()) == m.count
        assert all(hist.labels[s] == m.index for s in m.samples)


@pytest.mark.slow
def test_mug_pose_modes_include_upright_and_on_its_side(mug: analysis.DatasetAnalysis) -> None:
    modes = mug.pose_modes
    names = modes.names()
    assert "upright" in names
    assert any(n.startswith("on its side") for n in names)
    assert sum(m.count for m in modes.modes) == len(mug.placements)
    assert (modes.labels >= 0).all()
    upright = modes.modes[names.index("upright")]
    assert upright.tilt_deg < 10.0
    assert upright.robust_share > 0.9
    # Resting upright, the COM (3.5 cm above the base) is at its height above the table.
    assert upright.com_height == pytest.approx(mug.scene.object_com[2], abs=0.003)
    side = next(m for m in modes.modes if m.name.startswith("on its side"))
    assert 70.0 < side.tilt_deg < 110.0
    assert side.count >= 0.2 * len(mug.placements)
    for m in modes.modes:
        rows = modes.labels == m.index
        assert m.count == rows.sum()
        assert m.mean_fitness == pytest.approx(mug.placements.fitness[rows].mean())
        assert m.robust_share == pytest.approx(mug.placements.robust[rows].mean())


@pytest.mark.slow
def test_mug_edge_poses_are_their_own_mode_and_can_be_excluded(
    mug: analysis.DatasetAnalysis,
) -> None:
    edge = mug.edge
    assert edge.sum() > 0  # a 2000-evaluation search already finds the table's edge
    last = mug.pose_modes.modes[-1]
    assert last.edge and last.name.startswith("edge")
    assert last.count == edge.sum()
    assert np.array_equal(mug.pose_modes.labels == last.index, edge)
    # Edge poses: COM beyond the 0.6 m top, or part of the mug below the top beside it.
    com = analysis.com_in_support(mug.placements, mug.scene)
    beyond = (np.abs(com[:, :2]) > 0.3).any(axis=1)
    assert np.all(edge[beyond])
    kept = analysis.exclude_edge_poses(mug.placements, mug.scene)
    assert len(kept) == len(mug.placements) - edge.sum()
    assert not analysis.edge_mask(kept, mug.scene).any()


@pytest.mark.slow
def test_pooled_histogram_samples_are_rows_of_the_pooled_placements(
    mug_dataset: Path, tmp_path: Path
) -> None:
    # A second seed's dataset stands in as a copy: pooled, the histogram counts both.
    copy = tmp_path / "seed-copy"
    copy.mkdir()
    for f in mug_dataset.iterdir():
        if f.is_file():
            (copy / f.name).write_bytes(f.read_bytes())
    own = analysis.load_placements(mug_dataset)
    for exclude_edges in (False, True):
        a = analysis.analyse_dataset(mug_dataset, pooled=[copy], exclude_edges=exclude_edges)
        hist = a.histogram_placements
        edges = analysis.edge_mask(own, a.scene)
        assert len(hist) == 2 * (len(own) - edges.sum() if exclude_edges else len(own))
        assert a.histogram.placements == int(hist.dr_ran.sum())
        assert not exclude_edges or not analysis.edge_mask(hist, a.scene).any()
        modes = a.to_dict()["variance_histogram"]["modes"]
        samples = [s for m in modes for s in m["samples"]]
        assert samples and {s["dataset"] for s in samples} <= set(hist.sources)
        for s in samples:  # each sample is the row of the pooled set it names
            assert s["position"] == pytest.approx(hist.position[s["row"]].tolist())
            assert s["dr_variance_mean"] == pytest.approx(hist.dr_variance_mean[s["row"]])
    # Without pooling, the edge-free histogram's rows are those of the edge-free set too.
    a = analysis.analyse_dataset(mug_dataset, exclude_edges=True)
    assert len(a.histogram_placements) == len(own) - edges.sum()
    for m in a.to_dict()["variance_histogram"]["modes"]:
        for s in m["samples"]:
            row = a.histogram_placements.position[s["row"]]
            assert s["position"] == pytest.approx(row.tolist())


@pytest.mark.slow
def test_mug_coverage_curve_matches_the_search(
    mug: analysis.DatasetAnalysis, mug_dataset: Path
) -> None:
    curve = mug.coverage
    meta = analysis.read_metadata(mug_dataset)
    assert curve.cells == 6**6
    assert curve.total_evaluations == meta["budget"] == curve.evaluations[-1]
    assert curve.final == pytest.approx(meta["coverage"])  # the search's own archive
    assert np.all(np.diff(curve.coverage) >= 0)
    assert np.all(np.diff(curve.evaluations) > 0)
    # Each cell filled is one elite of the final archive.
    assert curve.filled == len(mug.placements)
    assert curve.at(0) == 0.0 and curve.at(10**9) == curve.final


@pytest.mark.slow
def test_write_analysis_files(mug: analysis.DatasetAnalysis, tmp_path: Path) -> None:
    paths = analysis.write_analysis(mug, tmp_path)
    table = pq.read_table(paths["parquet"])
    assert table.column_names[:5] == ["vertex", "x", "y", "z", "score"]
    np.testing.assert_array_equal(table.column("score").to_numpy(), mug.heatmap.score)
    assert table.column("vertex").to_pylist() == list(range(len(mug.heatmap.vertices)))
    for ext in ("ply", "glb"):
        loaded = trimesh.load(paths[ext], force="mesh", process=False)
        assert len(loaded.vertices) == len(mug.heatmap.vertices)
        colours = np.asarray(loaded.visual.vertex_colors)[:, :3]
        np.testing.assert_array_equal(colours, analysis.colormap(mug.heatmap.score))
    numbers = json.loads(paths["json"].read_text())
    assert numbers["statistics"]["placements"] == len(mug.placements)
    assert numbers["statistics"]["edge_poses"] == int(mug.edge.sum())
    assert len(numbers["heatmap"]["score"]) == len(mug.heatmap.vertices)
    assert [m["count"] for m in numbers["variance_histogram"]["modes"]] == [
        m.count for m in mug.histogram.modes
    ]
    assert not math.isnan(numbers["coverage"]["final"])
