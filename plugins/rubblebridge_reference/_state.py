"""The reference solver's working arrays: the particle state, its time derivatives, and the
names of the time series a run records."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SERIES = ("time_s", "dt_s", "mass_kg", "momentum_x_kg_m_s", "momentum_y_kg_m_s", "momentum_z_kg_m_s",
          "angular_momentum_x_kg_m2_s", "angular_momentum_y_kg_m2_s", "angular_momentum_z_kg_m2_s",
          "e_kin_J", "e_int_J", "e_grav_J", "e_tot_J", "e_ext_J", "n_eroded")


@dataclass
class State:
    """Mutable particle state (SI): the integrator's working arrays."""

    x: np.ndarray        # (N,3) m
    v: np.ndarray        # (N,3) m/s
    rho: np.ndarray      # (N,) kg/m^3
    e: np.ndarray        # (N,) J/kg
    S: np.ndarray        # (N,3,3) Pa, deviatoric stress
    eps_p: np.ndarray    # (N,) accumulated plastic strain
    D: np.ndarray        # (N,) damage
    eps_geo: np.ndarray  # (N,) geometric strain (erosion)
    eroded: np.ndarray   # (N,) bool

    KEYS = ("x", "v", "rho", "e", "S", "eps_p", "D", "eps_geo", "eroded")

    def copy(self) -> "State":
        return State(*(getattr(self, k).copy() for k in self.KEYS))


@dataclass
class Rates:
    """Time derivatives at one state, plus what was computed on the way."""

    a: np.ndarray        # (N,3) m/s^2, total
    drho: np.ndarray
    de: np.ndarray
    dS: np.ndarray
    geo: np.ndarray      # equivalent strain rate, 1/s
    p: np.ndarray        # pressure used, Pa
    c: np.ndarray        # longitudinal sound speed, m/s
    a_grav: np.ndarray | None
    pot: np.ndarray | None
    a_damp: np.ndarray | None   # (N,3) damping part of a
    a_held: np.ndarray | None   # (N_fixed,3) acceleration the held particles would have had

    KEYS = ("a", "drho", "de", "dS", "geo", "p", "c", "a_grav", "pot", "a_damp", "a_held")
