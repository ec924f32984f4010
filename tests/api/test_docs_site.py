"""The documentation sources: every API entry names an existing public object, every page
in mkdocs.yml's nav exists, and the README stays a front page."""

from __future__ import annotations

import importlib
import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
API = (ROOT / "docs" / "api.md").read_text()
ENTRIES = re.findall(r"^::: (\S+)", API, flags=re.M)


def _resolve(dotted: str):
    parts = dotted.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except ImportError:
            continue
        for name in parts[cut:]:
            obj = getattr(obj, name)
        return obj
    raise ImportError(dotted)


@pytest.mark.parametrize("dotted", ENTRIES)
def test_api_entry_exists(dotted):
    assert _resolve(dotted) is not None


def test_api_covers_the_public_names():
    import pp_islanded as ppi

    documented = {e.split(".")[1] for e in ENTRIES}
    assert set(ppi.__all__) <= documented


def test_nav_pages_exist():
    nav = re.findall(r":\s*(\S+\.(?:md|ipynb))\s*$", (ROOT / "mkdocs.yml").read_text(), re.M)
    assert len(nav) >= 15
    for page in nav:
        assert (ROOT / "docs" / page).is_file(), page


def test_readme_is_a_front_page():
    assert len((ROOT / "README.md").read_text().splitlines()) <= 150


def _headings(markdown: str) -> list[str]:
    """The ATX headings of a Markdown text, outside fenced code."""
    out, fenced = [], False
    for line in markdown.splitlines():
        if line.lstrip().startswith(("```", "~~~")):
            fenced = not fenced
        elif not fenced and re.match(r"#{1,6} ", line):
            out.append(line)
    return out


NOTEBOOKS = sorted((ROOT / "examples").glob("*.ipynb"))


@pytest.mark.parametrize("notebook", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_headings_have_no_inline_code(notebook):
    """mkdocs-jupyter builds a notebook's title and table of contents from its Markdown with
    every inline code span cut out ("Coupled Newton (, the default)"): headings carry plain
    names."""
    cells = json.loads(notebook.read_text())["cells"]
    headings = [
        h
        for cell in cells
        if cell["cell_type"] == "markdown"
        for h in _headings("".join(cell["source"]))
    ]
    assert headings and headings[0].startswith("# "), "the first heading is the page title"
    assert [h for h in headings if "`" in h] == []


def test_nothing_cites_files_users_do_not_have():
    """The study's table ships in pp_islanded/data; the project's private notes
    (``../shared``) are not part of a clone or an install."""
    paths = [ROOT / "README.md", *(ROOT / "docs").rglob("*.md"), *NOTEBOOKS]
    paths += [*(ROOT / "pp_islanded").rglob("*.py"), *(ROOT / "pp_islanded").rglob("*.json")]
    paths += [*(ROOT / "tests").rglob("*.json")]
    cited = [p.relative_to(ROOT) for p in paths if "shared/reference" in p.read_text()]
    assert cited == []
