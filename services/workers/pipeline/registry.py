"""The ordered stage registry: every job stage, found as a module, and what derives from it.

The built-in stages are the modules of :mod:`placeit.workers.pipeline.stages`, each
with one ``STAGE``; modules named in the environment variable ``PLACEIT_STAGE_MODULES``
(comma-separated importable module names, each with a ``STAGE``) are added to them, so
a stage kept outside this package needs no edit here either. From the registry come
the seed keys (:meth:`StageRegistry.seed_keys`, recorded in every dataset), the CLI's
progress labels and counted stages, the stages a job runs, the summary fields and the
report's sections.
"""

from __future__ import annotations

import functools
import importlib
import os
import pkgutil
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from placeit.schemas.jobs import JobSpec
from placeit.workers.pipeline.stage import ReportSection, Stage

__all__ = [
    "FRAME_LABELS",
    "STAGE_MODULES_ENV",
    "StageRegistry",
    "default_registry",
    "discover",
]

STAGE_MODULES_ENV = "PLACEIT_STAGE_MODULES"
"""Environment variable: more stage modules (comma-separated importable names)."""

FRAME_LABELS: Mapping[str, str] = {"prepare": "preparing meshes", "dataset": "writing the dataset"}
"""The pipeline's own steps around the stages (not stages: every job has them)."""


@dataclass(frozen=True)
class StageRegistry:
    """Job stages in run order (see the module docstring).

    Attributes:
        stages: the stages, sorted by ``(after_dataset, order)``.

    Raises:
        ValueError: two stages share a name or a seed key, or there is no ``search``
            stage first.
    """

    stages: tuple[Stage, ...]

    def __post_init__(self) -> None:
        ordered = tuple(sorted(self.stages, key=lambda s: (s.after_dataset, s.order, s.name)))
        object.__setattr__(self, "stages", ordered)
        names = [s.name for s in ordered]
        dupes = sorted({n for n in names if names.count(n) > 1} | (set(names) & set(FRAME_LABELS)))
        if dupes:
            raise ValueError(f"stage names must be unique and not {sorted(FRAME_LABELS)}: {dupes}")
        keys = [s.seed_key for s in ordered if s.seed_key is not None]
        if len(set(keys)) != len(keys) or any(k < 0 for k in keys):
            raise ValueError(f"stage seed keys must be unique and >= 0, got {keys}")
        if not ordered or ordered[0].name != "search":
            raise ValueError("the first stage must be 'search' (every other stage reads it)")

    def names(self) -> tuple[str, ...]:
        """Every step of a job in order: prepare, the stages, dataset, the later stages."""
        before = [s.name for s in self.stages if not s.after_dataset]
        after = [s.name for s in self.stages if s.after_dataset]
        return ("prepare", *before, "dataset", *after)

    def get(self, name: str) -> Stage:
        """The stage called ``name``.

        Raises:
            KeyError: no such stage.
        """
        for stage in self.stages:
            if stage.name == name:
                return stage
        raise KeyError(f"no stage {name!r}; stages: {', '.join(s.name for s in self.stages)}")

    def seed_keys(self) -> dict[str, int]:
        """Each stage's seed child number, by name (stages that draw nothing left out)."""
        return {s.name: s.seed_key for s in self.stages if s.seed_key is not None}

    def labels(self) -> dict[str, str]:
        """What the CLI's progress display calls each step, by name."""
        labels = {s.name: s.label for s in self.stages}
        return {name: FRAME_LABELS.get(name) or labels[name] for name in self.names()}

    def counted(self) -> tuple[str, ...]:
        """The steps whose progress the CLI shows as a count."""
        return tuple(s.name for s in self.stages if s.counted)

    def enabled(self, spec: JobSpec) -> tuple[Stage, ...]:
        """The stages ``spec`` runs, in order."""
        return tuple(s for s in self.stages if s.enabled(spec))

    def report_sections(self, spec: JobSpec | None, dataset_dir: Path) -> list[ReportSection]:
        """The report sections of a dataset's stages.

        ``spec`` None (``placeit report`` of a folder): every stage's own ``report``
        decides from the dataset whether it has something to say.
        """
        sections: list[ReportSection] = []
        for stage in self.stages:
            if stage.report is not None and (spec is None or stage.enabled(spec)):
                sections.extend(stage.report(Path(dataset_dir)))
        return sections


def discover(extra_modules: Iterable[str] = ()) -> StageRegistry:
    """The registry of the built-in stage modules plus ``extra_modules``.

    Raises:
        ImportError: a module cannot be imported.
        ValueError: a module has no ``STAGE``, or the stages clash.
    """
    from placeit.workers.pipeline import stages as package

    names = [f"{package.__name__}.{m.name}" for m in pkgutil.iter_modules(package.__path__)]
    found = []
    for name in [*sorted(names), *extra_modules]:
        module = importlib.import_module(name)
        stage = getattr(module, "STAGE", None)
        if not isinstance(stage, Stage):
            raise ValueError(f"stage module {name} has no STAGE = Stage(...)")
        found.append(stage)
    return StageRegistry(tuple(found))


def default_registry() -> StageRegistry:
    """The built-in stages plus those named in ``PLACEIT_STAGE_MODULES``."""
    raw = os.environ.get(STAGE_MODULES_ENV, "")
    return _registry(tuple(m.strip() for m in raw.split(",") if m.strip()))


@functools.lru_cache(maxsize=8)
def _registry(extra_modules: tuple[str, ...]) -> StageRegistry:
    return discover(extra_modules)
