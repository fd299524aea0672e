"""The published material model (MODEL.md §7) and kernel (§8) against hand-computed values."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from rubblebridge.errors import InputError
from rubblebridge.model import OLIVINE
from rubblebridge.physics import damage, eos, hugoniot, kernel, strength
from rubblebridge.physics.materials import load_materials, shipped_olivine

MPa, GPa = 1e6, 1e9


# ------------------------------------------------------------------ Collins yield surface


def test_intact_branch_lundborg_values():
    # Y_i = Y_i0 + mu_i p / (1 + mu_i p / (Y_M - Y_i0)), hand-computed for olivine
    assert strength.lundborg_intact(np.array(0.0), OLIVINE) == pytest.approx(90 * MPa)
    p = 1 * GPa
    expected = 90e6 + 0.8 * p / (1 + 0.8 * p / 1410e6)
    assert strength.lundborg_intact(np.array(p), OLIVINE) == pytest.approx(expected, rel=1e-14)
    assert expected == pytest.approx(600.4e6, rel=1e-3)
    # tends to Y_M at high pressure, monotone
    ps = np.linspace(0, 1e3 * GPa, 1000)
    y = strength.lundborg_intact(ps, OLIVINE)
    assert np.all(np.diff(y) > 0) and y[-1] < OLIVINE.Y_M and y[-1] > 0.99 * OLIVINE.Y_M


def test_intact_branch_in_tension_reaches_zero_and_stays():
    p0 = -OLIVINE.Y_i0 * (OLIVINE.Y_M - OLIVINE.Y_i0) / (OLIVINE.mu_i * OLIVINE.Y_M)
    assert p0 == pytest.approx(-105.75 * MPa)
    y = strength.lundborg_intact(np.array([p0 * 0.999, p0 * 1.001, 2 * p0, -2 * GPa, -1e12]), OLIVINE)
    assert y[0] > 0 and y[0] < 0.1 * MPa
    assert np.all(y[1:] == 0.0)


def test_damaged_branch_coulomb_and_limit():
    p = np.array([0.0, 100 * MPa, 4 * GPa, 10 * GPa, -10 * MPa])
    y = strength.coulomb_damaged(p, OLIVINE)
    np.testing.assert_allclose(y, [1 * MPa, 61 * MPa, 2401 * MPa, 2500 * MPa, 0.0])


def test_collins_mixture_and_d1():
    p = np.array(100 * MPa)
    yi = 90e6 + 0.8 * 1e8 / (1 + 0.8 * 1e8 / 1410e6)
    yd = 1e6 + 0.6 * 1e8
    for d in (0.0, 0.25, 1.0):
        assert strength.collins_yield(p, np.array(d), OLIVINE) == pytest.approx((1 - d) * yi + d * yd)
    # fully damaged: the damaged (Coulomb) strength alone
    assert strength.collins_yield(p, np.array(1.0), OLIVINE) == pytest.approx(61 * MPa)


def test_collins_yd_above_yi_rule():
    p = np.array(3 * GPa)
    yi = strength.lundborg_intact(p, OLIVINE)
    yd = strength.coulomb_damaged(p, OLIVINE)
    assert yd > yi  # 1801 MPa vs 978 MPa
    for d in (0.0, 0.5, 1.0):
        assert strength.collins_yield(p, np.array(d), OLIVINE) == pytest.approx(yi)


def test_collins_nonnegative_everywhere():
    p = np.linspace(-5 * GPa, 20 * GPa, 2001)
    for d in (0.0, 0.3, 1.0):
        y = strength.collins_yield(p, np.full_like(p, d), OLIVINE)
        assert np.all(y >= 0) and np.all(np.isfinite(y))
    assert np.all(strength.collins_yield(np.array([-1 * GPa]), np.array([1.0]), OLIVINE) == 0)


def test_yield_stress_by_model():
    p = np.array([0.0, 1 * GPa])
    assert np.all(strength.yield_stress(p, p * 0, dataclasses.replace(OLIVINE, strength="elastic")) == np.inf)
    assert np.all(strength.yield_stress(p, p * 0, dataclasses.replace(OLIVINE, strength="hydro")) == 0)
    lp = dataclasses.replace(OLIVINE, strength="linear-plastic", yield_stress=50 * MPa)
    assert np.all(strength.yield_stress(p, p * 0, lp) == 50 * MPa)


# ------------------------------------------------------------------ stress update


def _deviator(rng):
    a = rng.normal(size=(3, 3))
    a = a + a.T
    return a - np.trace(a) / 3 * np.eye(3)


def test_radial_return_onto_yield_surface_with_plastic_strain():
    rng = np.random.default_rng(0)
    s = _deviator(rng)
    Y, G = 100 * MPa, OLIVINE.shear_modulus
    s *= 2 * Y / strength.von_mises(s)
    s_new, deps = strength.radial_return(s[None], np.array([Y]), G)
    assert strength.von_mises(s_new[0]) == pytest.approx(Y)
    np.testing.assert_allclose(s_new[0] / Y, s / (2 * Y), rtol=1e-12)  # radial: same direction
    assert deps[0] == pytest.approx(Y / (3 * G))
    # inside the surface: unchanged, no plastic strain
    s_in, d_in = strength.radial_return(0.5 * s[None], np.array([2 * Y]), G)
    np.testing.assert_array_equal(s_in[0], 0.5 * s)
    assert d_in[0] == 0.0


def test_jaumann_rate_shear_and_rotation():
    G = 10.0
    L = np.zeros((3, 3))
    L[0, 1] = 2.0  # simple shear dv_x/dy
    rate = strength.jaumann_rate(np.zeros((3, 3)), L, G)
    eps = 0.5 * (L + L.T)
    np.testing.assert_allclose(rate, 2 * G * eps)
    # pure rotation: d/dt (R S R^T) = W S - S W
    rng = np.random.default_rng(1)
    s = _deviator(rng)
    W = np.array([[0, -1.0, 0.5], [1.0, 0, -0.2], [-0.5, 0.2, 0]])
    np.testing.assert_allclose(strength.jaumann_rate(s, W, G), W @ s - s @ W, atol=1e-12)


# ------------------------------------------------------------------ damage and erosion


def test_failure_strain_and_damage_law():
    p = np.array([0.0, 300 * MPa, 310 * MPa, 1.3 * GPa])
    ef = damage.failure_strain(p, OLIVINE)
    np.testing.assert_allclose(ef, [1e-4, 1e-4, 1e-4, 1e-2], rtol=1e-12)
    # eps_f = max(eps_fc, B (p - p_c)): B (p - p_c) = 1e-4 at p = 310 MPa exactly
    assert damage.failure_strain(np.array(320 * MPa), OLIVINE) == pytest.approx(2e-4)
    d = damage.damage(np.array([0.0, 5e-5, 1e-4, 1e-3, 5e-3]), np.array([0, 0, 0, 0, 1.3 * GPa]), OLIVINE)
    np.testing.assert_allclose(d, [0.0, 0.5, 1.0, 1.0, 0.5])


def test_incremental_damage_equals_law_at_constant_pressure_and_never_heals():
    p = np.array(800 * MPa)  # eps_f = 5e-3
    d, eps = np.array(0.0), 0.0
    for inc in np.full(10, 3e-4):
        d = damage.damage_update(d, np.array(inc), p, OLIVINE)
        eps += inc
    assert d == pytest.approx(float(damage.damage(np.array(eps), p, OLIVINE)))
    d2 = damage.damage_update(d, np.array(0.0), np.array(5 * GPa), OLIVINE)
    assert d2 == d  # a pressure rise alone does not lower the damage
    assert damage.damage_update(np.array(0.9), np.array(1.0), p, OLIVINE) == 1.0


def test_erosion_threshold():
    g = np.array([0.0, 0.89, 0.9, 0.91, 5.0])
    np.testing.assert_array_equal(damage.eroded(g, OLIVINE), [False, False, False, True, True])
    # uniaxial strain rate eps_dot: equivalent rate sqrt(2/3) eps_dot
    e = np.zeros((3, 3))
    e[0, 0] = 3.0
    assert damage.equivalent_strain_rate(e) == pytest.approx(math.sqrt(2 / 3) * 3.0)


# ------------------------------------------------------------------ EOS


def test_mie_gruneisen_branches_by_hand():
    k = OLIVINE.rho0 * OLIVINE.C1**2
    mu = 0.2
    ph = k * mu * (1 + mu) / (1 - (0.83 - 1) * mu) ** 2
    assert eos.hugoniot_pressure(np.array(mu), OLIVINE) == pytest.approx(ph, rel=1e-14)
    assert eos.hugoniot_pressure(np.array(-0.1), OLIVINE) == pytest.approx(-0.1 * k)
    rho = OLIVINE.rho0 * (1 + mu)
    e = 1e6
    eh = 0.5 * ph / OLIVINE.rho0 * mu / (1 + mu)
    assert eos.pressure(np.array(rho), np.array(e), OLIVINE) == pytest.approx(ph + 1.0 * rho * (e - eh), rel=1e-14)
    # linear EOS: p = K mu, independent of e
    lin = dataclasses.replace(OLIVINE, eos="linear")
    assert eos.pressure(np.array(rho), np.array(e), lin) == pytest.approx(k * mu)
    assert eos.sound_speed(np.array(rho), np.array(e), lin) == pytest.approx(OLIVINE.C1)


def test_eos_continuous_at_zero_compression():
    eps = 1e-9
    mu = np.array([-eps, 0.0, eps])
    ph = eos.hugoniot_pressure(mu, OLIVINE)
    k = OLIVINE.rho0 * OLIVINE.C1**2
    np.testing.assert_allclose(ph, k * mu, rtol=1e-6, atol=1e-12)
    d = eos.hugoniot_pressure_dmu(mu, OLIVINE)
    np.testing.assert_allclose(d, k, rtol=1e-6)
    # sound speed at the reference state is C1
    assert eos.sound_speed(np.array(OLIVINE.rho0), np.array(0.0), OLIVINE) == pytest.approx(OLIVINE.C1)


@pytest.mark.parametrize("mu,e", [(0.1, 0.0), (0.3, 2e6), (-0.05, 1e5), (0.6, 1e7)])
def test_sound_speed_matches_isentropic_derivative(mu, e):
    # c^2 = dp/drho along de = (p/rho^2) drho (isentrope), by central differences
    rho = OLIVINE.rho0 * (1 + mu)
    p = float(eos.pressure(np.array(rho), np.array(e), OLIVINE))
    d = rho * 1e-6
    pp = eos.pressure(np.array(rho + d), np.array(e + p / rho**2 * d), OLIVINE)
    pm = eos.pressure(np.array(rho - d), np.array(e - p / rho**2 * d), OLIVINE)
    c2 = float((pp - pm) / (2 * d))
    assert float(eos.sound_speed(np.array(rho), np.array(e), OLIVINE)) ** 2 == pytest.approx(c2, rel=1e-6)


@pytest.mark.parametrize("up", [500.0, 1000.0, 2000.0, 5000.0])
def test_hugoniot_consistent_with_mie_gruneisen(up):
    s = hugoniot.shock_state(up, OLIVINE)
    assert s.us == pytest.approx(6220 + 0.83 * up)
    assert s.pressure == pytest.approx(3214 * s.us * up)
    # Rankine-Hugoniot energy jump e = p (1/rho0 - 1/rho) / 2 = up^2 / 2
    assert s.energy == pytest.approx(0.5 * s.pressure * (1 / OLIVINE.rho0 - 1 / s.density))
    # the EOS at the shocked (rho, e) gives the Hugoniot pressure: e = e_H there
    p = eos.pressure(np.array(s.density), np.array(s.energy), OLIVINE)
    assert float(p) == pytest.approx(s.pressure, rel=1e-12)


# ------------------------------------------------------------------ kernel


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_kernel_normalised(dim):
    r = np.linspace(0, 2.0, 400001)
    shell = {1: 2.0 + 0 * r, 2: 2 * np.pi * r, 3: 4 * np.pi * r**2}[dim]
    assert np.trapezoid(kernel.w(r, 1.0, dim) * shell, r) == pytest.approx(1.0, abs=1e-8)


def test_kernel_values_and_gradient():
    h = 2.0
    assert kernel.w(np.array(0.0), h) == pytest.approx(1 / (np.pi * h**3))
    assert kernel.w(np.array(1.5 * h), h) == pytest.approx(1 / (np.pi * h**3) * 0.25 * 0.5**3)
    assert kernel.w(np.array(2.0 * h), h) == 0.0
    r = np.linspace(0.01, 2.2 * h, 500)
    num = (kernel.w(r + 1e-6, h) - kernel.w(r - 1e-6, h)) / 2e-6
    np.testing.assert_allclose(kernel.dw_dr(r, h), num, rtol=1e-5, atol=1e-10)
    g = kernel.grad_w(np.array([[1.0, 2.0, -0.5]]), h)
    rr = np.sqrt(1 + 4 + 0.25)
    np.testing.assert_allclose(g[0], kernel.dw_dr(np.array(rr), h) * np.array([1.0, 2.0, -0.5]) / rr)
    assert np.all(kernel.grad_w(np.zeros((1, 3)), h) == 0)


# ------------------------------------------------------------------ materials as data


def test_shipped_olivine_toml_is_the_model_table():
    """The data file holds the shipped default (the table + Grady-Kipp flaws) and the thesis's
    model as written, equal to the constants of rubblebridge.model."""
    from rubblebridge.model import MATERIALS, OLIVINE_DEFAULT, OLIVINE_THESIS
    from rubblebridge.physics.materials import DATA

    mats = load_materials(DATA / "olivine.toml")
    assert shipped_olivine() == mats["olivine"]
    for name, ref in (("olivine", OLIVINE_DEFAULT), ("olivine-thesis", OLIVINE_THESIS)):
        m = mats[name]
        assert MATERIALS[name] == ref
        for k, v in ref.to_dict().items():
            if isinstance(v, float):
                assert getattr(m, k) == pytest.approx(v, rel=1e-12), (name, k)
            else:
                assert getattr(m, k) == v, (name, k)
        assert m.shear_modulus == pytest.approx(0.6 * m.rho0 * m.C1**2, rel=2e-3)
    assert mats["olivine"].tensile_failure == "grady-kipp" and mats["olivine-thesis"].tensile_failure == "none"
    # the thesis's model is the table of MODEL.md §7 (the dataclass defaults) but for its name
    assert dataclasses.replace(OLIVINE_THESIS, name=OLIVINE.name) == OLIVINE


def test_material_tables_override_and_refuse_bad_keys():
    mats = load_materials('[materials.weak]\nY_i0 = 9e6\nstrength = "collins"\n')
    assert mats["weak"].Y_i0 == 9e6 and mats["weak"].name == "weak" and mats["weak"].rho0 == OLIVINE.rho0
    with pytest.raises(InputError, match="materials.weak.Yi0: unknown key"):
        load_materials({"materials": {"weak": {"Yi0": 1.0}}})
    with pytest.raises(InputError, match="rho0"):
        load_materials({"weak": {"rho0": -1.0}})
    with pytest.raises(InputError, match="strength"):
        load_materials({"weak": {"strength": "plastic"}})
