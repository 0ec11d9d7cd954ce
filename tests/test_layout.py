"""The package's shape: no import cycle, and every layer imports only from the layers below it."""

from __future__ import annotations

import ast
from pathlib import Path

import eant_torch

ROOT = Path(eant_torch.__file__).parent
# Lower layers first; a module may import from its own layer and from the layers after it in this list.
LAYERS = ["cli", "controls", "run", "search", "exploitation", "tasks", "genome", "executors", "schemas", "checks"]


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports(path: Path, modules: set[str]) -> set[str]:
    """The package's modules that ``path`` imports, anywhere in it (function bodies included)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names = []
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module] + [f"{node.module}.{alias.name}" for alias in node.names]
        found.update(name for name in names if name in modules)
    return found


def graph() -> dict[str, set[str]]:
    paths = {module_name(p): p for p in ROOT.rglob("*.py") if p.name != "_moved.py"}
    modules = set(paths)
    return {name: imports(path, modules) - {name} for name, path in paths.items()}


def layer(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def test_no_import_cycle():
    edges = graph()
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(edges[node]):
            if state.get(nxt) == 1:
                cycle = stack[stack.index(nxt):] + [nxt]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if nxt not in state:
                visit(nxt)
        stack.pop()
        state[node] = 2

    for node in sorted(edges):
        if node not in state:
            visit(node)


def test_layers_import_downwards():
    wrong = []
    for module, targets in graph().items():
        source = layer(module)
        if source not in LAYERS:
            continue
        for target in targets:
            if layer(target) in LAYERS and LAYERS.index(layer(target)) < LAYERS.index(source):
                wrong.append(f"{module} -> {target}")
    assert not wrong, "imports that point up a layer: " + ", ".join(sorted(wrong))


def test_the_old_module_paths_are_the_new_modules_with_a_warning():
    import importlib
    import sys
    import warnings

    from eant_torch._moved import MOVED

    for old, new in MOVED.items():
        sys.modules.pop(old, None)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            module = importlib.import_module(old)
        assert module is importlib.import_module(new), old
        assert any(issubclass(w.category, DeprecationWarning) and new in str(w.message) for w in caught), old


def test_the_public_names_are_at_the_top_level():
    import eant_torch

    for name in eant_torch.__all__:
        assert getattr(eant_torch, name) is not None, name
