"""A third-party plugin distribution (tests/thirdparty: one backend of each role, each class with
its Options in <= 30 lines) installed for real with pip, then proved against ``rubblebridge.testing``
in a fresh interpreter that finds it only through its installed entry point; deliberately broken
variants of four of them fail their conformance classes. About 10-30 s (pip install, a fresh
interpreter running 43 + 5 conformance tests and a tiny pipeline run), depending on the load."""

from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from rubblebridge.packing import holding_sphere

SRC = Path(__file__).parent / "thirdparty"
PKG = SRC / "rb_thirdparty"
MAX_LINES = 30
#: role -> (module, backend name)
BACKENDS = {"gravity": ("gravity", "numpy-direct"), "aggregator": ("aggregator", "hcp-pack"),
            "filler": ("filler", "cubic-fill"), "solver": ("solver", "tiny-sph"),
            "reaccumulator": ("reaccumulator", "perfect-merge")}


def code_lines(path: Path) -> dict[str, int]:
    """Non-blank, non-comment lines (docstrings count) of each top-level class of a module,
    decorators included."""
    src = path.read_text()
    lines = src.splitlines()
    out = {}
    for node in ast.parse(src).body:
        if isinstance(node, ast.ClassDef):
            a = min([node.lineno] + [d.lineno for d in node.decorator_list])
            out[node.name] = sum(1 for ln in lines[a - 1:node.end_lineno] if ln.strip() and not ln.strip().startswith("#"))
    return out


def test_each_backend_with_its_options_fits_30_lines(tmp_path):
    """Every role has a backend module; its classes (backend + Options) hold <= 30 code lines.
    The counter is checked on a module whose two classes hold 31 lines."""
    for role, (mod, _) in BACKENDS.items():
        counts = code_lines(PKG / f"{mod}.py")
        assert counts and sum(counts.values()) <= MAX_LINES, (role, counts)
    big = tmp_path / "big.py"
    big.write_text("import x\n\n\n@d\nclass A:\n    # c\n" + "    a = 1\n" * 14 + "\n\nclass B:\n" + "    b = 2\n" * 14)
    assert code_lines(big) == {"A": 16, "B": 15}


def test_holding_sphere_matches_the_definition():
    """The host helper the filler uses: the sphere of smallest |x - X| / R <= 1 (brute force over
    all pairs). Where a small sphere's centre is nearest to a point held by a large sphere only,
    nearest-centre assignment differs from it (so the check can fail)."""
    rng = np.random.default_rng(4)
    c = rng.uniform(-10, 10, (40, 3))
    r = rng.uniform(0.5, 4.0, 40)
    x = rng.uniform(-12, 12, (5000, 3))
    q = np.linalg.norm(x[:, None] - c[None], axis=2) / r[None]
    want = np.where(q.min(1) <= 1.0, q.argmin(1), -1)
    got = holding_sphere(x, c, r)
    np.testing.assert_array_equal(got, want)
    assert 0.1 * len(x) < (got >= 0).sum() < len(x)  # both kinds of point present
    big_small = holding_sphere([[2.5, 0, 0]], [[0.0, 0, 0], [3.2, 0, 0]], [3.0, 0.5])
    nearest = int(np.argmin(np.linalg.norm(np.array([[0.0, 0, 0], [3.2, 0, 0]]) - [2.5, 0, 0], axis=1)))
    assert big_small[0] == 0 and nearest == 1
    assert holding_sphere(np.zeros((0, 3)), c, r).shape == (0,)


INSTALLED = '''
import importlib.metadata as md
import os

import rubblebridge
from rubblebridge import testing as T

SITE = os.environ["RB_THIRDPARTY_SITE"]


def test_found_through_the_installed_entry_point():
    import rb_thirdparty

    assert rb_thirdparty.__file__.startswith(SITE), rb_thirdparty.__file__
    eps = [ep for ep in md.entry_points(group="rubblebridge") if ep.value == "rb_thirdparty"]
    assert len(eps) == 1 and str(eps[0].dist.locate_file("")).startswith(SITE)
    rows = {(r[0], r[1]): r for r in rubblebridge.backends()}
    for role, name in ROLES.items():
        assert rows[(role, name)][2], rows[(role, name)]


def test_a_run_with_a_third_party_backend_in_every_role(tmp_path):
    """tests/data/tiny.toml's pipeline with the five installed backends: the host drives them
    (the filler's dx and h from FillerOptions) from pebbles to re-accumulation."""
    from rubblebridge.run import Run

    data = {"seed": 7, "name": "tiny", "pebbles": {"n": 80, "alpha": 2.5, "r_min": 1.5, "r_max": 3.0},
            "aggregate": {"backend": "hcp-pack"}, "shape": {"kind": "sphere", "radius": 7.0}, "excise": {},
            "fill": {"backend": "cubic-fill", "dx": 0.7, "bulk_porosity": 0.6},
            "impact": {"radius": 1.0, "speed": 3000.0},
            "solver": {"backend": "tiny-sph", "t_end": 2e-4, "n_snapshots": 2},
            "gravity": {"backend": "numpy-direct"}, "analysis": {}, "output": {"figures": False},
            "reaccumulate": {"backend": "perfect-merge", "t_ff_multiple": 2.0}}
    run = Run.from_dict(data, output=tmp_path / "tiny.h5", progress=False)
    s = run.execute()
    assert list(s) == ["pebbles", "aggregate", "excise", "fill", "impact", "analysis", "reaccumulate"]
    half_site = 0.5 * 0.7**3 / (4 / 3 * 3.141592653589793 * 7.0**3)
    assert abs(s["fill"]["bulk_porosity"] - 0.6) <= half_site
    assert s["impact"]["n_particles"] > s["fill"]["n_particles"] and run.archive.n_snapshots() == 3
    assert s["reaccumulate"]["backend"] == "perfect-merge"


class TestGravity(T.GravityConformance):
    backend_name = "numpy-direct"
    rtol = 1e-12  # an exact sum, as the reference
    n = 1000      # N^2 pair arrays in memory


class TestAggregator(T.AggregatorConformance):
    backend_name = "hcp-pack"


class TestFiller(T.FillerConformance):
    backend_name = "cubic-fill"
    options = {"dx": 1.0, "bulk_porosity": 0.6}  # the test body's pebbles fill 47 % of its shape


class TestSolver(T.SolverConformance):
    backend_name = "tiny-sph"
    options = {"t_end": 3e-4, "n_snapshots": 2}  # the tiny impact starts 2 h apart: run into contact
    momentum_rtol = 1e-12
    resumable = True


class TestReaccumulator(T.ReaccumulatorConformance):
    backend_name = "perfect-merge"
'''

BROKEN = '''
import dataclasses
import sys

import pytest

import rubblebridge
import rubblebridge.plugins as plugins
from rubblebridge import testing as T
from rb_thirdparty import CubicFill, HcpPack, NumpyDirect, PerfectMerge


class RepulsiveGravity(NumpyDirect):
    name = "broken-gravity"  # sign of the force flipped

    def compute(self, positions, masses):
        acc, pot = super().compute(positions, masses)
        return -acc, pot


class LooseAggregator(HcpPack):
    name = "broken-aggregator"  # the pile spread over ten times its size

    def aggregate(self, pebbles, ctx):
        agg = super().aggregate(pebbles, ctx)
        return dataclasses.replace(agg, position=10.0 * agg.position)


class MisreportingFiller(CubicFill):
    name = "broken-filler"  # reports a porosity 0.05 off the particles'

    def fill(self, excised, material, ctx):
        body = super().fill(excised, material, ctx)
        body.summary["bulk_porosity"] += 0.05
        return body


class WeakGravityMerge(PerfectMerge):
    name = "broken-reaccumulator"  # integrates with G / 1e6

    def reaccumulate(self, handoff, ctx):
        return PerfectMerge(self.options.replace(G=self.options.G * 1e-6)).reaccumulate(handoff, ctx)


@rubblebridge.hookimpl
def rubblebridge_add_backends(register):
    for cls in (RepulsiveGravity, LooseAggregator, MisreportingFiller, WeakGravityMerge):
        register.add(cls)


@pytest.fixture(scope="module", autouse=True)
def broken_registered():
    plugins._registry = plugins.build_registry(extra_plugins=[sys.modules[__name__]])
    yield
    plugins.reset_registry()


class TestBrokenGravity(T.GravityConformance):
    backend_name = "broken-gravity"
    rtol = 1e-12
    n = 1000


class TestBrokenAggregator(T.AggregatorConformance):
    backend_name = "broken-aggregator"


class TestBrokenFiller(T.FillerConformance):
    backend_name = "broken-filler"
    options = {"dx": 1.0, "bulk_porosity": 0.6}


class TestBrokenReaccumulator(T.ReaccumulatorConformance):
    backend_name = "broken-reaccumulator"
    options = {"t_ff_multiple": 3.0}  # with the true G the cloud has collapsed by then (M_lr / M = 1.0)
'''

#: conformance tests each broken variant must fail (only these are run for them)
MUST_FAIL = {"TestBrokenGravity": {"test_two_bodies_exact", "test_against_direct"},
             "TestBrokenAggregator": {"test_bound_and_compact"},
             "TestBrokenFiller": {"test_bulk_porosity_matches_particles"},
             "TestBrokenReaccumulator": {"test_cold_cloud_collapses"}}


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """The distribution installed with the venv's pip (a copy of its sources, so that the build
    leaves nothing in the checkout), into a directory of its own."""
    tmp = tmp_path_factory.mktemp("thirdparty")
    src = tmp / "src"
    shutil.copytree(SRC, src, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info", "build"))
    target = tmp / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
                    "--no-index", "--disable-pip-version-check", "--target", str(target), str(src)],
                   check=True, capture_output=True, text=True, timeout=300)
    assert list(target.glob("rb_thirdparty-0.1.0.dist-info/entry_points.txt"))
    return target


def _env(site: Path) -> dict:
    """The environment with the install first on PYTHONPATH (entry points read from its dist-info)."""
    env = {k: v for k, v in os.environ.items() if k != "RUBBLEBRIDGE_DISABLE_PLUGIN_AUTOLOAD"}
    path = [str(site)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else [])
    return {**env, "PYTHONPATH": os.pathsep.join(path), "RB_THIRDPARTY_SITE": str(site)}


def test_cli_lists_the_installed_backends_with_their_plugin(site):
    out = subprocess.run([sys.executable, "-m", "rubblebridge", "backends"], env=_env(site), check=True,
                         capture_output=True, text=True, timeout=300).stdout
    rows = {tuple(ln.split()[:2]): ln.split() for ln in out.splitlines() if ln.strip()}
    for role, (_, name) in BACKENDS.items():
        assert rows.get((role, name)) == [role, name, "yes", "rb_thirdparty"], out


def test_installed_backends_pass_and_broken_ones_fail_the_conformance(site, tmp_path):
    """pytest on the conformance subclasses, in a fresh interpreter with PYTHONPATH = the install."""
    roles = {role: name for role, (_, name) in BACKENDS.items()}
    (tmp_path / "test_installed.py").write_text(f"ROLES = {roles!r}\n" + textwrap.dedent(INSTALLED))
    (tmp_path / "test_broken.py").write_text(textwrap.dedent(BROKEN))
    (tmp_path / "pytest.ini").write_text("[pytest]\n")
    broken = [f"test_broken.py::{cls}::{t}" for cls, tests in MUST_FAIL.items() for t in sorted(tests)]
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "--junitxml=out.xml",
                           *broken, "test_installed.py"], cwd=tmp_path, env=_env(site),
                          capture_output=True, text=True, timeout=600)
    outcome: dict[tuple[str, str], str] = {}
    for case in ET.parse(tmp_path / "out.xml").getroot().iter("testcase"):
        kind = next((c.tag for c in case if c.tag in ("failure", "error", "skipped")), "passed")
        outcome[(case.get("classname").split(".")[-1], case.get("name"))] = kind
    good = {k: v for k, v in outcome.items() if not k[0].startswith("TestBroken")}
    classes = {k[0] for k in good}
    assert {"TestGravity", "TestAggregator", "TestFiller", "TestSolver", "TestReaccumulator"} <= classes, classes
    assert len(good) >= 35 and set(good.values()) == {"passed"}, (
        {k: v for k, v in good.items() if v != "passed"}, proc.stdout[-3000:])
    for cls, tests in MUST_FAIL.items():
        failed = {name for (c, name), v in outcome.items() if c == cls and v == "failure"}
        assert failed == tests, (cls, failed, proc.stdout[-3000:])
    assert proc.returncode == 1  # some tests failed: the broken ones
