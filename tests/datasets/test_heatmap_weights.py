"""The heatmap's three weights on constructed placements of a cube resting on a plate.

Ten placements rest on the cube's −z face and barely survive the perturbations
(σ_DR = 10⁻³), two rest on +x and hardly move (σ_DR = 10⁻⁹), one rests on +y in
between (σ_DR = 10⁻⁶). The frequency map is dominated by −z, the robustness map by +x;
the paper's weight (fitness − f_min with f_min = −10⁴) is the frequency map.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from placeit.datasets import analysis
from placeit.datasets.analysis.heatmap import (
    DEFAULT_HEATMAP_WEIGHT,
    HEATMAP_WEIGHTS,
    placement_weights,
)

SIDE = 0.05
BAND = 0.1 * SIDE  # the contact chunk: a tenth of the cube's height
TO_BOTTOM = {
    "-z": Rotation.identity(),
    "+x": Rotation.from_euler("y", 90, degrees=True),
    "+y": Rotation.from_euler("x", -90, degrees=True),
}
#: face down → (placements, σ_DR, fitness −σ)
GROUPS = {"-z": (10, 1e-3, -2e-7), "+x": (2, 1e-9, -5e-7), "+y": (1, 1e-6, -1e-7)}


@pytest.fixture(scope="module")
def scene() -> analysis.SceneGeometry:
    plate = trimesh.creation.box((1.0, 1.0, 0.02))
    plate.apply_translation((0.0, 0.0, -0.01))  # top face at z = 0
    return analysis.SceneGeometry.from_meshes(trimesh.creation.box((SIDE,) * 3), plate)


@pytest.fixture(scope="module")
def placements() -> analysis.PlacementSet:
    rng = np.random.default_rng(0)
    pos, quat, fit, sigma = [], [], [], []
    for face, (count, sigma_dr, fitness) in GROUPS.items():
        for _ in range(count):
            yaw = Rotation.from_euler("z", rng.uniform(-np.pi, np.pi))
            pos.append([*rng.uniform(-0.3, 0.3, size=2), SIDE / 2])
            quat.append((yaw * TO_BOTTOM[face]).as_quat())
            fit.append(fitness)
            sigma.append(sigma_dr)
    return analysis.PlacementSet.from_poses(
        np.array(pos),
        np.array(quat),
        np.array(fit),
        robust=np.array(sigma) < 1e-4,
        dr_variance_mean=np.array(sigma),
    )


def _face_masks(vertices: np.ndarray) -> dict[str, np.ndarray]:
    """The cube vertices within a chunk of each face (object frame)."""
    h = SIDE / 2 - BAND - 1e-9
    return {"-z": vertices[:, 2] <= -h, "+x": vertices[:, 0] >= h, "+y": vertices[:, 1] >= h}


def _expected(vertices: np.ndarray, credit: dict[str, float]) -> np.ndarray:
    """Normalised Σ over the groups of (placements × credit) on their chunk."""
    masks = _face_masks(vertices)
    total = sum(GROUPS[f][0] * credit[f] * masks[f] for f in GROUPS)
    return total / total.max()


def test_the_three_weights_give_the_maps_they_promise(
    placements: analysis.PlacementSet, scene: analysis.SceneGeometry
) -> None:
    maps = {
        w: analysis.contact_heatmap(placements, scene, weight=w, fitness_offset=-10_000.0)
        for w in HEATMAP_WEIGHTS
    }
    v = maps["frequency"].vertices
    masks = _face_masks(v)
    for w, heat in maps.items():
        assert heat.params["weight"] == w
        assert np.array_equal(heat.contacts, maps["frequency"].contacts)
    # frequency: 1 per placement.
    np.testing.assert_allclose(
        maps["frequency"].score, _expected(v, {"-z": 1.0, "+x": 1.0, "+y": 1.0}), atol=1e-12
    )
    # robustness: −log10 σ_DR = 3, 9, 6 → 0, 1, 0.5 from the least to the most robust.
    np.testing.assert_allclose(
        maps["robustness"].score, _expected(v, {"-z": 0.0, "+x": 1.0, "+y": 0.5}), atol=1e-12
    )
    # paper: every fitness − f_min is 10⁴ to within 10⁻¹⁰ relative: the frequency map.
    np.testing.assert_allclose(maps["paper"].score, maps["frequency"].score, rtol=0, atol=1e-9)
    # The direction: the frequent fragile face dominates frequency, the robust one robustness.
    only_bottom = masks["-z"] & ~masks["+x"] & ~masks["+y"]
    only_px = masks["+x"] & ~masks["-z"] & ~masks["+y"]
    freq, rob = maps["frequency"].score, maps["robustness"].score
    # (normalised by the corner that all three chunks share: 13 and 2.5)
    np.testing.assert_allclose(freq[only_bottom], 10 / 13, atol=1e-12)
    np.testing.assert_allclose(freq[only_px], 2 / 13, atol=1e-12)
    np.testing.assert_allclose(rob[only_px], 2 / 2.5, atol=1e-12)
    assert np.all(rob[only_bottom] == 0.0)
    assert DEFAULT_HEATMAP_WEIGHT == "robustness"
    default = analysis.contact_heatmap(placements, scene, fitness_offset=-10_000.0)
    assert np.array_equal(default.score, rob)


def test_paper_weight_follows_the_fitness_when_the_offset_is_close(
    placements: analysis.PlacementSet,
) -> None:
    """With an offset near the fitnesses the paper's weight does rank by quality."""
    w = placement_weights(placements, "paper", -1e-6)
    fit = placements.fitness
    np.testing.assert_allclose(w, fit + 1e-6, rtol=1e-12)
    assert w[fit == -1e-7].min() > w[fit == -5e-7].max()


def test_robustness_needs_dr_labels_and_weights_are_checked(
    scene: analysis.SceneGeometry,
) -> None:
    no_dr = analysis.PlacementSet.from_poses([0.0, 0.0, SIDE / 2], [0, 0, 0, 1], [-1e-7])
    with pytest.raises(ValueError, match="DR variance"):
        analysis.contact_heatmap(no_dr, scene)
    with pytest.raises(ValueError, match="weight must be one of"):
        placement_weights(no_dr, "quality", -1.0)  # type: ignore[arg-type]
    same = analysis.PlacementSet.from_poses(
        np.zeros((2, 3)),
        np.tile([0.0, 0.0, 0.0, 1.0], (2, 1)),
        [-1e-7, -1e-7],
        robust=[True, True],
        dr_variance_mean=[0.0, 1e-13],  # both below the floor: equal, so both weigh 1
    )
    np.testing.assert_array_equal(placement_weights(same, "robustness", -1.0), [1.0, 1.0])
    assert len(placement_weights(no_dr.subset(np.zeros(1, dtype=bool)), "robustness", -1.0)) == 0
