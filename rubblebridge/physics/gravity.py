"""Exact softened self-gravity by direct summation, in plain numpy: the host's own answer
against which gravity backends and engines are checked.

Pair force F_ij = G m_i m_j x_ij / (|x_ij|^2 + zeta)^(3/2) (Plummer form, zeta in m^2);
specific potential Phi_i = -G sum_{j != i} m_j / sqrt(|x_ij|^2 + zeta). A pair at zero
distance with zeta = 0 contributes nothing. Cost O(N^2) in time (about 30 ms for 1.4e3
particles on one core), O(CHUNK_PAIRS) in memory.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..constants import G_SI
from ..backends import GravityBackend, GravityOptions, check_particles

#: pairs evaluated at once (the work arrays hold 5 x CHUNK_PAIRS float64)
CHUNK_PAIRS = 100_000


def direct_sum(positions: np.ndarray, masses: np.ndarray, softening: float = 0.0,
               G: float = G_SI) -> tuple[np.ndarray, np.ndarray]:
    """(accelerations (N, 3) m s^-2, specific potentials (N,) J/kg) of every particle
    due to all others; positions (N, 3) m, masses (N,) kg, softening zeta m^2, G SI.

    The terms of particle i are added over j in index order with the operations of a
    plain loop (rinv = 1 / sqrt(r^2 + zeta), a += m_j rinv^3 x_ij, Phi -= m_j rinv), so
    the result equals such a loop's (e.g. the ``direct`` gravity plugin's) to the bit."""
    x = np.ascontiguousarray(positions, dtype=np.float64)
    m = np.ascontiguousarray(masses, dtype=np.float64)
    n = x.shape[0]
    acc = np.zeros((n, 3))
    pot = np.zeros(n)
    cols = max(1, min(n, CHUNK_PAIRS // max(n, 1)))
    xj = [np.ascontiguousarray(x[:, k])[:, None] for k in range(3)]
    mj = m[:, None]
    # pair arrays are (j, i): a sum over axis 0 adds the j terms in index order
    d, r, t = np.empty((3, n, cols)), np.empty((n, cols)), np.empty((n, cols))
    for i0 in range(0, n, cols):
        i1 = min(n, i0 + cols)
        c = i1 - i0
        dd, rr, tt = d[:, :, :c], r[:, :c], t[:, :c]
        for k in range(3):
            np.subtract(xj[k], x[None, i0:i1, k], out=dd[k])      # x_j - x_i
        np.multiply(dd[0], dd[0], out=rr)
        np.multiply(dd[1], dd[1], out=tt)
        rr += tt
        np.multiply(dd[2], dd[2], out=tt)
        rr += tt
        rr += softening
        skip = rr == 0.0
        skip[np.arange(i0, i1), np.arange(c)] = True                # no self-force
        rr[skip] = 1.0
        np.sqrt(rr, out=rr)
        np.divide(1.0, rr, out=rr)                                  # rinv
        rr[skip] = 0.0
        np.multiply(mj, rr, out=tt)                                 # m_j rinv
        pot[i0:i1] = -tt.sum(axis=0)
        tt *= rr
        tt *= rr                                                    # m_j rinv^3
        for k in range(3):
            dd[k] *= tt
            acc[i0:i1, k] = dd[k].sum(axis=0)
    return acc * G, pot * G


@dataclass(frozen=True)
class HostDirectSumOptions(GravityOptions):
    """Only the common gravity options (G, softening m^2, t_ramp s)."""


class HostDirectSum(GravityBackend):
    """:func:`direct_sum` as a gravity backend (exact, O(N^2), numpy; not registered): built
    directly, e.g. ``HostDirectSum(softening=1.0, t_ramp=0.0)``. The fallback of
    :func:`exact_gravity` and the check the verification problems apply to engines."""

    name = "host-direct-sum"
    exact = True
    Options = HostDirectSumOptions

    def compute(self, positions, masses):
        x, m = check_particles(positions, masses)
        return direct_sum(x, m, self.options.softening, self.options.G)


def exact_gravity(**options) -> GravityBackend:
    """An exact gravity backend with the common gravity ``options`` (G, softening m^2,
    t_ramp s): the first available registered backend whose class declares ``exact = True``
    (compiled, faster; the same numbers), else :class:`HostDirectSum`."""
    from ..plugins import get_registry

    for info in get_registry().infos("gravity"):
        if info.available and getattr(info.cls, "exact", False):
            return info.cls(**options)
    return HostDirectSum(**options)
