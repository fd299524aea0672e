"""Every verification problem fails when its physics is broken on purpose (reference engine).

Each case runs a problem with a modified Material (the analytic answer keeps the table's
material) or the plain gradient, and asserts that the problem's check fails; the same
problems pass with the right physics in test_verify.py.
"""

from __future__ import annotations

import dataclasses

import pytest

from rubblebridge.verify import PROBLEMS, run_problem


def reference_has_corrected_gradient() -> bool:
    from rubblebridge.plugins import get_registry

    cls = get_registry().get("solver", "reference")
    return "gradient_correction" in {f.name for f in dataclasses.fields(cls.Options)}


def flipped_gamma(m):
    """Gamma -> -Gamma (Material refuses a negative gamma, so set it past the validation)."""
    m = dataclasses.replace(m, name=f"{m.name}-flipped-gamma")
    object.__setattr__(m, "gamma", -m.gamma)
    return m


BROKEN = [
    ("grueneisen_release", {"gamma": 0.0}, "Gamma = 0"),
    ("grueneisen_release", flipped_gamma, "Gamma sign flipped"),
    ("collins_intact_uniaxial", {"mu_i": 0.0}, "mu_i = 0"),
    ("collins_intact_uniaxial", {"strength": "linear-plastic", "yield_stress": 90e6}, "constant yield Y_i0"),
    ("collins_damaged_uniaxial", {"mu_d": 0.0}, "mu_d = 0 (constant damaged yield)"),
    ("ivanov_damage_uniaxial", {"B": 2e-11}, "eps_f slope B doubled"),
    ("ivanov_damage_uniaxial", {"p_c": 0.0}, "eps_f offset p_c = 0"),
    ("tension_damaged_no_tension", {"strength": "linear-plastic", "yield_stress": 1e6},
     "damaged material carrying tension (no D = 1 => p >= 0)"),
]


@pytest.mark.parametrize("name,modify,what", BROKEN, ids=[f"{n}:{w}" for n, _, w in BROKEN])
def test_broken_physics_fails(name, modify, what, tmp_path):
    records = run_problem(PROBLEMS[name](modify=modify), "reference", tmp_path)
    assert records and not any(r.passed for r in records), (what, records)
    # and by a margin: the error is at least twice the tolerance
    assert all(r.rel_error > 2 * r.tolerance for r in records), (what, records)


@pytest.mark.slow
def test_planar_shock_5kms_fails_with_a_wrong_hugoniot_slope(tmp_path):
    records = run_problem(PROBLEMS["planar_shock_5kms"](modify={"S1": 1.0}), "reference", tmp_path)
    assert not all(r.passed for r in records), records


def test_plain_gradient_fails_the_porous_problem(tmp_path):
    """The plain SPH gradient at h = dx on the filler's porous body: median trace ~0.83."""
    opts = {"gradient_correction": False} if reference_has_corrected_gradient() else {}
    records = run_problem(PROBLEMS["porous_gradient_identity"](options=opts), "reference", tmp_path)
    (r,) = records
    assert not r.passed and 0.75 < r.value < 0.9, r


def test_gravity_coupling_fails_when_the_force_is_not_applied(tmp_path):
    """A gravity backend whose compute() is not what the solver applies (here: the solver
    gets half the force) fails the applied-acceleration check."""
    import numpy as np

    prob = PROBLEMS["gravity_coupling"]()
    setup, overrides, gravity = prob.setup("reference")

    class Half:
        options = gravity.options

        def evaluate(self, x, m, t):
            a, pot = gravity.evaluate(x, m, t)
            return 0.5 * a, 0.5 * pot

        def ramp(self, t):
            return gravity.ramp(t)

        def compute(self, x, m):
            return gravity.compute(x, m)

    snaps, res = prob.solve("reference", setup, overrides, Half(), tmp_path)
    rec = prob.evaluate(snaps, res, setup)[0]
    assert rec.quantity == "applied_acceleration_rel_error" and not rec.passed
    assert rec.value == pytest.approx(0.5, rel=1e-6)
    assert np.isfinite(rec.value)
