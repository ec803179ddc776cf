"""The search loop: exact budget, checkpoint/resume identical to an uninterrupted run."""

from __future__ import annotations

import numpy as np
import pytest

from placeit.engine.drops import MEASURE_DIM
from placeit.engine.evaluator import Evaluator
from placeit.engine.qd import MeasurementArchive, make_optimizer
from placeit.engine.scenarios import builtin_scenario
from placeit.engine.search import Search, run_search
from placeit.schemas.search import OptimizerName, SearchParams

PARAMS = SearchParams(batch_size=50, mu=50, lambda_=50, n_emitters=2, emitter_batch=20)


@pytest.fixture(scope="module")
def evaluator() -> Evaluator:
    with Evaluator.from_spec(builtin_scenario("mug-on-table")) as ev:
        yield ev


def _search(name: OptimizerName, budget: int, seed: int = 0) -> Search:
    res = builtin_scenario("mug-on-table").measure_resolution
    optimizer = make_optimizer(name, 6, MEASURE_DIM, res, PARAMS, seed)
    return Search(optimizer, MeasurementArchive(res, MEASURE_DIM), budget)


@pytest.mark.parametrize(
    "name", [OptimizerName.RANDOM, OptimizerName.ME_SCS, OptimizerName.CMA_MAE]
)
def test_budget_is_exact_and_elites_are_logged_successes(evaluator: Evaluator, name) -> None:
    search = _search(name, budget=130)
    while not search.done:
        search.tell(evaluator.evaluate(search.ask()))
    out = search.outcome()
    assert len(out.log) == 130
    assert out.curve.points[-1].evaluations == 130
    assert np.all(out.log.drops.success[out.optimizer_elites])
    assert out.archive.successes == int(out.log.drops.success.sum())
    with pytest.raises(RuntimeError, match="budget"):
        search.ask()


def test_checkpoint_and_resume_gives_the_same_run(evaluator: Evaluator) -> None:
    straight = _search(OptimizerName.CMA_MAE, budget=160, seed=4)
    while not straight.done:
        straight.tell(evaluator.evaluate(straight.ask()))

    first = _search(OptimizerName.CMA_MAE, budget=160, seed=4)
    first.tell(evaluator.evaluate(first.ask()))
    first.tell(evaluator.evaluate(first.ask()))
    blob = first.state()
    resumed = Search.from_state(blob)
    while not resumed.done:
        resumed.tell(evaluator.evaluate(resumed.ask()))

    a, b = straight.outcome(), resumed.outcome()
    np.testing.assert_array_equal(a.log.genomes, b.log.genomes)
    np.testing.assert_array_equal(a.log.drops.final_pos, b.log.drops.final_pos)
    np.testing.assert_array_equal(a.optimizer_elites, b.optimizer_elites)
    assert a.archive.coverage == b.archive.coverage


def test_an_incremental_log_restores_the_same_run(evaluator: Evaluator) -> None:
    """Head state + log rows written in pieces (as checkpoints do) = the whole search."""
    straight = _search(OptimizerName.CMA_MAE, budget=160, seed=4)
    while not straight.done:
        straight.tell(evaluator.evaluate(straight.ask()))

    first = _search(OptimizerName.CMA_MAE, budget=160, seed=4)
    parts, saved = [], 0
    for _ in range(3):
        first.tell(evaluator.evaluate(first.ask()))
        if first.evaluations == 80:
            first.log()  # a compacted log is split the same way
        parts.append(first.log_rows(saved))
        saved = first.evaluations
    head = first.head_state()
    resumed = Search.from_parts(head, parts)
    while not resumed.done:
        resumed.tell(evaluator.evaluate(resumed.ask()))

    a, b = straight.outcome(), resumed.outcome()
    np.testing.assert_array_equal(a.log.genomes, b.log.genomes)
    np.testing.assert_array_equal(a.log.drops.final_pos, b.log.drops.final_pos)
    np.testing.assert_array_equal(a.log.cells, b.log.cells)
    np.testing.assert_array_equal(a.optimizer_elites, b.optimizer_elites)
    with pytest.raises(ValueError, match="starts at row"):
        Search.from_parts(head, [parts[0], parts[2]])
    with pytest.raises(ValueError, match="rows for"):
        Search.from_parts(head, parts[:2])
    with pytest.raises(ValueError, match="log rows start"):
        first.log_rows(first.evaluations + 1)


def test_misuse_is_refused(evaluator: Evaluator) -> None:
    search = _search(OptimizerName.RANDOM, budget=100)
    genomes = search.ask()
    with pytest.raises(RuntimeError, match="tell"):
        search.ask()
    with pytest.raises(RuntimeError, match="between batches"):
        search.state()
    with pytest.raises(RuntimeError, match="results for a batch"):
        search.tell(evaluator.evaluate(genomes[:3]))


def test_run_search_reports_progress(evaluator: Evaluator) -> None:
    seen = []
    res = builtin_scenario("mug-on-table").measure_resolution
    out = run_search(
        make_optimizer(OptimizerName.RANDOM, 6, MEASURE_DIM, res, PARAMS, 1),
        evaluator.evaluate,
        MeasurementArchive(res, MEASURE_DIM),
        120,
        progress=seen.append,
    )
    assert [p.evaluations for p in seen] == [50, 100, 120]
    assert len(out.log) == 120
