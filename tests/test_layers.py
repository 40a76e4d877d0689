"""The house: the import graph of the project's packages has no cycle and no upward edge.

Layers, lowest first: ``estimators`` < ``tenseg_gym.physics`` < ``tenseg_gym.sensing`` <
``tenseg_gym.envs`` < ``tenseg_gym.studies`` and ``agents`` (side by side) <
``tenseg_gym.cli``. Read from the source with ``ast`` (nothing is imported), so an
import inside a function counts too.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("estimators", "tenseg_gym", "agents")
#: module prefix -> layer; the longest matching prefix wins
LAYERS = {
    "estimators": 0,
    "tenseg_gym.physics": 1,
    "tenseg_gym.outputs": 1,
    "tenseg_gym.sensing": 2,
    "tenseg_gym.envs": 3,
    "tenseg_gym.studies": 4,
    "agents": 4,
    "tenseg_gym.cli": 5,
}
#: the package root and the alias shim of old module paths sit outside the layers
OUTSIDE = {"tenseg_gym", "tenseg_gym._moved"}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {
        _module_name(path): path
        for package in PACKAGES
        for path in (ROOT / package).rglob("*.py")
        if "__pycache__" not in path.parts
    }


def _resolve(module: str, is_package: bool, node: ast.ImportFrom) -> str:
    if node.level == 0:
        return node.module or ""
    base = module.split(".")
    base = base if is_package else base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _imports(module: str, path: Path) -> list[tuple[str, int, bool]]:
    """(imported project module, line, at module level?) for every import in the file."""
    tree = ast.parse(path.read_text(), filename=str(path))
    top_level = {id(node) for node in tree.body}
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            target = _resolve(module, path.name == "__init__.py", node)
            names = [target]
            # "from package import submodule" imports the submodule
            names += [f"{target}.{alias.name}" for alias in node.names]
        else:
            continue
        for name in names:
            if name.split(".")[0] in PACKAGES:
                out.append((name, node.lineno, id(node) in top_level))
    return out


def _layer(module: str) -> int | None:
    matches = [prefix for prefix in LAYERS if module == prefix or module.startswith(prefix + ".")]
    return LAYERS[max(matches, key=len)] if matches else None


@pytest.fixture(scope="module")
def graph() -> dict[str, list[tuple[str, int, bool]]]:
    modules = _modules()
    edges = {}
    for name, path in modules.items():
        edges[name] = [
            (target, line, top) for target, line, top in _imports(name, path) if target in modules
        ]
    return edges


def test_every_module_is_in_a_layer(graph):
    assert len(graph) > 40
    for module in graph:
        assert module in OUTSIDE or _layer(module) is not None, module


def test_no_import_goes_up_a_layer(graph):
    upward = []
    for module, targets in graph.items():
        if module in OUTSIDE:
            continue
        for target, line, _ in targets:
            if target in OUTSIDE:
                continue
            if _layer(target) > _layer(module):
                upward.append(f"{module}:{line} imports {target}")
    assert not upward, "\n".join(upward)


def test_studies_and_agents_do_not_import_each_other(graph):
    crossing = [
        f"{module}:{line} imports {target}"
        for module, targets in graph.items()
        for target, line, _ in targets
        if (module.startswith("agents") and target.startswith("tenseg_gym.studies"))
        or (module.startswith("tenseg_gym.studies") and target.startswith("agents"))
    ]
    assert not crossing, "\n".join(crossing)


def test_no_project_import_hides_inside_a_function(graph):
    hidden = [
        f"{module}:{line} imports {target}"
        for module, targets in graph.items()
        for target, line, top in targets
        if not top
    ]
    assert not hidden, "\n".join(hidden)


def test_the_module_graph_has_no_cycle(graph):
    # package __init__ files re-export their children: an edge parent -> child is not a
    # cycle with child -> parent's siblings, so cycles are looked for between modules
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(module: str) -> None:
        state[module] = 1
        stack.append(module)
        for target, _, _ in graph[module]:
            if target == module or module.startswith(target + "."):
                continue  # a module importing its own package (relative import of a sibling)
            if state.get(target) == 1:
                cycle = stack[stack.index(target) :] + [target]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if target not in state:
                visit(target)
        stack.pop()
        state[module] = 2

    for module in graph:
        if module not in state:
            visit(module)
