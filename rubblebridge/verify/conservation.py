"""``conservation``: momentum and total energy of a small 3-D impact without gravity."""


from __future__ import annotations

import dataclasses

import numpy as np

from ..model import OLIVINE
from .base import Problem
from .setups import lattice_sphere, make_setup


class ConservationProblem(Problem):
    """Small 3-D impact without gravity (olivine, full Collins model, 5.5 km/s):
    total momentum conserved to 1e-10 of the projectile momentum, total energy
    (kinetic + internal, plus ``e_fracture_J``, the energy of broken bonds, where an
    engine reports it) to 0.3 % of its initial value.

    Energy tolerance: symmetric SPH conserves energy exactly in the semi-discrete
    equations; what is left is the integrator's second-order error. The reference's
    drift is 5.9e-4 at C_cfl = 0.3 and 1.3e-4 at 0.15 (ratio 4.6: time-integration
    error). 3e-3 (5x) leaves room for another second-order integrator at C_cfl <= 0.3;
    an engine whose equations do not conserve energy, or that loses the fracture
    energy of broken bonds without counting it, exceeds it."""

    name = "conservation"
    description = "3-D impact without gravity: momentum and total energy"
    r_target_dx, r_proj_dx, dx, speed = 7.0, 2.0, 1.0, 5500.0
    tol_p, tol_e = 1e-10, 3e-3

    def setup(self, engine):
        mat = self.physics(OLIVINE)
        xt = lattice_sphere(self.r_target_dx * self.dx, self.dx)
        zc = (self.r_target_dx + self.r_proj_dx + 1.0) * self.dx
        xp = lattice_sphere(self.r_proj_dx * self.dx, self.dx, (0.3 * self.dx, 0.0, zc))
        pos = np.vstack([xt, xp])
        vel = np.zeros_like(pos)
        vel[len(xt):, 2] = -self.speed
        vel[len(xt):, 0] = 0.1 * self.speed  # slightly oblique: all three momentum components matter
        bid = np.r_[np.zeros(len(xt)), np.ones(len(xp))].astype(np.int8)
        s = make_setup(pos, self.dx, mat, velocity=vel, body_id=bid, h=self.dx)
        t_end = 1.5 * self.r_target_dx * self.dx / mat.C1
        return s, {"t_end": t_end, "n_snapshots": 5}, None

    def evaluate(self, snapshots, result, setup):
        m = np.asarray(setup.body.mass)
        ts = result.timeseries or {}
        # from the engine's per-step time series when it has them, else from the snapshots
        if all(f"momentum_{c}_kg_m_s" in ts for c in "xyz"):
            p = np.array([ts[f"momentum_{c}_kg_m_s"] for c in "xyz"]).T
        else:
            p = np.array([(m[:, None] * s.velocity).sum(0) for s in snapshots])
        if "e_tot_J" in ts:
            # e_fracture_J: energy an engine removes by breaking bonds (PERI), counted back in
            e = (np.asarray(ts["e_tot_J"]) - np.asarray(ts.get("e_ext_J", 0.0))
                 + np.asarray(ts.get("e_fracture_J", 0.0)))
        else:
            e = np.array([0.5 * np.sum(m * np.einsum("ik,ik->i", s.velocity, s.velocity)) + np.sum(m * s.energy)
                          for s in snapshots])
        scale = float(np.linalg.norm(p[0]))
        dp = float(np.abs(p - p[0]).max())
        de = float(np.abs(e - e[0]).max())
        ps = np.array([(m[:, None] * s.velocity).sum(0) for s in snapshots])
        dps = float(np.abs(ps - ps[0]).max())
        self.artifacts = {"kind": "conservation", "t_s": np.asarray(ts.get("time_s", [])),
                          "e_rel": (e - e[0]) / abs(e[0]), "e_fracture_counted": "e_fracture_J" in ts}
        energy = self.record("energy_change_rel", de / abs(e[0]), 0.0, self.tol_e, scale=1.0)
        uncounted = (result.summary or {}).get("e_fracture_uncounted")
        if uncounted:  # an engine that breaks bonds without counting their energy: fails, with the reason
            energy = dataclasses.replace(energy, passed=False, note=f"fracture energy not counted: {uncounted}")
        return [self.record("momentum_change_rel", dp / scale, 0.0, self.tol_p, scale=1.0),
                self.record("momentum_change_rel_snapshots", dps / scale, 0.0, self.tol_p, scale=1.0), energy]
