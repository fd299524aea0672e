"""``direct`` gravity: exact O(N^2) pairwise sum (numba, parallel). The reference for trees.

Softened pair force F_ij = G m_i m_j x_ij / (|x_ij|^2 + zeta)^(3/2); potential
Phi_i = -G sum_{j!=i} m_j / sqrt(|x_ij|^2 + zeta). Units SI.

The numba kernel is imported on first use, not at plugin load: without numba the
backend is listed as unavailable (``requires``), not as a broken plugin.
"""

from __future__ import annotations

from dataclasses import dataclass

import rubblebridge
from rubblebridge.backends import GravityBackend, GravityOptions, check_particles, check_targets


@dataclass(frozen=True)
class DirectOptions(GravityOptions):
    """Only the common gravity options (G, softening, t_ramp)."""


class DirectGravity(GravityBackend):
    """Exact pairwise gravity. Cost O(N^2): about 1e5 particles per minute on 2 cores."""

    name = "direct"
    requires = ("numba",)
    exact = True  # the same sum as rubblebridge.physics.gravity.direct_sum, bit for bit
    Options = DirectOptions

    def compute(self, positions, masses):
        from ._kernel import direct_sum

        x, m = check_particles(positions, masses)
        acc, pot = direct_sum(x, m, self.options.softening)
        G = self.options.G
        return acc * G, pot * G

    def compute_on(self, positions, masses, targets):
        """The field of all particles on ``targets`` (k,) only, bit-identical to those rows of
        :meth:`compute`: accelerations (k, 3) m s^-2, potentials (k,) J/kg."""
        from ._kernel import direct_sum_on

        x, m = check_particles(positions, masses)
        tg = check_targets(targets, x.shape[0])
        acc, pot = direct_sum_on(x, m, self.options.softening, tg)
        G = self.options.G
        return acc * G, pot * G


@rubblebridge.hookimpl
def rubblebridge_add_backends(register):
    register.add_gravity(DirectGravity)
