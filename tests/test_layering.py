"""The package's layering: nothing imports upward, no import cycles, and no module or class past its size limit."""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "sb3_ve"
#: the layers, bottom first: a module may import its own layer and the ones below it, never one above
LAYERS = (
    ("sb3_ve.version", "sb3_ve.utils"),
    ("sb3_ve.envs", "sb3_ve.density"),
    ("sb3_ve.buffers",),
    ("sb3_ve.vesac", "sb3_ve.gcsl"),
    ("sb3_ve.evaluation", "sb3_ve.callbacks"),
    # the tools on top: RL Zoo's command line and its checks, tuning, plots, the benchmark runner
    ("sb3_ve.zoo_checks", "sb3_ve.zoo", "sb3_ve.tuning", "sb3_ve.train", "sb3_ve.enjoy", "sb3_ve.plot", "sb3_ve.benchmark"),
)
MAX_MODULE_LINES = 600
MAX_CLASS_LINES = 450


def module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def layer_of(module: str) -> int:
    if module == "sb3_ve":
        return len(LAYERS)  # the package's __init__ re-exports from every layer
    for index, prefixes in enumerate(LAYERS):
        if any(module == prefix or module.startswith(prefix + ".") for prefix in prefixes):
            return index
    raise AssertionError(f"{module} is in no layer of tests/test_layering.py: add it to LAYERS")


def imports() -> list[tuple[str, str, bool]]:
    """(importer, imported, at module level) for every import of an sb3_ve module inside the package."""
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        importer = module_name(path)
        tree = ast.parse(path.read_text(), str(path))
        top_level = {id(node) for node in tree.body}
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.level == 0 and (node.module or "").startswith("sb3_ve"):
                names = [str(node.module)]
            elif isinstance(node, ast.Import):
                names = [alias.name for alias in node.names if alias.name.startswith("sb3_ve")]
            else:
                continue
            found += [(importer, name, id(node) in top_level) for name in names]
    return found


def test_every_module_is_in_a_layer():
    for path in PACKAGE.rglob("*.py"):
        layer_of(module_name(path))


def test_nothing_imports_upward():
    upward = [
        f"{importer} (layer {layer_of(importer)}) imports {imported} (layer {layer_of(imported)})"
        for importer, imported, _ in imports()
        if layer_of(imported) > layer_of(importer)
    ]
    assert not upward, "\n".join(upward)


def module_level_cycles(found: list[tuple[str, str, bool]]) -> list[list[str]]:
    """The cycles of the module-level import graph (a package importing its own submodules is no cycle)."""
    graph: dict[str, set[str]] = defaultdict(set)
    for importer, imported, top_level in found:
        if top_level and importer != imported and not importer.startswith(imported + "."):
            graph[importer].add(imported)
    state: dict[str, int] = {}
    cycles: list[list[str]] = []

    def visit(module: str, stack: list[str]) -> None:
        state[module] = 1
        stack.append(module)
        for target in sorted(graph[module]):
            if state.get(target) == 1:
                cycles.append([*stack[stack.index(target) :], target])
            elif target not in state:
                visit(target, stack)
        stack.pop()
        state[module] = 2

    for module in sorted(graph):
        if module not in state:
            visit(module, [])
    return cycles


def test_no_import_cycles_at_module_level():
    cycles = module_level_cycles(imports())
    assert not cycles, "\n".join(" -> ".join(cycle) for cycle in cycles)


def test_no_module_or_class_past_its_size_limit():
    too_big = []
    for path in sorted(PACKAGE.rglob("*.py")):
        text = path.read_text()
        if len(text.splitlines()) > MAX_MODULE_LINES:
            too_big.append(f"{path.relative_to(PACKAGE.parent)}: {len(text.splitlines())} lines")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.ClassDef) and node.end_lineno is not None:
                length = node.end_lineno - node.lineno + 1
                if length > MAX_CLASS_LINES:
                    too_big.append(f"{path.relative_to(PACKAGE.parent)}: class {node.name} {length} lines")
    assert not too_big, "split these by job:\n" + "\n".join(too_big)


def test_the_checks_see_a_violation(tmp_path, monkeypatch):
    """The import scan finds an upward import and a cycle when one is there (the checks can fail)."""
    package = tmp_path / "sb3_ve"
    (package / "buffers").mkdir(parents=True)
    (package / "__init__.py").write_text("")
    (package / "utils.py").write_text("from sb3_ve.buffers import thing\n")
    (package / "buffers" / "__init__.py").write_text("from sb3_ve.utils import other\n")
    monkeypatch.setitem(globals(), "PACKAGE", package)
    found = imports()
    assert ("sb3_ve.utils", "sb3_ve.buffers", True) in found
    assert any(layer_of(imported) > layer_of(importer) for importer, imported, _ in found)
    assert module_level_cycles(found) == [["sb3_ve.buffers", "sb3_ve.utils", "sb3_ve.buffers"]]
