"""curator's floors: a module imports only its own floor and the floors below it, and no two modules
import each other, directly or in a loop. A new folder or top-level module needs a floor here.

Imports are read from the source (module level and inside functions; those under
``TYPE_CHECKING`` are for type checkers only and are skipped)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "curator"

FLOORS: list[tuple[str, ...]] = [
    ("curator", "categories", "device", "geometry", "strict_model", "provenance", "measures", "cli_help"),
    ("store",),
    ("sim", "sources"),
    ("detectors", "mapping"),
    ("scoring", "selection", "labeling", "evaluation"),
    ("exploration",),
    ("pipeline",),
    ("viz",),
    ("stages",),
    ("benchmarks", "studies", "schema_files"),
    ("cli",),
]
"""Bottom to top. ``curator`` is the package's own ``__init__`` (the version)."""

ALLOWED_UPWARD = {("curator.pipeline.registry", "curator.stages")}
"""Upward imports with their reason in a comment where they are made: the stage registry imports
the stage modules on first lookup, and they register themselves with it."""


STAGE_MAX_LINES = 200
"""A stage file is thin glue (load the inputs, call its concept's functions, save): the logic
lives in the concept folders, where the floors above keep it importable without the pipeline."""


def _modules() -> dict[str, Path]:
    found = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        found[name] = path
    return found


def _imports(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    tree = ast.parse(path.read_text())
    typing_only = {id(node) for branch in ast.walk(tree) if isinstance(branch, ast.If) and "TYPE_CHECKING" in ast.unparse(branch.test)
                   for node in ast.walk(branch)}
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(tree):
        if id(node) in typing_only:
            continue
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.split(".")[0] == "curator"}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package.split(".")[: len(package.split(".")) - node.level + 1] + ([base] if base else []))
            if base.split(".")[0] != "curator":
                continue
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                out.add(sub if sub in modules else base)
    return out


def _unit(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "curator"


def _floor(module: str) -> int:
    unit = _unit(module)
    for level, units in enumerate(FLOORS):
        if unit in units:
            return level
    raise AssertionError(f"{module}: its folder {unit!r} has no floor in tests/test_layout.py FLOORS")


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    modules = _modules()
    return {name: _imports(name, path, modules) for name, path in modules.items()}


def test_every_module_imports_only_its_floor_and_below(graph):
    upward = {(a, b) for a, targets in graph.items() for b in targets if _floor(b) > _floor(a)}
    assert upward == ALLOWED_UPWARD, f"imports running up a floor: {sorted(upward - ALLOWED_UPWARD)}"


def test_no_import_circles(graph):
    """Tarjan's strongly connected components over module imports: every component is one module."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    circles: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph.get(v, ()):
            if w not in graph:
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                circles.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    assert circles == []


def test_the_checks_read_real_imports(graph):
    """A stage imports the pipeline floor below it, and the walk sees that, so the checks above do not
    pass on an empty graph."""
    assert any(b.startswith("curator.pipeline") for b in graph["curator.stages.select"])
    assert _floor("curator.stages.select") > _floor("curator.pipeline.context")


def test_stage_files_stay_thin():
    """Every curator/stages/*.py has at most STAGE_MAX_LINES lines; a longer one moves its helpers
    to the module of their concept (curator/labeling/, curator/detectors/, curator/sources/, ...)."""
    lines = {path: len(path.read_text().splitlines()) for path in sorted((PACKAGE / "stages").glob("*.py"))}
    assert lines, "no stage files found: the check would pass on nothing"
    long = [f"{path.relative_to(PACKAGE.parent)}: {n} lines" for path, n in lines.items() if n > STAGE_MAX_LINES]
    assert long == [], f"stage files over {STAGE_MAX_LINES} lines (move pure helpers to their concept's module): {long}"
