"""Pebble sampler (MODEL.md §3): power law against its analytic CDF, validation, seeds."""

from __future__ import annotations

import logging

import numpy as np
import pytest
from scipy import stats

from rubblebridge.errors import InputError
from rubblebridge.pebbles import (PebbleOptions, check_resolution, radius_cdf, radius_from_uniform, sample_pebbles,
                                  sample_radii, summarize)

R_MIN, R_MAX = 6.86, 32.8


@pytest.mark.parametrize("alpha", [1.0, 1.95, 2.5, 4.0])
def test_ks_against_analytic_cdf(alpha):
    rng = np.random.default_rng(int(alpha * 100))
    r = sample_radii(100_000, alpha, R_MIN, R_MAX, rng)
    assert r.min() >= R_MIN and r.max() <= R_MAX
    p = stats.kstest(r, lambda x: radius_cdf(x, alpha, R_MIN, R_MAX)).pvalue
    assert p > 0.01
    # the test has power: a slightly wrong exponent is rejected
    p_wrong = stats.kstest(r, lambda x: radius_cdf(x, alpha + 0.15, R_MIN, R_MAX)).pvalue
    assert p_wrong < 1e-3


def test_cumulative_number_is_a_power_law():
    """The MODEL.md §3 formula is the differential law dN/dR ~ R^-alpha, so
    N(>R) ~ R^(1-alpha) far below R_max (log-log slope of the survival function)."""
    alpha = 2.5
    r = sample_radii(400_000, alpha, 1.0, 1000.0, np.random.default_rng(3))
    grid = np.array([1.5, 2.0, 3.0, 5.0, 8.0])
    surv = np.array([(r > g).mean() for g in grid])
    slope = np.polyfit(np.log(grid), np.log(surv), 1)[0]
    assert slope == pytest.approx(1.0 - alpha, abs=0.03)


def test_cdf_endpoints_and_inverse():
    for alpha in (1.0, 1.0 + 1e-9, 1.95, 4.0):
        assert radius_cdf(R_MIN, alpha, R_MIN, R_MAX) == pytest.approx(0.0, abs=1e-15)
        assert radius_cdf(R_MAX, alpha, R_MIN, R_MAX) == pytest.approx(1.0, rel=1e-12)
        u = np.linspace(0, 1, 11)
        np.testing.assert_allclose(radius_cdf(radius_from_uniform(u, alpha, R_MIN, R_MAX), alpha, R_MIN, R_MAX),
                                   u, atol=1e-12)
    # the general formula of MODEL.md §3 (alpha != 1)
    u, a = 0.3, 2.5
    ref = ((R_MAX ** (1 - a) - R_MIN ** (1 - a)) * u + R_MIN ** (1 - a)) ** (1 / (1 - a))
    assert radius_from_uniform(u, a, R_MIN, R_MAX) == pytest.approx(ref, rel=1e-12)
    # alpha -> 1 is continuous with the logarithmic form
    assert radius_from_uniform(u, 1 + 1e-7, R_MIN, R_MAX) == pytest.approx(R_MIN * (R_MAX / R_MIN) ** u, rel=1e-6)


def test_same_seed_same_radii():
    o = PebbleOptions(n=500, alpha=1.95, r_min=1.0, r_max=5.0, v_min=0.01)
    a = sample_pebbles(o, 3214.0, np.random.default_rng(42))
    b = sample_pebbles(o, 3214.0, np.random.default_rng(42))
    c = sample_pebbles(o, 3214.0, np.random.default_rng(43))
    np.testing.assert_array_equal(a.radius, b.radius)
    np.testing.assert_array_equal(a.velocity, b.velocity)
    assert not np.array_equal(a.radius, c.radius)
    # radii do not depend on the velocity options
    d = sample_pebbles(o.replace(v_min=0.0), 3214.0, np.random.default_rng(42))
    np.testing.assert_array_equal(a.radius, d.radius)


def test_velocity_dispersion():
    o = PebbleOptions(n=20_000, alpha=2.5, r_min=1.0, r_max=4.0, v_min=0.02, eta=1 / 13)
    p = sample_pebbles(o, 2000.0, np.random.default_rng(1))
    speed = np.linalg.norm(p.velocity, axis=1)
    np.testing.assert_allclose(speed, 0.02 * (4.0 / p.radius) ** (3 / 13), rtol=1e-12)
    # |v| = v_min (M_max / M)^eta
    m_max = 2000.0 * 4 / 3 * np.pi * 4.0**3
    np.testing.assert_allclose(speed, 0.02 * (m_max / p.mass) ** (1 / 13), rtol=1e-12)
    # isotropic directions: mean unit vector ~ 0, <cos^2> = 1/3
    u = p.velocity / speed[:, None]
    assert np.all(np.abs(u.mean(0)) < 0.03)
    assert np.mean(u[:, 2] ** 2) == pytest.approx(1 / 3, abs=0.01)
    assert np.all(p.position == 0)
    assert p.density == 2000.0
    # no dispersion by default
    p0 = sample_pebbles(o.replace(v_min=0.0), 2000.0, np.random.default_rng(1))
    assert np.all(p0.velocity == 0)


def test_density_option_overrides_material():
    o = PebbleOptions(n=3, alpha=2, r_min=1, r_max=2, density=2500.0)
    assert sample_pebbles(o, 3214.0, np.random.default_rng(0)).density == 2500.0
    with pytest.raises(InputError, match="density"):
        sample_pebbles(o.replace(density=None), None, np.random.default_rng(0))


@pytest.mark.parametrize("table, match", [
    ({"n": 0, "alpha": 2.5, "r_min": 1, "r_max": 5}, r"pebbles\.n = 0: must be >= 1"),
    ({"n": 10, "alpha": 0, "r_min": 1, "r_max": 5}, r"pebbles\.alpha = 0.*must be > 0"),
    ({"n": 10, "alpha": 2.5, "r_min": -1, "r_max": 5}, r"pebbles\.r_min = -1.*must be > 0"),
    ({"n": 10, "alpha": 2.5, "r_min": 5, "r_max": 5}, r"pebbles\.r_max = 5.*must be > r_min"),
    ({"n": 10, "alpha": 2.5, "r_min": 1, "r_max": 5, "eta": 0.2}, r"pebbles\.eta = 0.2: must be >= 0"),
    ({"n": 10, "alpha": 2.5, "r_min": 1, "r_max": 5, "v_min": -1}, r"pebbles\.v_min"),
    ({"n": 2.5, "alpha": 2.5, "r_min": 1, "r_max": 5}, r"pebbles\.n = 2.5: must be an integer"),
    ({"n": 10, "alpha": 2.5, "r_min": 1, "r_max": 5, "colour": 1}, r"pebbles\.colour: unknown key"),
])
def test_validation_messages(table, match):
    with pytest.raises(InputError, match=match):
        PebbleOptions.from_mapping(table, where="pebbles")


def test_sample_radii_checks_arguments():
    rng = np.random.default_rng(0)
    with pytest.raises(InputError, match="r_max"):
        sample_radii(10, 2.0, 3.0, 2.0, rng)
    with pytest.raises(InputError, match="alpha"):
        sample_radii(10, -1.0, 1.0, 2.0, rng)
    with pytest.raises(InputError, match="Generator"):
        sample_radii(10, 2.0, 1.0, 2.0, np.random.RandomState(0))


def test_resolution_warnings(caplog):
    o = PebbleOptions(n=10, alpha=2.5, r_min=6.86, r_max=100.0)
    with caplog.at_level(logging.WARNING, logger="rubblebridge.pebbles"):
        w = check_resolution(o, h=2.54, target_radius=164.0)
    assert len(w) == 2 and "3 h" in w[0] and "half the target radius" in w[1]
    assert len(caplog.records) == 2
    assert check_resolution(o.replace(r_max=32.8), h=2.0, target_radius=164.0) == []
    assert check_resolution(o) == []


def test_summarize():
    o = PebbleOptions(n=50, alpha=2.5, r_min=1, r_max=3)
    p = sample_pebbles(o, 3000.0, np.random.default_rng(0))
    s = summarize(p)
    assert s["n_pebbles"] == 50 and s["mass_kg"] == pytest.approx(p.mass.sum())
    assert 1 <= s["r_min_m"] < s["r_max_m"] <= 3


@pytest.mark.parametrize("alpha", [1.0, 1.95, 2.5, 4.0, 5.0])
def test_pebble_volume_gives_the_count_of_the_law(alpha):
    """<R^3> of the truncated law against 2e5 sampled radii (standard error ~0.5 %: 5 sigma), and
    ``volume`` -> n = round(volume / <V>) in the options (either n or volume, never both)."""
    from rubblebridge.errors import InputError
    from rubblebridge.pebbles import mean_cube

    r = sample_radii(200_000, alpha, 1.0, 4.0, np.random.default_rng(3))
    r3 = r**3
    assert mean_cube(alpha, 1.0, 4.0) == pytest.approx(r3.mean(), abs=5 * r3.std() / np.sqrt(r3.size))
    v = 4 / 3 * np.pi * mean_cube(alpha, 1.0, 4.0)
    assert PebbleOptions(alpha=alpha, r_min=1.0, r_max=4.0, volume=123.4 * v).n == 123
    with pytest.raises(InputError, match="give exactly one"):
        PebbleOptions(alpha=alpha, r_min=1.0, r_max=4.0, n=5, volume=10.0)
    with pytest.raises(InputError, match="give exactly one"):
        PebbleOptions(alpha=alpha, r_min=1.0, r_max=4.0)
