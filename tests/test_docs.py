"""The documentation: the generated mission reference is current, and every relative link (in
README.md and docs/*.md, and every `docs/<page>.md#<anchor>` named in the code) points at a file
that exists and, with an anchor, at one of its headings. Fast: nothing is planned or flown."""

from __future__ import annotations

import re
import sys
from pathlib import Path

from gcs_planner.mission import Mission

REPO = Path(__file__).resolve().parents[1]
PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
LINK = re.compile(r"\]\(([^)\s]+)\)")
CODE_POINTER = re.compile(r"\bdocs/([\w-]+\.md)(#[\w-]+)?")


def mission_reference():
    sys.path.insert(0, str(REPO / "scripts"))
    try:
        import mission_reference
    finally:
        sys.path.pop(0)
    return mission_reference


def slug(heading: str) -> str:
    """GitHub's anchor of a Markdown heading: lower case, punctuation dropped, spaces to '-'."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def anchors_of(page: Path) -> set[str]:
    headings = [line.lstrip("#") for line in page.read_text(encoding="utf-8").splitlines()
                if re.match(r"#{1,6} ", line)]
    return {slug(h) for h in headings}


def broken(page: Path, target: str) -> str | None:
    """Why a link in `page` to `target` is broken (None: it is not)."""
    if re.match(r"[a-z]+:", target):  # https:, mailto:
        return None
    path, _, anchor = target.partition("#")
    resolved = (page.parent / path).resolve() if path else page
    if not resolved.exists():
        return f"({target}): no such file"
    if anchor and resolved.suffix == ".md" and anchor not in anchors_of(resolved):
        return f"({target}): no heading in {resolved.name} has the anchor #{anchor}"
    return None


def test_mission_reference_is_current() -> None:
    ref = mission_reference()
    committed = ref.PAGE.read_text(encoding="utf-8") if ref.PAGE.exists() else ""
    assert committed == ref.page(), (
        f"{ref.PAGE.relative_to(REPO)} is stale (the mission model changed): "
        f"run `{ref.COMMAND}` and commit it")
    for name in Mission.model_fields:
        assert f"`{name}" in committed


def test_every_relative_link_in_the_docs_resolves() -> None:
    bad = []
    for page in PAGES:
        for target in LINK.findall(page.read_text(encoding="utf-8")):
            why = broken(page, target)
            if why:
                bad.append(f"{page.relative_to(REPO)}: {why}")
    assert not bad, "\n".join(bad)


def test_every_docs_pointer_in_the_code_resolves() -> None:
    """`see docs/faults.md#link-loss-in-flight` in a comment names a page and heading."""
    bad = []
    for package in ("gcs_planner", "sitl_stub", "scripts", "bench", "tests"):
        for source in sorted((REPO / package).rglob("*.py")):
            for number, line in enumerate(source.read_text(encoding="utf-8").splitlines(), 1):
                for name, anchor in CODE_POINTER.findall(line):
                    why = broken(REPO / "docs" / name, f"{name}{anchor}")
                    if why:
                        bad.append(f"{source.relative_to(REPO)}:{number}: docs/{why}")
    assert not bad, "\n".join(bad)


def test_the_readme_stays_short() -> None:
    lines = len((REPO / "README.md").read_text(encoding="utf-8").splitlines())
    assert lines <= 300, f"README.md has {lines} lines; move detail into docs/"


def test_slug_follows_github() -> None:
    assert (slug("Flying through MAVSDK (`--backend mavsdk`)")
            == "flying-through-mavsdk---backend-mavsdk")
    assert slug("Link loss in flight") == "link-loss-in-flight"
    assert slug("PX4: offboard_loss") == "px4-offboard_loss"
