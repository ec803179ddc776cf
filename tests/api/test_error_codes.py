"""The README's list of stable error codes is exactly what the API can emit (issue 17 §5).

The codes are collected from the source of ``placeit.api`` (and the catalogue's
not-found errors, which the API maps to ``<kind>_not_found``) by walking its syntax
tree: the code argument of every ``ApiError``, ``error_response``, ``MeshRejected``,
``_reject`` and ``_unauthorized``; every ``"code": …`` entry of a dict display (but
logging ``extra=``); every assignment to ``code``; the returns of the functions that
compute a code; the values of ``STATUS_CODES`` and the ``*_CODE`` fallbacks. A code
added to the API without the README (or left in the README after the code is gone)
fails this test.
"""

from __future__ import annotations

import ast
import re
from collections.abc import Iterator
from pathlib import Path

import placeit.api
import placeit.engine.textures
from placeit.catalog import errors as catalog_errors

README = Path(__file__).resolve().parents[2] / "README.md"
API_DIR = Path(placeit.api.__file__).resolve().parent
TEXTURES = Path(placeit.engine.textures.__file__).resolve()
CODE_RE = re.compile(r"^[a-z][a-z0-9_]*[a-z0-9]$")

CODE_ARG = {"ApiError": 1, "error_response": 1, "MeshRejected": 1, "_reject": 0, "_unauthorized": 0}
"""Callee name → position of its ``code`` argument."""
CODE_FUNCTIONS = {"_validation_code", "_mesh_error_code", "_body_parse_error"}
"""Functions whose return value is a code (or a tuple starting with one)."""
UNREACHABLE_NOT_FOUND = {"api_key_not_found"}
"""``ApiKeyNotFound`` is raised only by ``placeit keys``; no route looks keys up by id."""


def _strings(node: ast.AST | None) -> Iterator[str]:
    """The string constants a code expression can evaluate to."""
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        yield node.value
    elif isinstance(node, ast.IfExp):
        yield from _strings(node.body)
        yield from _strings(node.orelse)
    elif isinstance(node, ast.BoolOp):
        for value in node.values:
            yield from _strings(value)
    elif isinstance(node, ast.Tuple) and node.elts:
        yield from _strings(node.elts[0])


def _callee(node: ast.Call) -> str:
    func = node.func
    if isinstance(func, ast.Name):
        return func.id
    if isinstance(func, ast.Attribute):
        return func.attr
    return ""


def _codes_in(tree: ast.AST) -> Iterator[str]:
    log_extras = {  # `logger.info(..., extra={"code": …})` is a log field, not an error
        id(kw.value)
        for node in ast.walk(tree)
        if isinstance(node, ast.Call)
        for kw in node.keywords
        if kw.arg == "extra"
    }
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            position = CODE_ARG.get(_callee(node))
            if position is not None:
                if len(node.args) > position:
                    yield from _strings(node.args[position])
                for kw in node.keywords:
                    if kw.arg == "code":
                        yield from _strings(kw.value)
            func = node.func
            if (
                isinstance(func, ast.Attribute)
                and func.attr == "get"
                and isinstance(func.value, ast.Name)
                and func.value.id == "STATUS_CODES"
                and len(node.args) > 1
            ):
                yield from _strings(node.args[1])
        elif isinstance(node, ast.Dict) and id(node) not in log_extras:
            for key, value in zip(node.keys, node.values, strict=True):
                if isinstance(key, ast.Constant) and key.value == "code":
                    yield from _strings(value)
        elif isinstance(node, ast.Assign):
            for target in node.targets:
                names = target.elts if isinstance(target, ast.Tuple) else [target]
                first = names[0] if names else None
                value = node.value.elts[0] if isinstance(node.value, ast.Tuple) else node.value
                if isinstance(first, ast.Name) and (
                    first.id == "code" or first.id.endswith("_CODE")
                ):
                    yield from _strings(value)
                if isinstance(target, ast.Name) and target.id == "STATUS_CODES":
                    assert isinstance(node.value, ast.Dict)
                    for v in node.value.values:
                        yield from _strings(v)
        elif isinstance(node, ast.AnnAssign):
            if isinstance(node.target, ast.Name) and node.target.id == "STATUS_CODES":
                assert isinstance(node.value, ast.Dict)
                for v in node.value.values:
                    yield from _strings(v)
            elif isinstance(node.target, ast.Name) and node.target.id.endswith("_CODE"):
                yield from _strings(node.value)
        elif isinstance(node, ast.FunctionDef) and node.name in CODE_FUNCTIONS:
            for inner in ast.walk(node):
                if isinstance(inner, ast.Return):
                    yield from _strings(inner.value)


def emitted_codes() -> set[str]:
    """Every error code ``placeit.api`` can put in an error body."""
    codes: set[str] = set()
    for path in sorted(API_DIR.rglob("*.py")):
        codes.update(_codes_in(ast.parse(path.read_text(encoding="utf-8"), str(path))))
    # The upload check raises the engine's TextureError with its code (textures.py).
    textures = ast.parse(TEXTURES.read_text(encoding="utf-8"), str(TEXTURES))
    for node in ast.walk(textures):
        if isinstance(node, ast.Call) and getattr(node.func, "id", "") == "TextureError":
            codes.update(_strings(node.args[0]))
    for value in vars(catalog_errors).values():
        is_kind = isinstance(value, type) and issubclass(value, catalog_errors.NotFound)
        if is_kind and value is not catalog_errors.NotFound:
            codes.add(f"{value.kind.replace(' ', '_')}_not_found")
    return {c for c in codes if CODE_RE.match(c)} - UNREACHABLE_NOT_FOUND


def readme_codes() -> set[str]:
    """The codes of README's "Codes are stable: …" paragraph."""
    text = README.read_text(encoding="utf-8")
    match = re.search(r"Codes\s+are\s+stable:", text)
    assert match is not None, "README has no 'Codes are stable:' paragraph"
    paragraph = text[match.start() : text.index("\n\n", match.start())]
    return set(re.findall(r"`([a-z0-9_]+)`", paragraph))


def test_the_collector_finds_codes_of_every_kind() -> None:
    """Guards the test below: each way of emitting a code is seen."""
    codes = emitted_codes()
    expected = {
        "dataset_corrupt",  # ApiError with an IfExp code
        "file_missing",
        "json_too_deep",  # returned by _body_parse_error
        "missing_field",  # returned by _validation_code
        "invalid_api_key",  # _unauthorized, and the event stream's data
        "empty_mesh",  # _mesh_error_code
        "invalid_mesh",  # a dict display in the sandbox
        "mesh_parse_timeout",  # MeshRejected
        "duplicate_field",
        "method_not_allowed",  # STATUS_CODES
        "client_error",  # a *_CODE fallback
        "internal_error",
        "not_found",
        "job_not_found",  # the catalogue's NotFound kinds
        "range_not_satisfiable",
        "dataset_inconsistent",
        "texture_too_large",  # the engine's TextureError, raised by the upload check
    }
    assert expected <= codes, sorted(expected - codes)
    assert "api_key_not_found" not in codes


def test_the_readme_lists_exactly_the_codes_the_api_emits() -> None:
    emitted, listed = emitted_codes(), readme_codes()
    assert not emitted - listed, f"emitted but not in README: {sorted(emitted - listed)}"
    assert not listed - emitted, f"in README but never emitted: {sorted(listed - emitted)}"
