"""Data flows one way: a graspkit module imports only from lower layers (docs/design.md)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "graspkit"

LAYERS = {
    "errors": 0, "typed": 0, "progress": 0, "transforms": 0.5, "_transforms_kernels": 0.5, "assets": 0.5, "repair": 0.5,
    "_raster": 0.5,
    "gripper": 0.75, "robot": 1, "mesh": 1,
    "support": 1.5,
    "contacts": 2, "collision": 2, "reach": 2,
    "candidates": 3, "ik": 3, "perception": 3.25,
    "capability": 3.5,
    "quality": 4,
    "database": 5,
    "planner": 6,
    "servo": 7,
    "fallback": 8, "mission": 8, "scenario": 8, "simulator": 8,
    "physics": 8.5,
    "demo": 9,
    "viz": 10, "cli": 11,
}  # fmt: skip


def _top(module: str) -> str:
    return module.split(".")[1] if module.startswith("graspkit.") else ""


def _imports(path: Path) -> set[str]:
    """Every graspkit module ``path`` imports, relative imports and ``from graspkit import X``
    (a submodule, or a lazily re-exported name mapped to its module) included."""
    import graspkit

    tree = ast.parse(path.read_text())
    package = ["graspkit", *path.relative_to(PACKAGE).parts[:-1]]
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parent = package[: len(package) - node.level + 1]
                base = ".".join([*parent, base] if base else parent)
            if base == "graspkit":
                for alias in node.names:
                    lazy = graspkit._LAZY.get(alias.name)
                    if lazy is not None:
                        found.add(lazy)
                    elif (PACKAGE / alias.name).exists() or (PACKAGE / f"{alias.name}.py").exists():
                        found.add(f"graspkit.{alias.name}")
            else:
                found.add(base)
        elif isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
    return {m for m in found if m.startswith("graspkit.")}


MODULES = sorted(p for p in PACKAGE.rglob("*.py") if p.name != "__main__.py")


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_module_imports_only_from_lower_layers(path: Path) -> None:
    rel = path.relative_to(PACKAGE)
    own = rel.parts[0].removesuffix(".py")
    if own == "__init__":
        return  # the package root re-exports lazily
    assert own in LAYERS, f"{rel}: add the module to LAYERS in this test and docs/design.md"
    for module in _imports(path):
        other = _top(module)
        if other == own:
            continue  # siblings of a subpackage
        assert other in LAYERS, f"{rel} imports unknown graspkit module {module}"
        assert LAYERS[other] < LAYERS[own], (
            f"{rel} (layer {LAYERS[own]}) imports {module} (layer {LAYERS[other]})"
        )


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _is_module(name: str) -> bool:
    rel = PACKAGE.parent.joinpath(*name.split("."))
    return rel.with_suffix(".py").is_file() or (rel / "__init__.py").is_file()


def _module_edges(path: Path) -> set[str]:
    """The graspkit modules ``path`` imports anywhere (function-local imports too), each resolved to
    the submodule when ``from package import name`` names one, else to the package itself."""
    me = _module_name(path)
    package = me.split(".") if path.name == "__init__.py" else me.split(".")[:-1]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parent = package[: len(package) - node.level + 1]
                base = ".".join([*parent, base] if base else parent)
            found.update(f"{base}.{a.name}" if _is_module(f"{base}.{a.name}") else base for a in node.names)
        elif isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
    return {m for m in found if m.startswith("graspkit.") and _is_module(m)} - {me}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph.get(v, ()):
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
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_cycle_finder_finds_a_cycle_and_only_cycles() -> None:
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a", "d"}, "d": set(), "e": {"d"}}
    assert _cycles(graph) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle_between_graspkit_modules() -> None:
    """Not even through an import inside a function (``database.build`` and
    ``database.grasp_database`` imported each other that way)."""
    graph = {_module_name(p): _module_edges(p) for p in PACKAGE.rglob("*.py")}
    assert graph["graspkit.database.grasp_database"] >= {"graspkit.database.build"}  # the edge is seen
    assert _cycles(graph) == []
