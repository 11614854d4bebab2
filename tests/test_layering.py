"""Data flows one way: a graspkit module imports only from lower layers (docs/design.md)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "graspkit"

LAYERS = {
    "errors": 0, "typed": 0, "progress": 0, "transforms": 0.5, "assets": 0.5, "repair": 0.5, "_raster": 0.5,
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
