"""The import graph of the packages: layers run one way, no circle between files, no ``__main__`` imported.

    protocol  <  agents, world  <  analysis, viewing  <  launch  <  experiments

Every import counts, at module level or inside a function (a function-level import
is still a dependency; it only defers its cost). agents and world never import
each other; analysis and viewing never import each other.
"""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RANK = {"protocol": 0, "agents": 1, "world": 1, "analysis": 2, "viewing": 2, "launch": 3, "experiments": 4}


def _modules() -> dict[str, Path]:
    mods = {}
    for pkg in RANK:
        for f in (ROOT / pkg).rglob("*.py"):
            parts = list(f.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join(parts)] = f
    return mods


def _graph() -> dict[str, set[str]]:
    mods = _modules()

    def owner(name: str | None) -> str | None:
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    edges: dict[str, set[str]] = defaultdict(set)
    for m, f in mods.items():
        package = m if f.name == "__init__.py" else m.rpartition(".")[0]
        for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[:len(package.split(".")) - (node.level - 1)]
                    mod = ".".join(base + ([node.module] if node.module else []))
                else:
                    mod = node.module
                targets = [mod] + [f"{mod}.{a.name}" for a in node.names]
            else:
                continue
            for t in targets:
                o = owner(t)
                if o is not None and o != m:
                    edges[m].add(o)
    return edges


def test_every_import_runs_down_the_layers():
    wrong = [f"{a} -> {b}" for a, bs in _graph().items() for b in bs
             if (RANK[b.split(".")[0]] > RANK[a.split(".")[0]])
             or (a.split(".")[0] != b.split(".")[0] and RANK[a.split(".")[0]] == RANK[b.split(".")[0]])]
    assert not sorted(wrong)


def test_no_module_imports_a_main():
    assert not sorted(f"{a} -> {b}" for a, bs in _graph().items() for b in bs if b.endswith("__main__"))


def test_no_import_circle_between_files():
    edges = _graph()
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    circles: list[list[str]] = []

    def visit(v: str) -> None:       # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in edges.get(v, ()):
            if w not in index:
                visit(w)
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
                circles.append(sorted(comp))

    for v in list(edges):
        if v not in index:
            visit(v)
    assert not circles


def test_the_checker_sees_function_level_and_relative_imports():
    edges = _graph()
    assert "agents.config" in edges["agents.recipe"]           # from .config import ...
    assert "agents.reference" in edges["agents.recipe"]        # inside a function
    assert "launch.cli" in edges["launch.__main__"]


def test_the_console_command_lists_every_subcommand():
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-m", "experiments.cli", "--help"], capture_output=True, text=True,
                          cwd=ROOT, timeout=60)
    from experiments.cli import SUBCOMMANDS

    assert done.returncode == 0
    for name in ("run", "plot", "view", "export", "animate", "router", "batch", "reproduce", "bench"):
        assert name in SUBCOMMANDS and f"  {name} " in done.stdout
