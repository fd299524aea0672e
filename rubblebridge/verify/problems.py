"""The verification problems (engine-independent; registered in ``PROBLEMS``).

Every problem is a 3-D particle set every engine can express: quasi-1-D columns
along x in a thin box periodic in y and z (waves, shocks), or small spheres in an
open domain. Smoothing length h = H_OVER_DX dx on a simple cubic lattice: at
h = dx the SPH gradient of a linear field on that lattice is 2.0 % too large
(wave speeds 2 % fast); at h = 1.3 dx it is 0.65 % small (see the ``kernel``
problem), so the wave and shock problems use h = 1.3 dx.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..model import OLIVINE, Body, ImpactSetup, Material, Snapshot, SolverResult
from ..physics import eos, hugoniot
from ..physics import kernel as kern
from .base import Problem, Record, Unsupported, register

H_OVER_DX = 1.3
#: lattice sites across the periodic y and z directions: > 2 (2h + skin) / dx for SPH and
#: > 2 (horizon + skin) / dx = 7.2 for PERI (horizon 3 dx), so every engine runs the columns
COLUMN_WIDTH = 8
#: the piston columns (planar shocks: no engine without an EOS runs them) stay at 6
SHOCK_WIDTH = 6


# --------------------------------------------------------------------------- builders


def lattice_sphere(radius: float, dx: float, centre=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Simple cubic lattice sites (spacing dx, through the centre) with |x - c| <= radius."""
    k = int(np.ceil(radius / dx)) + 1
    g = np.arange(-k, k + 1) * dx
    pts = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    pts = pts[np.linalg.norm(pts, axis=1) <= radius * (1 + 1e-12)]
    return pts + np.asarray(centre, dtype=float)


def column(nx: int, dx: float, width: int = COLUMN_WIDTH) -> tuple[np.ndarray, np.ndarray]:
    """Lattice column of nx x width x width sites at (k + 1/2) dx; returns (positions, layer index)."""
    ix, iy, iz = np.meshgrid(np.arange(nx), np.arange(width), np.arange(width), indexing="ij")
    pos = (np.stack([ix, iy, iz], -1).reshape(-1, 3) + 0.5) * dx
    return pos, ix.reshape(-1)


def make_setup(pos, dx, material: Material, *, velocity=None, h=None, energy=None, body_id=None,
               fixed=None, periodic=(False, False, False), box=None, density=None,
               damage=None) -> ImpactSetup:
    """ImpactSetup of lattice sites ``pos`` (spacing dx, m) at ``density`` (default rho0;
    particle mass density dx^3), one material, SI."""
    n = pos.shape[0]
    h = H_OVER_DX * dx if h is None else h
    rho = material.rho0 if density is None else float(density)
    m = rho * dx**3
    body = Body.from_arrays(pos, m, h, rho, spacing=dx, velocity=velocity, energy=energy,
                            body_id=np.zeros(n, np.int8) if body_id is None else body_id,
                            damage=damage)
    bid = np.asarray(body.body_id)
    mt = float(m * np.sum(bid == 0))
    mp = float(m * np.sum(bid == 1))
    vel = body.velocity
    vimp = vel[bid == 1].mean(0) if mp > 0 else np.zeros(3)
    q = 0.5 * mp * float(vimp @ vimp) / mt if mt > 0 else 0.0
    return ImpactSetup(body=body, materials=(material,), impact_point=np.zeros(3), impact_velocity=vimp,
                       target_mass=mt, projectile_mass=mp, q_J_per_kg=q, fixed_velocity=fixed,
                       periodic=periodic, box=box)


def layer_means(values: np.ndarray, layer: np.ndarray, nx: int) -> np.ndarray:
    cnt = np.bincount(layer, minlength=nx)
    return np.bincount(layer, weights=values, minlength=nx) / np.maximum(cnt, 1)


# --------------------------------------------------------------------------- kernel


@register
class KernelProblem(Problem):
    """Cubic B-spline: normalisation by quadrature (1/2/3-D), and on lattices the
    partition of unity sum_j V_j W_ij = 1 and the gradient identity
    sum_j V_j (x_j - x_i) (x) grad_i W_ij = I (h = dx in 1-D, h = 2 dx in 3-D)."""

    name = "kernel"
    description = "kernel normalisation and gradient (quadrature and lattice sums)"
    tol = 1e-3

    def setup(self, engine):  # pragma: no cover - run() is overridden
        raise Unsupported("kernel needs no solver run")

    def evaluate(self, snapshots, result, setup):  # pragma: no cover
        return []

    def run(self, engine, workdir):
        if engine != "reference":
            raise Unsupported(f"kernel checks rubblebridge.physics.kernel, the reference engine's kernel; "
                              f"engine {engine!r} uses its own kernel internally, which cannot be called")
        return self.records()

    def records(self) -> list[Record]:
        out = []
        h = 1.0
        r = np.linspace(0.0, 2.0 * h, 200001)
        for dim, shell in ((1, lambda r: 2.0 * np.ones_like(r)), (2, lambda r: 2 * np.pi * r),
                           (3, lambda r: 4 * np.pi * r**2)):
            integral = np.trapezoid(kern.w(r, h, dim) * shell(r), r)
            out.append(self.record(f"normalisation_{dim}d_quadrature", integral, 1.0, self.tol))
        # 1-D lattice, h = dx
        g = np.arange(-4, 5).astype(float)
        out.append(self.record("partition_of_unity_1d_h=dx", kern.w(np.abs(g), 1.0, 1).sum(), 1.0, self.tol))
        grad1 = np.sum(g * kern.grad_w(-g[:, None], 1.0, 1)[:, 0])
        out.append(self.record("gradient_identity_1d_h=dx", grad1, 1.0, self.tol))
        # 3-D simple cubic lattice, h = 2 dx
        g3 = np.arange(-5, 6).astype(float)
        X = np.stack(np.meshgrid(g3, g3, g3, indexing="ij"), -1).reshape(-1, 3)
        hh = 2.0
        out.append(self.record("partition_of_unity_3d_h=2dx", kern.w(np.linalg.norm(X, axis=1), hh).sum(),
                               1.0, self.tol))
        M = np.einsum("pa,pb->ab", X, kern.grad_w(-X, hh))
        out.append(self.record("gradient_identity_3d_h=2dx_max", 1.0 + np.abs(M - np.eye(3)).max(), 1.0, self.tol))
        gsum = np.abs(kern.grad_w(-X + np.array([0.3, 0.1, -0.2]), hh).sum(0)).max()
        # grad of a constant field at an off-lattice point: sum_j V_j grad W = grad(1) = 0, scale 1/h
        out.append(self.record("gradient_of_constant_3d_off_lattice", gsum, 0.0, self.tol, scale=1.0 / hh))
        return out


# --------------------------------------------------------------------------- elastic wave


@register
class ElasticWaveProblem(Problem):
    """Small velocity pulse in a fully periodic column of linear-elastic olivine
    (linear EOS): each half travels at c_L = sqrt((K + 4G/3)/rho0) (uniaxial strain)."""

    name = "elastic_wave"
    description = "1-D longitudinal wave speed vs sqrt((K + 4G/3)/rho)"
    nx, dx, amplitude, sigma_dx = 160, 1.0, 1.0, 8.0
    travel = 0.3  # fraction of the column length each pulse travels
    tol = 0.02
    width, h_over_dx = COLUMN_WIDTH, H_OVER_DX

    def material(self) -> Material:
        return dataclasses.replace(OLIVINE, name="olivine-linear-elastic", eos="linear", strength="elastic")

    def setup(self, engine):
        mat = self.physics(self.material())
        pos, layer = column(self.nx, self.dx, self.width)
        self.layer = layer
        L = self.nx * self.dx
        self.x0 = 0.5 * L
        vel = np.zeros_like(pos)
        vel[:, 0] = self.amplitude * np.exp(-0.5 * ((pos[:, 0] - self.x0) / (self.sigma_dx * self.dx)) ** 2)
        w = self.width * self.dx
        s = make_setup(pos, self.dx, mat, velocity=vel, periodic=(True, True, True),
                       box=((0.0, 0.0, 0.0), (L, w, w)), h=self.h_over_dx * self.dx)
        self.c_expected = self.material().longitudinal_wave_speed
        t_end = self.travel * L / self.c_expected
        return s, {"t_end": t_end, "n_snapshots": 12}, None

    def evaluate(self, snapshots, result, setup):
        L = self.nx * self.dx
        ts, xs = [], []
        for snap in snapshots:
            x = snap.position[:, 0]
            d = np.mod(x - self.x0 + 0.5 * L, L) - 0.5 * L   # signed distance from the start, periodic
            vx = snap.velocity[:, 0]
            right = d > 0
            wgt = np.clip(vx[right], 0.0, None) ** 2
            if snap.time < 3.0 * self.sigma_dx * self.dx / self.c_expected or wgt.sum() == 0:
                continue
            ts.append(snap.time)
            xs.append(np.sum(wgt * d[right]) / wgt.sum())
        self.artifacts = {"kind": "wave", "t_s": np.array(ts), "x_m": np.array(xs), "c_expected": self.c_expected,
                          "profile_x_m": None}
        if snapshots:
            last = snapshots[-1]
            self.artifacts.update(profile_x_m=layer_means(last.position[:, 0], self.layer, self.nx),
                                  profile_v_m_s=layer_means(last.velocity[:, 0], self.layer, self.nx),
                                  profile_t_s=last.time)
        if len(ts) < 3:
            return [self.record("wave_speed_m_s", np.nan, self.c_expected, self.tol, note="too few snapshots")]
        c = np.polyfit(ts, xs, 1)[0]
        return [self.record("wave_speed_m_s", c, self.c_expected, self.tol)]


# --------------------------------------------------------------------------- planar shock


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

    def evaluate(self, snapshots, result, setup):
        t_end = snapshots[-1].time
        ts, xs = [], []
        for snap in snapshots:
            if snap.time < 0.25 * t_end:
                continue
            x, _ = self.front(snap)
            ts.append(snap.time)
            xs.append(x)
        us = np.polyfit(ts, xs, 1)[0] if len(ts) >= 3 else np.nan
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


@register
class PlanarShock1(PlanarShockProblem):
    name = "planar_shock_1kms"
    description = "piston at 1 km/s into olivine: Us = C1 + S1 up, p = rho0 Us up"
    up = 1000.0


@register
class PlanarShock2(PlanarShockProblem):
    name = "planar_shock_2kms"
    description = "piston at 2 km/s into olivine: Us = C1 + S1 up, p = rho0 Us up"
    up = 2000.0


@register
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
        t_end = snapshots[-1].time
        ts, xs = [], []
        for snap in snapshots:
            if snap.time < 0.25 * t_end:
                continue
            x, _ = self.front(snap)
            ts.append(snap.time)
            xs.append(x)
        us = np.polyfit(ts, xs, 1)[0] + self.up if len(ts) >= 3 else np.nan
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


# --------------------------------------------------------------------------- lithostatic sphere


@register
class LithostaticSphereProblem(Problem):
    """A self-gravitating fluid sphere (olivine density, linear EOS, no strength)
    starting at rest settles into hydrostatic equilibrium
    p(r) = (2/3) pi G rho^2 (R^2 - r^2), R = (3 N dx^3 / (4 pi))^(1/3).

    No velocity damping: gravity is switched on slowly through the gravity
    backend's ramp (t_ramp = 6 sound-crossing times R/C1, every engine honours
    it), so the sphere follows the equilibrium adiabatically; the residual
    breathing oscillation (~1 %) is averaged over the snapshots after 10
    crossings. Compared as the mean pressure in three interior shells
    r/R < 0.3, 0.3-0.5, 0.5-0.7."""

    name = "lithostatic_sphere"
    description = "self-gravitating sphere at rest relaxes to p = (2/3) pi G rho^2 (R^2 - r^2)"
    radius_dx, dx = 7.0, 100.0
    ramp_crossings, average_after, crossings, n_snapshots = 6.0, 10.0, 14.0, 28
    shells = ((0.0, 0.3), (0.3, 0.5), (0.5, 0.7))
    tol = 0.10

    def material(self) -> Material:
        return dataclasses.replace(OLIVINE, name="olivine-fluid", eos="linear", strength="hydro")

    def setup(self, engine):
        import rubblebridge

        mat = self.physics(self.material())
        pos = lattice_sphere(self.radius_dx * self.dx, self.dx)
        s = make_setup(pos, self.dx, mat)
        self.R = (3.0 * pos.shape[0] / (4.0 * np.pi)) ** (1.0 / 3.0) * self.dx
        self.cross = self.R / mat.C1
        self.gravity = rubblebridge.backend("gravity", "direct", softening=(0.01 * self.dx) ** 2,
                                            t_ramp=self.ramp_crossings * self.cross)
        self.G = self.gravity.options.G
        return s, {"t_end": self.crossings * self.cross, "n_snapshots": self.n_snapshots}, self.gravity

    def shell_pressures(self, snap: Snapshot, setup: ImpactSetup) -> tuple[np.ndarray, np.ndarray]:
        """(measured, analytic) mean pressure per shell of one snapshot, Pa."""
        rho = self.material().rho0
        m = np.asarray(setup.body.mass)
        x = snap.position - (m[:, None] * snap.position).sum(0) / m.sum()
        r = np.linalg.norm(x, axis=1)
        p = snap.pressure if snap.pressure is not None else eos.pressure(snap.density, snap.energy,
                                                                            setup.materials[0])
        p_an = 2.0 / 3.0 * np.pi * self.G * rho**2 * (self.R**2 - r**2)
        sel = [(r >= a * self.R) & (r < b * self.R) for a, b in self.shells]
        return np.array([p[s].mean() for s in sel]), np.array([p_an[s].mean() for s in sel])

    def evaluate(self, snapshots, result, setup):
        late = [s for s in snapshots if s.time >= self.average_after * self.cross * (1 - 1e-9)]
        if len(late) < 3:
            return [self.record("pressure_interior_Pa", np.nan, 1.0, self.tol,
                                note=f"only {len(late)} snapshots after {self.average_after} crossings")]
        pairs = [self.shell_pressures(s, setup) for s in late]
        meas = np.mean([a for a, _ in pairs], axis=0)
        expd = np.mean([b for _, b in pairs], axis=0)
        self.artifacts = {"kind": "shells", "shells": self.shells, "p": meas, "p_expected": expd}
        return [self.record(f"pressure_r/R_{a:.1f}-{b:.1f}_Pa", meas[k], expd[k], self.tol,
                            note=f"mean of {len(late)} snapshots")
                for k, (a, b) in enumerate(self.shells)]


# --------------------------------------------------------------------------- conservation


@register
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
        return [self.record("momentum_change_rel", dp / scale, 0.0, self.tol_p, scale=1.0),
                self.record("momentum_change_rel_snapshots", dps / scale, 0.0, self.tol_p, scale=1.0),
                self.record("energy_change_rel", de / abs(e[0]), 0.0, self.tol_e, scale=1.0)]


# --------------------------------------------------------------------------- gravity coupling


@register
class GravityCouplingProblem(Problem):
    """The self-gravity force the engine *applied* equals an independent direct sum.

    A cloud of isolated particles (separation 4 dx, kernel support 2 h = 2 dx and a
    PERI horizon of 3 dx do not reach a neighbour, so no other force acts) starts at
    rest under full-strength gravity (no ramp). The applied acceleration is read from
    the motion, (v(t) - v(0)) / t from the engine's snapshots, and compared with the
    ``direct`` backend's compute() at the initial positions. Over the run (a few time
    steps) the particles move ~1e-18 of their separation, so the acceleration is
    constant to that order; float64 round-off of the velocity sums is ~1e-13: the
    tolerance 1e-9 leaves room for an engine's time bookkeeping and nothing else (a
    force applied on a fraction of the steps, a stale or mis-scaled force, or one not
    applied at all fails). The acceleration an engine reports in
    ``Snapshot.gravity_acceleration`` is compared as well when present (same tolerance);
    it must be what the engine applied (for LAMMPS: f/m of the fix external force read
    back from LAMMPS, not the callback's own array).
    """

    name = "gravity_coupling"
    description = "force the engine applied (from the motion) equals a direct sum"
    radius_sep, separation, dx = 4.0, 10.0, 2.5
    tol = 1e-9

    def setup(self, engine):
        import rubblebridge

        pos = lattice_sphere(self.radius_sep * self.separation, self.separation)
        s = make_setup(pos, self.dx, self.physics(OLIVINE), h=self.dx)
        t_end = 8 * 0.3 * self.dx / OLIVINE.longitudinal_wave_speed
        self.gravity = rubblebridge.backend("gravity", "direct", softening=(0.1 * self.dx) ** 2, t_ramp=0.0)
        return s, {"t_end": t_end, "n_snapshots": 2}, self.gravity

    def evaluate(self, snapshots, result, setup):
        m = np.asarray(setup.body.mass)
        s0 = snapshots[0]
        ref, _ = self.gravity.compute(np.asarray(setup.body.position), m)
        scale = float(np.abs(ref).max())
        worst, n = 0.0, 0
        for snap in snapshots[1:]:
            if snap.time <= 0:
                continue
            acc = (snap.velocity - s0.velocity) / (snap.time - s0.time)
            worst = max(worst, float(np.abs(acc - ref).max()) / scale)
            n += 1
        out = [self.record("applied_acceleration_rel_error", worst if n else np.nan, 0.0, self.tol, scale=1.0,
                           note=f"{n} snapshots, a = dv/dt")]
        rep = [s for s in snapshots if s.gravity_acceleration is not None]
        if rep:
            w = max(float(np.abs(s.gravity_acceleration - self.gravity.compute(s.position, m)[0]).max()) / scale
                    for s in rep)
            out.append(self.record("reported_acceleration_rel_error", w, 0.0, self.tol, scale=1.0,
                                   note=f"{len(rep)} snapshots"))
        self.artifacts = {"kind": "gravity", "a_ref": np.linalg.norm(ref, axis=1),
                          "a_meas": np.linalg.norm((snapshots[-1].velocity - s0.velocity)
                                                   / max(snapshots[-1].time - s0.time, 1e-300), axis=1)}
        return out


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


@register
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
