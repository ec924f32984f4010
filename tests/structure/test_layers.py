"""The package's layers, read from its source: no import cycles (function-level imports
counted), no package module imported inside a function (but those listed to be lifted), the
model imports no solver, writer, batch or entry point, the two solvers never import each
other, validation reads only the schema and the exceptions."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import pp_islanded

ROOT = Path(pp_islanded.__file__).parent
PKG = "pp_islanded"


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _type_checking(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
        isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING"
    )


def _targets(node: ast.AST, package: str, modules: set[str]) -> list[str]:
    """The package names an ``import`` / ``from ... import`` statement imports (relative
    ones resolved against ``package``); none for any other node."""
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names if alias.name.split(".")[0] == PKG]
    if not isinstance(node, ast.ImportFrom):
        return []
    base = node.module or ""
    if node.level:
        up = package.split(".")[: len(package.split(".")) - node.level + 1]
        base = ".".join(up + ([base] if base else []))
    if base.split(".")[0] != PKG:
        return []
    # `from pkg import module` names a module
    return [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]


def _imports(path: Path, name: str, is_pkg: bool, modules: set[str]) -> set[tuple[str, bool]]:
    """The package modules ``name`` imports anywhere in its code (not under TYPE_CHECKING),
    each with whether the import sits inside a function or method body."""
    package = name if is_pkg else name.rpartition(".")[0]
    found: set[tuple[str, bool]] = set()

    def visit(node: ast.AST, in_function: bool) -> None:
        if isinstance(node, ast.If) and _type_checking(node):
            for child in node.orelse:
                visit(child, in_function)
            return
        in_function = in_function or isinstance(
            node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda
        )
        for target in _targets(node, package, modules):
            while target and target not in modules:
                target = target.rpartition(".")[0]
            if target and target != name:
                found.add((target, in_function))
        for child in ast.iter_child_nodes(node):
            visit(child, in_function)

    visit(ast.parse(path.read_text(encoding="utf-8")), False)
    return found


def _read() -> dict[str, set[tuple[str, bool]]]:
    paths = {_module_name(p): p for p in ROOT.rglob("*.py")}
    modules = set(paths)
    return {
        name: _imports(path, name, path.name == "__init__.py", modules)
        for name, path in paths.items()
    }


IMPORTS = _read()
#: module -> the package modules it imports (module level and function level)
GRAPH = {name: {target for target, _ in found} for name, found in IMPORTS.items()}
#: (module, imported package module) of every import inside a function or method body
FUNCTION_LEVEL = {
    (name, target) for name, found in IMPORTS.items() for target, inner in found if inner
}


def _within(prefix: str) -> list[str]:
    return [m for m in GRAPH if m == prefix or m.startswith(prefix + ".")]


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def strong(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            strong(v)
    return out


def test_the_graph_sees_the_package():
    """The reader finds known imports (a broken reader would pass every rule below)."""
    assert "pp_islanded.engine" in GRAPH["pp_islanded.run"]
    assert "pp_islanded.model" in GRAPH["pp_islanded.engine.engine"]
    assert "pp_islanded.newton.start" in GRAPH["pp_islanded.newton.solve"]
    assert _cycles({"a": {"b"}, "b": {"a"}, "c": {"a"}}) == [["a", "b"]]


def test_the_reader_tells_function_level_imports(tmp_path):
    source = tmp_path / "mod.py"
    source.write_text(
        "from typing import TYPE_CHECKING\n"
        "import pp_islanded.a\n"
        "if TYPE_CHECKING:\n"
        "    from pp_islanded import b\n"
        "def f():\n"
        "    from pp_islanded.c import x\n"
        "    import numba\n"
        "    if TYPE_CHECKING:\n"
        "        from pp_islanded import d\n"
        "class K:\n"
        "    def m(self):\n"
        "        from . import e\n"
    )
    modules = {PKG, *(f"{PKG}.{m}" for m in ("a", "b", "c", "d", "e", "mod"))}
    assert _imports(source, f"{PKG}.mod", False, modules) == {
        (f"{PKG}.a", False),
        (f"{PKG}.c", True),
        (f"{PKG}.e", True),
    }


def test_no_import_cycles():
    assert _cycles(GRAPH) == []


def test_no_function_level_package_imports():
    """Package modules are imported at module level (or under ``TYPE_CHECKING``): an import
    inside a function hides a dependency, and a cycle, from the module's header. Optional
    third-party dependencies (numba, dask, matplotlib, opendssdirect) may be imported
    inside a function; the package's own modules may not."""
    assert sorted(FUNCTION_LEVEL) == []


#: what the model may not import: solvers, writers, batch, engine and entry points
ABOVE_THE_MODEL = (
    "pp_islanded.newton",
    "pp_islanded.nested",
    "pp_islanded.batch",
    "pp_islanded.run",
    "pp_islanded.engine",
    "pp_islanded.results",
    "pp_islanded.cli",
    "pp_islanded.diagnostic",
    "pp_islanded.plotting",
    "pp_islanded.toolbox",
    "pp_islanded.convert",
    "pp_islanded.create",
    "pp_islanded.safe_load",
)


def _reaches(module: str, forbidden: tuple[str, ...]) -> set[str]:
    return {t for t in GRAPH[module] if any(t == f or t.startswith(f + ".") for f in forbidden)}


@pytest.mark.parametrize("module", _within("pp_islanded.model"))
def test_the_model_imports_nothing_above_it(module):
    assert _reaches(module, ABOVE_THE_MODEL) == set()


@pytest.mark.parametrize(
    "module, other",
    [(m, "pp_islanded.nested") for m in _within("pp_islanded.newton")]
    + [(m, "pp_islanded.newton") for m in _within("pp_islanded.nested")],
)
def test_the_solvers_never_import_each_other(module, other):
    assert _reaches(module, (other,)) == set()


@pytest.mark.parametrize("module", _within("pp_islanded.validate"))
def test_validation_reads_only_the_schema_and_the_exceptions(module):
    allowed = ("pp_islanded.validate", "pp_islanded.schema", "pp_islanded.exceptions")
    assert _reaches(module, allowed) == GRAPH[module]
