"""Real dataset folders for the dataset tests, made with the engine.

``make_dataset`` does what ``placeit sample SCENARIO --n N --no-dr --out DIR`` does
(random drops in the naive space, every success a placement, the dataset metadata
with the full scenario spec) but through the engine's functions, so the tests do not
depend on the command line.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from placeit.datasets.dataset import dataset_metadata, write_dataset
from placeit.engine.drops import MEASURE_DIM
from placeit.engine.evaluator import Evaluator
from placeit.engine.qd import MeasurementArchive, make_optimizer
from placeit.engine.scene import resolve_scenario
from placeit.engine.search import run_search
from placeit.engine.search_spaces import make_search_space, space_geometry
from placeit.schemas.scenario import ScenarioSpec
from placeit.schemas.search import OptimizerName, SearchParams, SearchSpaceName


def make_dataset(
    spec: ScenarioSpec,
    out: Path,
    *,
    n: int,
    seed: int = 0,
    cache_dir: Path | None = None,
    with_spec: bool = True,
    mesh_dir: Path | None = None,
) -> Path:
    """Write ``out/placements.parquet`` and ``out/evaluations.parquet`` for ``spec``.

    Args:
        spec: the scenario.
        out: the dataset folder.
        n: random drops.
        seed: the job seed.
        cache_dir: convex-decomposition cache.
        with_spec: record ``scenario_spec`` in the metadata (as the job pipeline does);
            False writes what older datasets hold (``scenario`` only).
        mesh_dir: the uploaded-mesh store (for ``mesh_id`` meshes).
    """
    resolved = resolve_scenario(spec, cache_dir=cache_dir, mesh_dir=mesh_dir)
    params = SearchParams(batch_size=100)
    with Evaluator(resolved) as evaluator:
        space = make_search_space(SearchSpaceName.NAIVE, space_geometry(evaluator))
        optimizer = make_optimizer(
            OptimizerName.RANDOM,
            space.genome_dim,
            MEASURE_DIM,
            spec.measure_resolution,
            params,
            np.random.SeedSequence(seed).spawn(2)[0],
        )
        outcome = run_search(
            optimizer,
            lambda g: evaluator.evaluate(g, space=space),
            MeasurementArchive(spec.measure_resolution, MEASURE_DIM),
            n,
        )
        measure_box = evaluator.box
        com = evaluator.simulation.frames.com
    extra: dict[str, object] = {
        "object_com": np.asarray(com).tolist(),
        "coverage": outcome.archive.coverage,
        "dr_applied": False,
    }
    if with_spec:
        extra["scenario_spec"] = resolved.spec.model_dump(mode="json")
    meta = dataset_metadata(
        scenario=resolved.metadata(),
        sim=spec.sim.model_dump(),
        dr=spec.dr.model_dump(),
        search={"optimizer": "random", "space": "naive", **params.model_dump()},
        method="rand_sample",
        seed=seed,
        budget=n,
        measure_box=measure_box,
        extra=extra,
    )
    write_dataset(
        out,
        scenario_name=spec.name,
        method="rand_sample",
        seed=seed,
        log=outcome.log,
        placements=np.flatnonzero(outcome.log.drops.success),
        stability=None,
        meta=meta,
    )
    return out


def box_scenario(folder: Path) -> ScenarioSpec:
    """A 6 x 4 x 3 cm box from an OBJ file (a user's own mesh) on the built-in table."""
    folder.mkdir(parents=True, exist_ok=True)
    trimesh.creation.box(extents=(0.06, 0.04, 0.03)).export(folder / "box.obj")
    (folder / "box.yaml").write_text(
        "name: box-on-table\n"
        "object: {mesh: box.obj, scale: 1.0, mass: 0.2}\n"
        "support: {builtin: table}\n",
        encoding="utf-8",
    )
    return ScenarioSpec.from_yaml(folder / "box.yaml")
