"""The engine owns repeated solves: read from the source, nothing outside
``pp_islanded/engine`` writes its state, the batch path never reaches ``runpp_droop`` and
the engine imports nothing above it (entry points, batch, analysis)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import pp_islanded

ROOT = Path(pp_islanded.__file__).parent
OUTSIDE = sorted(p for p in ROOT.rglob("*.py") if "engine" not in p.relative_to(ROOT).parts)
ENGINE = sorted((ROOT / "engine").rglob("*.py"))
#: the engine's state: its cache entry and counters, and the entry's fields
STATE = {"entry", "builds", "hits", "last_hit", "last_fast_write", "fast_writes"}
ENTRY_FIELDS = {"key", "fp", "model", "z_model", "fixed", "pq", "private", "start", "floor"}
ENTRY_FIELDS |= {"writer", "snapshot"}


def _name(node: ast.AST) -> str | None:
    """``x`` of a name ``x`` or of an attribute ``....x``."""
    if isinstance(node, ast.Name):
        return node.id
    return node.attr if isinstance(node, ast.Attribute) else None


def _writes(tree: ast.AST) -> list[str]:
    """``x.entry = ...``, ``x.hits += ...``, ``entry.start = ...`` and the like."""
    found = []
    for node in ast.walk(tree):
        targets = []
        if isinstance(node, ast.Assign):
            targets = node.targets
        elif isinstance(node, (ast.AugAssign, ast.AnnAssign)):
            targets = [node.target]
        flat = [e for t in targets for e in (t.elts if isinstance(t, ast.Tuple) else [t])]
        for sub in flat:
            if isinstance(sub, ast.Attribute):
                owner = _name(sub.value)
                if sub.attr == "entry" or (owner == "engine" and sub.attr in STATE):
                    found.append(f"line {node.lineno}: {owner}.{sub.attr}")
                elif owner == "entry" and sub.attr in ENTRY_FIELDS:
                    found.append(f"line {node.lineno}: entry.{sub.attr}")
    return found


def _imported(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.module:
            out.add(node.module)
            out |= {f"{node.module}.{a.name}" for a in node.names}
        elif isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
    return out


def test_the_reader_sees_writes():
    """A write of the state is found (a broken reader would pass the rule below)."""
    tree = ast.parse(
        "engine.entry = None\nentry.start = x\nself.engine.entry.floor = 1\nengine.hits += 1\n"
    )
    assert len(_writes(tree)) == 4
    assert _writes(ast.parse("start = entry.start\nself.entryway = 1\n")) == []
    assert any(_writes(ast.parse(p.read_text(encoding="utf-8"))) for p in ENGINE)


@pytest.mark.parametrize("path", OUTSIDE, ids=lambda p: str(p.relative_to(ROOT)))
def test_nothing_outside_the_engine_writes_its_state(path):
    assert _writes(ast.parse(path.read_text(encoding="utf-8"))) == []


@pytest.mark.parametrize(
    "path",
    sorted((ROOT / "batch").rglob("*.py")),
    ids=lambda p: str(p.relative_to(ROOT)),
)
def test_the_batch_path_never_reaches_runpp_droop(path):
    imported = _imported(path)
    assert not {m for m in imported if m == "pp_islanded.run" or m.startswith("pp_islanded.run.")}
    assert "pp_islanded.runpp_droop" not in imported


#: what the engine may not import
ABOVE_THE_ENGINE = (
    "pp_islanded.run",
    "pp_islanded.batch",
    "pp_islanded.cli",
    "pp_islanded.diagnostic",
    "pp_islanded.toolbox",
    "pp_islanded.plotting",
    "pp_islanded.convert",
)


@pytest.mark.parametrize("path", ENGINE, ids=lambda p: str(p.relative_to(ROOT)))
def test_the_engine_imports_nothing_above_it(path):
    imported = {m for m in _imported(path) if m.startswith("pp_islanded")}
    bad = {m for m in imported for a in ABOVE_THE_ENGINE if m == a or m.startswith(a + ".")}
    assert bad == set()
