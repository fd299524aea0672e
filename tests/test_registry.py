"""Plugin host: discovery, registry errors, availability by optional requirement."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import rubblebridge
from rubblebridge.backends import GravityBackend, GravityOptions
from rubblebridge.errors import BackendNotFound, BackendUnavailable, PluginError
from rubblebridge.plugins import build_registry


class NeedsMissing(GravityBackend):
    name = "needs-missing"
    requires = ("no_such_module_rb_xyz",)
    Options = GravityOptions

    def compute(self, positions, masses):  # pragma: no cover - never available
        raise AssertionError


class _Plugin:
    @rubblebridge.hookimpl
    def rubblebridge_add_backends(self, register):
        register.add_gravity(NeedsMissing)


def test_every_role_has_a_default_backend():
    roles = {r for r, *_ in rubblebridge.backends()}
    assert roles == {"aggregator", "filler", "solver", "gravity", "reaccumulator"}


def test_unknown_backend_lists_installed():
    with pytest.raises(BackendNotFound, match=r"gravity.backend = 'nope': unknown gravity backend; available: .*direct"):
        rubblebridge.backend("gravity", "nope")


def test_unknown_role():
    with pytest.raises(BackendNotFound, match="roles are aggregator, filler, solver, gravity"):
        rubblebridge.backend("integrator", "x")


def test_unavailable_backend_names_missing_module():
    reg = build_registry(extra_plugins=[_Plugin()])
    info = [i for i in reg.infos("gravity") if i.name == "needs-missing"][0]
    assert not info.available and info.missing == "no_such_module_rb_xyz"
    with pytest.raises(BackendUnavailable, match="needs the package providing 'no_such_module_rb_xyz'"):
        reg.get("gravity", "needs-missing")
    with pytest.raises(BackendNotFound, match=r"unavailable: needs-missing \(missing no_such_module_rb_xyz\)"):
        reg.get("gravity", "other")


def test_only_marked_functions_are_hooks():
    class Unmarked:
        def rubblebridge_add_backends(self, register):  # not @hookimpl: ignored
            register.add_gravity(NeedsMissing)

    reg = build_registry(extra_plugins=[Unmarked()])
    assert "needs-missing" not in reg.names("gravity")


def test_bad_registration_is_a_plugin_error():
    class Bad:
        @rubblebridge.hookimpl
        def rubblebridge_add_backends(self, register):
            register.add_solver(NeedsMissing)  # a gravity class as solver

    with pytest.raises(PluginError, match="add_solver"):
        build_registry(extra_plugins=[Bad()])


def test_typo_in_hook_name_is_caught():
    class Typo:
        @rubblebridge.hookimpl
        def rubblebridge_add_backend(self, register):  # missing 's'
            pass

    with pytest.raises(Exception, match="unknown hook"):
        build_registry(extra_plugins=[Typo()])


THIRD_PARTY = {
    "pyproject.toml": """
        [build-system]
        requires = ["setuptools"]
        build-backend = "setuptools.build_meta"
        [project]
        name = "rb-thirdparty-gravity"
        version = "0.0.1"
        [project.entry-points.rubblebridge]
        thirdparty = "rb_thirdparty_gravity"
        """,
    "rb_thirdparty_gravity/__init__.py": """
        from dataclasses import dataclass
        import rubblebridge
        from rubblebridge.backends import GravityBackend, GravityOptions
        from rubblebridge.options import opt

        @dataclass(frozen=True)
        class HalfOptions(GravityOptions):
            factor: float = opt(0.5, gt=0.0)

        class HalfDirect(GravityBackend):
            '''Direct sum scaled by a factor (a test plugin).'''
            name = "thirdparty"
            Options = HalfOptions

            def compute(self, positions, masses):
                acc, pot = rubblebridge.backend("gravity", "direct", G=self.options.G).compute(positions, masses)
                return acc * self.options.factor, pot * self.options.factor

        @rubblebridge.hookimpl
        def rubblebridge_add_backends(register):
            register.add_gravity(HalfDirect)
        """,
}


def test_third_party_distribution_is_discovered(tmp_path):
    """A throwaway distribution really installed (pip) is listed and selectable."""
    src = tmp_path / "src"
    for rel, text in THIRD_PARTY.items():
        (src / rel).parent.mkdir(parents=True, exist_ok=True)
        (src / rel).write_text(textwrap.dedent(text))
    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
                    "--target", str(site), str(src)], check=True, capture_output=True)
    env = {**os.environ, "PYTHONPATH": str(site)}
    out = subprocess.run([sys.executable, "-m", "rubblebridge", "backends"], env=env, capture_output=True,
                         text=True, check=True).stdout
    assert "thirdparty" in out and "rb_thirdparty_gravity" in out
    code = ("import rubblebridge, numpy as np; g = rubblebridge.backend('gravity', 'thirdparty', factor=0.25);"
            "a, p = g.compute(np.array([[0., 0, 0], [1, 0, 0]]), np.array([1., 1.]));"
            "print(float(p[0]))")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout
    assert float(out) == pytest.approx(-0.25 * 6.674e-11)
    # selectable by name in a run file
    run = Path(__file__).parent.parent / "inputs" / "quickstart.toml"
    text = run.read_text()
    rf = tmp_path / "tp.toml"
    import re
    text = re.sub(r"\[gravity\][^\[]*", '[gravity]\nbackend = "thirdparty"\nfactor = 0.5\n\n', text)
    rf.write_text(text)
    res = subprocess.run([sys.executable, "-m", "rubblebridge", "validate", str(rf)], env=env,
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert "gravity=thirdparty" in res.stdout
    # autoload disabled: not found, and the message lists the real ones
    env2 = {**env, "RUBBLEBRIDGE_DISABLE_PLUGIN_AUTOLOAD": "1"}
    res = subprocess.run([sys.executable, "-m", "rubblebridge", "validate", str(rf)], env=env2,
                         capture_output=True, text=True)
    assert res.returncode == 2 and "unknown gravity backend" in res.stderr and "direct" in res.stderr
