"""One figure numbering, the paper's: every "Fig" + number in a tracked file names its subject.

The paper's figures (their captions' titles): 1 the overview, 2 "Placeit! principle",
3 "QDGP pipeline", 4 "Example solutions" (random and robust renders), 5 "Comparison
between methods" (coverage against evaluations), 6 "Placing heatmaps", 7 "Resistance
to local perturbations" (the σ_DR histogram and its modes), 8 "Real-world transfer".

A citation's subject is the nearest subject keyword on its line before it, else the
nearest after it on its line, else the last one on the line above. It must be a
keyword of the figure cited. A range (two numbers joined by a dash) only has to name
figures that exist.
"""

from __future__ import annotations

import re

from tests.test_repository_rules import tracked_texts

#: Figure number → lower-case keywords of its subject (paper captions).
FIGURES: dict[int, tuple[str, ...]] = {
    1: ("overview", "two object meshes"),
    2: ("principle", "mutation-selection"),
    3: ("qdgp", "grasp-and-place", "pipeline"),
    4: ("example", "random", "robust", "render"),
    5: ("coverage", "evaluations", "comparison", "cvg"),
    6: ("heatmap",),
    7: ("histogram", "σ_dr", "variance", "perturbation", "flipped", "artefact", "modes"),
    8: ("real-world", "real world", "transfer"),
}
#: "Fig" + "." + number, or a range of two numbers joined by a dash.
CITATION = re.compile("Fig" + r"\.\s*(\d+)(?:\s*[–-]\s*(\d+))?")
KEYWORDS = re.compile("|".join(re.escape(k) for ks in FIGURES.values() for k in ks))
_FIGURE_OF = {k: n for n, ks in FIGURES.items() for k in ks}


def _subject(line: str, start: int, end: int, previous: str) -> int | None:
    """The figure whose keyword is nearest the citation at ``line[start:end]``."""
    low = line.lower()
    before = [m for m in KEYWORDS.finditer(low) if m.end() <= start]
    if before:
        return _FIGURE_OF[before[-1].group()]
    after = [m for m in KEYWORDS.finditer(low) if m.start() >= end]
    if after:
        return _FIGURE_OF[after[0].group()]
    above = list(KEYWORDS.finditer(previous.lower()))
    return _FIGURE_OF[above[-1].group()] if above else None


def figure_mismatches(texts: dict[str, str]) -> list[str]:
    """``path:line: …`` for every figure citation whose subject is not the figure's."""
    found = []
    for rel, text in texts.items():
        lines = text.splitlines()
        for i, line in enumerate(lines):
            for m in CITATION.finditer(line):
                first, last = int(m.group(1)), int(m.group(2) or m.group(1))
                where = f"{rel}:{i + 1}: {m.group()!r}"
                if not (first in FIGURES and last in FIGURES and first <= last):
                    found.append(f"{where} names no figure of the paper (1–{len(FIGURES)})")
                    continue
                if m.group(2):
                    continue
                subject = _subject(line, m.start(), m.end(), lines[i - 1] if i else "")
                if subject != first:
                    about = "no subject" if subject is None else f"the subject of figure {subject}"
                    found.append(
                        f"{where} is cited for {about}; figure {first} is {FIGURES[first]}"
                    )
    return found


def test_every_figure_citation_names_its_subject() -> None:
    texts = tracked_texts()
    cited = sum(len(CITATION.findall(t)) for t in texts.values())
    assert cited >= 15  # the docstrings, templates, README and RESULTS cite figures
    assert figure_mismatches(texts) == []


def test_the_check_itself_catches_wrong_numbers() -> None:
    fig = "Fig" + "."
    wrong = {
        "a.md": f"the contact heatmap ({fig} 5)\n",
        "b.py": f"(coverage curve — {fig} 5; contact heatmap — {fig} 7)\n",
        "c.md": f"draws coverage curves\nlike the paper's {fig} 4; see\n",
        "d.md": f"see {fig} 9\n",
        "e.md": f"nothing here ({fig} 2)\n",
    }
    found = figure_mismatches(wrong)
    assert [f.split(":")[0] for f in found] == ["a.md", "b.py", "c.md", "d.md", "e.md"]
    right = {
        "a.md": f"the contact heatmap ({fig} 6)\n",
        "b.py": f"(coverage curve — {fig} 5; contact heatmap — {fig} 6)\n",
        "c.md": f"draws coverage curves\nlike the paper's {fig} 5; see\n",
        "d.md": f"(paper {fig} 5–7)\n",
        "e.md": f"# {fig} 4: random placements (top)\n",
    }
    assert figure_mismatches(right) == []
