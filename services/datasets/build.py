"""Arrow tables of a dataset from engine results (schemas in ``placeit.schemas.datasets``)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from placeit.engine.crosscheck import exported_robust
from placeit.engine.drops import DropResults
from placeit.engine.stability import StabilityResults
from placeit.schemas.datasets import CROSSCHECK_PREFIX, EVALUATIONS_SCHEMA, PLACEMENTS_SCHEMA
from placeit.schemas.jobs import RobustIn

CrossCheckColumns = Mapping[str, "np.ndarray | None"]
"""The cross-check columns of the placements (``mj_*`` or ``bt_*``), by name (e.g.
``CrossCheckResults.columns()``)."""

_CROSSCHECK_PREFIXES = tuple(f"{p}_" for p in CROSSCHECK_PREFIX.values())


def _nullable(values: np.ndarray, valid: np.ndarray) -> pa.Array:
    return pa.array(values, mask=~valid)


@dataclass(frozen=True)
class EvaluationRows:
    """Evaluations of one job, as the rows of a dataset table.

    Attributes:
        scenario: scenario name.
        method: search method name.
        seed: job seed.
        eval_index: (n,) evaluation indices.
        genomes: (n, d) genomes.
        drops: the n outcomes.
        cells: (n,) measurement-archive cells (-1 when none).

    Raises:
        ValueError: the arrays do not have one row per outcome.
    """

    scenario: str
    method: str
    seed: int
    eval_index: np.ndarray
    genomes: np.ndarray
    drops: DropResults
    cells: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.drops)
        if not (len(self.eval_index) == len(self.genomes) == len(self.cells) == n):
            raise ValueError("eval_index, genomes, cells and drops must have the same length")


def _columns(rows: EvaluationRows, stability: StabilityResults | None) -> dict[str, pa.Array]:
    scenario, method, seed = rows.scenario, rows.method, rows.seed
    eval_index, genomes, drops, cells = rows.eval_index, rows.genomes, rows.drops, rows.cells
    n = len(drops)
    simulated = np.isfinite(drops.variance)
    cols: dict[str, pa.Array] = {
        "scenario": pa.array([scenario] * n, pa.string()),
        "method": pa.array([method] * n, pa.string()),
        "seed": pa.array(np.full(n, seed, dtype=np.int64)),
        "eval_index": pa.array(np.asarray(eval_index, dtype=np.int64)),
    }
    for prefix, pos, quat in (
        ("", drops.final_pos, drops.final_quat),
        ("init_", drops.init_pos, drops.init_quat),
    ):
        for k, axis in enumerate("xyz"):
            cols[f"{prefix}pos_{axis}"] = pa.array(pos[:, k])
        for k, axis in enumerate("xyzw"):
            cols[f"{prefix}quat_{axis}"] = pa.array(quat[:, k])
    cols["fitness"] = _nullable(drops.fitness, simulated)
    cols["variance"] = _nullable(drops.variance, simulated)
    cols["cell"] = _nullable(np.asarray(cells, dtype=np.int64), simulated & (cells >= 0))
    for k in range(6):
        cols[f"m{k}"] = _nullable(drops.measures[:, k], simulated)
    cols["genome"] = pa.array(list(np.asarray(genomes, dtype=np.float64)), pa.list_(pa.float64()))
    cols["steps"] = pa.array(drops.steps.astype(np.int32))
    if stability is None:
        cols["robust"] = pa.nulls(n, pa.bool_())
        for name in ("dr_variance_mean", "dr_variance_max", "dr_returned"):
            cols[name] = pa.nulls(n, pa.float64())
    else:
        cols["robust"] = pa.array(stability.robust)
        # NaN (nothing to report, e.g. no trial ran to its end) is stored as null.
        for name, values in (
            ("dr_variance_mean", stability.variance_mean),
            ("dr_variance_max", stability.variance_max),
            ("dr_returned", stability.returned),
        ):
            cols[name] = _nullable(values, ~np.isnan(values))
    return cols


def evaluations_table(rows: EvaluationRows) -> pa.Table:
    """Every evaluation with its status (``EVALUATIONS_SCHEMA``), one row per evaluation."""
    cols = _columns(rows, None)
    cols["status"] = pa.array(rows.drops.status_names(), pa.string())
    return pa.Table.from_pydict(cols, schema=EVALUATIONS_SCHEMA)


def placements_table(
    rows: EvaluationRows,
    stability: StabilityResults | None,
    crosscheck: CrossCheckColumns | None = None,
    valid_grasps: pa.Array | None = None,
    *,
    robust_in: RobustIn = "search_engine",
) -> pa.Table:
    """One row per placement with its DR and cross-check statistics (``PLACEMENTS_SCHEMA``).

    Args:
        rows: the k placements' evaluations.
        stability: their DR results (None: DR did not run).
        crosscheck: their other-engine columns (``mj_*`` of a Bullet job, ``bt_*`` of
            a MuJoCo one; the absent ones are null; None: not run).
        valid_grasps: (k,) int64 valid grasp–place pairs per placement, null where not
            paired (None: QDGP did not run; all null).
        robust_in: what ``robust`` asks (:data:`~placeit.schemas.jobs.RobustIn`):
            ``both_engines``, the DR label in both engines (``stability``'s and the
            cross-check's); ``search_engine``, ``stability``'s alone. The search
            engine's own label is ``robust_search_engine`` either way.

    Raises:
        ValueError: a cross-check column the schema lacks, ``valid_grasps`` of another
            length, or ``both_engines`` with DR results but no DR label of the other engine.
    """
    cols = _columns(rows, stability)
    k = len(rows.drops)
    cols["dr_trials_run"] = (
        pa.nulls(k, pa.int32())
        if stability is None
        else pa.array(np.asarray(stability.trials_run, dtype=np.int32))
    )
    cols["dr_steps_run"] = (
        pa.nulls(k, pa.int64())
        if stability is None
        else pa.array(np.asarray(stability.steps_run, dtype=np.int64))
    )
    checked = dict(crosscheck or {})
    unknown = set(checked) - set(PLACEMENTS_SCHEMA.names)
    if unknown:
        raise ValueError(f"cross-check columns not in the placements schema: {sorted(unknown)}")
    for field in PLACEMENTS_SCHEMA:
        if field.name.startswith(_CROSSCHECK_PREFIXES):
            values = checked.get(field.name)
            if values is None:
                cols[field.name] = pa.nulls(k, field.type)
            elif pa.types.is_floating(field.type):
                cols[field.name] = _nullable(
                    np.asarray(values, dtype=np.float64), ~np.isnan(values)
                )
            else:
                cols[field.name] = pa.array(np.asarray(values), field.type)
    agree = None
    other = next(
        (
            checked[f"{p}_robust"]
            for p in CROSSCHECK_PREFIX.values()
            if checked.get(f"{p}_robust") is not None
        ),
        None,
    )
    if stability is not None and other is not None:
        agree = pa.array(np.asarray(stability.robust) & np.asarray(other))
    cols["engines_agree"] = agree if agree is not None else pa.nulls(k, pa.bool_())
    cols["robust_search_engine"] = cols["robust"]
    if stability is not None:
        cols["robust"] = pa.array(exported_robust(stability.robust, other, robust_in))
    if valid_grasps is not None and len(valid_grasps) != k:
        raise ValueError(f"{k} placements but valid_grasps for {len(valid_grasps)}")
    cols["valid_grasps"] = pa.nulls(k, pa.int64()) if valid_grasps is None else valid_grasps
    return pa.Table.from_pydict(cols, schema=PLACEMENTS_SCHEMA)
