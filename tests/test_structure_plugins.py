"""The default plugins' shape: in each package under ``plugins/``, no import cycle between its
modules (module-level, function-level and ``if TYPE_CHECKING:`` imports all count), no module
over 500 lines and no function or method over 120 lines. Each check is shown to fail on a
constructed bad case (the helpers are shared with the host's checks: tests/structure.py)."""

from __future__ import annotations

from pathlib import Path

from structure import cycles, function_lengths, import_graph, long_functions, long_modules, package_modules

PLUGINS = Path(__file__).resolve().parents[1] / "plugins"
MAX_MODULE_LINES = 500
MAX_FUNCTION_LINES = 120
DEFAULT_PLUGINS = {"rubblebridge_direct", "rubblebridge_kdtree", "rubblebridge_lammps", "rubblebridge_lattice",
                   "rubblebridge_rebound", "rubblebridge_reference"}


def plugin_packages(root: Path = PLUGINS) -> dict[str, Path]:
    """Package name -> directory, for every package directly under ``root``."""
    return {p.name: p for p in sorted(root.iterdir()) if (p / "__init__.py").is_file()}


def _all_modules() -> dict[str, dict[str, Path]]:
    pkgs = plugin_packages()
    assert DEFAULT_PLUGINS <= set(pkgs), sorted(pkgs)
    return {name: package_modules(d) for name, d in pkgs.items()}


def test_no_import_cycle_within_a_plugin():
    found = {pkg: cycles(import_graph(mods)) for pkg, mods in _all_modules().items()}
    assert {pkg: c for pkg, c in found.items() if c} == {}
    # the graphs are not vacuous: the runners import their sibling modules
    lammps = import_graph(_all_modules()["rubblebridge_lammps"])
    assert "rubblebridge_lammps.held_gravity" in lammps["rubblebridge_lammps.rubble"]


def test_no_plugin_module_over_500_lines():
    for pkg, mods in _all_modules().items():
        assert long_modules(mods, MAX_MODULE_LINES) == {}, pkg


def test_no_plugin_function_over_120_lines():
    for pkg, mods in _all_modules().items():
        assert long_functions(mods, MAX_FUNCTION_LINES) == {}, pkg


def test_checks_fail_on_bad_cases(tmp_path):
    """Each check fails on a constructed package that breaks it."""
    pkg = tmp_path / "badpkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    # a -> b (inside a function), b -> c (only for type checking), c -> a (absolute): one cycle
    (pkg / "a.py").write_text("def f():\n    from . import b\n")
    (pkg / "b.py").write_text("from typing import TYPE_CHECKING\n\nif TYPE_CHECKING:\n    from .c import X\n")
    (pkg / "c.py").write_text("from badpkg.a import f\nX = f\n")
    # relative imports across levels: sub.d -> e (from ..e), e -> sub.d (from .sub import d)
    (pkg / "sub" / "d.py").write_text("from ..e import y\n")
    (pkg / "e.py").write_text("from .sub import d\ny = 1\n")
    # no cycle: g imports the package (its __init__), which imports nothing back
    (pkg / "g.py").write_text("from . import a\nimport badpkg\n")
    mods = package_modules(pkg)
    assert set(mods) == {"badpkg", "badpkg.sub", "badpkg.a", "badpkg.b", "badpkg.c", "badpkg.e", "badpkg.g",
                         "badpkg.sub.d"}
    graph = import_graph(mods)
    assert graph["badpkg.b"] == {"badpkg.c"} and graph["badpkg.sub.d"] == {"badpkg.e"}
    assert cycles(graph) == [["badpkg.a", "badpkg.b", "badpkg.c"], ["badpkg.e", "badpkg.sub.d"]]
    (pkg / "b.py").write_text("X = 1\n")   # the type-checking import was what closed the first cycle
    assert cycles(import_graph(package_modules(pkg))) == [["badpkg.e", "badpkg.sub.d"]]

    (pkg / "long.py").write_text("x = 1\n" * (MAX_MODULE_LINES + 1))
    (pkg / "fits.py").write_text("x = 1\n" * MAX_MODULE_LINES)
    assert long_modules(package_modules(pkg), MAX_MODULE_LINES) == {"badpkg.long": MAX_MODULE_LINES + 1}

    body = "    x = 1\n"
    (pkg / "funcs.py").write_text("def too_long():\n" + body * MAX_FUNCTION_LINES + "\n\n"
                                  "class C:\n    def fits(self):\n" + ("    " + body) * (MAX_FUNCTION_LINES - 1))
    lengths = function_lengths(package_modules(pkg))
    assert lengths["badpkg.funcs:1 too_long"] == MAX_FUNCTION_LINES + 1
    assert lengths[f"badpkg.funcs:{MAX_FUNCTION_LINES + 5} fits"] == MAX_FUNCTION_LINES
    assert long_functions(package_modules(pkg), MAX_FUNCTION_LINES) == {"badpkg.funcs:1 too_long": MAX_FUNCTION_LINES + 1}
