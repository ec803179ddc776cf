"""Optimisers on analytic problems (no physics): a genome is "dropped" by a formula."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pydantic
import pytest

from placeit.engine.qd.measurement import MeasureGrid, MeasurementArchive
from placeit.engine.qd.optimizers import (
    CmaMae,
    Elites,
    MapElites,
    Optimizer,
    RandomSampler,
    make_optimizer,
    optimizer_from_state,
)
from placeit.schemas.search import (
    METHOD_PARTS,
    OPTIMIZER_PARAMS,
    MethodName,
    OptimizerName,
    SearchParams,
    SearchSpaceName,
    method_of,
    method_parts,
    params_for,
)

D, M = 4, 2
RESOLUTION = (8, 8)
SMALL = SearchParams(batch_size=64, mu=40, lambda_=30, n_emitters=3, emitter_batch=8)
ALL = list(OptimizerName)


def ball_problem(genomes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Success iff ||θ|| < 0.8; measures = first two genes; fitness = −||θ||²."""
    success = np.linalg.norm(genomes, axis=1) < 0.8
    return -np.sum(genomes**2, axis=1), genomes[:, :M].copy(), success


def step(opt: Optimizer, problem=ball_problem) -> np.ndarray:
    genomes = opt.ask()
    fitness, measures, success = problem(genomes)
    opt.tell(genomes, fitness, measures, success)
    return genomes


def build(name: OptimizerName, seed=0, params: SearchParams = SMALL):
    return make_optimizer(name, D, M, RESOLUTION, params, seed)


def expected_batch(opt) -> int:
    if isinstance(opt, RandomSampler):
        return opt.params.batch_size
    if isinstance(opt, MapElites):
        return opt.params.mu if opt.archive.empty else opt.params.lambda_
    return opt.params.n_emitters * opt.params.emitter_batch


def assert_elites_equal(a: Elites, b: Elites) -> None:
    for field in ("genomes", "fitness", "measures", "success", "cell"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))


# -- schemas ---------------------------------------------------------------------------


def test_method_parts_covers_the_ten_methods() -> None:
    assert len(MethodName) == 10
    assert set(METHOD_PARTS) == set(MethodName)
    assert method_parts("rand_sample") == (OptimizerName.RANDOM, SearchSpaceName.NAIVE)
    assert method_parts(MethodName.FACE_ALIGNMENT) == (
        OptimizerName.RANDOM,
        SearchSpaceName.FACE_ALIGNMENT,
    )
    assert method_parts("contact_rand_sample") == (OptimizerName.RANDOM, SearchSpaceName.CONTACT)
    assert method_parts("me_rand") == (OptimizerName.ME_RAND, SearchSpaceName.NAIVE)
    assert method_parts("contact_me_scs") == (OptimizerName.ME_SCS, SearchSpaceName.CONTACT)
    assert method_parts("contact_cma_mae") == (OptimizerName.CMA_MAE, SearchSpaceName.CONTACT)
    for method, (optimizer, space) in METHOD_PARTS.items():
        assert method_of(optimizer, space) is method
    with pytest.raises(ValueError, match="unknown method"):
        method_parts("cma_me")
    with pytest.raises(ValueError, match="only sampled at random"):
        method_of("cma_mae", "pca_alignment")


def test_search_params_defaults_and_validation() -> None:
    params = SearchParams()
    assert (params.batch_size, params.mu, params.lambda_) == (500, 500, 500)
    assert (params.mutation_prob, params.mutation_sigma) == (0.3, 0.1)
    assert (params.n_emitters, params.emitter_batch) == (15, 36)
    assert (params.sigma0, params.alpha, params.f_min) == (0.2, 0.2, -10_000.0)
    assert (params.ranker, params.restart_rule, params.selection_rule) == ("imp", "basic", "mu")
    assert SearchParams(alpha=0.01).alpha == 0.01
    assert SearchParams(restart_rule=50).restart_rule == 50
    for field in SearchParams.model_fields.values():
        assert field.description
    with pytest.raises(pydantic.ValidationError):
        SearchParams(mutation_prob=1.5)
    with pytest.raises(pydantic.ValidationError):
        SearchParams(alpha=0.0)
    with pytest.raises(pydantic.ValidationError):
        SearchParams(f_min=float("-inf"))
    with pytest.raises(pydantic.ValidationError):
        SearchParams(restart_rule=True)
    with pytest.raises(pydantic.ValidationError):
        SearchParams(**{"lambda": 3})  # extra fields are refused
    with pytest.raises(pydantic.ValidationError):
        params.mu = 3  # frozen
    assert SearchParams.model_validate_json(params.model_dump_json()) == params
    assert json.loads(params.model_dump_json())["lambda_"] == 500


# -- the ask/tell contract -------------------------------------------------------------


@pytest.mark.parametrize("name", ALL)
def test_contract_errors(name: OptimizerName) -> None:
    opt = build(name)
    with pytest.raises(RuntimeError, match=r"call ask\(\) before tell\(\)"):
        opt.tell(np.zeros((1, D)), np.zeros(1), np.zeros((1, M)), np.ones(1, dtype=bool))
    genomes = opt.ask()
    n = len(genomes)
    with pytest.raises(RuntimeError, match=r"ask\(\) was called twice"):
        opt.ask()
    fitness, measures, success = ball_problem(genomes)
    with pytest.raises(RuntimeError, match=rf"tell\(\) got 3 results for a batch of {n}"):
        opt.tell(genomes[:3], fitness[:3], measures[:3], success[:3])
    with pytest.raises(RuntimeError, match=rf"got {n - 1} results for a batch of {n}"):
        opt.tell(genomes, fitness[:-1], measures, success)
    with pytest.raises(RuntimeError, match="unchanged and in the same order"):
        opt.tell(genomes[::-1], fitness[::-1], measures[::-1], success[::-1])
    changed = genomes.copy()
    changed[0, 0] = 0.123456
    with pytest.raises(RuntimeError, match="unchanged"):
        opt.tell(changed, fitness, measures, success)
    with pytest.raises(ValueError, match="boolean"):
        opt.tell(genomes, fitness, measures, success.astype(int))
    with pytest.raises(ValueError, match="measures must have shape"):
        opt.tell(genomes, fitness, np.zeros((n, M + 1)), success)
    bad = fitness.copy()
    bad[success] = np.nan
    if success.any():
        with pytest.raises(ValueError, match="above f_min"):
            opt.tell(genomes, bad, measures, success)
    # Errors leave the batch pending: the correct tell still works, and only once.
    assert opt.pending
    opt.tell(genomes, fitness, measures, success)
    assert not opt.pending
    assert (opt.evaluations, opt.iterations) == (n, 1)
    with pytest.raises(RuntimeError, match=r"call ask\(\) before tell\(\)"):
        opt.tell(genomes, fitness, measures, success)


@pytest.mark.parametrize("name", ALL)
def test_ask_returns_a_copy(name: OptimizerName) -> None:
    opt = build(name)
    genomes = opt.ask()
    kept = genomes.copy()
    genomes[:] = 0.0
    opt.tell(kept, *ball_problem(kept))


# pyribs warns when CMA-ES resamples a genome 100 times to stay in the bounds.
@pytest.mark.filterwarnings("ignore:During bounds handling")
@pytest.mark.parametrize("name", ALL)
def test_asks_in_bounds_with_right_shape(name: OptimizerName) -> None:
    # Large steps push offspring and CMA-ES samples against the bounds.
    params = SMALL.model_copy(update={"mutation_sigma": 1.5, "mutation_prob": 1.0, "sigma0": 2.0})
    opt = build(name, params=params)
    assert isinstance(opt, Optimizer)
    assert opt.name is name
    for _ in range(6):
        size = expected_batch(opt)
        genomes = step(opt)
        assert genomes.shape == (size, D)
        assert genomes.dtype == np.float64
        assert np.all(genomes >= -1.0) and np.all(genomes <= 1.0)


def test_map_elites_batches_random_until_the_archive_has_an_elite() -> None:
    opt = MapElites(D, M, RESOLUTION, SMALL, 0)

    def nothing_works(genomes):
        return np.full(len(genomes), np.nan), genomes[:, :M], np.zeros(len(genomes), bool)

    assert len(step(opt, nothing_works)) == SMALL.mu
    assert opt.last_parents is None
    assert len(step(opt, nothing_works)) == SMALL.mu
    assert len(step(opt)) == SMALL.mu
    assert not opt.archive.empty
    assert len(step(opt)) == SMALL.lambda_
    assert opt.last_parents is not None


# -- reproducibility -------------------------------------------------------------------


@pytest.mark.parametrize("name", ALL)
def test_same_seed_same_run_and_different_seed_different_run(name: OptimizerName) -> None:
    a, b, c = build(name, seed=7), build(name, seed=7), build(name, seed=8)
    for _ in range(5):
        ga, gb, gc = step(a), step(b), step(c)
        np.testing.assert_array_equal(ga, gb)
        assert not np.array_equal(ga, gc)
    assert_elites_equal(a.elites(), b.elites())
    assert len(a.elites()) > 0


# Values different from SMALL's for every field, still valid.
OTHER_VALUES = {
    "batch_size": 50,
    "mu": 33,
    "lambda_": 21,
    "mutation_prob": 0.6,
    "mutation_sigma": 0.25,
    "n_emitters": 2,
    "emitter_batch": 5,
    "sigma0": 0.4,
    "alpha": 0.01,
    "f_min": -500.0,
    "ranker": "obj",
    "selection_rule": "filter",
    "restart_rule": 3,
    "cma_x0": "zeros",
    # search-space options (read by the contact space, never by an optimiser)
    "contact_orientation": "cone",
    "contact_axis": (1.0, 0.0, 0.0),
    "face_support": "any",
    "pca_offset": "paper",
}


@pytest.mark.parametrize("name", ALL)
def test_optimizer_params_lists_every_field_that_changes_the_run(name: OptimizerName) -> None:
    assert set(OTHER_VALUES) == set(SearchParams.model_fields)
    read = OPTIMIZER_PARAMS[name]
    assert list(params_for(name, SMALL)) == list(read)
    unread = {k: v for k, v in OTHER_VALUES.items() if k not in read}
    a, b = build(name, seed=3), build(name, seed=3, params=SMALL.model_copy(update=unread))
    for _ in range(4):
        np.testing.assert_array_equal(step(a), step(b))
    for field in read:
        if field == "f_min":
            continue  # only the failure fitness told to the archive; tested elsewhere
        changed = build(name, seed=3, params=SMALL.model_copy(update={field: OTHER_VALUES[field]}))
        reference = build(name, seed=3)
        runs = [[step(opt) for _ in range(15)] for opt in (reference, changed)]
        assert any(
            x.shape != y.shape or not np.array_equal(x, y) for x, y in zip(*runs, strict=True)
        ), f"{name}: changing {field} did not change the genomes"


def test_seed_can_be_a_generator_or_seed_sequence() -> None:
    for name in ALL:
        from_gen = [build(name, seed=np.random.default_rng(3)) for _ in range(2)]
        from_seq = [build(name, seed=np.random.SeedSequence(3)) for _ in range(2)]
        np.testing.assert_array_equal(from_gen[0].ask(), from_gen[1].ask())
        np.testing.assert_array_equal(from_seq[0].ask(), from_seq[1].ask())
    with pytest.raises(TypeError, match="seed must be"):
        build(OptimizerName.RANDOM, seed=1.5)
    with pytest.raises(ValueError, match="unknown optimizer"):
        make_optimizer("cma_me", D, M, RESOLUTION, SMALL, 0)
    with pytest.raises(TypeError, match="SearchParams"):
        RandomSampler(D, M, RESOLUTION, {"batch_size": 3}, 0)
    with pytest.raises(ValueError, match="resolution"):
        RandomSampler(D, M, (2, 2, 2), SMALL, 0)


# -- archive invariants ----------------------------------------------------------------


@pytest.mark.parametrize("name", ALL)
def test_archive_holds_the_best_success_per_cell(name: OptimizerName) -> None:
    opt = build(name, seed=1)
    reference = MeasurementArchive(RESOLUTION, M, f_min=SMALL.f_min)
    for _ in range(8):
        genomes = opt.ask()
        fitness, measures, success = ball_problem(genomes)
        opt.tell(genomes, fitness, measures, success)
        reference.add(measures, fitness, success)

    elites = opt.elites()
    if name is OptimizerName.ME_SCS:
        elites = elites.successful()  # this problem's failures have measures too
    else:
        assert elites.success.all()
    assert np.all(np.diff(elites.cell) > 0)  # one elite per cell, ordered by cell
    assert elites.cell.dtype == np.int64
    np.testing.assert_array_equal(elites.cell, MeasureGrid(RESOLUTION).cell_of(elites.measures))
    # Each elite is what its genome evaluates to, and it is the best success of its cell.
    fitness, measures, success = ball_problem(elites.genomes)
    assert success.all()
    np.testing.assert_array_equal(elites.fitness, fitness)
    np.testing.assert_array_equal(elites.measures, measures)
    best = reference.data()
    np.testing.assert_array_equal(elites.cell, best["cell"])
    np.testing.assert_array_equal(elites.fitness, best["fitness"])
    with pytest.raises(ValueError):
        elites.fitness[0] = 1.0  # elites are read-only


def scs_optimizer(lambda_: int = 5) -> MapElites:
    params = SearchParams(mu=5, lambda_=lambda_, mutation_prob=0.0, f_min=-1000.0)
    return MapElites(2, 2, (2, 2), params, 0, selection="scs")


# One measure inside each cell of the 2 x 2 grid, and a failure that has no measures.
A, B, C, E = (-0.5, -0.5), (-0.5, 0.5), (0.5, -0.5), (0.5, 0.5)
NO_MEASURE = (np.nan, np.nan)
Row = tuple[tuple[float, float], float, bool]


def tell_rows(opt: MapElites, rows: list[Row], genomes: np.ndarray | None = None) -> np.ndarray:
    """Tells hand-made (measures, fitness, success) results for the asked genomes."""
    genomes = opt.ask() if genomes is None else genomes
    assert len(genomes) == len(rows)
    measures = np.array([r[0] for r in rows], dtype=float)
    fitness = np.array([r[1] for r in rows], dtype=float)
    success = np.array([r[2] for r in rows], dtype=bool)
    opt.tell(genomes, fitness, measures, success)
    return genomes


def cell_table(opt: MapElites) -> dict[tuple[float, float], tuple[bool, float]]:
    """{measure of the cell: (success, fitness)}; NaN fitness shown as -inf."""
    elites = opt.elites()
    names = {int(MeasureGrid((2, 2)).cell_of(np.array([x]))[0]): x for x in (A, B, C, E)}
    return {
        names[int(c)]: (bool(s), -np.inf if np.isnan(f) else float(f))
        for c, s, f in zip(elites.cell, elites.success, elites.fitness, strict=True)
    }


def test_me_scs_precedence_rules() -> None:
    opt = scs_optimizer()
    first = tell_rows(
        opt,
        [
            (A, -5.0, False),  # a failure may take an empty cell
            (B, np.nan, False),  # ... even without a fitness
            (C, -1.0, True),
            (NO_MEASURE, np.nan, False),  # a failure without measures cannot be placed
            (C, -0.1, False),  # within a batch, the success wins over a fitter failure
        ],
    )
    assert cell_table(opt) == {A: (False, -5.0), B: (False, -np.inf), C: (True, -1.0)}
    elites = opt.elites()
    np.testing.assert_array_equal(elites.genomes[elites.success], first[2:3])

    tell_rows(
        opt,
        [
            (A, -100.0, True),  # a success replaces a failure, however unfit
            (C, 0.0, False),  # a failure never replaces a success, however fit
            (B, -3.0, False),  # between failures the fitter wins (NaN is the least fit)
            (C, -2.0, True),  # between successes the fitter wins: -1 stays
            (NO_MEASURE, np.nan, False),
        ],
    )
    assert cell_table(opt) == {A: (True, -100.0), B: (False, -3.0), C: (True, -1.0)}

    tell_rows(
        opt,
        [
            (B, -4.0, False),  # a less fit failure does not replace a failure
            (B, -3.0, False),  # a tie keeps the incumbent
            (C, -0.5, True),  # a fitter success replaces a success
            (E, -1.0, False),
            (E, -50.0, True),  # in a new cell, the success wins within the batch
        ],
    )
    assert cell_table(opt) == {
        A: (True, -100.0),
        B: (False, -3.0),
        C: (True, -0.5),
        E: (True, -50.0),
    }
    assert len(opt.elites().successful()) == 3


def test_me_scs_parents_are_successful_elites_when_there_are_any() -> None:
    opt = scs_optimizer(lambda_=50)
    first = tell_rows(
        opt,
        [
            (A, -1.0, False),
            (B, -2.0, False),
            (C, -3.0, False),
            (E, -4.0, False),
            (NO_MEASURE, np.nan, False),
        ],
    )
    # No success yet: parents are drawn among the failed elites (all four of them).
    children = opt.ask()
    np.testing.assert_array_equal(children, opt.last_parents)  # mutation_prob = 0
    assert {tuple(g) for g in children} == {tuple(g) for g in first[:4]}

    # One success arrives: from then on, every parent is that success.
    rows: list[Row] = [(A, -1.0, False)] * 50
    rows[17] = (B, -1.0, True)
    tell_rows(opt, rows, genomes=children)
    winner = children[17]
    np.testing.assert_array_equal(opt.parent_pool(), winner[None, :])
    children = opt.ask()
    np.testing.assert_array_equal(opt.last_parents, np.repeat(winner[None, :], 50, axis=0))
    np.testing.assert_array_equal(children, opt.last_parents)


def test_me_rand_parents_are_elites_and_mutation_matches_params() -> None:
    params = SearchParams(mu=200, lambda_=2000, mutation_prob=0.3, mutation_sigma=0.1)

    def small_ball(genomes):  # elites lie 5 sigma away from the bounds: no clipping
        fitness, measures, _ = ball_problem(genomes)
        return fitness, measures, np.linalg.norm(genomes, axis=1) < 0.5

    opt = MapElites(D, M, RESOLUTION, params, 5)
    step(opt, small_ball)
    genomes = opt.ask()
    parents = opt.last_parents
    assert {tuple(p) for p in parents} <= {tuple(g) for g in opt.elites().genomes}
    changed = genomes != parents
    assert 0.27 < changed.mean() < 0.33
    assert np.std((genomes - parents)[changed]) == pytest.approx(0.1, rel=0.1)
    assert np.mean((genomes - parents)[changed]) == pytest.approx(0.0, abs=0.01)

    zero = MapElites(D, M, RESOLUTION, params.model_copy(update={"mutation_sigma": 0.0}), 5)
    step(zero, small_ball)
    np.testing.assert_array_equal(zero.ask(), zero.last_parents)  # zero noise copies parents


def test_cma_mae_survives_batches_without_any_success() -> None:
    # pyribs 0.12 would raise IndexError here: an all-failure batch is "flat", the emitter
    # restarts, and restarting samples an elite from the empty archive.
    opt = CmaMae(D, M, RESOLUTION, SMALL, 0)

    def nothing_works(genomes):
        return (
            np.full(len(genomes), np.nan),
            np.full((len(genomes), M), np.nan),
            np.zeros(len(genomes), bool),
        )

    for _ in range(3):
        genomes = step(opt, nothing_works)
        assert np.all(np.abs(genomes) <= 1.0)
    assert all(e.restarts >= 1 for e in opt.scheduler.emitters)
    assert len(opt.elites()) == 0
    assert opt.archive.empty and opt.result_archive.empty
    step(opt)
    assert len(opt.elites()) > 0


def test_cma_mae_beats_random_sampling_when_success_is_rare() -> None:
    # Success iff θ lies in a small ball off the centre (~0.5 % of the box); the measures
    # spread the ball's first two coordinates over the whole measure space.
    centre, radius = np.array([0.5, -0.4, 0.3, 0.5]), 0.35

    def rare(genomes):
        success = np.linalg.norm(genomes - centre, axis=1) < radius
        measures = np.clip((genomes[:, :M] - centre[:M]) / radius, -1.0, 1.0)
        measures[~success] = np.nan  # failures do not say where they landed
        return -np.sum((genomes - centre) ** 2, axis=1), measures, success

    coverage = {}
    for name in (OptimizerName.RANDOM, OptimizerName.CMA_MAE):
        opt = make_optimizer(name, D, M, (20, 20), SearchParams(batch_size=540), 0)
        yardstick = MeasurementArchive((20, 20), M)
        while opt.evaluations < 20 * 540:
            genomes = opt.ask()
            fitness, measures, success = rare(genomes)
            opt.tell(genomes, fitness, measures, success)
            yardstick.add(measures, fitness, success)
        assert yardstick.evaluations == 20 * 540
        coverage[name] = yardstick.coverage
    assert coverage[OptimizerName.RANDOM] < 0.3
    assert coverage[OptimizerName.CMA_MAE] > 0.5
    assert coverage[OptimizerName.CMA_MAE] > 3 * coverage[OptimizerName.RANDOM]


# -- checkpoints -----------------------------------------------------------------------


@pytest.mark.parametrize("name", ALL)
def test_state_round_trip_continues_identically(name: OptimizerName) -> None:
    opt = build(name, seed=3)
    for _ in range(3):
        step(opt)
    restored = type(opt).from_state(opt.state())
    assert_elites_equal(restored.elites(), opt.elites())
    assert (restored.evaluations, restored.iterations) == (opt.evaluations, opt.iterations)
    for _ in range(3):
        np.testing.assert_array_equal(step(restored), step(opt))
    assert_elites_equal(restored.elites(), opt.elites())

    # A checkpoint taken between ask and tell keeps the pending batch.
    pending = opt.ask()
    again = optimizer_from_state(opt.state())
    assert again.pending
    again.tell(pending, *ball_problem(pending))
    opt.tell(pending, *ball_problem(pending))
    np.testing.assert_array_equal(again.ask(), opt.ask())


def test_state_errors() -> None:
    blob = build(OptimizerName.RANDOM).state()
    with pytest.raises(TypeError, match="optimizer_from_state"):
        CmaMae.from_state(blob)
    with pytest.raises(ValueError, match="not an optimizer state"):
        RandomSampler.from_state(b"garbage")
    with pytest.raises(ValueError, match="not an optimizer state"):
        RandomSampler.from_state(pickle.dumps({"format": "other"}))


def test_state_stores_only_occupied_cells() -> None:
    # pyribs preallocates one row per cell: 10^6 cells x (4 + 2 + 2) float64 ≈ 64 MB.
    opt = RandomSampler(D, 6, (10,) * 6, SMALL, 0)

    def six_measures(genomes):
        fitness, _, success = ball_problem(genomes)
        return fitness, np.concatenate([genomes, genomes[:, :2]], axis=1), success

    step(opt, six_measures)
    blob = opt.state()
    assert len(blob) < 100_000
    restored = RandomSampler.from_state(blob)
    assert_elites_equal(restored.elites(), opt.elites())
    np.testing.assert_array_equal(step(restored, six_measures), step(opt, six_measures))


def test_pyribs_cma_es_kernels_use_numba_s_disk_cache() -> None:
    # Compiled once per machine, not once per process (≈ 5 s of CPU each).
    from numba.core.caching import NullCache
    from ribs.emitters.opt._cma_es import CMAEvolutionStrategy

    from placeit.engine.qd import optimizers

    for name in optimizers._CMA_ES_KERNELS:
        kernel = getattr(CMAEvolutionStrategy, name)
        assert not isinstance(kernel._cache, NullCache), name
