"""Shared structure checks for the host (tests/test_structure.py) and the default plugins
(tests/test_structure_plugins.py): module names, the import graph counting every kind of import
(module level, inside functions, under ``if TYPE_CHECKING:``), cycles, module and function
lengths. Each is shown to fail on constructed bad cases in those tests."""

from __future__ import annotations

import ast
from pathlib import Path


def package_modules(pkg_dir: Path) -> dict[str, Path]:
    """Dotted module name -> file, for every module of the package in ``pkg_dir``."""
    mods = {}
    for p in sorted(pkg_dir.rglob("*.py")):
        rel = p.relative_to(pkg_dir.parent)
        if "__pycache__" in rel.parts:
            continue
        parts = list(rel.with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        mods[".".join(parts)] = p
    return mods


def import_graph(mods: dict[str, Path]) -> dict[str, set[str]]:
    """Module -> the modules of ``mods`` it imports: every ``import`` / ``from`` statement in the
    file, at module level, inside functions and inside ``if TYPE_CHECKING:`` alike; relative
    imports resolved against the importing module's package; ``from P import X`` names the
    module P.X when that is a module, else P."""
    graph: dict[str, set[str]] = {}
    for m, p in mods.items():
        pkg = m.split(".") if p.name == "__init__.py" else m.split(".")[:-1]
        deps: set[str] = set()
        for n in ast.walk(ast.parse(p.read_text())):
            if isinstance(n, ast.Import):
                deps.update(a.name for a in n.names if a.name in mods)
            elif isinstance(n, ast.ImportFrom):
                if n.level:
                    base = pkg[:len(pkg) - (n.level - 1)]
                    name = ".".join(base + ([n.module] if n.module else []))
                else:
                    name = n.module or ""
                if name not in mods:
                    continue
                for a in n.names:
                    full = f"{name}.{a.name}"
                    deps.add(full if full in mods else name)
        deps.discard(m)
        graph[m] = deps
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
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

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(out)


def long_modules(mods: dict[str, Path], limit: int) -> dict[str, int]:
    """Modules over ``limit`` lines -> their line count."""
    counts = {m: len(p.read_text().splitlines()) for m, p in mods.items()}
    return {m: k for m, k in counts.items() if k > limit}


def function_lengths(mods: dict[str, Path]) -> dict[str, int]:
    """``module:line name`` -> length (end_lineno - lineno + 1) of every function and method."""
    out = {}
    for m, p in mods.items():
        for n in ast.walk(ast.parse(p.read_text())):
            if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)):
                out[f"{m}:{n.lineno} {n.name}"] = n.end_lineno - n.lineno + 1
    return out


def long_functions(mods: dict[str, Path], limit: int) -> dict[str, int]:
    return {k: v for k, v in function_lengths(mods).items() if v > limit}


def private_attributes(mods: dict[str, Path]) -> dict[str, set[str]]:
    """Module -> the private attribute names (``x._name``, not dunders) its code reads or calls."""
    out = {}
    for m, p in mods.items():
        names = set()
        for n in ast.walk(ast.parse(p.read_text())):
            if isinstance(n, ast.Attribute) and n.attr.startswith("_") and not n.attr.startswith("__"):
                names.add(n.attr)
        out[m] = names
    return out
