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


# The pages a pilot or integrator reads (the site's first three sections, and the README):
# what to do, what it does, what was measured and how to repeat it. The history of a change
# (issue numbers, dated runs, commits, this project's sessions and machines) belongs in the
# engineering pages and the issues.
USER_PAGES = [
    "README.md",
    *(f"docs/pages/{name}.md" for name in (
        "index", "demo", "install", "ardupilot", "attitude-targets", "configuration", "first-flight",
        "operating", "failsafes", "flight-log", "tuning", "simulators", "firmware",
    )),
]  # fmt: skip
HISTORY = [
    (
        re.compile(
            r"\bissues?\b(?!\s+(?:a|an|the|its|it)\b)[^.\n]{0,3}#?\d+|\bissue's\b|-issue-\d+", re.I
        ),
        "an issue",
    ),
    (re.compile(r"\bstop \d+\b", re.I), "a stop"),
    (re.compile(r"\bthis (?:VM|machine)\b", re.I), "this project's machine"),
    (re.compile(r"\b20\d\d-\d\d-\d\d\b"), "a dated run"),
    (re.compile(r"\b(?:at|of|from) [0-9a-f]{7,10}\b"), "a commit"),
]


def test_the_pages_for_pilots_carry_no_development_history() -> None:
    found = []
    for name in USER_PAGES:
        for number, line in enumerate((REPO / name).read_text().splitlines(), 1):
            for pattern, what in HISTORY:
                if m := pattern.search(line):
                    found.append(f"{name}:{number}: {what}: {m.group(0)!r}")
    assert not found, "\n".join(found)


def test_the_history_check_sees_what_it_is_for() -> None:
    lines = {
        "see the realistic envelope (issue 22)": "an issue",
        "[tuning](tuning.md#the-realistic-envelope-issue-22)": "an issue",
        "within the issue's 3 cm": "an issue",
        "measured in stop 31": "a stop",
        "on this VM at 45 s": "this project's machine",
        "(fresh clones, 2026-12-17)": "a dated run",
        "533 passed at bd944c9": "a commit",
    }
    for line, what in lines.items():
        assert [w for p, w in HISTORY if p.search(line)] == [what], line
    for clean in ("a GCS issues a command", "PX4 1.15.4", "20 s circles", "issues the arm"):
        assert not [w for p, w in HISTORY if p.search(clean)], clean


def test_every_test_the_failsafe_table_names_exists() -> None:
    """failsafes.md names each rule's test: each name is a test in the file it names (a
    ``::name`` with no file is in the row's previous file)."""
    text = (REPO / "docs" / "pages" / "failsafes.md").read_text()
    rows = [line for line in text.splitlines() if "`tests/" in line and line.startswith("|")]
    assert len(rows) >= 15, len(rows)
    for row in rows:
        current = None
        for ref in re.findall(r"`(tests/[\w/]+\.py)?(?:::(\w+))?`", row):
            path, name = ref
            current = path or current
            assert current is not None, row
            source = (REPO / current).read_text()
            if name:
                assert f"def {name}(" in source, (current, name)
