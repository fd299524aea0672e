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
