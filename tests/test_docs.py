"""The README and the guides hold together: every relative link they make leads to a file of
the repository, and the README stays an entry page (at most 120 lines)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from conftest import REPO

# the pages written by hand: the README, the guides, and the notes beside the runs (the
# reports that the study writes, docs/results/**/results.md, are its output, not these)
PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md")),
         REPO / "docs" / "results" / "notes.md",
         REPO / "docs" / "results" / "kinematics" / "README.md"]


def _links(text: str) -> list[str]:
    text = re.sub(r"`[^`]*`", "", text)  # code spans (across lines too) hold no links
    text = re.sub(r"^(    |\t).*$", "", text, flags=re.M)  # so do indented code blocks
    return [m.group(1) for m in re.finditer(r"\]\(([^)\s]+)\)", text)]


def test_the_link_finder_finds_links():
    got = _links("see [a](docs/a.md), `Q[j](s)` and ![b](fig.png#x)\n    [c](code.md)\n")
    assert got == ["docs/a.md", "fig.png#x"]


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(REPO)))
def test_every_relative_link_leads_to_a_file(page: Path):
    missing = [t for t in _links(page.read_text())
               if not t.startswith(("http://", "https://", "#"))
               and not (page.parent / t.split("#")[0]).exists()]
    assert missing == [], f"{page.relative_to(REPO)} links to what is not there: {missing}"


def test_the_readme_is_an_entry_page():
    text = (REPO / "README.md").read_text()
    assert len(text.splitlines()) <= 120
    # the two commands of the set-up, near the top
    head = "\n".join(text.splitlines()[:40])
    assert "bash scripts/demo.sh" in head and "python3 -m pytest" in head
