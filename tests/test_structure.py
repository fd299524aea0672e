"""The host's shape (issues #15, #25): no import cycle between host modules counting every kind
of import, no host module over 450 lines and no function over 120, no host module naming a
default plugin (its package or a backend name it registers), and the stage modules of the
pipeline never reach into the scheduler's private names. Each check is shown to fail on a
constructed bad case."""

from __future__ import annotations

import ast
import importlib.metadata as md
from pathlib import Path

from structure import cycles, function_lengths, import_graph, long_functions, long_modules, package_modules, \
    private_attributes

HOST = Path(__file__).resolve().parents[1] / "rubblebridge"
MAX_LINES = 450
MAX_FUNCTION_LINES = 120
#: the pipeline's stage modules: they get a StageServices and never touch the scheduler (Run)
STAGE_MODULES = ("rubblebridge.pipeline.stages", "rubblebridge.pipeline.impact", "rubblebridge.pipeline.analyse",
                 "rubblebridge.pipeline.reaccumulation", "rubblebridge.pipeline.services")
SCHEDULER = ("rubblebridge.pipeline.run", "rubblebridge.run")

#: (module, string) pairs that equal a default backend name by coincidence, with the reason
ALLOWED = {
    ("rubblebridge.analysis.core", "lattice"): "the analysis summary key 'lattice' (cubic / hcp, measured "
                                               "from the initial body), not the filler",
}


def host_modules(root: Path = HOST) -> dict[str, Path]:
    return package_modules(root)


def run_private_names() -> set[str]:
    """The private names of the scheduler: its methods and the attributes it sets on self."""
    from rubblebridge.pipeline.run import Run

    names = {n for n in vars(Run) if n.startswith("_") and not n.startswith("__")}
    tree = ast.parse((HOST / "pipeline" / "run.py").read_text())
    for n in ast.walk(tree):
        if (isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name) and n.value.id == "self"
                and n.attr.startswith("_") and not n.attr.startswith("__")):
            names.add(n.attr)
    return names


def stage_problems(mods: dict[str, Path], private: set[str]) -> list[str]:
    """Stage modules that import the scheduler or use one of its private names."""
    graph = import_graph(mods)
    attrs = private_attributes(mods)
    out = []
    for m in STAGE_MODULES:
        if m not in mods:
            continue
        out += [f"{m} imports {d}" for d in sorted(graph[m] & set(SCHEDULER))]
        out += [f"{m} uses {a}" for a in sorted(attrs[m] & private)]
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
    graph = import_graph(host_modules())
    assert cycles(graph) == []
    # not vacuous: the scheduler imports the stages, the archive its trajectory half
    assert "rubblebridge.pipeline.stages" in graph["rubblebridge.pipeline.run"]
    assert "rubblebridge.archive.trajectory" in graph["rubblebridge.archive.store"]


def test_no_host_module_over_450_lines():
    assert long_modules(host_modules(), MAX_LINES) == {}


def test_no_host_function_over_120_lines():
    assert long_functions(host_modules(), MAX_FUNCTION_LINES) == {}
    assert max(function_lengths(host_modules()).values()) > 50    # the count sees real functions


def test_the_stage_modules_never_touch_the_scheduler():
    private = run_private_names()
    assert {"_ensure", "_begin", "_finish", "_cache"} <= private
    assert stage_problems(host_modules(), private) == []


def test_no_host_module_names_a_default_plugin():
    packages, names = default_plugin_names()
    assert {"rubblebridge_kdtree", "rubblebridge_lammps"} <= packages and {"kdtree", "lammps-smd"} <= names
    assert named_defaults(host_modules(), packages, names) == []


def test_checks_fail_on_bad_cases(tmp_path):
    """Each structural check fails on a constructed tree that breaks it."""
    pkg = tmp_path / "rubblebridge"
    (pkg / "pipeline").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "pipeline" / "__init__.py").write_text("")
    (pkg / "a.py").write_text("def f():\n    from . import b\n")
    (pkg / "b.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .a import f\n")
    (pkg / "c.py").write_text('"""doc naming kdtree is fine"""\nX = "kdtree"\nimport rubblebridge_lammps\n')
    (pkg / "pipeline" / "run.py").write_text("class Run:\n    def _ensure(self):\n        pass\n")
    (pkg / "pipeline" / "impact.py").write_text("from .run import Run\n\ndef stage(run):\n    return run._ensure()\n")
    mods = host_modules(pkg)
    assert cycles(import_graph(mods)) == [["rubblebridge.a", "rubblebridge.b"]]   # closed by TYPE_CHECKING
    bad = named_defaults(mods, {"rubblebridge_lammps"}, {"kdtree"})
    assert sorted(b.split(": ", 1)[1] for b in bad) == ["'kdtree'", "import rubblebridge_lammps"]
    assert stage_problems(mods, {"_ensure"}) == ["rubblebridge.pipeline.impact imports rubblebridge.pipeline.run",
                                                 "rubblebridge.pipeline.impact uses _ensure"]
    (pkg / "d.py").write_text("x = 1\n" * (MAX_LINES + 1))
    assert long_modules(host_modules(pkg), MAX_LINES) == {"rubblebridge.d": MAX_LINES + 1}
    (pkg / "e.py").write_text("def f():\n" + "    x = 1\n" * MAX_FUNCTION_LINES)
    assert long_functions(host_modules(pkg), MAX_FUNCTION_LINES) == {"rubblebridge.e:1 f": MAX_FUNCTION_LINES + 1}
