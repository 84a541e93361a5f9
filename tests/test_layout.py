"""The package's layering: no module imports, directly or through others, a module that
imports it back (a circle makes every module of it part of every other's concern)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "paper_repro"


def module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def import_graph() -> dict[str, set[str]]:
    """Module -> the package modules it imports anywhere (top level or inside functions)."""
    modules = {module_name(p): p for p in PACKAGE.rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        deps = set()
        for node in ast.walk(ast.parse(path.read_text())):
            targets = []
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            deps |= {t for t in targets if t in modules and t != name}
        # A package's own __init__ re-exporting its modules is not a dependency of theirs.
        graph[name] = {d for d in deps if not name.startswith(d + ".")}
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        stack.append(n)
        for d in sorted(graph.get(n, ())):
            if state.get(d) == 1:
                return stack[stack.index(d) :] + [d]
            if d not in state and (c := visit(d)):
                return c
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state and (c := visit(n)):
            return c
    return None


def test_the_import_graph_has_no_circle():
    cycle = find_cycle(import_graph())
    assert cycle is None, " -> ".join(cycle)


def test_the_cycle_finder_finds_a_circle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


@pytest.mark.parametrize("base", ["paper_repro.envs", "paper_repro.risk", "paper_repro.io"])
def test_base_modules_import_nothing_of_the_package(base):
    assert import_graph()[base] == set()


def test_the_longest_first_list_names_tests_that_exist():
    """conftest.LONGEST_FIRST orders the suite; a renamed test would drop out of it silently."""
    from conftest import LONGEST_FIRST

    root = PACKAGE.parent
    for name in LONGEST_FIRST:
        path, func = name.split("::")
        tree = ast.parse((root / path).read_text())
        defined = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
        assert func in defined, name


#: Functions of the package over MAX_FUNCTION_LINES today, with their length: the theory
#: checks (one readable function per theorem, as the notebooks show them) and the
#: orchestration that issue "one home per concept" splits next. None may grow; a function
#: split below the limit must leave this list (so it cannot grow back unseen).
MAX_FUNCTION_LINES = 80
LONG_FUNCTIONS = {
    "theory/lower_bound.py:check_theorem4": 173,
    "theory/observation.py:check_theorem2": 163,
    "theory/gradients.py:check_lagrangian_gradients": 108,
    "theory/cvar_dual.py:check_cvar_lp": 101,
    "theory/transition.py:check_theorem1": 92,
}


def test_no_function_is_longer_than_the_limit_or_than_it_was():
    lengths = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                key = f"{path.relative_to(PACKAGE).as_posix()}:{node.name}"
                lengths[key] = max(lengths.get(key, 0), node.end_lineno - node.lineno + 1)
    too_long = {k: n for k, n in lengths.items() if n > LONG_FUNCTIONS.get(k, MAX_FUNCTION_LINES)}
    assert not too_long, too_long
    fixed = {k for k in LONG_FUNCTIONS if lengths.get(k, 0) <= MAX_FUNCTION_LINES}
    assert not fixed, f"now within the limit; remove from LONG_FUNCTIONS: {sorted(fixed)}"


def test_no_module_imports_another_modules_private_names():
    # A name with a leading underscore is its module's own: another module that needs it
    # needs a public function (or the code belongs in that module).
    private = []
    for path in sorted(PACKAGE.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("paper_repro"):
                private += [
                    f"{path.relative_to(PACKAGE)}: {node.module}.{a.name}"
                    for a in node.names
                    if a.name.startswith("_") and not a.name.startswith("__")
                ]
    assert not private, private
