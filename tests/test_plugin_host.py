"""What the plugins decide and the host does not name (issue #15): CLI commands a plugin adds
(``rubblebridge_add_commands``), each role's default backend chosen by the backends'
``default_priority``, and the shipped plugins read from the distribution's own entry points."""

from __future__ import annotations

import importlib.metadata as md
import tomllib
from pathlib import Path

import pytest

import rubblebridge
from rubblebridge import cli, plugins, runfile
from rubblebridge.backends import GravityBackend, GravityOptions
from rubblebridge.errors import InputError, PluginError, RubbleBridgeError
from rubblebridge.plugins import build_registry
from rubblebridge.testing import backends_plugin

ROOT = Path(__file__).resolve().parents[1]


# --------------------------------------------------------------------------- commands


def _configure_hello(parser):
    parser.add_argument("who")
    parser.add_argument("--times", type=int, default=1)


def _main_hello(args):
    if args.times < 1:
        raise InputError(f"--times = {args.times}: must be >= 1")
    if args.who == "fail":
        raise RubbleBridgeError("hello failed at run time")
    print(" ".join([f"hello {args.who}"] * args.times))
    return 0


class Hello:
    @rubblebridge.hookimpl
    def rubblebridge_add_commands(self, commands):
        commands.add("hello", _configure_hello, _main_hello, help="say hello (a test plugin)")


class HelloAgain:
    @rubblebridge.hookimpl
    def rubblebridge_add_commands(self, commands):
        commands.add("hello", _configure_hello, _main_hello, help="another hello")


class BrokenHook:
    @rubblebridge.hookimpl
    def rubblebridge_add_commands(self, commands):
        raise RuntimeError("this plugin is broken")


class BrokenConfigure:
    @rubblebridge.hookimpl
    def rubblebridge_add_commands(self, commands):
        def configure(parser):
            raise RuntimeError("configure exploded")

        commands.add("wreck", configure, _main_hello, help="a command whose configure fails")


@pytest.fixture
def registry_with(monkeypatch):
    """Install a registry with extra in-process plugins as the process-wide one."""
    def use(*extra):
        reg = build_registry(extra_plugins=list(extra))
        monkeypatch.setattr(plugins, "_registry", reg)
        return reg
    return use


def test_plugin_object_adds_a_command(registry_with, capsys):
    reg = registry_with(Hello())
    assert reg.commands["hello"].help == "say hello (a test plugin)"
    assert cli.main(["hello", "world", "--times", "2"]) == 0
    assert capsys.readouterr().out.strip() == "hello world hello world"
    assert "say hello (a test plugin)" in cli.build_parser().format_help()
    # exit codes as for the host's commands: bad input 2, runtime failure 1, usage error 2
    assert cli.main(["hello", "world", "--times", "0"]) == 2
    assert "--times = 0: must be >= 1" in capsys.readouterr().err
    assert cli.main(["hello", "fail"]) == 1
    assert "hello failed at run time" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        cli.main(["hello"])
    assert e.value.code == 2 and "required: who" in capsys.readouterr().err


def test_same_command_name_twice_is_a_clear_error(registry_with, capsys):
    with pytest.raises(PluginError, match=r"command 'hello' registered twice \(by .+ and .+\); uninstall one"):
        build_registry(extra_plugins=[Hello(), HelloAgain()])

    class TakesRun:
        @rubblebridge.hookimpl
        def rubblebridge_add_commands(self, commands):
            commands.add("run", _configure_hello, _main_hello)

    registry_with(TakesRun())
    assert cli.main(["backends"]) == 1
    assert "command 'run' is a rubblebridge command already" in capsys.readouterr().err


def test_bad_command_registration_is_a_plugin_error():
    class BadName:
        @rubblebridge.hookimpl
        def rubblebridge_add_commands(self, commands):
            commands.add("Bad Name", _configure_hello, _main_hello)

    class NotCallable:
        @rubblebridge.hookimpl
        def rubblebridge_add_commands(self, commands):
            commands.add("ok", _configure_hello, "main")

    with pytest.raises(PluginError, match="command name 'Bad Name': must be"):
        build_registry(extra_plugins=[BadName()])
    with pytest.raises(PluginError, match="command 'ok': main = 'main' is not callable"):
        build_registry(extra_plugins=[NotCallable()])


def test_a_broken_plugin_command_leaves_the_others_working(registry_with, capsys):
    reg = registry_with(BrokenHook(), BrokenConfigure(), Hello())
    assert any("this plugin is broken" in why for why in reg.broken_plugins.values())
    assert cli.main(["hello", "x"]) == 0
    assert cli.main(["backends"]) == 0
    out = capsys.readouterr().out
    assert "this plugin is broken" in out           # listed like a plugin whose backends broke
    assert cli.main(["wreck", "anything"]) == 1
    assert "command 'wreck' (plugin" in capsys.readouterr().err
    assert {"import", "hello", "wreck"} <= set(reg.commands) and "lammps" in reg.exports   # the others stay
    with pytest.raises(SystemExit) as e:
        cli.main(["export", "--help"])
    out = capsys.readouterr().out
    assert e.value.code == 0 and all(f in out for f in ("xdmf", "swift", "miluphcuda", "lammps")), out


def test_lammps_plugin_adds_export_and_import():
    reg = build_registry()
    assert {n: c.plugin for n, c in reg.commands.items()} == {"import": "rubblebridge_lammps"}
    assert {n: c.plugin for n, c in reg.exports.items()} == {"lammps": "rubblebridge_lammps"}
    assert "export" not in cli.EXTERNAL_COMMANDS and "import" not in cli.EXTERNAL_COMMANDS
    names = list(cli.build_parser(reg)._subparsers._group_actions[0].choices)
    assert names == ["run", "validate", "backends", "info", "verify", "crossval", "analyse", "campaign",
                     "study", "report", "export", "import"]
    export = cli.build_parser(reg)._subparsers._group_actions[0].choices["export"]
    assert list(export._subparsers._group_actions[0].choices) == ["xdmf", "swift", "miluphcuda", "lammps"]


def test_export_bad_input_exits_2(capsys, tmp_path):
    assert cli.main(["export", "lammps", str(tmp_path / "missing.toml"), str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "run file not found" in err and "Traceback" not in err
    assert cli.main(["export", "lammps", str(ROOT / "inputs" / "quickstart.toml"), str(tmp_path), "--steps", "0"]) == 2
    assert "--steps = 0: must be >= 1" in capsys.readouterr().err


# --------------------------------------------------------------------------- defaults


def _gravity(name, priority, requires=()):
    return type(f"G_{name}", (GravityBackend,), {"name": name, "default_priority": priority,
                                                 "requires": requires, "Options": GravityOptions,
                                                 "compute": lambda self, x, m: None})


_plugin = backends_plugin


def test_default_is_the_available_backend_of_highest_priority():
    hi_missing = _gravity("hi-missing", 1000, ("no_such_module_rb_xyz",))
    reg = build_registry(extra_plugins=[_plugin(hi_missing, _gravity("mid", 500), _gravity("low", 1))])
    assert [i.name for i in reg.defaults("gravity")][:3] == ["hi-missing", "mid", "kdtree"]
    assert reg.default("gravity") == "mid"          # the unavailable one above it is skipped
    reg = build_registry(extra_plugins=[_plugin(hi_missing)])
    assert reg.default("gravity") == "kdtree"
    # none of them available: the lowest-ranked one, so that get() says what is missing
    only = build_registry(extra_plugins=[_plugin(hi_missing, _gravity("lower-missing", 999,
                                                                      ("no_such_module_rb_abc",)))])
    only._infos = {k: v for k, v in only._infos.items() if v.name in ("hi-missing", "lower-missing")}
    assert only.default("gravity") == "lower-missing"


def test_defaults_on_this_machine_are_the_published_ones(monkeypatch):
    """Every table without ``backend =`` gets what the host used to name itself."""
    reg = plugins.get_registry()
    solver = "lammps-rubble" if [i for i in reg.infos("solver") if i.name == "lammps-rubble"][0].available \
        else "lammps-smd"
    want = {"aggregate": "rebound", "fill": "lattice", "solver": solver, "gravity": "kdtree",
            "reaccumulate": "rebound"}
    assert {s: runfile.default_backend(s) for s in runfile.BACKEND_SECTIONS} == want
    assert [i.name for i in reg.defaults("solver")] == ["lammps-rubble", "lammps-smd"]
    # lammps-rubble unavailable (no compiler): lammps-smd, as the README says
    import rubblebridge_lammps

    monkeypatch.setattr(rubblebridge_lammps.LammpsRubble, "unavailable_reason", classmethod(lambda c: "no C++"))
    assert build_registry().default("solver") == "lammps-smd"
    # a run file that names no backend at all parses with these defaults
    data = tomllib.loads((ROOT / "inputs" / "quickstart.toml").read_text())
    for section in ("aggregate", "fill", "solver", "gravity"):
        data[section].pop("backend", None)
    cfg = runfile.parse(data, base_dir=ROOT / "inputs")
    assert {k: v for k, v in cfg.backends.items() if v} == {k: want[k] for k in ("aggregate", "fill", "solver",
                                                                                 "gravity")}


def test_no_default_for_a_role_names_the_installed_ones(monkeypatch):
    reg = build_registry()
    for info in reg.infos("filler"):
        monkeypatch.setattr(info.cls, "default_priority", None)
    monkeypatch.setattr(plugins, "_registry", reg)
    with pytest.raises(InputError, match=r"^fill.backend: not given, and no installed filler backend is a default "
                                         r".*available: lattice"):
        runfile.default_backend("fill")


# --------------------------------------------------------------------------- shipped plugins


def test_shipped_plugins_are_this_distributions_entry_points():
    declared = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["entry-points"]["rubblebridge"]
    assert sorted(ep.value for ep in plugins.shipped_plugins()) == sorted(declared.values())
    assert {ep.dist.name for ep in plugins.shipped_plugins()} == {"rubblebridge"}
    # autoload off: exactly those, each registered under its module name
    reg = build_registry(autoload=False)
    assert {name for name, _ in reg.pm.list_name_plugin() if not name.isdigit()} >= set(declared.values())
    assert {i.plugin for i in reg.infos()} == set(declared.values())


def test_a_shipped_plugin_that_fails_to_import_is_reported(monkeypatch):
    eps = list(plugins.shipped_plugins())
    bad = md.EntryPoint(name="ghost", value="rubblebridge_no_such_plugin_xyz", group=plugins.ENTRY_POINT_GROUP)
    monkeypatch.setattr(plugins, "shipped_plugins", lambda: (*eps, bad))
    reg = build_registry(autoload=False)
    assert "ModuleNotFoundError" in reg.broken_plugins["rubblebridge_no_such_plugin_xyz"]
    assert reg.default("gravity") == "kdtree"       # the others still load


def test_escape_diagnostic_gravity_is_the_default_else_the_exact_sum(monkeypatch):
    from rubblebridge.analysis.escape import ExactDirectSum, gravity_backend
    from rubblebridge.backends import G_SI
    from rubblebridge.errors import BackendNotFound

    assert gravity_backend().name == "kdtree" and gravity_backend("direct").name == "direct"
    with pytest.raises(BackendNotFound, match="gravity.backend = 'nope'"):
        gravity_backend("nope")
    reg = build_registry()
    for info in reg.infos("gravity"):
        monkeypatch.setattr(info.cls, "default_priority", None)
    monkeypatch.setattr(plugins, "_registry", reg)
    # no default: an available exact backend (the shipped direct sum), as 'kdtree' fell back to 'direct'
    exact = [i.name for i in reg.infos("gravity") if i.available and getattr(i.cls, "exact", False)]
    assert gravity_backend().name == exact[0]
    for info in reg.infos("gravity"):
        monkeypatch.setattr(info.cls, "exact", False, raising=False)
    g = gravity_backend(G=2 * G_SI)
    assert isinstance(g, ExactDirectSum)
    import numpy as np

    acc, pot = g.compute(np.array([[0.0, 0, 0], [10.0, 0, 0]]), np.array([1e9, 3e9]))
    # softening 1e-9 m^2 against r^2 = 100 m^2: 1e-11 relative
    np.testing.assert_allclose(acc[:, 0], [2 * G_SI * 3e9 / 100, -2 * G_SI * 1e9 / 100], rtol=1e-10)
    np.testing.assert_allclose(pot, [-2 * G_SI * 3e9 / 10, -2 * G_SI * 1e9 / 10], rtol=1e-10)
    # a run file may name it "default" (also without any default backend) but no unknown backend
    data = tomllib.loads((ROOT / "inputs" / "quickstart.toml").read_text())
    data.setdefault("analysis", {})["gravity_backend"] = "default"
    runfile.check(runfile.parse(data, base_dir=ROOT / "inputs"))
    data["analysis"]["gravity_backend"] = "kdtree-typo"
    with pytest.raises(InputError, match=r"^analysis.gravity_backend = 'kdtree-typo': must be an installed gravity "
                                         r"backend or 'none'; installed: .*kdtree.*; or 'default'"):
        runfile.check(runfile.parse(data, base_dir=ROOT / "inputs"))


def export_plugin(fmt: str):
    """An in-process plugin adding the export format ``fmt`` (the hello command's parser and main)."""
    class ExportPlugin:
        @rubblebridge.hookimpl
        def rubblebridge_add_commands(self, commands):
            commands.add_export(fmt, _configure_hello, _main_hello, help="a test export format")
    return ExportPlugin()


def test_a_plugin_adds_an_export_format(registry_with, capsys):
    registry_with(export_plugin("hello"))
    assert cli.main(["export", "hello", "world", "--times", "2"]) == 0
    assert capsys.readouterr().out.strip() == "hello world hello world"
    assert cli.main(["export", "hello", "x", "--times", "0"]) == 2
    assert "--times = 0: must be >= 1" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:   # argparse's usage error: exit 2, one line
        cli.main(["export", "nosuch", "x"])
    assert e.value.code == 2 and "invalid choice: 'nosuch'" in capsys.readouterr().err


def test_an_export_format_taken_twice_names_both(registry_with):
    reg = registry_with(export_plugin("xdmf"))
    with pytest.raises(PluginError, match="export format 'xdmf' is a rubblebridge format already"):
        cli.build_parser(reg)
    with pytest.raises(PluginError, match="export format 'hello' registered twice"):
        build_registry(extra_plugins=[export_plugin("hello"), export_plugin("hello")])
    with pytest.raises(PluginError, match="export format name 'Bad': must be"):
        build_registry(extra_plugins=[export_plugin("Bad")])
