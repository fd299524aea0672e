"""The direct-sum reference gravity backend."""

import numpy as np

import rubblebridge
from conformance import G, GravityConformance


class TestDirectConformance(GravityConformance):
    backend_name = "direct"
    rtol = 1e-12


def test_uniform_sphere_potential_inside():
    """Phi(r) = -G M (3R^2 - r^2) / (2 R^3) inside a uniform sphere (lattice of equal masses)."""
    R, dx = 1.0, 0.06
    g = np.arange(-R, R + dx, dx)
    x = np.array(np.meshgrid(g, g, g, indexing="ij")).reshape(3, -1).T
    x = x[np.linalg.norm(x, axis=1) < R]
    M = 1e12
    m = np.full(len(x), M / len(x))
    _, pot = rubblebridge.backend("gravity", "direct").compute(x, m)
    r = np.linalg.norm(x, axis=1)
    inner = r < 0.6 * R
    expected = -G * M * (3 * R**2 - r**2) / (2 * R**3)
    assert np.median(np.abs(pot[inner] / expected[inner] - 1)) < 5e-3


def test_targets_equal_the_full_sum_to_the_bit():
    """compute_on: the direct sum on a subset gives those rows of the full sum, bit for bit;
    a backend without its own compute_on (the base default) computes all and slices."""
    rng = np.random.default_rng(1)
    x = rng.normal(size=(500, 3))
    m = rng.uniform(1.0, 2.0, 500)
    d = rubblebridge.backend("gravity", "direct", softening=1e-4)
    a, p = d.compute(x, m)
    tg = rng.permutation(500)[:77]
    a_t, p_t = d.compute_on(x, m, tg)
    assert np.array_equal(a_t, a[tg]) and np.array_equal(p_t, p[tg])
    a_e, _ = d.evaluate(x, m, t=0.5 * d.options.t_ramp, targets=tg)
    assert np.array_equal(a_e, 0.5 * a[tg])

    from rubblebridge.backends import GravityBackend

    class Plain(GravityBackend):   # only compute(): every other backend
        name = "plain"

        def compute(self, positions, masses):
            return d.compute(positions, masses)

    a_b, p_b = Plain().compute_on(x, m, tg)
    assert np.array_equal(a_b, a[tg]) and np.array_equal(p_b, p[tg])
