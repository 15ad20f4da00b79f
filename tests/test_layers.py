"""The package layers point one way and no module imports itself through others.

Order, bottom to top: ``library_db`` ← ``offline`` ← ``clients`` and ``library_db`` ←
``server`` ← ``clients``. Every import counts, at module level or inside a function, so a
lazy import cannot hide an arrow against the order or a cycle.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("library_db", "offline", "server", "clients")
# The packages each package may import (besides itself).
ALLOWED = {
    "library_db": set(),
    "offline": {"library_db"},
    "server": {"library_db"},
    "clients": {"library_db", "offline", "server"},
}


def module_files(root: Path) -> dict[str, Path]:
    """Map dotted module names to their files for every module of :data:`PACKAGES`."""
    out = {}
    for pkg in PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


def _resolve(name: str, modules: dict[str, Path]) -> str | None:
    """The longest known module prefix of ``name`` (``a.b.c`` → ``a.b`` if c is a symbol)."""
    parts = name.split(".")
    while parts:
        cand = ".".join(parts)
        if cand in modules:
            return cand
        parts.pop()
    return None


def import_graph(root: Path) -> dict[str, set[str]]:
    """Edges module → imported project module, from every import statement of each file."""
    modules = module_files(root)
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for mod, path in modules.items():
        is_pkg = path.name == "__init__.py"
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = mod.split(".") if is_pkg else mod.split(".")[:-1]
                    base = base[: len(base) - (node.level - 1)]
                    stem = ".".join(base + ([node.module] if node.module else []))
                else:
                    stem = node.module or ""
                # ``from pkg import sub`` imports the submodule when there is one.
                targets = [f"{stem}.{a.name}" for a in node.names] or [stem]
            for target in targets:
                hit = _resolve(target, modules)
                if hit is not None and hit != mod:
                    graph[mod].add(hit)
    return graph


def layer_violations(graph: dict[str, set[str]]) -> list[str]:
    """Arrows from one package to another that :data:`ALLOWED` does not permit."""
    bad = []
    for mod, targets in sorted(graph.items()):
        src = mod.split(".")[0]
        for tgt in sorted(targets):
            dst = tgt.split(".")[0]
            if dst != src and dst not in ALLOWED[src]:
                bad.append(f"{mod} -> {tgt}")
    return bad


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    found: list[list[str]] = []
    counter = 0
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            node, it = work[-1]
            child = next(it, None)
            if child is None:
                work.pop()
                if work:
                    parent = work[-1][0]
                    low[parent] = min(low[parent], low[node])
                if low[node] == index[node]:
                    comp = []
                    while True:
                        top = stack.pop()
                        on_stack.discard(top)
                        comp.append(top)
                        if top == node:
                            break
                    if len(comp) > 1:
                        found.append(sorted(comp))
            elif child not in index:
                index[child] = low[child] = counter
                counter += 1
                stack.append(child)
                on_stack.add(child)
                work.append((child, iter(sorted(graph[child]))))
            elif child in on_stack:
                low[node] = min(low[node], index[child])
    return found


def test_imports_follow_the_layers():
    assert layer_violations(import_graph(ROOT)) == []


def test_no_import_cycles():
    assert cycles(import_graph(ROOT)) == []


def _plant(tmp_path: Path, files: dict[str, str]) -> Path:
    for pkg in PACKAGES:
        (tmp_path / pkg).mkdir()
        (tmp_path / pkg / "__init__.py").write_text("")
    for rel, text in files.items():
        (tmp_path / rel).write_text(text)
    return tmp_path


@pytest.mark.parametrize(
    "files, arrow",
    [
        ({"server/app.py": "from offline.collocation import interpolate\n", "offline/collocation.py": ""},
         "server.app -> offline.collocation"),
        ({"library_db/read.py": "def f():\n    import clients.client\n", "clients/client.py": ""},
         "library_db.read -> clients.client"),
        ({"offline/grid.py": "from server import app\n", "server/app.py": ""}, "offline.grid -> server.app"),
    ],
)
def test_a_planted_back_arrow_is_found(tmp_path, files, arrow):
    assert layer_violations(import_graph(_plant(tmp_path, files))) == [arrow]


def test_a_planted_cycle_is_found(tmp_path):
    root = _plant(tmp_path, {
        "clients/runner.py": "from clients import scenarios\n",
        "clients/scenarios.py": "from .plots import draw\n",
        "clients/plots.py": "def draw():\n    from clients.runner import run\n",
    })
    assert cycles(import_graph(root)) == [["clients.plots", "clients.runner", "clients.scenarios"]]
