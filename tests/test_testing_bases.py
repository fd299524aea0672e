"""``rubblebridge.testing`` from the package: the README's example backend (tests/data/rb_plummer.py,
registered as a third-party plugin) passes the gravity conformance bases, and a default plugin
whose requirement is missing loads as "unavailable", not as a broken plugin."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import rubblebridge
from rubblebridge.plugins import build_registry, reset_registry
from rubblebridge.testing import G, GravityConformance, ReaccumulatorConformance

EXAMPLE = Path(__file__).parent / "data" / "rb_plummer.py"


def _example_module():
    spec = importlib.util.spec_from_file_location("rb_plummer", EXAMPLE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module", autouse=True)
def plummer_registered():
    """Register the example as an extra plugin (as its entry point would after pip install)."""
    import rubblebridge.plugins as plugins

    mod = _example_module()
    plugins._registry = build_registry(extra_plugins=[mod])
    yield mod
    reset_registry()


class TestPlummerExample(GravityConformance):
    backend_name = "plummer"
    rtol = 1e-12  # a direct sum: as exact as the reference
    n = 1000      # the example holds N^2 pair arrays in memory


def test_example_is_short_and_its_eps_acts():
    """<= 30 lines; and eps is not ignored: with eps the pair force is G m / (d^2 + eps^2)."""
    n = sum(1 for ln in EXAMPLE.read_text().splitlines() if ln.strip() and not ln.lstrip().startswith("#"))
    assert n <= 30, n
    x = np.array([[0.0, 0, 0], [10.0, 0, 0]])
    m = np.array([1e9, 3e9])
    acc, _ = rubblebridge.backend("gravity", "plummer", eps=2.0, softening=0.0).compute(x, m)
    assert acc[0, 0] == pytest.approx(G * 3e9 * 10.0 / (100.0 + 4.0) ** 1.5, rel=1e-12)


def test_direct_without_numba_is_unavailable_not_broken():
    """numba hidden from the import system: the direct plugin still loads; its backend is unavailable."""
    code = textwrap.dedent("""
        import sys
        class Block:
            def find_spec(self, name, path=None, target=None):
                if name == "numba" or name.startswith("numba."):
                    raise ImportError("numba blocked for the test")
        sys.meta_path.insert(0, Block())
        from rubblebridge.plugins import build_registry
        reg = build_registry()
        info = [i for i in reg.infos("gravity") if i.name == "direct"]
        print("broken:", sorted(reg.broken_plugins))
        print("direct:", info[0].available if info else None, info[0].missing if info else None)
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True).stdout
    assert "direct: False numba" in out, out
    assert "rubblebridge_direct" not in out.split("direct:")[0], out


def test_solver_resume_base_with_the_reference_solver(tmp_path):
    """The opt-in solver resume test of the bases, run on a solver that resumes (reference)."""
    from rubblebridge.testing import SolverConformance

    class ReferenceResume(SolverConformance):
        backend_name = "reference"
        options = {"t_end": 3e-4, "n_snapshots": 2}
        resumable = True

    ReferenceResume().test_resume_from_snapshot(tmp_path)


class TestReboundReaccumulatorConformance(ReaccumulatorConformance):
    """The default reaccumulator against the bases (its own physics tests: tests/test_reaccumulate.py)."""
    backend_name = "rebound"
    checkpoint_options = {"checkpoint_interval": 1.0}
