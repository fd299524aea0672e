"""The host's shape, as issue #15 states it: no import cycle between host modules, no host
module over 450 lines, and no host module naming a default plugin (its package or a backend
name it registers). Each check is shown to fail on a constructed bad case."""

from __future__ import annotations

import ast
import importlib.metadata as md
from pathlib import Path

import pytest

HOST = Path(__file__).resolve().parents[1] / "rubblebridge"
MAX_LINES = 450

#: (module, string) pairs that equal a default backend name by coincidence, with the reason
ALLOWED = {
    ("rubblebridge.analysis.core", "lattice"): "the analysis summary key 'lattice' (cubic / hcp, measured "
                                               "from the initial body), not the filler",
}


def host_modules(root: Path = HOST) -> dict[str, Path]:
    mods = {}
    for p in sorted(root.rglob("*.py")):
        parts = list(p.relative_to(root.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        mods[".".join(parts)] = p
    return mods


def _type_checking_nodes(tree: ast.AST) -> set[int]:
    skip: set[int] = set()
    for n in ast.walk(tree):
        if isinstance(n, ast.If) and "TYPE_CHECKING" in ast.unparse(n.test):
            skip.update(id(c) for c in ast.walk(n))
    return skip


def import_graph(mods: dict[str, Path]) -> dict[str, set[str]]:
    """Module -> host modules it imports, at module level or inside functions (runtime
    imports only: ``if TYPE_CHECKING`` blocks are left out)."""
    graph: dict[str, set[str]] = {}
    for m, p in mods.items():
        tree = ast.parse(p.read_text())
        pkg = m.split(".") if p.name == "__init__.py" else m.split(".")[:-1]
        skip = _type_checking_nodes(tree)
        deps: set[str] = set()
        for n in ast.walk(tree):
            if id(n) in skip:
                continue
            if isinstance(n, ast.Import):
                deps.update(a.name for a in n.names if a.name in mods)
            elif isinstance(n, ast.ImportFrom):
                base = pkg[:len(pkg) - n.level + 1] if n.level else []
                name = ".".join(base + [n.module]) if n.module else ".".join(base)
                if n.level == 0:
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
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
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
    return out


def default_plugin_names() -> tuple[set[str], set[str]]:
    """(plugin packages, backend names) shipped in this distribution's entry points."""
    import rubblebridge.plugins as plugins

    eps = [ep for ep in md.distribution("rubblebridge").entry_points if ep.group == plugins.ENTRY_POINT_GROUP]
    packages = {ep.value.split(":")[0].split(".")[0] for ep in eps}
    reg = plugins.get_registry()
    names = {i.name for i in reg.infos() if i.plugin.split(".")[0] in packages or i.plugin in packages}
    return packages, names


def _docstring_ids(tree: ast.AST) -> set[int]:
    ids = set()
    for n in ast.walk(tree):
        if isinstance(n, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and n.body:
            first = n.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant):
                ids.add(id(first.value))
    return ids


def named_defaults(mods: dict[str, Path], packages: set[str], names: set[str]) -> list[str]:
    """Code strings (not docstrings or comments) in host modules that name a default plugin."""
    found = []
    for m, p in mods.items():
        tree = ast.parse(p.read_text())
        docs = _docstring_ids(tree)
        for n in ast.walk(tree):
            if isinstance(n, ast.Constant) and isinstance(n.value, str) and id(n) not in docs:
                s = n.value
                hit = s in names or any(s == pk or s.startswith(pk + ".") for pk in packages)
                if hit and (m, s) not in ALLOWED:
                    found.append(f"{m}:{n.lineno}: {s!r}")
            elif isinstance(n, (ast.Import, ast.ImportFrom)):
                mod = n.module if isinstance(n, ast.ImportFrom) else None
                for a in ([mod] if mod else [a.name for a in n.names]):
                    if a and a.split(".")[0] in packages:
                        found.append(f"{m}:{n.lineno}: import {a}")
    return found


def test_no_import_cycle_between_host_modules():
    assert cycles(import_graph(host_modules())) == []


def test_no_host_module_over_450_lines():
    long = {m: len(p.read_text().splitlines()) for m, p in host_modules().items()}
    assert {m: n for m, n in long.items() if n > MAX_LINES} == {}


def test_no_host_module_names_a_default_plugin():
    packages, names = default_plugin_names()
    assert {"rubblebridge_kdtree", "rubblebridge_lammps"} <= packages and {"kdtree", "lammps-smd"} <= names
    assert named_defaults(host_modules(), packages, names) == []


def test_checks_fail_on_bad_cases(tmp_path):
    """Each structural check fails on a constructed tree that breaks it."""
    pkg = tmp_path / "rubblebridge"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("def f():\n    from . import b\n")
    (pkg / "b.py").write_text("from .a import f\n")
    (pkg / "c.py").write_text('"""doc naming kdtree is fine"""\nX = "kdtree"\nimport rubblebridge_lammps\n')
    mods = host_modules(pkg)
    assert cycles(import_graph(mods)) == [["rubblebridge.a", "rubblebridge.b"]]
    bad = named_defaults(mods, {"rubblebridge_lammps"}, {"kdtree"})
    assert sorted(b.split(": ", 1)[1] for b in bad) == ["'kdtree'", "import rubblebridge_lammps"]
    (pkg / "d.py").write_text("x = 1\n" * (MAX_LINES + 1))
    assert len((pkg / "d.py").read_text().splitlines()) > MAX_LINES
