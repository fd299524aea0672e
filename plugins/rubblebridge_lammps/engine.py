"""The run loop shared by ``lammps-smd`` and ``lammps-peri`` (LAMMPS Python API, one
:class:`~.session.Session` per run; MACHDYN's stress read back by :mod:`.smd_stress`; restarts
by :mod:`.restart_state`).

Time: MACHDYN's ``fix smd/adjust_dt`` changes dt every step, which makes
thermo ``time`` wrong; the elapsed time is the fix's scalar (it accumulates
dt). PERI runs a fixed dt and t = step * dt.
"""

from __future__ import annotations

import logging
import math
import time
from pathlib import Path

import numpy as np

from rubblebridge.backends import GravityBackend, StageContext
from rubblebridge.errors import InputError, SolverError
from rubblebridge.model import ImpactSetup, Snapshot, SolverResult
from rubblebridge.progress import SimTimeBar

from . import _mpi, script
from .capture import fd_capture
from .gravity import GravityCoupler, raise_gravity_error
from .materials import failure_strain
from .restart_state import prepare_files, restart_name, save_state
from .session import Session, attach_gravity, emit_snapshot, gather_by_tag
from .smd_stress import det_f_from_green_strain, machdyn_stress, ulsph_stress

log = logging.getLogger("rubblebridge.lammps")

FRACTURE_FIX = "rbbonds"


class Runner:
    """Drives one run: setup, gravity, cadence, snapshots, restarts, result."""

    def __init__(self, engine: str, options, setup: ImpactSetup, gravity: GravityBackend | None,
                 ctx: StageContext):
        self.engine, self.o, self.setup, self.gravity, self.ctx = engine, options, setup, gravity, ctx
        self.log = ctx.log if ctx.log is not None else log
        self.layout = script.make_layout(setup, engine, options)
        self.n = setup.body.n
        self.workdir = Path(ctx.workdir)
        self.rank, self.size = _mpi.rank_size()
        self.series: dict[str, list[float]] = {}
        self.stop_reason = "t_end"
        self.last_position = np.array(setup.body.position, copy=True)
        self.last_velocity = np.array(setup.body.velocity, copy=True)
        mats = setup.materials
        self.eps_f_type = np.array([failure_strain(mats[k], getattr(options, "failure_plastic_strain", None))
                                    for k in self.layout.type_material])

    # -- helpers -----------------------------------------------------------------------
    def elapsed(self) -> float:
        if self.engine == "smd":
            return self.t_offset + self.s.fix_scalar(script.DT_FIX)
        return self.t_offset + (self.s.step() - self.step0) * self.s.dt()


    def _write_restart(self, k: int) -> None:
        every = self.o.restart_every
        if every and k % every:
            return
        name = restart_name(self.s.step())
        self.s.cmd(f"write_restart {self._rank0_workdir / name}")
        if self.rank == 0:
            st = {"file": name, "k": k, "time": self.elapsed(), "step": self.s.step(),
                  "t_offset": self.t_offset if self.engine == "peri" else 0.0,
                  "step0": self.step0,
                  # observables and counters so far: a resumed run continues them (rubblebridge, not LAMMPS)
                  "series": self.series, "counters": self._counters()}
            save_state(self.workdir, self._rank0_workdir, name, st)

    # -- main --------------------------------------------------------------------------
    def run(self) -> SolverResult:
        o, setup = self.o, self.setup
        wall0 = time.perf_counter()
        if self.layout.notes and self.rank == 0:
            self.log.warning("LAMMPS %s/%s material mapping approximations:\n  - %s", self.engine,
                             self.layout.pair, "\n  - ".join(self.layout.notes))
        state, data, self._rank0_workdir = prepare_files(setup, self.layout, self.workdir, self.ctx.resume,
                                                         o.box_padding)
        self.s = Session(self.workdir)
        self._prior: dict[str, float] = {}
        self._wall0 = self._wall_run0 = wall0
        try:
            return self._run(state, data, wall0)
        finally:
            self.s.close()

    def _run(self, state, data: Path, wall0: float) -> SolverResult:
        o, setup, s = self.o, self.setup, self.s
        restart = None if state is None else str(self._rank0_workdir / state["file"])
        s.cmds(script.setup_commands(setup, self.layout, o, str(data), restart_path=restart))
        if self.engine == "smd" and state is None and np.any(setup.body.energy != 0):
            self._set_initial_energy()
        self.fracture_uncounted = self._fracture_tally() if self.engine == "peri" else None
        self.coupler = None
        if self.gravity is not None:
            self.coupler = GravityCoupler(s, self.gravity, self.engine, self.n, time_fn=self.elapsed)
            attach_gravity(s, self.coupler, o.gravity_every)
        self.t_offset = 0.0
        self.step0 = 0
        k = 1
        self.resumed = state is not None
        if state is not None:
            k = int(state["k"]) + 1
            self.t_offset = float(state.get("t_offset", 0.0))
            self.step0 = int(state.get("step0", 0))
            self.series = {k2: list(v) for k2, v in state.get("series", {}).items()}
            self._prior = dict(state.get("counters", {}))
            self.log.info("resuming LAMMPS from %s (t = %.6g s, step %d)", state["file"], state["time"],
                          state["step"])
        before, after = script.peri_separation_commands(setup, self.layout) if state is None else ([], [])
        s.cmds(before + after)
        s.cmd("run 0 post no")
        self._raise_gravity_error()
        if self.coupler is not None:  # the setup call is not part of the run (on resume its step is > 0)
            self.coupler.seconds_in_run = 0.0
        t_snap = o.t_end / o.n_snapshots
        final = None
        last_step = -1
        if state is None:
            final = self.snapshot()
            self._emit(final)
            last_step = s.step()
        wall_run0 = self._wall_run0 = time.perf_counter()
        bar = SimTimeBar(f"impact ({self.engine}/{self.layout.pair})", o.t_end, self.elapsed(), s.step(),
                         enabled=self.ctx.progress and self.rank == 0)
        try:
            final, last_step = self._loop(k, t_snap, final, last_step, bar)
        finally:
            bar.close()
        self._last_emitted_step = last_step
        return self._result(final, wall0, wall_run0)

    def _loop(self, k, t_snap, final, last_step, bar):
        o, s = self.o, self.s
        dt_max = 0.0
        while k <= o.n_snapshots:
            t_next = k * t_snap
            t = self.elapsed()
            step = s.step()
            if t >= t_next * (1 - 1e-12):
                if last_step != step:
                    final = self.snapshot()
                    last_step = step
                    self._emit(final)
                    self._write_restart(k)
                    why = _mpi.stop_reason(self.ctx, final)
                    if why:
                        self.stop_reason = why
                        self.log.info("LAMMPS: stopped at t = %.6g s: %s", t, why)
                        break
                k += 1
                continue
            if step >= o.max_steps:
                self.stop_reason = "max_steps"
                self.log.warning("LAMMPS: max_steps = %d reached at t = %.6g s before t_end = %.6g s",
                                 o.max_steps, t, o.t_end)
                if last_step != step:
                    final = self.snapshot()
                    self._emit(final)
                    last_step = step
                break
            dt = s.dt()
            remaining = t_next - t
            if not (self.engine == "smd" and step == 0):
                dt_max = max(dt_max, dt)   # MACHDYN's dt jumps (TLSPH contact): plan with the largest seen
            # fix smd/adjust_dt sets dt = 1e-16 at step 0: take one step to learn the real dt
            first_smd = self.engine == "smd" and step == 0
            if first_smd or dt <= 0:
                nrun = 1
            elif remaining <= dt * (1 + 1e-9):
                nrun = 1
                if self.engine == "smd" and remaining < dt:
                    # land on the snapshot time: MACHDYN accumulates update->dt, then re-adjusts it
                    s.cmd(f"timestep {script._f(remaining)}")
            elif self.engine == "peri":   # fixed dt that divides the snapshot interval
                nrun = max(1, int(round(remaining / dt)))
            elif remaining <= 2.0 * dt:
                nrun = 1
            elif remaining <= 2.0 * dt_max:
                nrun = 1
            else:  # MACHDYN's dt may grow within a chunk: aim short, then land with the step above
                nrun = max(1, int(math.floor(0.5 * remaining / dt_max)))
            nrun = int(min(nrun, o.chunk_steps, o.max_steps - step))
            s.cmd(f"run {nrun} pre no post no")
            self._raise_gravity_error()
            bar.update(self.elapsed(), s.step())
        return final, last_step

    def _result(self, final, wall0, wall_run0) -> SolverResult:
        s = self.s
        if self._last_emitted_step != s.step():
            final = self.snapshot()
            self._emit(final)
        c = _mpi.comm()
        if c is not None and self.size > 1:
            final = c.bcast(final, root=0)
        cnt = self._counters()  # the whole run: this part plus the interrupted ones before a resume
        wall_run = cnt["wall_run_s"]
        summary = {"n_particles": self.n, "n_steps": s.step(), "t_end_s": self.elapsed(),
                   "stop_reason": self.stop_reason,
                   # MACHDYN / PERI restart files do not hold the whole material state (MAPPING.md):
                   # a resumed run continues close to, not exactly on, the uninterrupted one
                   "resumed": bool(getattr(self, "resumed", False)),
                   "resumed_exact": not getattr(self, "resumed", False),
                   "wall_s": cnt["wall_s"], "wall_run_s": wall_run, "n_ranks": self.size,
                   "n_eroded": int(final.eroded.sum()) if final.eroded is not None else 0}
        if self.engine == "peri":
            if self.fracture_uncounted:
                summary["e_fracture_uncounted"] = self.fracture_uncounted
            elif self.series.get("e_fracture_J"):
                summary["e_fracture_J"] = self.series["e_fracture_J"][-1]
                summary["e_fracture_stored_J"] = self.series["e_fracture_stored_J"][-1]
                summary["n_bonds_broken"] = int(round(self.series["n_bonds_broken"][-1]))
        if self.coupler is not None:
            summary["gravity_callback_s"] = cnt["gravity_callback_s"]
            summary["gravity_calls"] = cnt["gravity_calls"]
            summary["gravity_backend_s"] = cnt["gravity_backend_s"]
            summary["gravity_share_of_run"] = cnt["gravity_in_run_s"] / wall_run if wall_run > 0 else 0.0
        ts = {k2: np.asarray(v) for k2, v in self.series.items()}
        return SolverResult(final=final, n_steps=s.step(), timeseries=ts, summary=summary, log=s.text())

    def _counters(self) -> dict[str, float]:
        """Wall times (s) and gravity counters of the run so far, including the parts before a
        resume (stored with each restart); the work redone after a restart is counted once."""
        p, now = self._prior, time.perf_counter()
        c = {"wall_s": p.get("wall_s", 0.0) + now - self._wall0,
             "wall_run_s": p.get("wall_run_s", 0.0) + now - self._wall_run0}
        if self.coupler is not None:
            g = self.coupler
            c.update(gravity_callback_s=p.get("gravity_callback_s", 0.0) + g.seconds,
                     gravity_calls=int(p.get("gravity_calls", 0)) + g.calls,
                     gravity_backend_s=p.get("gravity_backend_s", 0.0) + g.backend_seconds,
                     gravity_in_run_s=p.get("gravity_in_run_s", 0.0) + g.seconds_in_run)
        return c

    def _set_initial_energy(self) -> None:
        e = self.s.lmp.numpy.extract_atom("esph")
        tag = self.s.atom("id").astype(np.int64)
        b = self.setup.body
        e[: len(tag)] = b.energy[tag - 1] * b.mass[tag - 1]

    def _raise_gravity_error(self) -> None:
        raise_gravity_error(self.coupler)

    def _emit(self, snap: Snapshot | None) -> None:
        emit_snapshot(self.ctx, self.size, self.rank, snap)

    # -- snapshot ----------------------------------------------------------------------
    def snapshot(self) -> Snapshot | None:
        s = self.s
        arrs = {"x": s.atom("x", 3), "v": s.atom("v", 3), "type": s.atom("type").astype(np.int64)}
        if self.engine == "smd":
            if self.layout.pair == "tlsph":  # current density = m / (V0 det F)
                detf = det_f_from_green_strain(s.compute_array("rbstrain")) if s.step() > 0 else None
                if detf is None:
                    detf = np.ones(s.nlocal())
                arrs["rho"] = s.atom("rmass") / (s.atom("vfrac") * detf)
            else:
                arrs["rho"] = s.compute_atom("rbrho")
            arrs.update(esph=s.atom("esph"), rmass=s.atom("rmass"),
                        mol=s.atom("molecule").astype(np.int64), eps=s.atom("eff_plastic_strain"),
                        dam=s.atom("damage"))
            if self.layout.pair == "tlsph":
                arrs["sig"] = s.compute_array(script.STRESS_COMPUTE)[:, :6]
            else:
                arrs["dev6"] = np.array(s.lmp.numpy.extract_atom("smd_stress", nelem=s.nlocal(), dim=6), copy=True)
        else:
            arrs.update(rho=s.atom("rmass"), dam=s.compute_atom("rbdam"))
        g = gather_by_tag(s, arrs, self.n)
        t = self.elapsed()
        step = s.step()
        e_grav = self._e_grav()                 # collective
        e_pair = self._peri_pair_energy() if self.engine == "peri" else 0.0   # collective
        frac = self._fracture_row() if self.engine == "peri" else {}            # collective
        acc = self.coupler.field_by_id() if self.coupler is not None else None  # collective
        if g is None:
            return None
        b = self.setup.body
        present = g["present"]
        pos = np.where(present[:, None], g["x"], self.last_position)
        vel = np.where(present[:, None], g["v"], 0.0)
        if not np.all(np.isfinite(pos[present])) or not np.all(np.isfinite(vel[present])):
            bad = int(np.flatnonzero(~np.isfinite(pos).all(1) | ~np.isfinite(vel).all(1))[0])
            raise SolverError(f"LAMMPS state became non-finite at step {step} (particle {bad})", step=step,
                              particle=bad)
        self.last_position = pos
        eroded = ~present
        if self.engine == "smd":
            eroded = eroded | (g["mol"] < 0)
            density = np.where(present, g["rho"], b.density)
            energy = np.where(present, g["esph"] / np.where(g["rmass"] > 0, g["rmass"], 1.0), 0.0)
            eps = g["eps"]
            if self.layout.pair == "tlsph":
                damage = np.clip(g["dam"], 0.0, 1.0)
            else:  # ULSPH has no damage: documented proxy
                eps_f = self.eps_f_type[np.clip(g["type"] - 1, 0, len(self.eps_f_type) - 1)]
                damage = np.clip(eps / eps_f, 0.0, 1.0)
            damage = np.where(eroded, 1.0, damage)
            e_int = float(np.sum(g["esph"][present]))
            # the stress MACHDYN applied (absent atoms: 0)
            pressure, dev = (machdyn_stress(g["sig"]) if self.layout.pair == "tlsph" else
                             ulsph_stress(g["rho"], g["type"], g["dev6"], self.layout))
            pressure = np.where(present, pressure, 0.0)
            dev = np.where(present[:, None, None], dev, 0.0)
        else:
            density = np.where(present, g["rho"], b.density)
            energy = np.zeros(self.n)
            eps = None
            damage = np.clip(np.where(present, g["dam"], 1.0), 0.0, 1.0)
            e_int = e_pair
            pressure = dev = None
        m = b.mass
        e_kin = float(0.5 * np.sum(m[present] * np.einsum("ij,ij->i", vel[present], vel[present])))
        mom = (m[present, None] * vel[present]).sum(0)
        row = {"time_s": t, "step": float(step), "dt_s": s.dt(), "mass_kg": float(m[present].sum()),
               "momentum_x_kg_m_s": mom[0], "momentum_y_kg_m_s": mom[1], "momentum_z_kg_m_s": mom[2],
               "e_kin_J": e_kin, "e_int_J": e_int, "e_grav_J": e_grav, "e_tot_J": e_kin + e_int + e_grav,
               "n_eroded": float(eroded.sum()), **frac}
        # a resumed run may take again the snapshot its restart was written at: one row per step
        again = bool(self.series.get("step")) and self.series["step"][-1] == float(step)
        for k2, v in row.items():
            col = self.series.setdefault(k2, [])
            if again and col:
                col[-1] = float(v)
            else:
                col.append(float(v))
        return Snapshot(step=step, time=t, position=pos, velocity=vel, density=density, energy=energy,
                        damage=damage, pressure=pressure, plastic_strain=eps, eroded=eroded,
                        gravity_acceleration=acc, deviatoric_stress=dev)

    def _e_grav(self) -> float:
        if self.coupler is None:
            return 0.0
        return self.coupler.energy_total()

    def _peri_pair_energy(self) -> float:
        """PERI strain energy (J) as LAMMPS tallies it (pair energy of the last thermo step).
        PERI tallies energy densities (J/m^3) per atom: times the particle volume (uniform on
        the lattice bodies PERI runs; the mean volume otherwise)."""
        try:
            e = self.s.thermo("evdwl")
        except Exception:
            return 0.0
        b = self.setup.body
        return e * float(np.mean(b.mass / b.density))

    def _fracture_tally(self) -> str | None:
        """Add fix rubble/peri/bonds (the compiled plugin), which tallies the energy of each bond
        pair peri/pmb breaks; returns None, or why the fracture energy is not counted."""
        if self.layout.pair != "pmb":
            return (f"pair_style peri/{self.layout.pair}: the broken-bond energy is tallied for peri/pmb only "
                    "(a state-based energy has no per-bond share)")
        from .build import PluginBuildError, plugin_path

        try:
            path = plugin_path()
        except PluginBuildError as e:
            why = f"the broken-bond energy is not counted: {e}"
            if self.rank == 0:
                self.log.warning("lammps-peri: %s", why)
            return why
        vals = {}
        for line in self.layout.coeffs:   # "i j c delta s0 alpha"
            f = line.split()
            vals[(int(f[0]), int(f[1]))] = (f[2], f[3])
        nt = self.layout.ntypes
        args = " ".join(" ".join(vals[(i, j)]) for i in range(1, nt + 1) for j in range(i, nt + 1))
        mobile = "rbmobile" if script.fixed_velocity_groups(self.setup) else "all"
        self.s.cmd(f"plugin load {path}")
        self.s.cmd(f"fix {FRACTURE_FIX} {mobile} rubble/peri/bonds {args}")
        return None

    def _fracture_row(self) -> dict[str, float]:
        """e_fracture_J (energy the broken bonds took out of KE + PE: stored energy at the break
        minus the kinetic energy their last force gave in the following half kick), its stored
        part, and the broken bonds; bonds broken in the step just taken are still in PE."""
        if self.fracture_uncounted:
            return {}
        lammps = _mpi.lammps_module()

        def vec(k: int) -> float:
            with fd_capture(self.s.out):
                return float(self.s.lmp.numpy.extract_fix(FRACTURE_FIX, lammps.LMP_STYLE_GLOBAL,
                                                          lammps.LMP_TYPE_VECTOR, nrow=k))

        # e_bonds_J: the intact bonds' energy by the pair's expression (equals e_int_J without contacts)
        return {"e_fracture_J": vec(0), "e_fracture_stored_J": vec(1), "n_bonds_broken": vec(2),
                "e_bonds_J": vec(3)}


def check_supported(setup: ImpactSetup) -> None:
    """Raise InputError for setups LAMMPS cannot express (1-D)."""
    if setup.dimension != 3:
        raise InputError(f"ImpactSetup.dimension = {setup.dimension}: LAMMPS MACHDYN/PERI run 3-D only")
