"""The package's import graph: modules, levels, arrows, cycles, upward arrows and the largest files.

    python -m r2bc.testing.import_graph          # the summary (what the architecture issue's note reports)
    python -m r2bc.testing.import_graph --arrows  # every arrow, and every cycle in full

Every ``import`` and ``from ... import`` of an ``r2bc`` module counts, at module level or inside a function
(an import inside a function is still a dependency, only a hidden one). A module is a ``.py`` file; a package's
``__init__.py`` is the package. An arrow "runs upward" when its target sits on a higher level than its source,
levels being the longest path to a leaf in the graph with every cycle collapsed into one node; so a cycle
always has upward arrows, and an acyclic graph has none.
"""

from __future__ import annotations

import argparse
import ast
import sys
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]  # src/


def module_name(path: Path, root: Path = ROOT) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imports(path: Path, modules: set[str], root: Path = ROOT) -> tuple[set[str], int]:
    """The r2bc modules ``path`` imports (resolved to modules that exist) and how many imports sit in functions."""
    tree = ast.parse(path.read_text())
    here = module_name(path, root)
    package = here if path.name == "__init__.py" else here.rpartition(".")[0]
    found, inside = set(), 0
    function_nodes = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            function_nodes.update(id(n) for n in ast.walk(node) if n is not node)
    for node in ast.walk(tree):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join(anchor + ([base] if base else []))
            names = [f"{base}.{a.name}" for a in node.names] + [base]
        targets = set()
        for name in names:
            while name and name not in modules:  # "from r2bc.tasks import get_task" -> r2bc.tasks
                name = name.rpartition(".")[0]
            if name and name != here and name.startswith("r2bc"):
                targets.add(name)
        if isinstance(node, ast.ImportFrom) and node.module and f"{node.module}" in modules:
            # "from r2bc.x import y": an arrow to r2bc.x, and to r2bc.x.y only where y is a module
            targets = {t for t in targets if t == node.module or t.startswith(node.module + ".")}
        if targets and id(node) in function_nodes:
            inside += 1
        found |= targets
    found.discard("r2bc")  # the package itself holds only __version__
    return found, inside


def graph(root: Path = ROOT) -> tuple[dict[str, set[str]], dict[str, int], dict[str, int]]:
    files = {module_name(p, root): p for p in sorted((root / "r2bc").rglob("*.py"))}
    modules = set(files)
    edges, inside, lines = {}, {}, {}
    for name, path in files.items():
        edges[name], inside[name] = imports(path, modules, root)
        lines[name] = len(path.read_text().splitlines())
    return edges, inside, lines


def strongly_connected(edges: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's algorithm: the graph's strongly connected components."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges.get(v, ()):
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
            out.append(sorted(comp))

    sys.setrecursionlimit(10_000)
    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def levels(edges: dict[str, set[str]]) -> dict[str, int]:
    """Each module's level: 0 for a module importing nothing of r2bc, else 1 + the highest level it imports,
    with a cycle counted as one node."""
    comps = strongly_connected(edges)
    comp_of = {v: i for i, c in enumerate(comps) for v in c}
    comp_edges = defaultdict(set)
    for v, ws in edges.items():
        for w in ws:
            if comp_of[w] != comp_of[v]:
                comp_edges[comp_of[v]].add(comp_of[w])
    level: dict[int, int] = {}
    for i in range(len(comps)):  # Tarjan emits components in reverse topological order: dependencies first
        level[i] = 1 + max((level[j] for j in comp_edges[i]), default=-1)
    return {v: level[comp_of[v]] for v in edges}


def summary(root: Path = ROOT) -> dict:
    edges, inside, lines = graph(root)
    level = levels(edges)
    arrows = [(v, w) for v, ws in edges.items() for w in ws]
    cycles = [c for c in strongly_connected(edges) if len(c) > 1]
    upward = [(v, w) for v, w in arrows if level[w] >= level[v]]
    largest = max(lines, key=lines.get)
    return {"modules": len(edges), "levels": max(level.values()) + 1, "arrows": len(arrows),
            "upward_arrows": len(upward), "cycles": len(cycles), "cycle_sizes": [len(c) for c in cycles],
            "imports_in_functions": sum(inside.values()), "largest_file": f"{largest} ({lines[largest]} lines)",
            "files_over_400_lines": sorted(m for m, n in lines.items() if n > 400),
            "_edges": edges, "_cycles": cycles, "_upward": upward, "_level": level}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--arrows", action="store_true", help="list every arrow and every cycle")
    parser.add_argument("--root", default=str(ROOT), help="the folder holding the r2bc package")
    args = parser.parse_args()
    s = summary(Path(args.root))
    for key, value in s.items():
        if not key.startswith("_"):
            print(f"{key}: {value}")
    for v, w in s["_upward"]:
        print(f"  upward: {v} (level {s['_level'][v]}) -> {w} (level {s['_level'][w]})")
    for c in s["_cycles"]:
        print(f"  cycle of {len(c)}: {', '.join(c)}")
    if args.arrows:
        for v in sorted(s["_edges"]):
            print(f"{v} [{s['_level'][v]}] -> {', '.join(sorted(s['_edges'][v])) or '-'}")


if __name__ == "__main__":
    main()
