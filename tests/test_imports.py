"""No import cycles in nsa, robot and sim, counting every import the code can execute: module
level and inside functions alike (a function-level import only hides a cycle, it does not break
it). The graph is built from the source (AST), not by importing, so an import behind a branch
that tests do not reach still counts. Only ``if TYPE_CHECKING:`` blocks are left out: they never
run."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("nsa", "robot", "sim")


def module_files() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or \
        (isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _imports(tree: ast.AST, module: str, is_package: bool) -> list[tuple[str, int]]:
    """(imported name, line) of every executable import in ``tree``; ``from x import y`` gives
    ``x.y`` (resolved against the known modules later) and relative imports are made absolute."""
    found: list[tuple[str, int]] = []

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import):
            found.extend((a.name, node.lineno) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                pkg = module.split(".") if is_package else module.split(".")[:-1]
                pkg = pkg[:len(pkg) - (node.level - 1)]
                base = ".".join(pkg + ([base] if base else []))
            found.extend((f"{base}.{a.name}" if base else a.name, node.lineno) for a in node.names)
            found.append((base, node.lineno))
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return found


def import_graph() -> dict[str, dict[str, int]]:
    """module -> {module it imports: first line}, over the project's own modules. Importing
    ``a.b.c`` also runs the packages ``a`` and ``a.b``, so those are edges too."""
    files = module_files()
    graph: dict[str, dict[str, int]] = {m: {} for m in files}
    for mod, path in files.items():
        tree = ast.parse(path.read_text(), filename=str(path))
        for name, line in _imports(tree, mod, path.name == "__init__.py"):
            parts = name.split(".")
            for k in range(1, len(parts) + 1):
                target = ".".join(parts[:k])
                if target in files and target != mod and not mod.startswith(target + "."):
                    graph[mod].setdefault(target, line)
    return graph


def cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def strong(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            strong(v)
    return out


def _describe(comp: list[str], graph: dict[str, dict[str, int]]) -> str:
    files = module_files()
    edges = [f"{a} -> {b} ({files[a].relative_to(ROOT)}:{line})"
             for a in comp for b, line in sorted(graph[a].items()) if b in comp]
    return "\n  ".join(edges)


def test_the_graph_sees_function_level_and_relative_imports(tmp_path: Path) -> None:
    src = ("import os\nfrom . import sibling\nfrom .sub import thing\n"
           "def f():\n    from nsa.hmm import bank\n    import nsa.config\n"
           "if TYPE_CHECKING:\n    from nsa.live import ports\n")
    names = {n for n, _ in _imports(ast.parse(src), "nsa.pkg.mod", False)}
    assert {"nsa.pkg.sibling", "nsa.pkg.sub.thing", "nsa.hmm.bank", "nsa.config"} <= names
    assert not any(n.startswith("nsa.live") for n in names)
    g = {"a": {"b": 1}, "b": {"c": 1}, "c": {"a": 1}, "d": {"a": 1}}
    assert cycles(g) == [["a", "b", "c"]]


@pytest.mark.parametrize("package", [
    "nsa",
    "robot",
    "sim",
])
def test_no_import_cycles(package: str) -> None:
    graph = import_graph()
    assert "nsa.hmm.bank" in graph and "nsa.hmm.synth" in graph["nsa.hmm.bank"]
    found = [c for c in cycles(graph) if any(m.split(".")[0] == package for m in c)]
    assert not found, "import cycles:\n  " + "\n\n  ".join(_describe(c, graph) for c in found)


@pytest.mark.parametrize("module, forbidden", [
    ("nsa.hmm.synth", "nsa.hmm.bank"),      # the cycle issue 13 broke: synthesis never loads the bank
    ("nsa.hmm.takes", "nsa.hmm.synth"),
    ("nsa.hmm.bank", "nsa.hmm.train"),
])
def test_the_broken_cycle_stays_broken(module: str, forbidden: str) -> None:
    assert forbidden not in import_graph()[module]
