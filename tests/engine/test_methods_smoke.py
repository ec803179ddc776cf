"""Every method runs on every scenario through the same interface (tiny budgets)."""

from __future__ import annotations

import numpy as np
import pytest

from placeit.engine.drops import MEASURE_DIM
from placeit.engine.evaluator import Evaluator
from placeit.engine.qd import MeasurementArchive, make_optimizer
from placeit.engine.scenarios import builtin_scenario, builtin_scenario_names
from placeit.engine.search import run_search
from placeit.engine.search_spaces import make_search_space, space_geometry
from placeit.schemas.search import MethodName, SearchParams, method_parts

TINY = SearchParams(batch_size=12, mu=12, lambda_=12, n_emitters=2, emitter_batch=6)
BUDGET = 24


@pytest.mark.slow
@pytest.mark.parametrize("scenario", builtin_scenario_names())
def test_all_methods_run_on_the_scenario(scenario: str) -> None:
    spec = builtin_scenario(scenario)
    with Evaluator.from_spec(spec) as ev:
        geometry = space_geometry(ev)
        for method in MethodName:
            optimizer_name, space_name = method_parts(method)
            space = make_search_space(space_name, geometry)
            optimizer = make_optimizer(
                optimizer_name, space.genome_dim, MEASURE_DIM, spec.measure_resolution, TINY, 0
            )
            archive = MeasurementArchive(spec.measure_resolution, MEASURE_DIM)
            out = run_search(optimizer, lambda g, s=space: ev.evaluate(g, s), archive, BUDGET)
            assert len(out.log) == BUDGET, method
            assert out.log.genomes.shape == (BUDGET, space.genome_dim)
            assert np.all(np.abs(out.log.genomes) <= 1.0)
            assert np.all(out.log.drops.success[out.optimizer_elites])
            assert out.archive.successes == int(out.log.drops.success.sum())
