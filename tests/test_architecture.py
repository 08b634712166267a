"""The dependency rule (docs/architecture.md), read from the source: imports point one way, and no module circles back.

Layers, lowest first; a module may import its own layer and those below, never one above:

    core  <-  data  <-  plugin machinery  <-  kit  <-  built-ins  <-  pipeline  <-  testing  <-  bench  <-  cli

The registry loads the built-ins by module name (importlib), the way it loads any plugin: that is not an import
arrow, so the machinery stays below what it loads.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "regpipe"

LAYERS = [  # (layer, module prefixes); the longest matching prefix decides a module's layer
    ("core", ["regpipe.errors", "regpipe.files", "regpipe.transform", "regpipe.cloud", "regpipe.result",
              "regpipe.spec", "regpipe.metrics", "regpipe.runtime", "regpipe.defaults", "regpipe.memory"]),
    ("data", ["regpipe.io", "regpipe.datasets"]),
    ("plugin machinery", ["regpipe.protocols", "regpipe.hookspecs", "regpipe.component", "regpipe.registry",
                          "regpipe.plugin_calls"]),
    ("kit", ["regpipe.kit"]),
    ("built-ins", ["regpipe.builtins"]),
    ("pipeline", ["regpipe.pipeline", "regpipe.record"]),
    ("testing", ["regpipe.testing"]),
    ("bench", ["regpipe.bench"]),
    ("cli", ["regpipe.cli", "regpipe.__main__"]),
    ("facade", ["regpipe"]),  # regpipe/__init__.py: what users import; nothing inside imports it
]


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): p for p in sorted(ROOT.rglob("*.py"))}


def layer(module: str) -> int:
    best = max(((len(prefix), rank) for rank, (_, prefixes) in enumerate(LAYERS) for prefix in prefixes
                if module == prefix or module.startswith(prefix + ".")), default=None)
    assert best is not None, f"{module} belongs to no layer: add it to LAYERS (and to docs/architecture.md)"
    return best[1]


def imports(module: str, source: str | None = None) -> set[str]:
    """regpipe modules ``module`` imports anywhere in its source (function-level imports included)."""
    found = set()
    for node in ast.walk(ast.parse(MODULES[module].read_text() if source is None else source)):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module and node.module.split(".")[0] == "regpipe":
            submodules = {f"{node.module}.{a.name}" for a in node.names} & MODULES.keys()
            found |= submodules if submodules and len(submodules) == len(node.names) else {node.module}
        elif isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.split(".")[0] == "regpipe"}
    return {m for m in found if m in MODULES} - {module}


GRAPH = {module: imports(module) for module in MODULES}


def test_every_module_has_a_layer():
    for module in MODULES:
        layer(module)


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_point_down_the_layers(module):
    upward = [f"{target} ({LAYERS[layer(target)][0]})" for target in sorted(GRAPH[module])
              if layer(target) > layer(module)]
    assert not upward, f"{module} ({LAYERS[layer(module)][0]}) imports a layer above it: {', '.join(upward)}"


def test_no_module_imports_itself_back():
    state: dict[str, str] = {}  # module -> "open" while on the path, "done" after

    def visit(module: str, path: list[str]) -> None:
        state[module] = "open"
        for target in sorted(GRAPH[module]):
            if state.get(target) == "open":
                cycle = path[path.index(target):] + [target]
                pytest.fail("import cycle: " + " -> ".join(cycle))
            if target not in state:
                visit(target, path + [target])
        state[module] = "done"

    for module in sorted(GRAPH):
        if module not in state:
            visit(module, [module])


def test_the_checker_sees_function_level_and_submodule_imports():
    """Imports inside functions count (the old circle warm-up -> built-ins closed through one)."""
    source = ("from regpipe.kit import warmup, ICPLoop\n"
              "def f():\n    from regpipe.builtins.indexes.kdtree import regpipe_components\n"
              "    import regpipe.bench.runner\n")
    found = imports("regpipe.kit.icp", source)
    assert found == {"regpipe.kit", "regpipe.builtins.indexes.kdtree", "regpipe.bench.runner"}
    assert [t for t in sorted(found) if layer(t) > layer("regpipe.kit.icp")] == [
        "regpipe.bench.runner", "regpipe.builtins.indexes.kdtree"]
