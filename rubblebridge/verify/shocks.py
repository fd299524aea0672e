"""Shock problems: ``planar_shock_1kms`` / ``_2kms`` / ``_5kms`` (the principal Hugoniot
Us = C1 + S1 up, p = rho0 Us up) and ``grueneisen_release`` (a state off the Hugoniot:
the Grueneisen term)."""


from __future__ import annotations

import dataclasses

import numpy as np

from ..model import OLIVINE, ImpactSetup, Material, Snapshot
from ..physics import eos, hugoniot
from .base import Problem
from .setups import COLUMN_WIDTH, H_OVER_DX, SHOCK_WIDTH, column, layer_means, make_setup


class PlanarShockProblem(Problem):
    """A piston (fixed-velocity particles) driven at up into olivine at rest
    (Mie-Grueneisen, no strength) in a column periodic in y and z. Shock speed
    from the motion of the up/2 crossing; pressure as the mean behind the front."""

    up = 1000.0
    nx, dx, n_piston = 150, 1.0, 4
    tol_us, tol_p, tol_rho = 0.03, 0.05, 0.05

    def material(self) -> Material:
        return dataclasses.replace(OLIVINE, name="olivine-hydro", strength="hydro")

    def setup(self, engine):
        mat = self.physics(self.material())
        pos, layer = column(self.nx, self.dx, SHOCK_WIDTH)
        self.layer = layer
        fixed = layer < self.n_piston
        vel = np.zeros_like(pos)
        vel[fixed, 0] = self.up
        self.shock = hugoniot.shock_state(self.up, self.material())
        w = SHOCK_WIDTH * self.dx
        L = self.nx * self.dx
        box = ((-0.5 * L, 0.0, 0.0), (1.5 * L, w, w))
        s = make_setup(pos, self.dx, mat, velocity=vel, fixed=fixed, periodic=(False, True, True), box=box)
        travel = 0.75 * (self.nx - self.n_piston) * self.dx
        t_end = travel / self.shock.us
        return s, {"t_end": t_end, "n_snapshots": 15}, None

    def front(self, snap: Snapshot) -> tuple[float, int]:
        """(position of the up/2 crossing, its layer index) from layer means."""
        vx = layer_means(snap.velocity[:, 0], self.layer, self.nx)
        xl = layer_means(snap.position[:, 0], self.layer, self.nx)
        above = np.flatnonzero(vx >= 0.5 * self.up)
        k = int(above.max())
        if k + 1 >= self.nx:
            return float(xl[-1]), k
        f = (vx[k] - 0.5 * self.up) / (vx[k] - vx[k + 1])
        return float(xl[k] + f * (xl[k + 1] - xl[k])), k

    def front_speed(self, snapshots) -> float:
        """Speed (m/s, lab frame) of the front position :meth:`front` fitted linearly over the
        snapshots after a quarter of the run (NaN with fewer than 3)."""
        t_end = snapshots[-1].time
        late = [snap for snap in snapshots if snap.time >= 0.25 * t_end]
        if len(late) < 3:
            return float("nan")
        return float(np.polyfit([snap.time for snap in late], [self.front(snap)[0] for snap in late], 1)[0])

    def evaluate(self, snapshots, result, setup):
        us = self.front_speed(snapshots)
        final = snapshots[-1]
        _, k = self.front(final)
        lo, hi = self.n_piston + 6, k - 8
        sel = (self.layer >= lo) & (self.layer <= hi)
        if final.pressure is not None and sel.sum() > 0:
            p = float(np.mean(final.pressure[sel]))
        else:  # engine records no pressure: the table's EOS at its density and energy
            mat = self.material()
            p = float(np.mean(eos.pressure(final.density[sel], final.energy[sel], mat))) if sel.sum() else np.nan
        rho = float(np.mean(final.density[sel])) if sel.sum() else np.nan
        s = self.shock
        self.artifacts = {"kind": "shock", "up": self.up, "us": us, "p": p, "rho": rho,
                          "us_expected": s.us, "p_expected": s.pressure, "rho_expected": s.density,
                          "profile_x_m": layer_means(final.position[:, 0], self.layer, self.nx),
                          "profile_v_m_s": layer_means(final.velocity[:, 0], self.layer, self.nx),
                          "profile_t_s": final.time}
        return [self.record("shock_speed_m_s", us, s.us, self.tol_us),
                self.record("pressure_Pa", p, s.pressure, self.tol_p),
                self.record("density_kg_m3", rho, s.density, self.tol_rho)]


class PlanarShock1(PlanarShockProblem):
    name = "planar_shock_1kms"
    description = "piston at 1 km/s into olivine: Us = C1 + S1 up, p = rho0 Us up"
    up = 1000.0


class PlanarShock2(PlanarShockProblem):
    name = "planar_shock_2kms"
    description = "piston at 2 km/s into olivine: Us = C1 + S1 up, p = rho0 Us up"
    up = 2000.0


class PlanarShock5(PlanarShockProblem):
    """Impact regime: up = 5 km/s (p = 167 GPa, rho/rho0 = 1.93) as a symmetric collision:
    two olivine columns (``nx`` layers each) meet at +-up, so the contact is at rest by
    symmetry and a shock with particle velocity up runs into each (no piston: at 5 km/s
    target particles jet back through a piston of fixed particles, which leaves the
    shocked state 3-5 % slow). Measured in the right column: front = the -up/2 crossing,
    moving at Us - up in this frame; pressure and density as the mean between the contact
    and the front. Same tolerances as the weak shocks."""

    name = "planar_shock_5kms"
    description = "symmetric collision at +-5 km/s (impact regime, 167 GPa)"
    up = 5000.0
    nx = 100
    slow = True

    def setup(self, engine):
        mat = self.physics(self.material())
        pos, layer = column(2 * self.nx, self.dx, SHOCK_WIDTH)
        self.layer = layer
        vel = np.zeros_like(pos)
        vel[:, 0] = np.where(layer < self.nx, self.up, -self.up)
        self.shock = hugoniot.shock_state(self.up, self.material())
        w = SHOCK_WIDTH * self.dx
        L = 2 * self.nx * self.dx
        s = make_setup(pos, self.dx, mat, velocity=vel, periodic=(False, True, True),
                       box=((-L, 0.0, 0.0), (2 * L, w, w)))
        t_end = 0.75 * self.nx * self.dx / self.shock.us
        return s, {"t_end": t_end, "n_snapshots": 15}, None

    def front(self, snap: Snapshot) -> tuple[float, int]:
        """(position of the -up/2 crossing in the right column, its layer index)."""
        n2 = 2 * self.nx
        vx = layer_means(snap.velocity[:, 0], self.layer, n2)
        xl = layer_means(snap.position[:, 0], self.layer, n2)
        right = np.arange(n2) >= self.nx
        above = np.flatnonzero(right & (vx >= -0.5 * self.up))
        k = int(above.max()) if above.size else self.nx
        if k + 1 >= n2:
            return float(xl[-1]), k
        f = (vx[k] + 0.5 * self.up) / (vx[k] - vx[k + 1])
        return float(xl[k] + f * (xl[k + 1] - xl[k])), k

    def evaluate(self, snapshots, result, setup):
        us = self.front_speed(snapshots) + self.up   # shock speed relative to the incoming material
        final = snapshots[-1]
        _, k = self.front(final)
        lo, hi = self.nx + 6, k - 8
        sel = (self.layer >= lo) & (self.layer <= hi)
        if final.pressure is not None and sel.sum() > 0:
            p = float(np.mean(final.pressure[sel]))
        else:  # engine records no pressure: the table's EOS at its density and energy
            p = float(np.mean(eos.pressure(final.density[sel], final.energy[sel], self.material()))) \
                if sel.sum() else np.nan
        rho = float(np.mean(final.density[sel])) if sel.sum() else np.nan
        s = self.shock
        n2 = 2 * self.nx
        self.artifacts = {"kind": "shock", "up": self.up, "us": us, "p": p, "rho": rho,
                          "us_expected": s.us, "p_expected": s.pressure, "rho_expected": s.density,
                          "profile_x_m": layer_means(final.position[:, 0], self.layer, n2),
                          "profile_v_m_s": layer_means(final.velocity[:, 0], self.layer, n2) + self.up,
                          "profile_t_s": final.time}
        return [self.record("shock_speed_m_s", us, s.us, self.tol_us),
                self.record("pressure_Pa", p, s.pressure, self.tol_p),
                self.record("density_kg_m3", rho, s.density, self.tol_rho)]


# --------------------------------------------------------------------------- Grueneisen release


def isentrope_release_velocity(rho: float, e: float, mat: Material, n: int = 4000) -> float:
    """Free-surface velocity (m/s) of a uniform state (rho kg/m^3, e J/kg) at rest released
    to p = 0 through a simple wave (Riemann invariant): u_fs = int c / rho' drho' from the
    zero-pressure density to rho, along the isentrope de/drho = p/rho^2 of ``mat`` (RK4)."""
    r, ee, u = float(rho), float(e), 0.0
    p = float(eos.pressure(r, ee, mat))
    if p <= 0:
        return 0.0
    dr = -r * 0.3 / n

    def f(rr, e_):
        pp = float(eos.pressure(rr, e_, mat))
        return pp / rr**2, float(eos.sound_speed(rr, e_, mat)) / rr

    for _ in range(n):
        k1 = f(r, ee)
        k2 = f(r + 0.5 * dr, ee + 0.5 * dr * k1[0])
        k3 = f(r + 0.5 * dr, ee + 0.5 * dr * k2[0])
        k4 = f(r + dr, ee + dr * k3[0])
        de = dr * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0]) / 6
        du = -dr * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1]) / 6
        p_next = float(eos.pressure(r + dr, ee + de, mat))
        if p_next <= 0:  # the last partial step, linearly to p = 0
            frac = p / (p - p_next)
            return u + frac * du
        r, ee, u, p = r + dr, ee + de, u + du, p_next
    return u


class GrueneisenReleaseProblem(Problem):
    """Off the principal Hugoniot: a column (free ends in x, periodic in y and z) of
    olivine (Mie-Grueneisen, no strength) at rest at uniform mu = 0.1 and e = e_H + 1.5
    MJ/kg releases from both free surfaces. Until the rarefactions meet, the centre
    plane stays at p0 = p_H + Gamma rho (e - e_H) (= 18.5 GPa; the Gamma term is 5.3
    GPa, 29 %), so the momentum of the right half grows as dP/dt = p0 A exactly (A the
    cross-section). Gamma = 0 gives 13.2 GPa, the flipped sign 7.9 GPa: both fail.
    Tolerance 2 %: the lattice gradient error at h = 1.3 dx is 0.65 %, and the fit to
    the snapshots is exact for a constant force."""

    name = "grueneisen_release"
    description = "uniform state off the Hugoniot (e > e_H) releases: p0 = p_H + Gamma rho (e - e_H)"
    nx, dx, mu, de = 60, 1.0, 0.1, 1.5e6
    tol = 0.02

    def material(self) -> Material:
        return dataclasses.replace(OLIVINE, name="olivine-hydro", strength="hydro")

    def state(self) -> tuple[float, float, float]:
        """(rho, e, p0) of the initial state with the table material."""
        mat = self.material()
        rho = mat.rho0 * (1.0 + self.mu)
        e = float(eos.hugoniot_energy(self.mu, mat)) + self.de
        return rho, e, float(eos.pressure(rho, e, mat))

    def setup(self, engine):
        rho, e, p0 = self.state()
        mat = self.physics(self.material())
        pos, layer = column(self.nx, self.dx)
        self.layer = layer
        L, w = self.nx * self.dx, COLUMN_WIDTH * self.dx
        s = make_setup(pos, self.dx, mat, density=rho, energy=np.full(len(pos), e),
                       periodic=(False, True, True), box=((-L, 0.0, 0.0), (2 * L, w, w)))
        c = float(eos.sound_speed(rho, e, self.material()))
        # the rarefaction heads (smeared over ~2 h) must not reach the centre
        t_end = 0.8 * (0.5 * L - 3.0 * H_OVER_DX * self.dx) / c
        return s, {"t_end": t_end, "n_snapshots": 10}, None

    def evaluate(self, snapshots, result, setup):
        rho, e, p0 = self.state()
        m = np.asarray(setup.body.mass)
        right = self.layer >= self.nx // 2
        area = (COLUMN_WIDTH * self.dx) ** 2
        ts = np.array([s.time for s in snapshots])
        P = np.array([float(np.sum(m[right] * s.velocity[right, 0])) for s in snapshots])
        ok = ts > 0
        slope = np.polyfit(ts[ok], P[ok], 1)[0] if ok.sum() >= 2 else np.nan
        self.artifacts = {"kind": "release", "t_s": ts, "P": P, "p0_expected": p0, "area": area}
        return [self.record("centre_pressure_from_momentum_Pa", slope / area, p0, self.tol,
                            note=f"p_H = {float(eos.hugoniot_pressure(self.mu, self.material())):.4g} Pa")]
