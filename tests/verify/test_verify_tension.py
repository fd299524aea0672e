"""``tension_intact_spall``: intact material in uniaxial extension (MODEL.md §7-8). The 0-D
spall path against closed forms, the problem on lammps-rubble and the reference, and its
failure with the tensile physics broken on purpose."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import brentq

from rubblebridge.model import OLIVINE
from rubblebridge.physics import eos
from rubblebridge.physics import strength as stren
from rubblebridge.verify import run_problem
from rubblebridge.verify.tension import IntactTensionProblem, uniaxial_extension_path


def _j(pa):
    return float(np.trapezoid(pa["sigma_xx_Pa"], pa["t_s"]))


def test_spall_path_against_closed_forms():
    """Elastic branch: sigma_xx = -p_EOS + (4/3) G eps (e from the work, 2e-4 of p); first flow
    where 2 G eps = Y_i(p) (solved independently); D = 1 within eps_fc (3 G / (2 G)) of strain
    after that (flow at least d eps_p = (2/3) d eps); the integration converged in J."""
    mat = OLIVINE
    pa = uniaxial_extension_path(mat, 1.0, 1e-3, 20000)
    G, K = mat.shear_modulus, mat.bulk_modulus
    el = pa["eps_p"] == 0.0
    mu = np.exp(-pa["eps"][el]) - 1.0
    sig_el = -eos.pressure(mat.rho0 * (1 + mu), 0.0, mat) + 4.0 / 3.0 * G * pa["eps"][el]
    assert np.abs(pa["sigma_xx_Pa"][el] - sig_el).max() <= 2e-4 * np.abs(sig_el).max()

    def f(eps):
        mu_ = np.exp(-eps) - 1.0
        return 2 * G * eps - float(stren.lundborg_intact(K * mu_, mat))

    eps_y = brentq(f, 1e-6, 1e-3)
    first = pa["eps"][np.argmax(pa["eps_p"] > 0)]
    assert abs(first - eps_y) <= 2.0 * np.diff(pa["eps"]).max()
    eps_f = pa["eps"][np.argmax(pa["D"] >= 1.0)]
    assert eps_y < eps_f <= eps_y + 1.5 * mat.eps_fc
    assert pa["sigma_xx_Pa"][pa["D"] >= 1.0].max() <= 2.0 / 3.0 * mat.Y_d0 * 1.001   # no tension at D = 1
    coarse = uniaxial_extension_path(mat, 1.0, 1e-3, 10000)
    assert abs(_j(coarse) - _j(pa)) <= 1e-3 * _j(pa)


def _records(engine, **modify):
    prob = IntactTensionProblem(modify=modify or None)
    return {r.quantity: r for r in run_problem(prob, engine)}


def test_lammps_rubble_passes():
    """Measured: J 0.39 % high, path within 0.65 % (the kernel normalisation), tol 3.4 %."""
    pytest.importorskip("lammps")
    recs = _records("lammps-rubble")
    assert all(r.passed for r in recs.values()), recs


def test_fails_when_tension_does_not_lower_the_strength():
    """mu_i = 0 (Y_i = Y_i0 in tension): J 2.65 x the model's (measured 1.65 off)."""
    pytest.importorskip("lammps")
    recs = _records("lammps-rubble", mu_i=0.0)
    assert not recs["spall_impulse"].passed and recs["spall_impulse"].rel_error > 0.5


@pytest.mark.slow
def test_fails_with_wrong_failure_strain_or_no_damage():
    """eps_fc doubled: J 41 % high; no damage (eps_fc = 1e30, intact material never fails): 140 %."""
    pytest.importorskip("lammps")
    for mod, at_least in (({"eps_fc": 2e-4}, 0.2), ({"eps_fc": 1e30}, 1.0)):
        r = _records("lammps-rubble", **mod)["spall_impulse"]
        assert not r.passed and r.rel_error > at_least, (mod, r)


# the reference engine: tests/verify/test_verify.py SLOW (measured: J 1.7 % high, the failure step within
# sigma_f dt / J = 2.7 %; tol 3.4 %)
