"""YAML of local spec and scenario files, with the numbers a person writes read as numbers.

PyYAML follows YAML 1.1, where ``1e-6`` and ``1e6`` (no dot) are strings. The spec
models are strict (:mod:`placeit.schemas.numbers`: a string is never a number), so
such a value would be refused; :func:`load_yaml` reads them as YAML 1.2 does, as
floats. Everything else is :func:`yaml.safe_load`.
"""

from __future__ import annotations

import re
from typing import Any

import yaml

__all__ = ["load_yaml"]

_FLOAT = re.compile(
    r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
    |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
    |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
    |[-+]?\.(?:inf|Inf|INF)
    |\.(?:nan|NaN|NAN))$""",
    re.VERBOSE,
)


class _Loader(yaml.SafeLoader):
    """``yaml.SafeLoader`` whose float resolver also matches ``1e-6`` and ``1e6``."""


_Loader.yaml_implicit_resolvers = {
    first: [(tag, regexp) for tag, regexp in resolvers if tag != "tag:yaml.org,2002:float"]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
_Loader.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT, list("-+0123456789."))


def load_yaml(text: str) -> Any:
    """Parses YAML text as :func:`yaml.safe_load` does, with ``1e-6`` a float.

    Raises:
        yaml.YAMLError: The text is not YAML.
    """
    return yaml.load(text, Loader=_Loader)
