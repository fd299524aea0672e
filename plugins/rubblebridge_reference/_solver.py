"""The reference SPH integrator (MODEL.md §7-8). Every rate is a numpy expression
over the neighbour pairs (i, j), i < j, each pair used for both particles.

Notation: x_ij = x_i - x_j, v_ij = v_i - v_j, h_ij = (h_i + h_j)/2,
gW_ij = grad_i W(x_ij, h_ij) = dW/dr x_ij / r (so grad_j W_ji = -gW_ij),
V_j = m_j / rho_j, sigma = S - p I.

* continuity:      drho_i/dt = sum_j m_j v_ij . gW_ij
* velocity gradient (Libersky-Petschek): L_i^ab = sum_j V_j (v_j - v_i)^a gW_ij^b,
  eps_dot = (L + L^T)/2, Omega = (L - L^T)/2  (MODEL.md §8 writes x for v); corrected
  (option ``gradient_correction``, default on) to L_i M_i^-1 with
  M_i = sum_j V_j (x_j - x_i) (x) gW_ij, plain where M_i is near-singular
  (:mod:`rubblebridge.physics.gradient`)
* momentum:        dv_i/dt = sum_j m_j T_ij . gW_ij,
  T_ij = sigma_i/rho_i^2 + sigma_j/rho_j^2 - Pi_ij I
* energy:          de_i/dt = -(1/2) sum_j m_j v_ij . T_ij . gW_ij
  (the symmetric form of the same T: total energy is conserved exactly by the
  semi-discrete equations, pressure, viscosity and deviatoric work alike)
* Monaghan viscosity: mu_ij = h_ij v_ij.x_ij / (r^2 + (eta h_ij)^2) if v_ij.x_ij < 0
  else 0; Pi_ij = (-alpha c_ij mu_ij + beta mu_ij^2) / rho_ij (pair means)
* deviatoric stress: Jaumann rate + radial return (rubblebridge.physics.strength),
  Ivanov damage, erosion (rubblebridge.physics.damage)
* time step: dt = C_cfl min h / (c_L + |v|) with c_L the longitudinal sound speed
  (bulk c for hydro), and dt <= k sqrt(h / |a|).

Leapfrog (default): v, rho, e, S are kicked with the rates at t_n for dt/2, x
drifts a full dt, the rates at t_{n+1} are evaluated with the kicked state
predicted to t_{n+1}, and the second half kick uses them. Total momentum changes
by dt/2 sum m (a_n + a_{n+1}) = 0 up to round-off.

Geometry: ``ImpactSetup.dimension`` 1 uses x only (kernel constant 2/3, 1/h; masses
are then per unit cross-section, rho dx, and m/rho is a length); 3 is the default.
Periodic axes use the minimum image and cKDTree's boxsize (a periodic length must
exceed 2 (2h + skin)). Fixed-velocity particles keep their initial velocity; the
work done on them is reported as ``e_ext_J`` (with damping work and the energy put
in by the gravity ramp), so e_tot_J - e_ext_J is the conserved total.
"""

from __future__ import annotations

import math
import time as _time

import numpy as np

from rubblebridge.errors import InputError, SolverError
from rubblebridge.progress import SimTimeBar
from rubblebridge.model import ImpactSetup, Snapshot, SolverResult
from rubblebridge.physics import damage as dmg
from rubblebridge.physics import fracture as frac
from rubblebridge.physics import kernel as kern

from ._checkpoint import Checkpoints
from ._neighbours import Neighbours
from ._rates import PairRates
from ._state import SERIES, Rates, State


class ReferenceRun(PairRates, Checkpoints):
    """One run of the reference solver on an :class:`ImpactSetup`."""

    def __init__(self, setup: ImpactSetup, gravity, ctx, options):
        self.setup, self.gravity, self.ctx, self.o = setup, gravity, ctx, options
        self.log = ctx.log
        b = setup.body
        self.n = b.n
        self.dim = setup.dimension
        self.m = np.array(b.mass, dtype=float)
        self.h = np.array(b.h, dtype=float)
        self.mats = setup.materials
        self.mat_id = np.array(b.material_id)
        self.groups = [(mat, np.flatnonzero(self.mat_id == k)) for k, mat in enumerate(self.mats)]
        self.groups = [(mat, ix) for mat, ix in self.groups if ix.size]
        self.G = np.zeros(self.n)
        for mat, ix in self.groups:
            if mat.strength != "hydro":
                self.G[ix] = mat.shear_modulus
        self.strong = self.G > 0
        # tensile failure (rubblebridge.physics.fracture): per-particle weakest flaws from the
        # particle id (1-based, as the LAMMPS atom id) and grain volume m / rho0
        self.n_tot = frac.flaws_total(self.n)
        self.eps_min = np.full(self.n, np.inf)
        self.v_grain = np.zeros(self.n)
        for mat, ix in self.groups:
            if mat.tensile_failure == "grady-kipp":
                self.v_grain[ix] = self.m[ix] / mat.rho0
                self.eps_min[ix] = frac.weakest_flaw_strain(ix + 1, self.v_grain[ix], mat)
        self.has_strength = bool(self.strong.any())
        self.fixed = (np.array(setup.fixed_velocity) if setup.fixed_velocity is not None
                      else np.zeros(self.n, bool))
        self.v_fixed = np.array(b.velocity)[self.fixed]
        self.periodic = np.array(setup.periodic, dtype=bool)
        if setup.box is not None:
            lo, hi = (np.array(setup.box[0], float), np.array(setup.box[1], float))
            if np.any(hi <= lo):
                raise InputError(f"ImpactSetup.box = {setup.box}: every hi must exceed lo")
        else:
            lo, hi = np.zeros(3), np.ones(3)
        self.lo, self.length = lo, hi - lo
        if self.dim == 1 and np.any(self.periodic[1:]):
            self.periodic = self.periodic & np.array([True, False, False])
        if gravity is not None and (np.any(self.periodic) or self.dim != 3):
            raise InputError("solver reference: self-gravity needs a 3-D open domain "
                             "(ImpactSetup.periodic all false, dimension 3)")
        skin = options.neighbour_skin * float(self.h.max())
        if np.any(self.periodic):
            need = 2.0 * (2.0 * float(self.h.max()) + skin)
            short = [k for k in np.flatnonzero(self.periodic) if self.length[k] <= need]
            if short:
                raise InputError(f"ImpactSetup.box: periodic length {self.length[short[0]]:.4g} m along axis "
                                 f"{short[0]} must exceed 2 (2 h + skin) = {need:.4g} m")
        self.nb = Neighbours(self.dim, self.periodic, self.lo, self.length, skin)
        self.kc = kern._constant(self.dim)
        self.series: dict[str, list] = {k: [] for k in SERIES}
        self.e_ext = 0.0
        self.n_fallback = 0

    # ------------------------------------------------------------------ integration

    def timestep(self, st: State, rt: Rates) -> tuple[float, int]:
        act = ~st.eroded
        speed = np.sqrt(np.einsum("ik,ik->i", st.v, st.v))
        dt_i = self.o.cfl * self.h / (rt.c + speed)
        if self.o.dt_force > 0:
            amag = np.sqrt(np.einsum("ik,ik->i", rt.a, rt.a))
            with np.errstate(divide="ignore"):
                dt_i = np.minimum(dt_i, self.o.dt_force * np.sqrt(self.h / amag))
        dt_i = np.where(act, dt_i, np.inf)
        k = int(np.argmin(dt_i))
        return float(dt_i[k]), k

    def kick(self, st: State, rt: Rates, dt: float, book: bool = False) -> None:
        """state += dt * rates. With ``book``, add the work of damping and of holding the
        fixed-velocity particles to e_ext (kinetic-energy change sum m v_mid . dv of those
        parts, v_mid the mean of the velocities before and after)."""
        if book and (rt.a_damp is not None or rt.a_held is not None):
            v_mid = st.v + 0.5 * dt * rt.a
            if rt.a_damp is not None:
                self.e_ext += dt * float(np.sum(self.m[:, None] * v_mid * rt.a_damp))
            if rt.a_held is not None:
                self.e_ext -= dt * float(np.sum(self.m[self.fixed, None] * st.v[self.fixed] * rt.a_held))
        st.v += dt * rt.a
        st.rho += dt * rt.drho
        st.e += dt * rt.de
        if self.has_strength:
            st.S += dt * rt.dS

    def wrap(self, x: np.ndarray) -> None:
        for k in np.flatnonzero(self.periodic):
            x[:, k] = self.lo[k] + np.mod(x[:, k] - self.lo[k], self.length[k])

    def ensure_neighbours(self, st: State, step: int) -> None:
        act = ~st.eroded
        if (self.o.rebuild_every and step % self.o.rebuild_every == 0) or \
                self.nb.moved(st.x, act) > 0.5 * self.nb.skin:
            self.nb.build(st.x, act, self.h)

    def step_leapfrog(self, st: State, rt: Rates, t: float, dt: float, step: int) -> Rates:
        half = 0.5 * dt
        self.kick(st, rt, half, book=True)            # v_{n+1/2}, rho, e, S half-kicked
        st.x += dt * st.v
        if self.dim < 3:
            st.x[:, self.dim:] = self.setup.body.position[:, self.dim:]
        self.wrap(st.x)
        pred = st.copy()
        self.kick(pred, rt, half)                     # predicted to t_{n+1}
        pred.v[self.fixed] = self.v_fixed
        self.plastic(pred, self.pressure(pred), final=False)
        self.ensure_neighbours(st, step)
        rt1 = self.rates(pred, t + dt)
        self.kick(st, rt1, half, book=True)
        st.v[self.fixed] = self.v_fixed
        self.plastic(st, self.pressure(st), final=True, dt=dt)
        st.eps_geo += half * (rt.geo + rt1.geo)
        return rt1

    def step_rk2(self, st: State, rt: Rates, t: float, dt: float, step: int) -> Rates:
        half = 0.5 * dt
        mid = st.copy()
        mid.x += half * st.v
        self.wrap(mid.x)
        self.kick(mid, rt, half)
        mid.v[self.fixed] = self.v_fixed
        self.plastic(mid, self.pressure(mid), final=False)
        self.ensure_neighbours(mid, step)
        rtm = self.rates(mid, t + half)
        st.x += dt * mid.v
        if self.dim < 3:
            st.x[:, self.dim:] = self.setup.body.position[:, self.dim:]
        self.wrap(st.x)
        self.kick(st, rtm, dt, book=True)
        st.v[self.fixed] = self.v_fixed
        self.plastic(st, self.pressure(st), final=True, dt=dt)
        st.eps_geo += dt * rtm.geo
        self.ensure_neighbours(st, step)
        return self.rates(st, t + dt)

    def erode(self, st: State) -> bool:
        if not self.o.erosion:
            return False
        new = np.zeros(self.n, bool)
        for mat, ix in self.groups:
            new[ix] = dmg.eroded(st.eps_geo[ix], mat)
        new &= ~st.eroded & ~self.fixed
        if new.any():
            st.eroded |= new
            st.S[new] = 0.0
            self.log.debug("eroded %d particles", int(new.sum()))
            return True
        return False

    # ------------------------------------------------------------------ diagnostics

    def diagnostics(self, st: State, rt: Rates, t: float, dt: float) -> dict[str, float]:
        m = self.m
        mom = (m[:, None] * st.v).sum(0)
        ang = (m[:, None] * np.cross(st.x, st.v)).sum(0)
        ek = 0.5 * float(np.sum(m * np.einsum("ik,ik->i", st.v, st.v)))
        ei = float(np.sum(m * st.e))
        eg = 0.5 * float(np.sum(m * rt.pot)) if rt.pot is not None else 0.0
        return {"time_s": t, "dt_s": dt, "mass_kg": float(m.sum()),
                "momentum_x_kg_m_s": mom[0], "momentum_y_kg_m_s": mom[1], "momentum_z_kg_m_s": mom[2],
                "angular_momentum_x_kg_m2_s": ang[0], "angular_momentum_y_kg_m2_s": ang[1],
                "angular_momentum_z_kg_m2_s": ang[2], "e_kin_J": ek, "e_int_J": ei, "e_grav_J": eg,
                "e_tot_J": ek + ei + eg, "e_ext_J": self.e_ext, "n_eroded": float(st.eroded.sum())}

    def append_series(self, d: dict[str, float]) -> None:
        for k in SERIES:
            self.series[k].append(float(d[k]))

    def check(self, st: State, step: int, diag: dict[str, float]) -> None:
        bad = ~(np.isfinite(st.x).all(1) & np.isfinite(st.v).all(1) & np.isfinite(st.rho)
                & np.isfinite(st.e) & np.isfinite(st.S).all((1, 2)))
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise SolverError(f"reference: non-finite state of particle {k} at step {step} "
                              f"(t = {diag['time_s']:.6g} s)", step=step, particle=k)
        neg = (st.rho <= 0) & ~st.eroded
        if neg.any():
            k = int(np.flatnonzero(neg)[0])
            raise SolverError(f"reference: density of particle {k} became {st.rho[k]:.4g} kg/m^3 at step "
                              f"{step}", step=step, particle=k)
        drift = abs(diag["e_tot_J"] - diag["e_ext_J"] - self.e0)
        if drift > self.o.energy_blowup * self.e_scale:
            spec = 0.5 * np.einsum("ik,ik->i", st.v, st.v) + st.e
            k = int(np.argmax(np.where(st.eroded, -np.inf, spec)))
            raise SolverError(f"reference: energy blow-up at step {step}: |E_tot - E_ext - E_0| = {drift:.4g} J "
                              f"exceeds {self.o.energy_blowup} x {self.e_scale:.4g} J; largest specific energy "
                              f"{spec[k]:.4g} J/kg at particle {k}", step=step, particle=k)

    def snapshot(self, st: State, rt: Rates, step: int, t: float) -> Snapshot:
        return Snapshot(step=step, time=t, position=st.x, velocity=st.v, density=st.rho, energy=st.e,
                        damage=st.D, pressure=self.pressure(st), plastic_strain=st.eps_p, eroded=st.eroded,
                        gravity_acceleration=rt.a_grav, deviatoric_stress=st.S)

    # ------------------------------------------------------------------ main loop

    def initial_state(self) -> State:
        b = self.setup.body
        x = np.array(b.position, dtype=float)
        self.wrap(x)
        n = self.n
        return State(x=x, v=np.array(b.velocity, dtype=float), rho=np.array(b.density, dtype=float),
                     e=np.array(b.energy, dtype=float), S=np.zeros((n, 3, 3)), eps_p=np.zeros(n),
                     D=np.array(b.damage, dtype=float), eps_geo=np.zeros(n),
                     eroded=(np.array(b.flags) & 2).astype(bool))

    def run(self) -> SolverResult:
        o, ctx = self.o, self.ctx
        t_out = o.t_end / o.n_snapshots
        wall0 = self._wall0 = _time.perf_counter()
        self._wall_before = 0.0  # wall time of the run's parts before a resume (s)
        sink = ctx.snapshot_sink or (lambda s: None)
        if ctx.resume and ctx.last_snapshot is not None:
            st, rt, step, t, k_out = self.restore(ctx.last_snapshot)
            self.nb.build(st.x, ~st.eroded, self.h)
            if self._builds_before is not None:  # the lists rebuilt here stand for those of the checkpoint
                self.nb.n_builds = self._builds_before
            self.log.info("reference: resumed at step %d, t = %.6g s", step, t)
            step0 = step
        else:
            st = self.initial_state()
            step, t, k_out = 0, 0.0, 0
            self.nb.build(st.x, ~st.eroded, self.h)
            rt = self.rates(st, 0.0)
            diag = self.diagnostics(st, rt, 0.0, 0.0)
            self.e0 = diag["e_tot_J"]
            e_grav_full = 0.0
            if self.gravity is not None:  # the scale counts gravity at full strength (ramp = 1)
                e_grav_full = 0.5 * float(np.sum(self.m * self.gravity.compute(st.x, self.m)[1]))
            self.e_scale = max(diag["e_kin_J"] + abs(diag["e_int_J"]) + max(abs(diag["e_grav_J"]),
                                                                            abs(e_grav_full)), 1e-300)
            self.append_series(diag)
            sink(self.snapshot(st, rt, 0, 0.0))
            if o.checkpoint_every:
                self.checkpoint(st, rt, 0, 0.0, 0)
            step0 = 0
        t_ramp = self.gravity.options.t_ramp if self.gravity is not None else 0.0
        stepper = self.step_leapfrog if o.integrator == "leapfrog" else self.step_rk2
        last = self.snapshot(st, rt, step, t)
        reason = "t_end"
        bar = SimTimeBar("impact (reference)", o.t_end, t, step, enabled=ctx.progress)
        try:
            while t < o.t_end * (1 - 1e-12):
                if step >= o.max_steps:
                    reason = "max_steps"
                    self.log.warning("reference: stopped at max_steps = %d (t = %.6g s)", o.max_steps, t)
                    break
                dt, kmin = self.timestep(st, rt)
                if dt < o.dt_min or not math.isfinite(dt) and (~st.eroded).any():
                    raise SolverError(f"reference: time step {dt:.4g} s below dt_min = {o.dt_min:.4g} s at step "
                                      f"{step}, set by particle {kmin}", step=step, particle=kmin)
                t_next = (k_out + 1) * t_out
                if not math.isfinite(dt) or t + dt >= t_next * (1 - 1e-12):
                    dt = t_next - t
                rt = stepper(st, rt, t, dt, step)
                step += 1
                out = t + dt >= t_next * (1 - 1e-12)
                t_prev, t = t, (t_next if out else t + dt)
                self.ramp_work(rt, t_prev, t)
                if self.erode(st):
                    self.nb.build(st.x, ~st.eroded, self.h)
                    rt = self.rates(st, t)
                diag = self.diagnostics(st, rt, t, dt)
                self.append_series(diag)
                self.check(st, step, diag)
                bar.update(t, step)
                at_rest = self.at_rest(st, rt, t, t_ramp)
                if out or at_rest:
                    k_out += 1
                    last = self.snapshot(st, rt, step, t)
                    sink(last)
                    if o.checkpoint_every and k_out % o.checkpoint_every == 0:
                        self.checkpoint(st, rt, step, t, k_out)
                    why = ctx.should_stop(last) if ctx.should_stop is not None else None
                    if why:
                        reason = why
                        self.log.info("reference: stopped at t = %.6g s (step %d): %s", t, step, why)
                        break
                if at_rest:
                    reason = "at_rest"
                    self.log.info("reference: nothing moves any more at t = %.6g s (step %d)", t, step)
                    break
        finally:
            bar.close()
        if last.step != step:
            last = self.snapshot(st, rt, step, t)
            sink(last)
        wall = _time.perf_counter() - wall0
        nsteps = step - step0
        summary = {"n_steps": step, "wall_s": self._wall_before + wall, "stop_reason": reason,
                   "particle_steps_per_s": self.n * nsteps / wall if wall > 0 else 0.0,
                   "n_neighbour_builds": self.nb.n_builds, "n_pairs": int(self.nb.i.size),
                   "n_eroded": int(st.eroded.sum()),
                   "gradient_correction": bool(self.o.gradient_correction),
                   "n_gradient_fallback": self.n_fallback,
                   "energy_drift_rel": (self.series["e_tot_J"][-1] - self.series["e_ext_J"][-1] - self.e0)
                   / self.e_scale}
        ts = {k: np.array(v) for k, v in self.series.items()}
        self.log.info("reference: %d steps in %.1f s (%.3g particle-steps/s), %s", nsteps, wall,
                      summary["particle_steps_per_s"], reason)
        return SolverResult(final=last, n_steps=step, timeseries=ts, summary=summary)

    def ramp_work(self, rt: Rates, t0: float, t1: float) -> None:
        """Energy put in by switching gravity on: E_grav = f(t) W(x), so the ramp adds
        (f(t1) - f(t0)) W; counted in e_ext_J like the work of pistons."""
        if self.gravity is None or rt.pot is None:
            return
        f0, f1 = self.gravity.ramp(t0), self.gravity.ramp(t1)
        if f1 != f0 and f1 > 0:
            self.e_ext += (f1 - f0) * 0.5 * float(np.sum(self.m * rt.pot)) / f1

    def at_rest(self, st: State, rt: Rates, t: float, t_ramp: float) -> bool:
        """Nothing moves: every free particle slower than stop_speed, and the current
        accelerations could not change that before t_end."""
        if self.o.stop_speed <= 0 or t < t_ramp:
            return False
        free = ~self.fixed & ~st.eroded
        if not free.any():
            return True
        vmax = float(np.sqrt(np.einsum("ik,ik->i", st.v[free], st.v[free]).max()))
        amax = float(np.sqrt(np.einsum("ik,ik->i", rt.a[free], rt.a[free]).max()))
        return vmax < self.o.stop_speed and vmax + amax * (self.o.t_end - t) < self.o.stop_speed
