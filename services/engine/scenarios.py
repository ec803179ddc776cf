"""The built-in scenario library: the paper's eight simulated scenarios plus bowl-on-plate."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from placeit.schemas.scenario import ScenarioSpec

#: The built-in scenarios, in the paper's order, and their kind. Each is a scenario file,
#: ``assets/scenarios/<name>.yaml``, written as a user's scenario file would be.
_KINDS: dict[str, str] = {
    "banana-on-table": "table-top",
    "mug-on-table": "table-top",
    "power-drill-on-table": "table-top",
    "stack-bowl": "stacking",
    "peg-in-hole": "insertion",
    "spoon-in-mug": "insertion",
    "screwdriver-on-support": "insertion",
    "hanging-mug": "hanging",
    "bowl-on-plate": "stacking",
}


def _builtin_file(name: str) -> Path:
    return Path(str(resources.files("placeit.engine") / "assets" / "scenarios" / f"{name}.yaml"))


def builtin_scenario_names() -> list[str]:
    """Names of the built-in scenarios, in the paper's order."""
    return list(_KINDS)


def scenario_kind(name: str) -> str:
    """table-top, stacking, insertion or hanging."""
    return _KINDS[name]


def builtin_scenario(name: str) -> ScenarioSpec:
    """The built-in scenario ``name``.

    Raises:
        KeyError: unknown name; the message lists the valid ones.
    """
    if name not in _KINDS:
        raise KeyError(
            f"unknown scenario {name!r}; built-in scenarios are: {', '.join(_KINDS)} "
            "(or give the path of a scenario YAML file)"
        )
    return ScenarioSpec.from_yaml(_builtin_file(name))


def load_scenario(name_or_path: str) -> ScenarioSpec:
    """A built-in scenario by name, or a scenario YAML file by path.

    Raises:
        KeyError: neither a built-in name nor an existing file.
        ValueError: the file does not validate.
    """
    if name_or_path in _KINDS:
        return builtin_scenario(name_or_path)
    path = Path(name_or_path)
    if path.suffix.lower() in {".yaml", ".yml"} or path.exists():
        if not path.is_file():
            raise KeyError(f"scenario file not found: {path}")
        return ScenarioSpec.from_yaml(path)
    return builtin_scenario(name_or_path)
