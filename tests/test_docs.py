"""The README and ``docs/*.md`` checked as CI runs the tests: every table parses, every command
of ``ipalm --help`` (and each of its actions) and every ``IPALM_`` variable the code reads is in
the README, and every link to a file or a heading resolves."""

from __future__ import annotations

import argparse
import itertools
import re
from pathlib import Path

import pytest

from ipalm.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
PAGES = [README, *sorted((ROOT / "docs").glob("*.md"))]
FENCE = re.compile(r"^(```|~~~)")
LINK = re.compile(r"(?<!\!)\[(?P<text>[^\]]+)\]\((?P<target>[^)\s]+)\)")
CODE_SPAN = re.compile(r"`[^`]*`")


def prose(path: Path) -> list[tuple[int, str]]:
    """(line number, text) of the lines outside fenced code blocks."""
    out = []
    fenced = False
    for n, line in enumerate(path.read_text("utf-8").splitlines(), 1):
        if FENCE.match(line.strip()):
            fenced = not fenced
            continue
        if not fenced:
            out.append((n, line))
    return out


def cells(row: str) -> list[str]:
    """A table row's cells: split on the pipes outside code spans and not escaped."""
    text = CODE_SPAN.sub(lambda m: "x" * len(m.group(0)), row.strip())
    text = text.replace("\\|", "xx")
    bounds = [i for i, c in enumerate(text) if c == "|"]
    stripped = row.strip()
    return [stripped[a + 1 : b].strip() for a, b in itertools.pairwise(bounds)]


def tables(path: Path) -> list[list[tuple[int, str]]]:
    """Each run of consecutive lines that start and end with ``|`` (``|x| <= 1`` is prose)."""
    out: list[list[tuple[int, str]]] = []
    previous = -1
    for n, line in prose(path):
        if line.strip().startswith("|") and line.strip().endswith("|"):
            if out and previous == n - 1:
                out[-1].append((n, line))
            else:
                out.append([(n, line)])
            previous = n
    return out


@pytest.mark.parametrize("path", PAGES, ids=lambda p: p.name)
def test_every_table_parses(path: Path) -> None:
    """A header, a separator, then rows of as many cells: a blank line inside a table makes
    its second half a "table" without a header, shown as text full of pipes."""
    problems = []
    for rows in tables(path):
        first, header = rows[0]
        if len(rows) < 2 or not re.fullmatch(r"\|(\s*:?-+:?\s*\|)+", rows[1][1].strip()):
            problems.append(f"{path.name}:{first}: a table row without a header and separator")
            continue
        width = len(cells(header))
        if len(cells(rows[1][1])) != width:
            problems.append(f"{path.name}:{rows[1][0]}: the separator has another width")
        for n, row in rows[2:]:
            if len(cells(row)) != width:
                problems.append(f"{path.name}:{n}: {len(cells(row))} cells, the header {width}")
    assert problems == [], problems


def commands(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    """Every command path of the parser: ``("serve",)``, ``("bench", "sim")``, ..."""
    out = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                out.append((*path, name))
                out += commands(sub, (*path, name))
    return out


def test_every_command_is_in_the_readme() -> None:
    """Each command of ``ipalm --help`` is in the README's list as a code span, and each of its
    actions in a code span of that command (``bench tasks|seed|...``)."""
    text = README.read_text("utf-8")
    (listing,) = [p for p in text.split("\n\n") if p.startswith("Commands (`ipalm --help`)")]
    spans = [s.strip("`") for s in CODE_SPAN.findall(listing)]
    missing = []
    for path in commands(build_parser()):
        if len(path) == 1:
            if not any(s == path[0] or s.startswith(path[0] + " ") for s in spans):
                missing.append(path[0])
        elif not any(
            s.startswith(path[0] + " ") and re.search(rf"(?<![\w-]){re.escape(path[1])}\b", s)
            for s in spans
        ):
            missing.append(" ".join(path))
    assert missing == [], missing


def test_every_environment_variable_the_code_reads_is_in_the_readme() -> None:
    found = set()
    for source in (ROOT / "ipalm").rglob("*.py"):
        found |= set(re.findall(r"IPALM_[A-Z0-9_]+", source.read_text("utf-8")))
    assert found, "no IPALM_ variable found: the scan is broken"
    text = README.read_text("utf-8")
    missing = sorted(v for v in found if f"`{v}`" not in text)
    assert missing == [], missing


def anchors(path: Path) -> set[str]:
    """The GitHub-style anchors of a page's headings."""
    out = set()
    for _, line in prose(path):
        if line.startswith("#"):
            title = line.lstrip("#").strip().lower()
            title = re.sub(r"[^\w\- ]", "", title.replace("`", ""))
            out.add(title.replace(" ", "-"))
    return out


@pytest.mark.parametrize("path", PAGES, ids=lambda p: p.name)
def test_every_link_resolves(path: Path) -> None:
    """Links to files of the repository and to headings; web links must be http(s) and not
    name the repository that does not exist (``github.com/ipalm/ipalm``)."""
    problems = []
    for n, line in prose(path):
        for match in LINK.finditer(CODE_SPAN.sub("", line)):
            target = match["target"]
            if re.match(r"[a-z][a-z0-9+.-]*:", target):
                if not target.startswith(("http://", "https://", "mailto:")):
                    problems.append(f"{path.name}:{n}: {target}")
                elif "github.com/ipalm/ipalm" in target:
                    problems.append(f"{path.name}:{n}: {target} does not exist")
                continue
            file, _, anchor = target.partition("#")
            resolved = (path.parent / file).resolve() if file else path
            if not resolved.exists():
                problems.append(f"{path.name}:{n}: {target} (no such file)")
            elif anchor and resolved.suffix == ".md" and anchor not in anchors(resolved):
                problems.append(f"{path.name}:{n}: {target} (no such heading)")
    assert problems == [], problems


def test_the_sim_extra_is_installed_from_the_repository() -> None:
    """``ipalm[sim]`` is not on PyPI: the docs say ``pip install -e '.[sim]'`` from a clone."""
    for path in PAGES:
        assert "pip install 'ipalm[" not in path.read_text("utf-8"), path.name
