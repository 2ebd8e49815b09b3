"""The repository stands alone: nothing points at files outside it, and every ``docs/`` citation resolves.

Scans every tracked text file (``git ls-files``, plus ``docs/*.md`` so a new note is checked before
it is committed), skipping binary files and this file.

- **Outside pointers**: the sibling folder of notes next to the checkout (by relative or absolute
  path), section citations of those notes, their folder of reference notes (not inside a
  ``docs/`` or URL path) and the notes' file names (`OUTSIDE` spells them out).
- **Citations**: every ``docs/<name>.md §N`` (also ``§N, §M``, ``§N-M``) must name an existing doc
  whose headings (``## N. …``, ``### N.M …``) contain each section N; outside ``docs/`` a ``§`` must
  belong to such a citation, and inside a doc a bare ``§N`` must be one of that doc's own sections.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from functools import cache
from pathlib import Path

import pytest

from pipeline.testing.tools import missing_tool

ROOT = Path(__file__).resolve().parents[1]
SELF = Path(__file__).resolve().relative_to(ROOT).as_posix()

_OUTSIDE_NOTES = r"(?:ganhead-architecture|headmodel-and-data|usd-ecosystem|sharp-heads|DESIGN|STYLE)\.md"
OUTSIDE = re.compile(
    r"\.\./shared"
    r"|/work/shared"
    r"|\breference\s*§"
    r"|shared/reference/"
    r"|(?<![\w/.-])reference/"
    r"|\breference\s+[\w.-]+\.md\b"
    rf"|(?<![\w-])(?<!docs/){_OUTSIDE_NOTES}",
    re.IGNORECASE,
)
_NUMBER = r"\d+(?:\.\d+)*"
_SECTION = rf"§{_NUMBER}(?:-{_NUMBER})?"
CITATION = re.compile(rf"docs/([\w.-]+?\.md)((?:(?:\s*,\s*|\s*;\s*|\s+and\s+|\s+){_SECTION})*)")
SECTION = re.compile(rf"§({_NUMBER})(?:-({_NUMBER}))?")
HEADING = re.compile(rf"^#{{2,6}}\s+({_NUMBER})\.?\s", re.MULTILINE)


def _files() -> list[str]:
    if shutil.which("git") is None:
        missing_tool("git is not installed; the check walks `git ls-files`")
    try:
        out = subprocess.run(
            ["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True, timeout=60
        ).stdout.decode("utf-8")
    except subprocess.CalledProcessError:
        missing_tool(f"{ROOT} is not a git checkout; the check walks `git ls-files`")
    names = {n for n in out.split("\0") if n}
    names |= {p.relative_to(ROOT).as_posix() for p in (ROOT / "docs").glob("*.md")}
    return sorted(n for n in names if n != SELF and (ROOT / n).is_file())


def _text(name: str) -> str | None:
    data = (ROOT / name).read_bytes()
    if b"\0" in data[:8192]:
        return None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return None


@cache
def doc_sections(name: str) -> frozenset[str] | None:
    """The section numbers of ``docs/<name>``'s headings, or None when the doc does not exist."""
    path = ROOT / "docs" / name
    if not path.is_file():
        return None
    return frozenset(HEADING.findall(path.read_text(encoding="utf-8")))


def outside_pointers(line: str) -> list[str]:
    """The pointers at files outside the repository on one line."""
    return [m.group(0) for m in OUTSIDE.finditer(line)]


def citation_problems(line: str, own_doc: str | None = None) -> list[str]:
    """What is wrong with the ``docs/`` citations and ``§`` references on one line.

    Args:
        line: the text.
        own_doc: the doc the line belongs to (``model.md``), whose sections a bare ``§N`` cites;
            None outside ``docs/``, where every ``§`` must follow ``docs/<name>.md``.
    """
    problems: list[str] = []
    for m in CITATION.finditer(line):
        sections = doc_sections(m.group(1))
        if sections is None:
            problems.append(f"docs/{m.group(1)} does not exist")
            continue
        for s in SECTION.finditer(m.group(2)):
            for number in filter(None, s.groups()):
                if number not in sections:
                    problems.append(f"docs/{m.group(1)} has no section {number}")
    rest = CITATION.sub("", line)
    if "§" in rest:
        if own_doc is None:
            problems.append("a § reference that does not follow docs/<name>.md")
        else:
            own = doc_sections(own_doc) or frozenset()
            for s in SECTION.finditer(rest):
                for number in filter(None, s.groups()):
                    if number not in own:
                        problems.append(f"docs/{own_doc} has no section {number} of its own")
    return problems


def _scan(check) -> list[str]:
    found = []
    for name in _files():
        text = _text(name)
        if text is None:
            continue
        for lineno, line in enumerate(text.splitlines(), 1):
            for problem in check(name, line):
                found.append(f"{name}:{lineno}: {problem}: {line.strip()[:160]}")
    return found


def test_no_pointer_outside_the_repository() -> None:
    found = _scan(lambda name, line: [f"points outside the repository ({p!r})" for p in outside_pointers(line)])
    assert not found, "write it up in docs/ and cite docs/<name>.md §N instead:\n" + "\n".join(found)


def test_docs_citations_resolve() -> None:
    def check(name: str, line: str) -> list[str]:
        own = Path(name).name if name.startswith("docs/") and name.endswith(".md") else None
        return citation_problems(line, own)

    found = _scan(check)
    assert not found, "\n".join(found)


def test_every_doc_has_numbered_sections() -> None:
    docs = sorted((ROOT / "docs").glob("*.md"))
    assert docs, "docs/ holds no notes"
    for path in docs:
        assert doc_sections(path.name), f"{path.relative_to(ROOT)}: no numbered headings (## 1. …, ### 1.1 …)"


SHARED, REF = "sha" + "red", "refer" + "ence"


@pytest.mark.parametrize(
    "line",
    [
        # written in pieces so that this file itself holds no pointer outside the repository
        f"See `../{SHARED}/DESIGN.md` for the architecture.",
        f"Frames ({REF}/ganhead-architecture.md §4.1):",
        f"MODEL_SCALE = 6.0  # ({REF} §4.1)",
        f"Definitions ({REF} headmodel-and-data.md §6)",
        f"read /work/{SHARED}/{REF}/usd-ecosystem.md",
        "the ARKit list of usd-ecosystem.md",
        f"as {SHARED}/DESIGN.md says",
        f"the notes in {SHARED}/{REF}/ say so",
    ],
)
def test_outside_pointers_are_found(line: str) -> None:
    assert outside_pointers(line)


@pytest.mark.parametrize(
    "line",
    [
        "Frames (docs/model.md §4.1, §4.4; docs/architecture.md §5):",
        "Unlike the reference (docs/model.md §3.4, §9.5) this also undoes the jaw rotation",
        "the reference's weights; the reference frame (FLAME x6)",
        "see docs/reference/notes.md",
        "https://docs.python.org/3/reference/datamodel.html",
    ],
)
def test_repo_relative_lines_pass(line: str) -> None:
    assert not outside_pointers(line)
    assert not citation_problems(line)


@pytest.mark.parametrize(
    ("line", "expected"),
    [
        ("(docs/model.md §99.1)", "docs/model.md has no section 99.1"),
        ("(docs/model.md §2.1-2.99)", "docs/model.md has no section 2.99"),
        ("(docs/nowhere.md §1)", "docs/nowhere.md does not exist"),
        ("Unlike upstream (§10.3 item 2)", "a § reference that does not follow docs/<name>.md"),
    ],
)
def test_bad_citations_are_found(line: str, expected: str) -> None:
    assert expected in citation_problems(line)
