"""The README stays a front page, and every link in it and in docs/ leads to a file and heading that exist."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from benchmarks.results_page import anchor

REPO = Path(__file__).resolve().parents[1]
PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
LINK = re.compile(r"\]\(([^)\s]+)\)")


def headings(page: Path) -> set[str]:
    """The anchors of a Markdown page's headings (code blocks skipped)."""
    text = re.sub(r"```.*?```", "", page.read_text(encoding="utf-8"), flags=re.S)
    return {anchor(line.lstrip("#")) for line in text.splitlines() if re.match(r"#{1,6} ", line)}


def test_readme_is_at_most_200_lines() -> None:
    assert len((REPO / "README.md").read_text(encoding="utf-8").splitlines()) <= 200


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_relative_link_names_an_existing_file_and_heading(page: Path) -> None:
    for target in LINK.findall(page.read_text(encoding="utf-8")):
        if re.match(r"[a-z]+://", target):
            continue
        path, _, fragment = target.partition("#")
        linked = (page.parent / path).resolve() if path else page
        # A link to a file of the repository, and to one of that page's headings when it names one.
        assert linked.is_file(), f"{page.name} links to missing {target}"
        if fragment and linked.suffix == ".md":
            assert fragment in headings(linked), f"{page.name} links to missing heading {target}"


DOTTED_NAME = re.compile(r"\bddt_lightning(?:\.[A-Za-z_][A-Za-z0-9_]*)+(?![\w*])")  # not a glob (plots.plot_*)


def resolves(dotted: str) -> bool:
    """Whether ``a.b.c`` is a module, or a name reached from the longest importable module prefix."""
    import importlib

    parts = dotted.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            target = importlib.import_module(".".join(parts[:cut]))
        except ImportError:
            continue
        for name in parts[cut:]:
            if not hasattr(target, name):
                return False
            target = getattr(target, name)
        return True
    return False


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_dotted_ddt_lightning_name_in_the_docs_imports(page: Path) -> None:
    # A path such as ddt_lightning/envs or a file name (ddt_lightning.data.gym.py) is not a dotted name.
    names = {name.removesuffix(".py") for name in DOTTED_NAME.findall(page.read_text(encoding="utf-8"))}
    assert [name for name in sorted(names) if not resolves(name)] == []
