"""Walks pydantic request models: every scalar leaf reachable from a root model.

A leaf is a place in a JSON body that holds a scalar (``int``, ``float``, ``bool`` or
``str``): a field, or an element of a tuple or list field, found through nested models,
``Optional``, unions, ``Annotated``, tuples and lists. The walk reads the models' own
annotations, so a field added later is walked too.
"""

from __future__ import annotations

import enum
import types
import typing
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Annotated, Any

from pydantic import BaseModel
from pydantic.fields import FieldInfo

Path = tuple[str | int, ...]
SCALARS = (bool, int, float, str)


@dataclass(frozen=True)
class Leaf:
    """One scalar place of a request body.

    Attributes:
        path: JSON keys and list indices from the root model, e.g. ``("qdgp", "hand",
            "palm_com", 0)``.
        kind: the scalar type accepted there (``bool``, ``int``, ``float`` or ``str``).
        metadata: every ``Annotated`` metadata object on the way from the field to it.
        field: the model field that holds it.
        owner: the model that declares that field.
        sequence_default: for an element of a tuple or list, a valid JSON list for the
            whole field (the field's default, else zeros), to put the element in.
    """

    path: Path
    kind: type
    metadata: tuple[Any, ...]
    field: FieldInfo
    owner: type[BaseModel]
    sequence_default: list[Any] | None = None

    @property
    def dotted(self) -> str:
        """The path as the API's errors name a field: ``qdgp.hand.palm_com.0``."""
        return ".".join(str(p) for p in self.path)

    def marker(self, marker_type: type) -> Any:
        """The metadata object of ``marker_type`` on this leaf, or ``None`` if absent."""
        found = [m for m in self.metadata if isinstance(m, marker_type)]
        return found[0] if found else None


def leaves(model: type[BaseModel]) -> list[Leaf]:
    """Every scalar leaf reachable from ``model`` (each path once per scalar kind)."""
    seen: dict[tuple[Path, type], Leaf] = {}
    for leaf in _model_leaves(model, (), ()):
        seen.setdefault((leaf.path, leaf.kind), leaf)
    return list(seen.values())


def _model_leaves(
    model: type[BaseModel], prefix: Path, stack: tuple[type[BaseModel], ...]
) -> Iterator[Leaf]:
    if model in stack:  # a recursive model: its fields were walked already
        return
    for name, info in model.model_fields.items():
        key = info.alias or name
        default = info.get_default(call_default_factory=True)
        yield from _annotation_leaves(
            info.annotation,
            (*prefix, key),
            tuple(info.metadata),
            info,
            model,
            (*stack, model),
            _json_list(default),
        )


def _json_list(value: Any) -> list[Any] | None:
    if isinstance(value, tuple | list):
        return [v.value if isinstance(v, enum.Enum) else v for v in value]
    return None


def _annotation_leaves(
    annotation: Any,
    path: Path,
    metadata: tuple[Any, ...],
    info: FieldInfo,
    owner: type[BaseModel],
    stack: tuple[type[BaseModel], ...],
    sequence_default: list[Any] | None,
) -> Iterator[Leaf]:
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin is Annotated:
        yield from _annotation_leaves(
            args[0], path, (*metadata, *args[1:]), info, owner, stack, sequence_default
        )
    elif origin in (typing.Union, types.UnionType):
        for arg in args:
            yield from _annotation_leaves(arg, path, metadata, info, owner, stack, sequence_default)
    elif origin in (tuple, list):
        items = [a for a in args if a is not Ellipsis] or [Any]
        length = len(args) if (origin is tuple and Ellipsis not in args) else 1
        filler = sequence_default or [_zero(items[min(i, len(items) - 1)]) for i in range(length)]
        for i in range(length):
            yield from _annotation_leaves(
                items[min(i, len(items) - 1)], (*path, i), metadata, info, owner, stack, filler
            )
    elif isinstance(annotation, type) and issubclass(annotation, BaseModel):
        yield from _model_leaves(annotation, path, stack)
    elif isinstance(annotation, type) and issubclass(annotation, enum.Enum):
        return  # a closed set of names: a string that is not one is refused anyway
    elif origin is typing.Literal or annotation is type(None):
        return
    elif annotation in SCALARS:
        yield Leaf(path, annotation, metadata, info, owner, sequence_default)
    elif origin is dict or annotation is dict or annotation is Any:
        raise TypeError(f"{owner.__name__} field {path}: a free-form {annotation} in a request")
    else:
        raise TypeError(f"{owner.__name__} field {path}: cannot walk {annotation!r}")


def _zero(annotation: Any) -> Any:
    base = (
        typing.get_args(annotation)[0] if typing.get_origin(annotation) is Annotated else annotation
    )
    return {bool: False, int: 1, float: 0.0, str: ""}.get(base, 1)


def body_with(base: dict[str, Any], leaf: Leaf, value: Any) -> dict[str, Any]:
    """A copy of ``base`` with ``value`` at ``leaf.path`` (nested mappings created as needed)."""
    body = _deep_copy(base)
    node: Any = body
    path = leaf.path
    for i, key in enumerate(path[:-1]):
        nxt = path[i + 1]
        if isinstance(nxt, int):
            node[key] = list(leaf.sequence_default or [])
        elif not isinstance(node.get(key), dict):
            node[key] = {}
        node = node[key]
    node[path[-1]] = value
    return body


def _deep_copy(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _deep_copy(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_deep_copy(v) for v in value]
    return value
