"""Imports point down only, and no module imports itself round a circle.

The layers, top to bottom (a module may import its own layer and the ones below it):

    superlidar.cli                       the command layer: every parser and ``run``; knows all
    evaluation                           the paper's tables and the speed benchmarks
    apps.lanes | apps.loop_closure       the two applications (never import each other)
    densifier                            the learning core
    superlidar.sim                       simulator and dataset builder
    superlidar                           the sensor core (io, projection, fusion, odometry, ...)

Every import counts: module-level and function-local, ``import x`` and ``from x import y``.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("superlidar", "densifier", "apps", "evaluation")
# (prefix, rank, group); the longest matching prefix decides; one group per rank may not import
# another group of the same rank
LAYERS = (("superlidar", 0, ""), ("superlidar.sim", 1, ""), ("densifier", 2, ""),
          ("apps", 3, ""), ("apps.lanes", 3, "lanes"), ("apps.loop_closure", 3, "loop_closure"),
          ("evaluation", 4, ""), ("superlidar.cli", 5, ""))


def modules(root: Path = ROOT) -> dict[str, Path]:
    """Dotted module name -> file, for every module of the shipped packages."""
    out = {}
    for pkg in PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


def layer(name: str) -> tuple[int, str]:
    best = max((p for p in LAYERS if name == p[0] or name.startswith(p[0] + ".")), key=lambda p: len(p[0]))
    return best[1], best[2]


def imports(name: str, path: Path, known: dict[str, Path]) -> list[tuple[str, int]]:
    """(imported module, line) for every import in the file, resolved to the most specific known
    module (``from a.b import c`` is ``a.b.c`` where that is a module, else ``a.b``)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")
                up = up[:len(up) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in known:
                t = t.rpartition(".")[0]
            if t and t != name and all(t != d for d, _ in found):
                found.append((t, node.lineno))
    return found


def graph(root: Path = ROOT) -> dict[str, list[tuple[str, int]]]:
    known = modules(root)
    return {name: imports(name, path, known) for name, path in known.items()}


def upward_imports(g: dict) -> list[str]:
    bad = []
    for src, edges in g.items():
        rank, group = layer(src)
        for dst, line in edges:
            r, grp = layer(dst)
            if r > rank:
                bad.append(f"{src} (line {line}) imports {dst}, a layer above it")
            elif r == rank and group and grp and grp != group:
                bad.append(f"{src} (line {line}) imports {dst}, the other app")
    return bad


def circles(g: dict) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w, _ in g.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(g):
        if v not in index:
            visit(v)
    return out


def test_imports_point_down():
    bad = upward_imports(graph())
    assert not bad, "upward imports:\n  " + "\n  ".join(bad)


def shortest_circle(g: dict, comp: list[str]) -> str:
    """One shortest way round a circle through ``comp[0]``, each step with its line."""
    start, inside = comp[0], set(comp)
    prev, todo = {start: None}, [start]
    while todo:
        nxt = []
        for v in todo:
            for w, line in g[v]:
                if w == start:
                    steps, u = [f"{v} (line {line}) -> {start}"], v
                    while prev[u] is not None:
                        p, ln = prev[u]
                        steps.insert(0, f"{p} (line {ln}) -> {u}")
                        u = p
                    return "; ".join(steps)
                if w in inside and w not in prev:
                    prev[w] = (v, line)
                    nxt.append(w)
        todo = nxt
    return ", ".join(comp)


def test_no_import_circles():
    g = graph()
    found = [shortest_circle(g, comp) for comp in circles(g)]
    assert not found, "import circles:\n  " + "\n  ".join(found)


def test_the_walk_sees_function_local_and_relative_imports(tmp_path):
    """The checker itself, on a made-up tree: a function-local upward import, a relative import
    closing a circle, and two apps importing each other, each reported."""
    for rel, text in {"superlidar/__init__.py": "", "superlidar/core.py": "def f():\n    import densifier.x\n",
                      "densifier/__init__.py": "", "densifier/x.py": "from . import y\n",
                      "densifier/y.py": "from densifier.x import z\n", "apps/__init__.py": "",
                      "apps/lanes/__init__.py": "", "apps/lanes/a.py": "from apps.loop_closure import b\n",
                      "apps/loop_closure/__init__.py": "", "apps/loop_closure/b.py": "",
                      "evaluation/__init__.py": ""}.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
    g = graph(tmp_path)
    bad = upward_imports(g)
    assert any(b.startswith("superlidar.core (line 2) imports densifier.x") for b in bad), bad
    assert any(b.startswith("apps.lanes.a (line 1) imports apps.loop_closure.b") for b in bad), bad
    assert len(bad) == 2
    assert circles(g) == [["densifier.x", "densifier.y"]]
    assert shortest_circle(g, circles(g)[0]) == ("densifier.x (line 1) -> densifier.y; "
                                                 "densifier.y (line 1) -> densifier.x")
