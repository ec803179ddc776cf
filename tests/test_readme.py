"""The README's commands and paths are true of the code.

- Every ``placeit …`` command of the README's fenced shell blocks (and of its inline
  code spans that start with ``placeit ``) names a subcommand of :data:`placeit.cli.app`
  and only options that subcommand has, found by click introspection of the typer app.
  The ``ray …`` commands (``ray start --port …``) are checked the same way against the
  installed Ray's own click command line.
- Every repository path the README names (a markdown link, or a path whose first part
  is a top-level entry of the repository) exists.
- The dataset schema version the README states is the one the code writes.
- The own-object example with given convex hulls (``hulls:``) loads and simulates: the
  given parts, not a decomposition, are what the engine drops on the table.

The checks are functions of a text, so the negative cases below show that they fail
on a README that names a flag, a subcommand or a file that does not exist.
"""

from __future__ import annotations

import re
import shlex
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import trimesh
import typer
import yaml

from placeit.cli import app
from placeit.engine.evaluator import Evaluator
from placeit.engine.scenarios import load_scenario

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"

#: A fenced code block: its info string and its body.
FENCE = re.compile(r"^```([^\n`]*)\n(.*?)^```", re.MULTILINE | re.DOTALL)
SHELL_LANGUAGES = frozenset({"bash", "sh", "shell", "console"})
#: An inline code span (outside fenced blocks; it may go on over a line break).
INLINE_CODE = re.compile(r"`([^`]+)`")
#: A markdown link or image target.
LINK = re.compile(r"\]\(([^)\s]+)\)")
#: A path-like word: letters, digits, ``_ . - /``, not preceded by one of them (so the
#: ``deploy/…`` inside ``~/placeit/deploy/…`` or a URL's path is not read as one).
PATH_WORD = re.compile(r"(?<![\w./~:-])((?:\.?[\w-]+/)+[\w.-]*|[\w-]+\.[A-Za-z]+)")


def tracked_top_level() -> frozenset[str]:
    """First components of the paths git tracks (``services``, ``README.md``, …)."""
    out = subprocess.run(
        ["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True
    ).stdout.decode()
    return frozenset(p.split("/", 1)[0] for p in out.split("\0") if p)


def shell_blocks(text: str) -> list[str]:
    """Bodies of the fenced blocks marked as shell (``bash``, ``sh``, …)."""
    return [body for lang, body in FENCE.findall(text) if lang.strip() in SHELL_LANGUAGES]


def shell_lines(block: str) -> list[list[str]]:
    """The block's commands as words: continuation lines joined, comments dropped."""
    commands, pending = [], ""
    for line in block.replace("\\\n", " ").splitlines():
        pending = f"{pending}\n{line}" if pending else line
        try:
            words = shlex.split(pending, comments=True)
        except ValueError:  # a quoted string goes on over the next line (curl -d '{…}')
            continue
        pending = ""
        if words:
            commands.append(words)
    return commands


def invocations(text: str, program: str = "placeit") -> list[list[str]]:
    """Every ``program`` command the README shows: the words after ``program``.

    From the shell blocks (also after ``--``, an environment assignment or ``;``) and
    from the inline code spans that start with ``program`` and a space. A ``ray``
    command ends at ``--`` (what follows is the entrypoint, e.g. ``placeit batch``).
    """
    found = []
    for block in shell_blocks(text):
        for words in shell_lines(block):
            found += [words[i + 1 :] for i, w in enumerate(words) if w == program]
    prose = FENCE.sub("", text)
    for raw in INLINE_CODE.findall(prose):
        span = " ".join(raw.split())
        if span.startswith(f"{program} "):
            found.append(shlex.split(span)[1:])
    if program != "placeit":
        found = [words[: words.index("--")] if "--" in words else words for words in found]
    return found


def _options(command: Any) -> set[str]:
    names = {"--help"}
    for param in command.params:
        if param.param_type_name == "option":
            names.update(param.opts, param.secondary_opts)
    return names


def check_invocation(words: list[str], root: Any, program: str = "placeit") -> list[str]:
    """Problems of one command line (the words after the program's name).

    Args:
        words: e.g. ``["run", "mug-on-table", "--budget", "2000"]``.
        root: the program's click command (``typer.main.get_command(app)``).
        program: its name, for the messages.

    Returns:
        One message per unknown subcommand or option; empty when the line is valid.
    """
    command, path, rest = root, [program], list(words)
    global_options = _options(root)
    while rest and rest[0] in global_options:  # placeit -v run …
        rest.pop(0)
    while hasattr(command, "commands") and rest:
        name = rest[0]
        if name not in command.commands:
            return [
                f"`{' '.join(path)}` has no subcommand {name!r} (in `{program} {' '.join(words)}`)"
            ]
        command, path, rest = command.commands[name], [*path, name], rest[1:]
    if hasattr(command, "commands"):
        return []  # a group named alone (`placeit keys`): it prints its help
    options = _options(command)
    problems = []
    for word in rest:
        flag = word.strip("[]").split("=", 1)[0]
        is_flag = flag.startswith("-") and flag != "-" and not re.fullmatch(r"-\d[\d.]*", flag)
        if is_flag and flag not in options:
            problems.append(
                f"`{' '.join(path)}` has no option {flag} (in `{program} {' '.join(words)}`)"
            )
    return problems


def command_problems(text: str) -> list[str]:
    """Problems of every ``placeit`` command of a README text."""
    root = typer.main.get_command(app)
    return [p for words in invocations(text) for p in check_invocation(words, root)]


def ray_command_problems(text: str) -> list[str]:
    """Problems of every ``ray`` command of a README text (Ray's own click CLI)."""
    from ray.scripts.scripts import cli

    return [p for words in invocations(text, "ray") for p in check_invocation(words, cli, "ray")]


def repository_paths(text: str, top_level: frozenset[str]) -> set[str]:
    """Repository paths a README text names: link targets and top-level-rooted words."""
    paths = set()
    for target in LINK.findall(text):
        if "://" not in target and not target.startswith(("#", "mailto:")):
            paths.add(target.split("#", 1)[0])
    for found in PATH_WORD.findall(text):
        word = found.rstrip(".")
        if word.split("/", 1)[0] in top_level:
            paths.add(word)
    return {p for p in paths if p}


def missing_paths(text: str, top_level: frozenset[str]) -> list[str]:
    """The repository paths a README text names that do not exist."""
    return sorted(p for p in repository_paths(text, top_level) if not (ROOT / p).exists())


# --------------------------------------------------------------------------- the README


def test_readme_placeit_commands_exist_with_their_options() -> None:
    text = README.read_text(encoding="utf-8")
    assert len(invocations(text)) > 30  # the parser finds the README's commands at all
    assert command_problems(text) == []


def test_readme_ray_commands_exist_with_their_options() -> None:
    text = README.read_text(encoding="utf-8")
    ray_lines = invocations(text, "ray")
    assert any(words[:1] == ["start"] and "--port" in words for words in ray_lines)
    assert ray_command_problems(text) == []


def test_readme_states_the_current_dataset_schema_version() -> None:
    from placeit.schemas.datasets import SCHEMA_VERSION

    stated = re.findall(r"Schema version (\d+\.\d+)", README.read_text(encoding="utf-8"))
    assert stated == [SCHEMA_VERSION]


def test_readme_repository_paths_exist() -> None:
    top_level = tracked_top_level()
    text = README.read_text(encoding="utf-8")
    named = repository_paths(text, top_level)
    assert {"ARCHITECTURE.md", "docs/design.md", "benchmarks/RESULTS.md"} <= named
    assert missing_paths(text, top_level) == []


# --------------------------------------------------------------------------- negative cases


def test_an_unknown_flag_is_reported() -> None:
    text = "```bash\nplaceit run mug-on-table --budget 10 --no-such-flag 3 --out out/x\n```\n"
    assert command_problems(text) == [
        "`placeit run` has no option --no-such-flag "
        "(in `placeit run mug-on-table --budget 10 --no-such-flag 3 --out out/x`)"
    ]


def test_a_flag_of_another_subcommand_is_reported() -> None:
    # --qdgp is an option of `run`, not of `sample`; `[--json]` and `--n=5` forms parse.
    text = (
        "```bash\nplaceit sample mug-on-table --n=5 --qdgp   # a comment --ignored\n"
        "placeit datasets [--json]\n```\n"
        "and inline: `placeit keys create me --jsn`\n"
    )
    assert command_problems(text) == [
        "`placeit sample` has no option --qdgp (in `placeit sample mug-on-table --n=5 --qdgp`)",
        "`placeit keys create` has no option --jsn (in `placeit keys create me --jsn`)",
    ]


def test_a_ray_flag_that_ray_start_lacks_is_reported() -> None:
    # The entrypoint after `--` is placeit's, not ray's: its --json is not checked here.
    text = (
        "```bash\nray start --head --port 6380 --dashboard-agent-port 52366\n"
        "ray job submit --address http://127.0.0.1:8265 -- placeit jobs --json\n```\n"
    )
    assert ray_command_problems(text) == [
        "`ray start` has no option --dashboard-agent-port "
        "(in `ray start --head --port 6380 --dashboard-agent-port 52366`)"
    ]


def test_an_unknown_subcommand_is_reported() -> None:
    text = (
        "```bash\nRAY_ADDRESS=x placeit scenarios frobnicate\n"
        "ray job submit -- placeit runn a\n```\n"
    )
    problems = command_problems(text)
    assert len(problems) == 2
    assert "`placeit scenarios` has no subcommand 'frobnicate'" in problems[0]
    assert "`placeit` has no subcommand 'runn'" in problems[1]


def test_a_missing_repository_path_is_reported() -> None:
    top_level = tracked_top_level()
    text = (
        "See [the map](ARCHITECTURE.md), `benchmarks/RESULTS.md`, `deploy/no-such.yaml`,\n"
        "[gone](docs/nowhere.md#part) and `out/mug/placements.parquet` (an output).\n"
    )
    assert missing_paths(text, top_level) == ["deploy/no-such.yaml", "docs/nowhere.md"]


# --------------------------------------------------------------------------- given hulls


def _hull_example() -> dict[str, Any]:
    """The README's scenario YAML block that gives its own convex hulls."""
    text = README.read_text(encoding="utf-8")
    blocks = [body for lang, body in FENCE.findall(text) if lang.strip() == "yaml"]
    with_hulls = [b for b in blocks if "hulls:" in b]
    assert len(with_hulls) == 1, "the README shows one scenario with given hulls"
    return yaml.safe_load(with_hulls[0])


def test_readme_hulls_example_simulates_the_given_parts(tmp_path: Path) -> None:
    spec = _hull_example()
    obj = spec["object"]
    assert len(obj["hulls"]) == 2
    # The README's files, made here: an L-shaped bracket (a 10 x 4 x 1 cm foot and a
    # 1 x 4 x 5 cm upright on its -x end, bottom face at z = 0) and its two boxes.
    foot = trimesh.creation.box((0.10, 0.04, 0.01))
    foot.apply_translation((0.0, 0.0, 0.005))
    upright = trimesh.creation.box((0.01, 0.04, 0.05))
    upright.apply_translation((-0.045, 0.0, 0.035))
    bracket = trimesh.boolean.union([foot, upright], engine="manifold")
    for rel, mesh in [(obj["mesh"], bracket), (obj["hulls"][0], foot), (obj["hulls"][1], upright)]:
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        mesh.export(tmp_path / rel)
    scenario_file = tmp_path / "bracket.yaml"
    scenario_file.write_text(yaml.safe_dump(spec), encoding="utf-8")

    scenario = load_scenario(str(scenario_file))
    with Evaluator.from_spec(scenario, cache_dir=tmp_path / "cache") as ev:
        hulls = ev.scenario.object.hulls
        assert len(hulls) == 2  # the given parts; a decomposition would differ
        bounds = sorted(np.round(h.bounds, 6).tolist() for h in hulls)
        assert bounds == sorted(
            [np.round(foot.bounds, 6).tolist(), np.round(upright.bounds, 6).tolist()]
        )
        # Dropped upright from 2 cm above the table top, it lands on its foot.
        top = float(ev.scenario.support.mesh.bounds[1][2])
        drops = ev.evaluate_poses(
            np.array([[0.0, 0.0, top + 0.02]]), np.array([[0.0, 0.0, 0.0, 1.0]])
        )
    assert drops.status_names() == ["success"]
    assert drops.final_pos[0, 2] == pytest.approx(top, abs=2e-3)
    assert abs(drops.final_quat[0, 3]) == pytest.approx(1.0, abs=1e-3)
