# pyproject.toml:   [project.entry-points.rubblebridge]
#                   plummer = "rb_plummer"
# rb_plummer.py
from dataclasses import dataclass

import numpy as np

import rubblebridge
from rubblebridge.backends import GravityBackend, GravityOptions, check_particles
from rubblebridge.options import opt


@dataclass(frozen=True)
class PlummerOptions(GravityOptions):
    eps: float = opt(0.0, ge=0.0, doc="Plummer length, on top of the common softening", unit="m")


class PlummerDirect(GravityBackend):
    """Direct sum softened by zeta + eps^2 (zeta: the common ``softening``; O(N^2), SI)."""
    name = "plummer"
    Options = PlummerOptions

    def compute(self, positions, masses):
        x, m = check_particles(positions, masses)
        d = x[None, :, :] - x[:, None, :]
        r2 = (d**2).sum(-1) + self.options.softening + self.options.eps**2
        np.fill_diagonal(r2, np.inf)
        inv = r2**-0.5
        acc = self.options.G * (m[None, :, None] * d * inv[..., None] ** 3).sum(1)
        return acc, -self.options.G * (m[None, :] * inv).sum(1)


@rubblebridge.hookimpl
def rubblebridge_add_backends(register):
    register.add_gravity(PlummerDirect)
