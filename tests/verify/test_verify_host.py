"""The verification package's seams with the host (#15): the host's exact direct sum, the
exact gravity the problems run with, the reference engine by declaration, the default
filler by priority, the problem table."""

from __future__ import annotations

import numpy as np
import pytest

import rubblebridge
from rubblebridge.errors import InputError
from rubblebridge.physics.gravity import direct_sum
from rubblebridge.verify import PROBLEMS, run_problem
from rubblebridge.verify import base, catalogue, cli
from rubblebridge.verify import gravity as vg
from rubblebridge.verify.setups import lattice_sphere

G = 6.674e-11


def test_direct_sum_two_bodies_exact():
    """Softened Plummer pair force and potential, to the last bits."""
    x = np.array([[0.0, 0.0, 0.0], [3.0, 4.0, 0.0]])     # |d| = 5 m
    m = np.array([1e9, 3e9])
    zeta = 2.0
    a, p = direct_sum(x, m, zeta, G)
    s3 = (25.0 + zeta) ** 1.5
    np.testing.assert_allclose(a[0], G * 3e9 * np.array([3.0, 4.0, 0.0]) / s3, rtol=1e-14)
    np.testing.assert_allclose(a[1], -G * 1e9 * np.array([3.0, 4.0, 0.0]) / s3, rtol=1e-14)
    np.testing.assert_allclose(p, [-G * 3e9 / 27.0**0.5, -G * 1e9 / 27.0**0.5], rtol=1e-14)
    # coincident particles without softening contribute nothing (no inf, no nan)
    a0, p0 = direct_sum(np.zeros((2, 3)), np.ones(2), 0.0, G)
    assert np.all(a0 == 0.0) and np.all(p0 == 0.0)


def test_direct_sum_equals_the_registered_exact_backend_to_the_bit():
    """The problems give the same numbers with the host's sum or a registered exact backend."""
    exact = [i for i in rubblebridge.backends("gravity") if i[2]]
    cls = next((i.cls for i in rubblebridge.plugins.get_registry().infos("gravity")
                if i.available and getattr(i.cls, "exact", False)), None)
    if cls is None:
        pytest.skip(f"no available gravity backend declares exact = True ({exact})")
    x = lattice_sphere(700.0, 100.0)
    m = np.full(len(x), 3214.0 * 1e6)
    b = cls(softening=1.0, t_ramp=0.0)
    a, p = b.compute(x, m)
    a2, p2 = vg.ExactGravity(softening=1.0, t_ramp=0.0).compute(x, m)
    assert np.array_equal(a, a2) and np.array_equal(p, p2)
    # Newton's third law holds to round-off of the sum
    assert np.linalg.norm((m[:, None] * a2).sum(0)) < 1e-13 * np.sum(m * np.linalg.norm(a2, axis=1))


def test_gravity_coupling_same_records_without_a_registered_exact_backend(monkeypatch, tmp_path):
    with_plugin = run_problem("gravity_coupling", "reference", tmp_path / "a")

    class NoExact:
        def infos(self, role=None):
            return [i for i in real.infos(role) if not getattr(i.cls, "exact", False)]

    real = rubblebridge.plugins.get_registry()
    monkeypatch.setattr(rubblebridge.plugins, "get_registry", lambda: NoExact())
    assert isinstance(vg.exact_gravity(softening=1.0), vg.ExactGravity)
    monkeypatch.undo()
    monkeypatch.setattr(vg, "exact_gravity", lambda **o: vg.ExactGravity(**o))
    host_only = run_problem("gravity_coupling", "reference", tmp_path / "b")
    assert [r.to_dict() for r in host_only] == [r.to_dict() for r in with_plugin]
    assert all(r.passed for r in host_only)


def test_reference_engine_is_the_solver_that_declares_it(monkeypatch, capsys):
    declared = [i.name for i in rubblebridge.plugins.get_registry().infos("solver")
                if getattr(i.cls, "reference_engine", False)]
    assert declared and base.reference_engine() == declared[0]
    assert base.is_reference_engine(declared[0]) and not base.is_reference_engine("some-engine")
    monkeypatch.setattr(base, "reference_engines", lambda: [])
    with pytest.raises(InputError, match="verify --engine: not given.*reference_engine = True.*name one of"):
        base.reference_engine()


def test_problem_table_order_and_default_filler():
    assert list(PROBLEMS)[:len(catalogue.BUILT_IN)] == [c.name for c in catalogue.BUILT_IN]
    from rubblebridge.verify.porous import default_filler

    assert default_filler() == rubblebridge.plugins.get_registry().default("filler")
    # the CLI's table marks a skip on a non-reference engine, not on the reference
    sk = [base.Skipped("kernel", "own kernel")]
    assert "reference engine runs" in cli.format_table(sk, "some-engine")
    assert "reference engine runs" not in cli.format_table(sk, base.reference_engine())
