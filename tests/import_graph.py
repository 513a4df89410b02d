"""The add-on's and the core's import graph, read from the source (AST; nothing is imported).

Used by ``tests/core/test_layering.py`` (no cycles, shared modules never reach into a product
folder) and runnable by hand for the figures ``docs/architecture.md`` records::

    python tests/import_graph.py            # modules, arrows, cycles, in-function imports
    python tests/import_graph.py --cycles   # also print every cycle's modules

A module is a dotted name relative to the checkout root (``addon.products.ldprt.writer``,
``core.transfer``). An arrow ``a -> b`` is any import statement in ``a`` that names ``b``
(``from . import x`` names the submodule ``x`` when it is one, else its package; importing
``a.b.c`` also runs the packages ``a`` and ``a.b`` it lies in, so those are arrows too unless the
importer lies in them); imports
inside functions count too, since they close a loop just as well at run time. Cycles are the
strongly connected components of more than one module (Tarjan), plus any module importing
itself.
"""
from __future__ import annotations

import ast
import pathlib
import sys
from dataclasses import dataclass, field

ROOT = pathlib.Path(__file__).resolve().parents[1]


@dataclass
class Import:
    source: str          # importing module
    target: str          # imported module (dotted, relative to ROOT)
    line: int
    in_function: bool


@dataclass
class Graph:
    modules: list                       # dotted names of the package's modules
    imports: list = field(default_factory=list)   # Import, targets inside the scanned packages
    function_imports: list = field(default_factory=list)  # every import inside a function (any target)

    @property
    def edges(self) -> dict:
        out = {m: set() for m in self.modules}
        for imp in self.imports:
            out[imp.source].add(imp.target)
        return out

    def in_function(self, package: str | None = None) -> list:
        """Imports inside a function body (any import, also of bpy or the stdlib)."""
        return [i for i in self.function_imports if package is None or _under(i.source, package)]

    def cycles(self, package: str | None = None) -> list:
        """Strongly connected components with more than one module (or a self-import)."""
        edges = {m: {t for t in ts if package is None or _under(t, package)}
                 for m, ts in self.edges.items() if package is None or _under(m, package)}
        return [sorted(c) for c in _tarjan(edges) if len(c) > 1 or next(iter(c)) in edges[next(iter(c))]]


def _under(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def module_name(path: pathlib.Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _files(packages) -> list:
    out = []
    for pkg in packages:
        base = ROOT / pkg
        out += sorted(p for p in base.rglob("*.py") if "__pycache__" not in p.parts)
    return out


def _resolve(module: str, is_package: bool, node: ast.ImportFrom) -> str:
    """The absolute dotted base of a ``from … import`` (relative to ROOT)."""
    if node.level == 0:
        return node.module or ""
    parts = module.split(".")
    if not is_package:
        parts = parts[:-1]
    up = node.level - 1
    parts = parts[:len(parts) - up] if up else parts
    if node.module:
        parts = parts + node.module.split(".")
    return ".".join(parts)


def _walk(tree):
    """(node, inside_function) for every import node."""
    stack = [(tree, False)]
    while stack:
        node, in_fn = stack.pop()
        for child in ast.iter_child_nodes(node):
            fn = in_fn or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(child, (ast.Import, ast.ImportFrom)):
                yield child, in_fn
            stack.append((child, fn))


def build(packages=("addon", "core", "operators", "panels")) -> Graph:
    files = _files(packages)
    names = {module_name(p): p for p in files}
    known = set(names)
    graph = Graph(sorted(known))
    for mod, path in names.items():
        is_pkg = path.name == "__init__.py"
        tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
        for node, in_fn in _walk(tree):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                base = _resolve(mod, is_pkg, node)
                for a in node.names:
                    sub = f"{base}.{a.name}" if base else a.name
                    targets.append(sub if sub in known else base)
            for t in targets:
                if in_fn:
                    graph.function_imports.append(Import(mod, t, node.lineno, True))
                # the longest scanned module the name lies in (``a.b.c`` -> ``a.b`` if ``a.b.c`` is
                # not a module of ours)
                while t and t not in known:
                    t = t.rpartition(".")[0]
                if t and t != mod:
                    graph.imports.append(Import(mod, t, node.lineno, in_fn))
                # importing ``a.b.c`` runs ``a/__init__`` and ``a/b/__init__`` first: arrows to
                # those packages too (not to the importer's own packages, already running)
                parts = t.split(".")
                for i in range(1, len(parts)):
                    pkg = ".".join(parts[:i])
                    if pkg in known and not _under(mod, pkg):
                        graph.imports.append(Import(mod, pkg, node.lineno, in_fn))
    return graph


def _tarjan(edges: dict) -> list:
    index, low, on, stack, out = {}, {}, set(), [], []
    counter = [0]
    sys.setrecursionlimit(max(10000, sys.getrecursionlimit()))

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges.get(v, ()):
            if w not in edges:
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on.discard(w)
                comp.add(w)
                if w == v:
                    break
            out.append(comp)

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def figures(graph: Graph, package: str) -> dict:
    mods = [m for m in graph.modules if _under(m, package)]
    arrows = {(i.source, i.target) for i in graph.imports if _under(i.source, package) and _under(i.target, package)}
    cycles = graph.cycles(package)
    return {
        "modules": len(mods),
        "arrows": len(arrows),
        "cycles": len(cycles),
        "modules_in_cycles": sum(len(c) for c in cycles),
        "largest_cycle": max((len(c) for c in cycles), default=0),
        "in_function_imports": len(graph.in_function(package)),
    }


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    g = build()
    for pkg in ("addon", "core", "operators", "panels"):
        print(pkg, figures(g, pkg))
        if "--cycles" in argv:
            for c in g.cycles(pkg):
                print("   cycle:", " ".join(c))
    return 0


if __name__ == "__main__":
    sys.exit(main())
