"""Re-simulate a dataset's placements from its files alone and compare with its labels.

``placeit verify DATASET --physics`` runs :func:`verify_physics`: a sample of the
placements is put back at its stored poses (object frame in the support frame) in a
scene rebuilt from the dataset's own scenario (a bundle's ``scenario.yaml``, or the
``scenario_spec`` metadata), left at rest for 1 s, then DR-tested with the dataset's
own perturbation draws (regenerated from its seed: the same axis and sign per trial).
The result is compared with what the dataset says:

* in the engine that made the data (the scenario's ``sim.engine``): every placement
  must stay (≤ 5 mm, ≤ 5°) and get its stored DR label again (``robust_search_engine``;
  ``robust`` in datasets before schema 1.6), and the stored ``robust`` must follow
  from the stored labels by the dataset's ``robust_in`` (both engines: its own and the
  cross-check's);
* in the other engine: the stored cross-check (``mj_stays`` / ``mj_robust`` of a
  Bullet dataset checked in MuJoCo, ``bt_stays`` / ``bt_robust`` of a MuJoCo one
  checked in Bullet) when the dataset has one, else the labels of the engine that
  made it (then the figure is how far the two engines agree).

Both engines re-simulate with the cross-check's own rule
(:meth:`~placeit.engine.evaluator_base.EvaluatorBase.crosscheck`,
:class:`~placeit.engine.crosscheck.CrossCheckParams`).

The verdict has two parts. The share of sampled placements whose re-simulated labels
all equal the stored ones (``agreement``) must reach ``min_agreement``
(:data:`DEFAULT_MIN_AGREEMENT`): re-simulating with the same engine version is
deterministic, so below 99 % the files, the meshes or the engine changed. And at most
``max_disagreements`` (default 0) of the disagreeing placements may have *moved*: been
stored as staying but left their pose by more than the "stays" tolerance (5 mm or 5°
in 1 s) when put back. A few poses moved into the air hide inside 1 % of a large
dataset; a stored placement that does not rest where it says is never noise. Every
disagreeing placement is reported (:class:`Disagreement`): its ``eval_index``, which
labels differ and how far it moved.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq

from placeit.datasets.analysis import data_file, read_metadata, scenario_of
from placeit.engine.crosscheck import COLUMN_PREFIX, Engine, exported_robust, other_engine
from placeit.engine.evaluator import open_evaluator
from placeit.engine.scene import resolve_scenario
from placeit.engine.stability import draw_perturbations
from placeit.schemas.datasets import PLACEMENTS_FILE
from placeit.schemas.layout import stage_seed

__all__ = [
    "DEFAULT_MAX_DISAGREEMENTS",
    "DEFAULT_MIN_AGREEMENT",
    "Disagreement",
    "PhysicsReport",
    "verify_physics",
]

DEFAULT_MIN_AGREEMENT = 0.99
"""Below this share of placements whose re-simulated labels equal the stored ones,
``placeit verify --physics`` exits 1 (our choice: re-simulation is deterministic, so
an honest dataset re-simulated in the engine and version that made it agrees on 100 %;
1 % leaves room for another CPU's floating point)."""

DEFAULT_MAX_DISAGREEMENTS = 0
"""Disagreeing placements that moved beyond the "stays" tolerance that
``placeit verify --physics`` accepts (our choice: none; such a placement is not a
resting pose, whatever the share of the others)."""


@dataclass(frozen=True)
class Disagreement:
    """One sampled placement whose re-simulated labels differ from the stored ones.

    Attributes:
        eval_index: the placement's ``eval_index``.
        differs: the labels that differ (``"stays"``, ``"robust"``).
        stored_stays: whether the dataset says it stays (Bullet: every placement does).
        stays: whether it stayed when re-simulated.
        stored_robust: the stored DR label (None: none compared).
        robust: the re-simulated DR label (None: none compared).
        moved_m: how far the object frame's origin moved in the 1 s at rest, m.
        turned_deg: how far it turned in that second, degrees.
    """

    eval_index: int
    differs: tuple[str, ...]
    stored_stays: bool
    stays: bool
    stored_robust: bool | None
    robust: bool | None
    moved_m: float
    turned_deg: float

    @property
    def moved_beyond_tolerance(self) -> bool:
        """Stored as staying, but it left its pose by more than the "stays" tolerance."""
        return self.stored_stays and not self.stays

    def describe(self) -> str:
        """One line: ``eval_index 12: stays stored True, re-simulated False; moved …``."""
        parts = [f"stays stored {self.stored_stays}, re-simulated {self.stays}"]
        if "robust" in self.differs:
            parts.append(f"robust stored {self.stored_robust}, re-simulated {self.robust}")
        return (
            f"eval_index {self.eval_index}: {'; '.join(parts)}; moved "
            f"{1000 * self.moved_m:.1f} mm, turned {self.turned_deg:.1f}°"
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {
            **dataclasses.asdict(self),
            "differs": list(self.differs),
            "moved_beyond_tolerance": self.moved_beyond_tolerance,
        }


@dataclass(frozen=True)
class PhysicsReport:
    """What re-simulating a sample of a dataset's placements found.

    Attributes:
        engine: the engine re-simulated in.
        compared_with: whose stored labels: ``bullet`` or ``mujoco`` (the main labels
            of the engine that made the dataset, or its cross-check in the other).
        sampled: placements re-simulated.
        of: placements in the dataset.
        stays: share of the sample that stayed where stored.
        stays_agreement: share whose "stays" equals the stored one.
        robust_agreement: share whose DR label equals the stored one (None: no labels).
        agreement: share with every label equal.
        threshold: the ``min_agreement`` asked for.
        max_disagreements: the disagreeing placements that moved beyond the "stays"
            tolerance accepted.
        disagreements: every sampled placement whose labels differ, in
            ``eval_index`` order.
    """

    engine: str
    compared_with: str
    sampled: int
    of: int
    stays: float
    stays_agreement: float
    robust_agreement: float | None
    agreement: float
    threshold: float
    max_disagreements: int = DEFAULT_MAX_DISAGREEMENTS
    disagreements: list[Disagreement] = field(default_factory=list)

    @property
    def moved(self) -> int:
        """Disagreeing placements that moved beyond the "stays" tolerance."""
        return sum(d.moved_beyond_tolerance for d in self.disagreements)

    @property
    def ok(self) -> bool:
        """The agreement reaches the threshold and at most ``max_disagreements`` moved."""
        return self.agreement >= self.threshold and self.moved <= self.max_disagreements

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {
            **self.__dict__,
            "disagreements": [d.to_dict() for d in self.disagreements],
            "moved": self.moved,
            "ok": self.ok,
        }


def _dr_draws(meta: dict[str, Any], n: int, trials: int) -> Any:
    """The dataset's DR perturbations of its n placements, from its seed."""
    key = int((meta.get("stage_seed_keys") or {}).get("dr", 1))
    seed = stage_seed(int(meta["seed"]), key)
    return draw_perturbations(np.random.default_rng(seed), n, trials)


def verify_physics(
    dataset_dir: Path,
    *,
    engine: Engine = "mujoco",
    sample: int = 200,
    seed: int = 0,
    mesh_dir: Path | None = None,
    min_agreement: float = DEFAULT_MIN_AGREEMENT,
    max_disagreements: int = DEFAULT_MAX_DISAGREEMENTS,
) -> PhysicsReport:
    """Re-simulate ``sample`` random placements of a dataset and compare their labels.

    Args:
        dataset_dir: a dataset folder or bundle.
        engine: ``bullet`` or ``mujoco``.
        sample: placements to re-simulate (all when fewer).
        seed: seeds the choice of the sample.
        mesh_dir: uploaded-mesh store (for ``mesh_id`` meshes).
        min_agreement: the share of agreeing placements :attr:`PhysicsReport.ok` needs.
        max_disagreements: the disagreeing placements that moved beyond the "stays"
            tolerance :attr:`PhysicsReport.ok` accepts.

    Raises:
        AnalysisError: not a dataset, or its scenario cannot be found.
        MeshError: a mesh cannot be loaded.
        ValueError: ``sample`` < 1, ``max_disagreements`` < 0 or an unknown engine.
    """
    if sample < 1:
        raise ValueError(f"sample must be at least 1 placement, got {sample}")
    if max_disagreements < 0:
        raise ValueError(f"max_disagreements must be at least 0, got {max_disagreements}")
    if engine not in ("bullet", "mujoco"):
        raise ValueError(f"engine must be 'bullet' or 'mujoco', got {engine!r}")
    meta = read_metadata(dataset_dir)
    table = pq.read_table(data_file(dataset_dir, PLACEMENTS_FILE))
    n = table.num_rows
    rows = np.sort(np.random.default_rng(seed).permutation(n)[: min(sample, n)])
    columns = {
        name: table.column(name).to_numpy(zero_copy_only=False) for name in table.column_names
    }
    pos = np.column_stack([columns[f"pos_{a}"] for a in "xyz"])[rows]
    quat = np.column_stack([columns[f"quat_{a}"] for a in "xyzw"])[rows]
    resolved = resolve_scenario(scenario_of(dataset_dir, mesh_dir), mesh_dir=mesh_dir)
    # The engine that made the data gave robust_search_engine (robust before schema 1.6;
    # robust may now also need the other engine's label: robust_in both_engines).
    own = "robust_search_engine" if "robust_search_engine" in table.column_names else "robust"
    stored_robust = table.column(own)
    has_dr = stored_robust.null_count == 0 and n > 0
    perturbations = _dr_draws(meta, n, resolved.spec.dr.trials).rows(rows) if has_dr else None
    stays, robust, moved_m, turned = _resimulate(resolved, engine, pos, quat, perturbations)

    compared_with = resolved.spec.sim.engine  # the engine that made the dataset
    expected_stays = np.ones(len(rows), dtype=bool)  # every placement is a resting success
    expected_robust = stored_robust.to_numpy(zero_copy_only=False)[rows] if has_dr else None
    stays_col, robust_col = (f"{COLUMN_PREFIX[engine]}_{s}" for s in ("stays", "robust"))
    if engine != compared_with and _filled(table, stays_col):
        compared_with = engine  # the dataset's own cross-check in this engine
        expected_stays = np.asarray(columns[stays_col], dtype=bool)[rows]
        if has_dr and _filled(table, robust_col):
            expected_robust = np.asarray(columns[robust_col], dtype=bool)[rows]
    same = stays == expected_stays
    robust_same = None if robust is None or expected_robust is None else robust == expected_robust
    if robust_same is not None:  # and robust follows from the labels by the dataset's rule
        robust_same &= _robust_rule_holds(table, columns, meta, resolved.spec.sim.engine)[rows]
    every = same if robust_same is None else same & robust_same
    eval_index = columns["eval_index"][rows]
    disagreements = [
        Disagreement(
            eval_index=int(eval_index[i]),
            differs=tuple(
                label
                for label, differs in (
                    ("stays", not same[i]),
                    ("robust", robust_same is not None and not robust_same[i]),
                )
                if differs
            ),
            stored_stays=bool(expected_stays[i]),
            stays=bool(stays[i]),
            stored_robust=_label(expected_robust if robust_same is not None else None, i),
            robust=_label(robust if robust_same is not None else None, i),
            moved_m=float(moved_m[i]),
            turned_deg=float(np.degrees(turned[i])),
        )
        for i in np.flatnonzero(~every).tolist()
    ]
    return PhysicsReport(
        engine=engine,
        compared_with=compared_with,
        sampled=len(rows),
        of=n,
        stays=float(stays.mean()) if len(rows) else 1.0,
        stays_agreement=float(same.mean()) if len(rows) else 1.0,
        robust_agreement=None if robust_same is None else float(robust_same.mean()),
        agreement=float(every.mean()) if len(rows) else 1.0,
        threshold=min_agreement,
        max_disagreements=max_disagreements,
        disagreements=disagreements,
    )


def _label(labels: np.ndarray | None, i: int) -> bool | None:
    """Label ``i`` of (n,) ``labels`` (None: no labels)."""
    return None if labels is None else bool(labels[i])


def _robust_rule_holds(
    table: Any, columns: dict[str, np.ndarray], meta: dict[str, Any], made_in: str
) -> np.ndarray:
    """(n,) bool: the stored ``robust`` is what the metadata's ``robust_in`` makes of the labels.

    ``both_engines``: ``robust_search_engine`` and the other engine's stored DR label;
    ``search_engine`` (and datasets before schema 1.6, which have no
    ``robust_search_engine``): nothing to derive, always true.
    """
    n = table.num_rows
    if "robust_search_engine" not in table.column_names or meta.get("robust_in") != "both_engines":
        return np.ones(n, dtype=bool)
    other = f"{COLUMN_PREFIX[other_engine(made_in)]}_robust"
    if not _filled(table, other):
        return np.zeros(n, dtype=bool)  # both engines asked for, the other's label missing
    derived = exported_robust(columns["robust_search_engine"], columns[other], "both_engines")
    return np.asarray(columns["robust"], dtype=bool) == derived


def _filled(table: Any, name: str) -> bool:
    """The table has column ``name`` and it holds no null."""
    return name in table.column_names and table.column(name).null_count == 0


def _resimulate(
    resolved: Any, engine: Engine, pos: np.ndarray, quat: np.ndarray, perturbations: Any
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray, np.ndarray]:
    """Poses (n, 3), (n, 4) re-simulated at rest for 1 s, then DR-tested, in ``engine``.

    Returns:
        (n,) stays, (n,) robust (None without perturbations), (n,) distance moved in
        the second at rest (m) and (n,) angle turned in it (rad).
    """
    with open_evaluator(resolved, engine=engine) as evaluator:
        checked = evaluator.crosscheck(pos, quat, perturbations)
    return checked.stays, checked.robust, checked.pos_drift, checked.rot_drift
