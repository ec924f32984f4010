"""The documentation sources: every API entry names an existing public object, every page
in mkdocs.yml's nav exists, and the README stays a front page."""

from __future__ import annotations

import importlib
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
