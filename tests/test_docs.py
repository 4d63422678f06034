"""The README is a front page (the rest is the documentation site, built strictly by
scripts/test): it fits two screens, starts with the two commands, and its links resolve."""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
README = (REPO / "README.md").read_text()


def test_the_readme_fits_two_screens_and_starts_with_the_two_commands() -> None:
    assert len(README.splitlines()) <= 100  # two screens of ~50 lines
    first_block = README.split("```")[1]
    assert "scripts/demo" in first_block and "scripts/test" in first_block


def test_every_local_link_of_the_readme_resolves() -> None:
    links = re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", README)
    local = [link for link in links if "://" not in link]
    assert local, "the README links into docs/"
    missing = [link for link in local if not (REPO / link).exists()]
    assert not missing, missing


def test_every_page_of_the_site_is_in_its_nav() -> None:
    """mkdocs warns (strict: fails) on a page left out of the nav; this says which one
    without building."""
    config = (REPO / "docs" / "mkdocs.yml").read_text()
    pages = REPO / "docs" / "pages"
    for page in pages.rglob("*.md"):
        assert str(page.relative_to(pages)) in config, page
