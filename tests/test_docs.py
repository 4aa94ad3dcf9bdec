"""The README and docs/ pages: every relative link resolves, and the README stays
short.

Pure text (no jax): a link ``[text](path)`` or ``[text](path#anchor)`` must name a file
inside the repository, and an anchor must be a heading of its target, by GitHub's slug
rule (lowercase, punctuation other than ``-`` and ``_`` dropped, spaces to ``-``).
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
README_MAX_LINES = 300
FIRST_SCREEN = 40  # lines: what it is, the two commands, the findings, the docs
# Words of how the project was made, not of the project: no page speaks of them.
NOT_FOR_USERS = (
    "session",
    "DESIGN.md",
    "design card",
    "this machine",
    "another user",
    "other user",
    "../shared",
)

FENCE = re.compile(r"^(```|~~~).*?^\1[ \t]*$", re.M | re.S)
LIST_ITEM = re.compile(r"^ {0,3}(?:[*+-]|\d+[.)])[ \t]")
CODE_SPAN = re.compile(r"`[^`\n]*`")
LINK = re.compile(r"!?\[[^\]\n]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
HEADING = re.compile(r"^#{1,6}[ \t]+(.+?)[ \t]*#*[ \t]*$", re.M)


def without_indented_code(text: str) -> str:
    """``text`` less its indented code blocks: lines indented by 4 after a blank line,
    outside a list (where the same indent continues an item)."""
    kept = []
    in_list = False
    after_blank = True
    in_code = False
    for line in text.splitlines():
        if not line.strip():
            after_blank = True
            continue
        indented = line.startswith(("    ", "\t"))
        in_code = indented and not in_list and (after_blank or in_code)
        if not in_code:
            if LIST_ITEM.match(line):
                in_list = True
            elif not indented and not line.startswith(" "):
                in_list = False
            kept.append(line)
        after_blank = False
    return "\n".join(kept)


def prose(text: str) -> str:
    """``text`` without code (fenced blocks, indented blocks, inline spans), where a
    ``[x](y)`` is not a link."""
    return CODE_SPAN.sub("", without_indented_code(FENCE.sub("", text)))


def slug(heading: str) -> str:
    """GitHub's anchor for a heading's text."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # a link: its text
    text = re.sub(r"[^\w\- ]", "", text.lower())
    return text.replace(" ", "-")


def anchors(page: Path) -> set[str]:
    """The anchors of ``page``'s headings; a repeated slug gets ``-1``, ``-2``, ..."""
    seen: dict[str, int] = {}
    found = set()
    for heading in HEADING.findall(FENCE.sub("", page.read_text())):
        base = slug(heading)
        count = seen.get(base, 0)
        seen[base] = count + 1
        if count == 0:
            found.add(base)
        else:
            found.add(f"{base}-{count}")
    return found


def relative_links(page: Path) -> list[str]:
    """The targets of ``page``'s links that are not URLs (no ``scheme:``)."""
    targets = LINK.findall(prose(page.read_text()))
    return [t for t in targets if not re.match(r"[a-zA-Z][a-zA-Z0-9+.-]*:", t)]


def broken(page: Path, target: str, root: Path = ROOT) -> str | None:
    """Why ``target``, a link on ``page``, does not resolve in ``root``; None when it
    does."""
    path, _, anchor = target.partition("#")
    file = (page.parent / path).resolve() if path else page.resolve()
    if not file.is_relative_to(root.resolve()):
        return "outside the repository"
    if not file.is_file():
        return "no such file"
    if anchor and file.suffix == ".md" and anchor not in anchors(file):
        return f"no heading #{anchor} in {file.relative_to(root.resolve())}"
    return None


def test_slug_follows_githubs_rule():
    assert (
        slug("Reproducing the paper's Section 6") == "reproducing-the-papers-section-6"
    )
    assert slug("Deep exploration: DeepSea") == "deep-exploration-deepsea"
    assert slug("Use the BLR functions in your own agent") == (
        "use-the-blr-functions-in-your-own-agent"
    )
    assert slug("`beta_rule` and top-k") == "beta_rule-and-top-k"


def test_links_in_code_are_not_links():
    text = (
        "```\n[a](missing.md)\n```\n"  # fenced
        "\n    [b](missing.md)\n"  # indented
        "\n`[c](missing.md)` [d](x.md)"  # a code span, then a link
    )
    assert LINK.findall(prose(text)) == ["x.md"]
    listed = "1. an item\n    continued, [e](y.md)\n\n    [f](z.md), still the item"
    assert LINK.findall(prose(listed)) == ["y.md", "z.md"]


def test_broken_links_are_caught(tmp_path):
    (tmp_path / "docs").mkdir()
    page = tmp_path / "docs" / "page.md"
    page.write_text("# A page\n\n## Its part\n")
    assert broken(page, "page.md#its-part", tmp_path) is None
    assert broken(page, "#a-page", tmp_path) is None
    assert broken(page, "missing.md", tmp_path) == "no such file"
    assert broken(page, "#no-part", tmp_path) == "no heading #no-part in docs/page.md"
    assert broken(page, "../../outside.md", tmp_path) == "outside the repository"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves(page):
    problems = []
    for target in relative_links(page):
        why = broken(page, target)
        if why is not None:
            problems.append(f"{target}: {why}")
    assert not problems, f"{page.relative_to(ROOT)}: " + "; ".join(problems)


def test_docs_pages_are_linked_from_the_readme():
    linked = {
        (ROOT / t.partition("#")[0]).resolve()
        for t in relative_links(ROOT / "README.md")
    }
    missing = [p.name for p in PAGES[1:] if p.resolve() not in linked]
    assert not missing, f"docs/ pages the README does not link: {missing}"


def test_readme_is_a_front_page():
    lines = len((ROOT / "README.md").read_text().splitlines())
    assert lines <= README_MAX_LINES, f"README.md is {lines} lines"


def test_the_readme_first_screen_says_what_it_is_and_found():
    first = "\n".join((ROOT / "README.md").read_text().splitlines()[:FIRST_SCREEN])
    for text in (
        "python -m experiments.run",
        "python -m experiments.paper",
        "python -m experiments.deepsea",
        "(results/paper/REPORT.md)",
        "(results/deepsea/REPORT.md)",
        "(docs/architecture.md)",
    ):
        assert text in first, f"the README's first {FIRST_SCREEN} lines lack {text}"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_the_docs_speak_of_the_project_only(page):
    text = page.read_text()
    found = [
        word
        for word in NOT_FOR_USERS
        if word in (text.lower() if word.islower() else text)
    ]
    assert not found, f"{page.relative_to(ROOT)} speaks of {found}"
