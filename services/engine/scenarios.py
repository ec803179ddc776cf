"""The built-in scenario library: the paper's eight simulated scenarios plus bowl-on-plate."""

from __future__ import annotations

from pathlib import Path

from placeit.schemas.scenario import ScenarioSpec

_KIND = {
    "table-top": "table-top",
    "stacking": "stacking",
    "insertion": "insertion",
    "hanging": "hanging",
}

# name → (kind, description, spec fields). Masses of generated objects are our choice,
# typical of the real object (steel peg, steel spoon, screwdriver).
_BUILTINS: dict[str, tuple[str, str, dict[str, object]]] = {
    "banana-on-table": (
        "table-top",
        "YCB banana dropped on a 0.6 m square table top.",
        {"object": {"builtin": "banana"}, "support": {"builtin": "table"}},
    ),
    "mug-on-table": (
        "table-top",
        "YCB mug on a 0.6 m square table top.",
        {"object": {"builtin": "mug"}, "support": {"builtin": "table"}},
    ),
    "power-drill-on-table": (
        "table-top",
        "YCB power drill on a 0.6 m square table top.",
        {"object": {"builtin": "power_drill"}, "support": {"builtin": "table"}},
    ),
    "stack-bowl": (
        "stacking",
        "YCB bowl stacked on (or in) a second YCB bowl.",
        {"object": {"builtin": "bowl"}, "support": {"builtin": "bowl"}},
    ),
    "peg-in-hole": (
        "insertion",
        "A 25 mm steel-like peg into a blind hole with 1.5 mm radial clearance.",
        {"object": {"builtin": "peg", "mass": 0.08}, "support": {"builtin": "hole_block"}},
    ),
    "spoon-in-mug": (
        "insertion",
        "A generated spoon put into the YCB mug.",
        {"object": {"builtin": "spoon", "mass": 0.035}, "support": {"builtin": "mug"}},
    ),
    "screwdriver-on-support": (
        "insertion",
        "A generated screwdriver stored tip-down in a rack with three holes.",
        {
            "object": {"builtin": "screwdriver", "mass": 0.09},
            "support": {"builtin": "screwdriver_support"},
        },
    ),
    "hanging-mug": (
        "hanging",
        "The YCB mug hung by its handle on a generated mug tree.",
        {"object": {"builtin": "mug"}, "support": {"builtin": "mug_tree"}},
    ),
    "bowl-on-plate": (
        "stacking",
        "The YCB bowl on a generated dinner plate (the paper's real-world scenario).",
        {"object": {"builtin": "bowl"}, "support": {"builtin": "plate"}},
    ),
}


def builtin_scenario_names() -> list[str]:
    """Names of the built-in scenarios, in the paper's order."""
    return list(_BUILTINS)


def scenario_kind(name: str) -> str:
    """table-top, stacking, insertion or hanging."""
    return _KIND[_BUILTINS[name][0]]


def builtin_scenario(name: str) -> ScenarioSpec:
    """The built-in scenario ``name``.

    Raises:
        KeyError: unknown name; the message lists the valid ones.
    """
    if name not in _BUILTINS:
        raise KeyError(
            f"unknown scenario {name!r}; built-in scenarios are: {', '.join(_BUILTINS)} "
            "(or give the path of a scenario YAML file)"
        )
    _, description, fields = _BUILTINS[name]
    return ScenarioSpec.model_validate({"name": name, "description": description, **fields})


def load_scenario(name_or_path: str) -> ScenarioSpec:
    """A built-in scenario by name, or a scenario YAML file by path.

    Raises:
        KeyError: neither a built-in name nor an existing file.
        ValueError: the file does not validate.
    """
    if name_or_path in _BUILTINS:
        return builtin_scenario(name_or_path)
    path = Path(name_or_path)
    if path.suffix.lower() in {".yaml", ".yml"} or path.exists():
        if not path.is_file():
            raise KeyError(f"scenario file not found: {path}")
        return ScenarioSpec.from_yaml(path)
    return builtin_scenario(name_or_path)
