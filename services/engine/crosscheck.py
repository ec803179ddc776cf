"""The cross-check of stored placements in the engine the search did not use.

A job searches and DR-tests in one engine (``sim.engine``); its cross-check puts every
placement back at rest at its stored pose in the *other* engine, simulates 1 s, and
DR-tests it there with the same perturbation draws. A Bullet job is checked in MuJoCo
(columns ``mj_*``), a MuJoCo job in Bullet (columns ``bt_*``); ``engines_agree`` is
robust in both. Each evaluator computes it with
:meth:`~placeit.engine.evaluator_base.EvaluatorBase.crosscheck`; this module holds
what the two share and imports no engine.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

from placeit.schemas.datasets import CROSSCHECK_PREFIX, CROSSCHECK_SUFFIXES
from placeit.schemas.jobs import RobustIn

if TYPE_CHECKING:  # placeit.engine.stability loads PyBullet; this module loads no engine
    from placeit.engine.stability import StabilityResults

__all__ = [
    "COLUMN_PREFIX",
    "CROSSCHECK_SUFFIXES",
    "CrossCheckParams",
    "CrossCheckResults",
    "Engine",
    "crosscheck_columns",
    "exported_robust",
    "other_engine",
]

Engine = Literal["bullet", "mujoco"]

COLUMN_PREFIX = CROSSCHECK_PREFIX
"""The prefix of the cross-check's ``placements.parquet`` columns, by checking engine
(the schema's, :data:`placeit.schemas.datasets.CROSSCHECK_PREFIX`)."""


def other_engine(engine: str) -> Engine:
    """The engine a job searched in ``engine`` is cross-checked in.

    Raises:
        ValueError: not ``bullet`` or ``mujoco``.
    """
    if engine == "bullet":
        return "mujoco"
    if engine == "mujoco":
        return "bullet"
    raise ValueError(f"engine must be 'bullet' or 'mujoco', got {engine!r}")


def exported_robust(own: np.ndarray, other: np.ndarray | None, rule: RobustIn) -> np.ndarray:
    """(n,) bool, the placements' ``robust`` label under a job's ``robust_in``.

    Args:
        own: (n,) bool, the DR label in the search's engine (``robust_search_engine``).
        other: (n,) bool, the cross-check's DR label (``mj_robust`` / ``bt_robust``), or
            None when the cross-check ran no DR test (or did not run).
        rule: ``both_engines`` (``own`` ∧ ``other``) or ``search_engine`` (``own``).

    Raises:
        ValueError: ``both_engines`` without the other engine's label.
    """
    own = np.asarray(own, dtype=bool)
    if rule == "search_engine":
        return own
    if other is None:
        raise ValueError(
            "robust_in both_engines needs the other engine's DR label (the cross-check "
            "with DR); use robust_in search_engine without it"
        )
    return own & np.asarray(other, dtype=bool)


def crosscheck_columns(engine: str) -> tuple[str, ...]:
    """The ``placements.parquet`` columns of a cross-check in ``engine`` (``mj_*``, ``bt_*``).

    Raises:
        ValueError: not ``bullet`` or ``mujoco``.
    """
    other_engine(engine)
    return tuple(f"{COLUMN_PREFIX[engine]}_{s}" for s in CROSSCHECK_SUFFIXES)


@dataclass(frozen=True)
class CrossCheckParams:
    """What "stays" means in the cross-check (issue 19), and its early exit.

    The object is put at rest at the stored pose and simulated for ``seconds``; it
    stays when it moved at most ``distance`` and turned at most ``angle``. With
    ``early_exit`` a run ends once the object is *still* — after ``rest_after``
    steps (past the settling of MuJoCo's soft contacts), speeds below
    ``rest_linear_speed`` and ``rest_angular_speed`` and σ over the last
    ``rest_window`` steps below ``rest_variance`` — and the drift is taken there:
    at those speeds the rest of the second adds at most ~10 µm and 0.01°, three
    orders of magnitude below the thresholds (agreement with the full run: RESULTS.md
    §8c for MuJoCo, §8g for Bullet). A pose balanced on an unstable equilibrium never
    gets that still: it drifts away at a growing speed. "Stays" means the same in
    both engines; the stillness thresholds are each engine's
    (:meth:`for_engine`).

    Attributes:
        seconds: simulated time from rest at the stored pose, s.
        distance: largest displacement of the object frame's origin, m.
        angle: largest rotation, rad.
        early_exit: end a run once the object is still.
        rest_after: steps before the first stillness check.
        check_every: steps between checks.
        rest_window: steps over which σ is taken.
        rest_linear_speed: m/s.
        rest_angular_speed: rad/s.
        rest_variance: m² + rad².
    """

    seconds: float = 1.0
    distance: float = 0.005
    angle: float = math.radians(5.0)
    early_exit: bool = True
    rest_after: int = 60
    check_every: int = 10
    rest_window: int = 20
    rest_linear_speed: float = 1e-5
    rest_angular_speed: float = 1e-4
    rest_variance: float = 1e-14

    @classmethod
    def for_engine(cls, engine: str) -> CrossCheckParams:
        """The defaults of a cross-check in ``engine``.

        MuJoCo's are the class defaults. A Bullet body at rest keeps jittering at
        ~1e-5 m/s and 1e-4 rad/s with σ ≈ 1e-11 over 20 steps and does not move on
        average, so MuJoCo's thresholds almost never end a Bullet run. Bullet's are
        10× the speeds and 10⁴× the variance. On 1 787 MuJoCo-searched placements of
        four scenarios every ``stays`` equals the full second's, the drifts differ by at
        most 22 µm, and the whole check is 4–13× cheaper than at full length
        (RESULTS.md §8g).

        Raises:
            ValueError: not ``bullet`` or ``mujoco``.
        """
        if engine == "bullet":
            return cls(rest_linear_speed=1e-4, rest_angular_speed=1e-3, rest_variance=1e-10)
        other_engine(engine)  # raises on an unknown engine
        return cls()

    def __post_init__(self) -> None:
        if self.seconds <= 0.0 or self.distance <= 0.0 or self.angle <= 0.0:
            raise ValueError(
                "seconds, distance and angle of the cross-check must be positive; got "
                f"{self.seconds}, {self.distance}, {self.angle}"
            )
        if self.rest_window < 2 or self.rest_after < self.rest_window or self.check_every < 1:
            raise ValueError(
                "need rest_window ≥ 2, rest_after ≥ rest_window and check_every ≥ 1; got "
                f"{self.rest_window}, {self.rest_after}, {self.check_every}"
            )


@dataclass(frozen=True)
class CrossCheckResults:
    """The cross-check of n stored poses (object frame in the support frame) in one engine.

    Attributes:
        stays: (n,) bool, at rest at the pose it moved at most ``distance`` and
            ``angle`` in ``seconds`` (``mj_stays`` / ``bt_stays``).
        pos_drift: (n,) displacement of the object frame's origin after ``seconds``, m.
        rot_drift: (n,) rotation after ``seconds``, rad.
        stability: the DR test at the stored pose with the given perturbations
            (``robust`` is ``mj_robust`` / ``bt_robust``); None when the job ran no DR test.
        engine: the engine that checked (``mujoco``: columns ``mj_*``; ``bullet``:
            ``bt_*``).
    """

    stays: np.ndarray
    pos_drift: np.ndarray
    rot_drift: np.ndarray
    stability: StabilityResults | None
    engine: Engine = "mujoco"

    def __len__(self) -> int:
        return len(self.stays)

    @property
    def robust(self) -> np.ndarray | None:
        """(n,) bool: the checking engine's DR label (None without a DR test)."""
        return None if self.stability is None else self.stability.robust

    def columns(self) -> dict[str, np.ndarray | None]:
        """The dataset columns, named as in ``placements.parquet``, in input order.

        ``<p>_stays`` (bool), ``<p>_pos_drift`` (m), ``<p>_rot_drift`` (rad),
        ``<p>_robust`` (bool), ``<p>_dr_variance_mean`` and ``<p>_dr_variance_max``
        (m² + rad²), ``<p>_dr_returned`` (fraction of trials), with ``<p>`` the
        engine's :data:`COLUMN_PREFIX`; the DR columns are None without a DR test.
        """
        s = self.stability
        values = (
            self.stays,
            self.pos_drift,
            self.rot_drift,
            None if s is None else s.robust,
            None if s is None else s.variance_mean,
            None if s is None else s.variance_max,
            None if s is None else s.returned,
        )
        return dict(zip(crosscheck_columns(self.engine), values, strict=True))

    @staticmethod
    def concatenate(parts: list[CrossCheckResults]) -> CrossCheckResults:
        """Join batches in order (all from one engine).

        Raises:
            ValueError: no parts, or parts from different engines.
        """
        if not parts:
            raise ValueError("no cross-check batches to join")
        engines = {p.engine for p in parts}
        if len(engines) != 1:
            raise ValueError(f"cross-check batches from different engines: {sorted(engines)}")
        dr = [p.stability for p in parts]
        if any(d is None for d in dr):
            stability = None
        else:
            from placeit.engine.stability import StabilityResults

            stability = StabilityResults.concatenate(dr)
        return CrossCheckResults(
            stays=np.concatenate([p.stays for p in parts]),
            pos_drift=np.concatenate([p.pos_drift for p in parts]),
            rot_drift=np.concatenate([p.rot_drift for p in parts]),
            stability=stability,
            engine=parts[0].engine,
        )
