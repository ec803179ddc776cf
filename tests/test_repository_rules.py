"""Rules of the repository itself: what it cites and who may talk SQL.

- A clone of the repository must be readable on its own: no tracked file cites a
  design document outside it (the design is ``docs/design.md``), and every
  ``docs/design.md §N`` citation names a section that exists.
- Only the catalogue talks SQL: no Python file outside ``services/catalog/`` imports
  SQLAlchemy or Alembic (found with :mod:`ast`, so a string or a comment that names
  them is not an import).
"""

from __future__ import annotations

import ast
import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DESIGN = ROOT / "docs" / "design.md"

#: The outside names, spelt in parts so that this file cites none of them itself: the
#: old, upper-case name of the design notes (kept outside the repository;
#: ``docs/design.md`` is lower case) and the workplace folder beside the clone.
OLD_DESIGN = "DE" + "SIGN"
OUTSIDE_FOLDER = "sha" + "red"

#: Citations of documents that are not in the repository.
OUTSIDE_CITATIONS = {
    f"{OLD_DESIGN}.md": re.compile(rf"{OLD_DESIGN}\.md"),
    f"{OLD_DESIGN} §N": re.compile(rf"\b{OLD_DESIGN}\s*§"),
    f"../{OUTSIDE_FOLDER}": re.compile(rf"\.\./{OUTSIDE_FOLDER}\b"),
    f"/work/{OUTSIDE_FOLDER}": re.compile(rf"/work/{OUTSIDE_FOLDER}\b"),
}
#: ``docs/design.md §6c, §7`` or ``docs/design.md §6b/§6c``: the sections cited.
DESIGN_CITATION = re.compile(r"docs/design\.md((?:[\s,/]*(?:and\s+)?§\d+[a-z]?)+)")
SECTION = re.compile(r"§(\d+[a-z]?)")
HEADING = re.compile(r"^##\s+(\d+[a-z]?)\.\s", re.MULTILINE)

#: The one package that may import SQL libraries, and its own tests (they test it on
#: real databases).
SQL_HOMES = ("services/catalog/", "tests/catalog/")
SQL_PACKAGES = frozenset({"sqlalchemy", "alembic"})


def tracked_files() -> list[str]:
    """Paths (relative, POSIX) of the files git tracks in this repository."""
    out = subprocess.run(
        ["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True
    ).stdout.decode()
    return sorted(p for p in out.split("\0") if p)


def tracked_texts() -> dict[str, str]:
    """The tracked text files (UTF-8, no NUL byte) and their contents, by path."""
    texts = {}
    for rel in tracked_files():
        path = ROOT / rel
        if not path.is_file():  # deleted in the work tree: not committed yet
            continue
        data = path.read_bytes()
        if b"\0" in data:
            continue
        try:
            texts[rel] = data.decode("utf-8")
        except UnicodeDecodeError:
            continue
    return texts


def outside_citations(texts: dict[str, str]) -> list[str]:
    """``path:line: kind`` for every citation of a document outside the repository."""
    found = []
    for rel, text in texts.items():
        for number, line in enumerate(text.splitlines(), start=1):
            for kind, pattern in OUTSIDE_CITATIONS.items():
                if pattern.search(line):
                    found.append(f"{rel}:{number}: cites {kind}")
    return found


def design_sections(text: str) -> set[str]:
    """The section numbers (``"3"``, ``"6b"``) of the design document's headings."""
    return set(HEADING.findall(text))


def unknown_design_sections(texts: dict[str, str], sections: set[str]) -> list[str]:
    """``path:line: §N`` for every ``docs/design.md §N`` whose section does not exist."""
    found = []
    for rel, text in texts.items():
        for number, line in enumerate(text.splitlines(), start=1):
            for match in DESIGN_CITATION.finditer(line):
                for section in SECTION.findall(match.group(1)):
                    if section not in sections:
                        found.append(f"{rel}:{number}: §{section}")
    return found


def sql_imports(rel: str, source: str) -> list[str]:
    """``path:line: module`` for every import of SQLAlchemy or Alembic in ``source``."""
    found = []
    for node in ast.walk(ast.parse(source, filename=rel)):
        if isinstance(node, ast.Import):
            modules = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            modules = [node.module]
        else:
            continue
        found += [f"{rel}:{node.lineno}: {m}" for m in modules if m.split(".")[0] in SQL_PACKAGES]
    return found


# -- the helpers find what they must (each rule is only as good as its finder) ---------


def test_outside_citations_are_found_and_the_repository_s_own_are_not() -> None:
    texts = {
        "a.py": f'"""Frames ({OLD_DESIGN}.md §3)."""\n',
        "b.md": f"see ../{OUTSIDE_FOLDER}/paper and /work/{OUTSIDE_FOLDER}/x\n",
        "c.md": f"The layering rule of {OLD_DESIGN} §2\n",
        "d.py": "# docs/design.md §3, ARCHITECTURE.md\n",
    }
    assert outside_citations(texts) == [
        f"a.py:1: cites {OLD_DESIGN}.md",
        f"b.md:1: cites ../{OUTSIDE_FOLDER}",
        f"b.md:1: cites /work/{OUTSIDE_FOLDER}",
        f"c.md:1: cites {OLD_DESIGN} §N",
    ]


def test_design_citations_name_their_sections() -> None:
    doc = "docs/design" + ".md"  # in parts: this file's own citations are checked too
    texts = {"a.py": f"x ({doc} §6c, §7) and {doc} §6b/§6c; {doc} §11"}
    assert unknown_design_sections(texts, {"6b", "6c", "7"}) == ["a.py:1: §11"]
    assert design_sections("## 6b. Contracts\n## 10. Stages\n### not a section\n") == {"6b", "10"}


def test_sql_imports_are_found_by_the_syntax_tree_not_by_the_text() -> None:
    source = (
        "import sqlalchemy as sa\n"
        "from alembic import command\n"
        "from sqlalchemy.exc import IntegrityError\n"
        "import sqlalchemy_utils\n"
        "from .sqlalchemy import x\n"
        "'''import sqlalchemy'''\n"
        "# from alembic import op\n"
    )
    assert sql_imports("m.py", source) == [
        "m.py:1: sqlalchemy",
        "m.py:2: alembic",
        "m.py:3: sqlalchemy.exc",
    ]


# -- the rules ---------------------------------------------------------------------------


def test_the_design_document_is_in_the_repository() -> None:
    assert "docs/design.md" in tracked_files()
    sections = design_sections(DESIGN.read_text(encoding="utf-8"))
    # The sections the code has always cited by number (they must keep their numbers).
    assert {"2", "3", "4", "5", "6", "6b", "6c", "7", "9"} <= sections


def test_every_design_citation_names_a_section_that_exists() -> None:
    sections = design_sections(DESIGN.read_text(encoding="utf-8"))
    assert unknown_design_sections(tracked_texts(), sections) == []


def test_no_tracked_file_cites_a_document_outside_the_repository() -> None:
    assert outside_citations(tracked_texts()) == []


def test_only_the_catalogue_imports_sqlalchemy_or_alembic() -> None:
    found = []
    for rel in tracked_files():
        if not rel.endswith(".py") or rel.startswith(SQL_HOMES) or not (ROOT / rel).is_file():
            continue
        found += sql_imports(rel, (ROOT / rel).read_text(encoding="utf-8"))
    assert found == []
