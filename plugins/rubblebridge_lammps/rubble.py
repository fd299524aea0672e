"""``lammps-rubble``: the published material model (MODEL.md §7-8) in LAMMPS, through the
compiled plugin of ``src/`` (pair style + fix ``rubble/sph``), driven by the Python API.

The plugin implements the discretisation of the reference solver
(:mod:`rubblebridge_reference._solver`) operation by operation: cubic B-spline kernel with
h_ij = (h_i + h_j)/2, continuity, symmetric momentum and energy with Monaghan viscosity,
the corrected velocity gradient L M^-1 (plain gradient where M is near-singular, counted),
Jaumann rate with radial return, Mie-Grueneisen (both branches, energy term), Collins
strength, Ivanov damage, p >= 0 at D = 1, erosion on the geometric strain, the leapfrog
with predicted state and the Courant step dt = min(cfl h / (c + |v|), dt_force sqrt(h/|a|)).
Started from the same state with the same options, both engines agree to round-off on the
first steps (tests/test_lammps_rubble.py).

Self-gravity: any gravity backend through ``fix external pf/callback`` (positions gathered
over the ranks), with a refresh policy. Self-gravity changes on the free-fall time (~10^3 s),
the SPH step is ~1e-4 s, so the field is held (the force on each atom is its mass times the
held acceleration, scaled by the ramp) and re-evaluated when, since the last evaluation,

* the mass-weighted rms displacement relative to the bulk motion exceeds
  ``gravity_refresh`` h (default 0.05), or
* any particle moved more than ``gravity_refresh_max`` h (default 2: fast ejecta), or
* ``gravity_refresh_steps`` steps have passed (default 50; 1 = every step).

Error bound: a particle displaced by d in the field of a body of radius R sees its held
acceleration off by ~ d / R of the largest field (the field gradient is ~ a_max / R), and a
neighbour of mass m moved by d at distance r changes the field by ~ 2 G m d / r^3, i.e.
~ 2 (m/M) (R/h)^2 (d/h) of a_max at r = h: at the defaults ~1e-3 for the bulk of the mass;
measured against every-step gravity in tests/test_lammps_rubble.py and
benchmarks/lammps_rubble.py (README).

Time: the fix accumulates its own time (global vector element 0) and lands exactly on every
snapshot time (``fix_modify ... tstop``); LAMMPS's own ``time`` is not used.
"""

from __future__ import annotations

import json
import logging
import math
import shutil
import time
from pathlib import Path

import numpy as np

from rubblebridge.backends import StageContext
from rubblebridge.errors import InputError, SolverError
from rubblebridge.model import ImpactSetup, Material, Snapshot, SolverResult

from . import _mpi, script
from .engine import RESTART_STATE, Session, emit_snapshot, gather_by_tag, prepare_files, raise_gravity_error
from .gravity import GravityCoupler
from .options import LammpsRubbleOptions

log = logging.getLogger("rubblebridge.lammps.rubble")

FIX = "rbsph"
#: file name of the plugin in an export folder
PLUGIN_NAME = "rubble.so"
#: columns of the fix's per-atom state (src/rubble_state.h, same order)
COLUMNS = ("rho", "e", "sxx", "syy", "szz", "sxy", "sxz", "syz", "eps_p", "damage", "eps_geo", "eroded",
           "held", "drho", "de", "dsxx", "dsyy", "dszz", "dsxy", "dsxz", "dsyz", "geo_rate", "c", "p",
           "vpx", "vpy", "vpz", "rho_p", "e_p", "spxx", "spyy", "spzz", "spxy", "spxz", "spyz",
           "fpx", "fpy", "fpz", "vfx", "vfy", "vfz", "geo_old", "fallback")
COL = {k: i for i, k in enumerate(COLUMNS)}
#: the fix's global vector
VEC_TIME, VEC_DT, VEC_EEXT, VEC_FALLBACK, VEC_ERODED, VEC_DTRAW = range(6)
#: Frobenius condition number ||M|| ||M^-1|| above which the gradient correction falls back
KAPPA_MAX = 100.0
_EOS = {"mie-gruneisen": "mie-gruneisen", "linear": "linear"}


def _material_coeff(m: Material) -> str:
    vals = (m.rho0, m.gamma, m.C1, m.S1, m.shear_modulus, m.Y_i0, m.mu_i, m.Y_M, m.Y_d0, m.mu_d, m.Y_d_lim,
            m.eps_fc, m.B, m.p_c, m.eps_ero, m.yield_stress)
    return f"{_EOS[m.eos]} {m.strength} " + " ".join(repr(float(v)) for v in vals)


def make_layout(setup: ImpactSetup, options) -> script.Layout:
    """Atom types as the other LAMMPS backends (1 + body_id * n_materials + material_id)."""
    script.check_setup(setup)
    b = setup.body
    nmat = len(setup.materials)
    types = 1 + b.body_id.astype(np.int64) * nmat + b.material_id.astype(np.int64)
    ntypes = 2 * nmat
    type_material = tuple(t % nmat for t in range(ntypes))
    coeffs = tuple(f"{t} {t} {_material_coeff(setup.materials[type_material[t - 1]])}"
                   for t in range(1, ntypes + 1))
    return script.Layout(engine="smd", pair="rubble", types=types, molecule=b.pebble_id.astype(np.int64) + 2,
                         ntypes=ntypes, type_material=type_material, dx=float(b.spacing),
                         h_max=float(b.h.max()), notes=(), coeffs=coeffs)


def setup_commands(setup: ImpactSetup, layout: script.Layout, options, data_path: str | None,
                   plugin: str, *, restart_path: str | None = None) -> list[str]:
    """Commands up to the pair style (the gravity fix and fix rubble/sph come after)."""
    bnd = " ".join("p" if p else "m" for p in setup.periodic)
    skin = options.neighbor_skin * layout.dx
    c = ["units si", "dimension 3", f"boundary {bnd}", "atom_style smd", "atom_modify map array",
         "newton off", f"neighbor {script._f(skin)} bin", "neigh_modify every 1 delay 0 check yes",
         f"plugin load {plugin}"]
    c.append(f"read_restart {restart_path}" if restart_path is not None else f"read_data {data_path}")
    groups = script.fixed_velocity_groups(setup)
    c += [g[2] for g in groups]
    if groups:
        c.append("group rbheld union " + " ".join(g[0] for g in groups))
    nt = layout.ntypes
    c.append("group rbtarget type " + " ".join(str(t) for t in range(1, nt // 2 + 1)))
    c.append("group rbprojectile type " + " ".join(str(t) for t in range(nt // 2 + 1, nt + 1)))
    corr = 1 if options.gradient_correction else 0
    c.append(f"pair_style rubble/sph {script._f(options.alpha)} {script._f(options.beta)} "
             f"{script._f(options.av_eta)} {corr} {script._f(KAPPA_MAX)}")
    c += [f"pair_coeff {s}" for s in layout.coeffs]
    return c


def fix_command(setup: ImpactSetup, options) -> str:
    held = " held rbheld" if script.fixed_velocity_groups(setup) else ""
    return (f"fix {FIX} all rubble/sph cfl {script._f(options.cfl)} dt_force {script._f(options.dt_force)} "
            f"erosion {1 if options.erosion else 0}{held}")


class RefreshingGravity(GravityCoupler):
    """GravityCoupler that re-evaluates the field only when the particles moved more than
    ``refresh`` h (relative to the mass-weighted mean displacement) or every ``steps`` calls,
    and otherwise applies the held accelerations (by atom id)."""

    def __init__(self, session, gravity, n: int, *, time_fn, h_min: float, refresh: float, refresh_max: float,
                 steps: int):
        super().__init__(session, gravity, "smd", n, time_fn=time_fn)
        self.limit = refresh * h_min
        self.limit_max = refresh_max * h_min
        self.steps = steps
        self.x_ref: np.ndarray | None = None    # positions (by id) at the last evaluation
        self.acc_all: np.ndarray | None = None  # held accelerations (by id), every rank
        self.pot_all: np.ndarray | None = None
        self.since = 0
        self.refreshes = 0

    def _need(self, tags, xl, m) -> bool:
        if self.x_ref is None or self.since + 1 >= self.steps:
            return True
        d = xl - self.x_ref[tags - 1]
        sums = np.concatenate([(m[:, None] * d).sum(0), [float(m.sum())]])
        if self.size > 1:
            sums = self.comm.allreduce(sums)
        bulk = sums[:3] / sums[3] if sums[3] > 0 else np.zeros(3)
        d2 = np.einsum("ik,ik->i", d - bulk, d - bulk)
        loc = np.array([float(np.sum(m * d2)), float(d2.max()) if len(d2) else 0.0])
        if self.size > 1:
            tot = self.comm.allreduce(loc[0])
            worst = self.comm.allreduce(loc[1], op=_mpi.mpi().MAX)
        else:
            tot, worst = loc
        rms = np.sqrt(tot / sums[3]) if sums[3] > 0 else 0.0
        return rms > self.limit or np.sqrt(worst) > self.limit_max

    def __call__(self, caller, ntimestep, nlocal, tag, x, f):
        nlocal = int(nlocal)
        tags = np.asarray(tag[:nlocal], dtype=np.int64)
        xl = np.asarray(x[:nlocal], dtype=np.float64)
        m, scale = self._masses(nlocal)
        if not self._need(tags, xl, m):
            t0 = time.perf_counter()
            f[:nlocal] = scale[:, None] * self.acc_all[tags - 1] * self._ramp_ratio()
            self._local_energy = float(0.5 * np.sum(m * self.pot_all[tags - 1])) * self._ramp_ratio()
            self.s.lmp.fix_external_set_energy_global(script.GRAVITY_FIX, self._local_energy)
            self.since += 1
            dt = time.perf_counter() - t0
            self.seconds += dt
            self.seconds_in_run += dt if ntimestep > 0 else 0.0
            self.calls += 1
            return
        super().__call__(caller, ntimestep, nlocal, tag, x, f)
        if self.error is not None:
            return
        self.t_ref = self.time_fn()
        self.x_ref = self.X.copy()   # positions of all atoms (by id) at this evaluation, every rank
        self.since = 0
        self.refreshes += 1

    def _collect(self, tags, acc, pot) -> None:
        """The field of every atom (by id) on every rank: atoms change ranks while it is held."""
        buf = np.zeros((self.n, 4))
        if self.size > 1:
            from .gravity import allgather_by_id  # noqa: PLC0415

            allgather_by_id(self.comm, tags, np.column_stack([acc, pot]), buf)
        else:
            buf[tags - 1, :3], buf[tags - 1, 3] = acc, pot
        self.acc_all, self.pot_all = buf[:, :3], buf[:, 3]
        self.last_acc, self.last_pot = self.acc_all, self.pot_all

    def _ramp_ratio(self) -> float:
        """The held field was evaluated with the ramp factor at t_ref; scale it to now."""
        f_ref = self.gravity.ramp(self.t_ref)
        return self.gravity.ramp(self.time_fn()) / f_ref if f_ref > 0 else 1.0


class RubbleRunner:
    """One run of the plugin on an ImpactSetup: snapshots, restarts, result."""

    def __init__(self, options: LammpsRubbleOptions, setup: ImpactSetup, gravity, ctx: StageContext,
                 plugin: Path):
        self.o, self.setup, self.gravity, self.ctx, self.plugin = options, setup, gravity, ctx, plugin
        self.log = ctx.log if ctx.log is not None else log
        self.layout = make_layout(setup, options)
        self.n = setup.body.n
        self.workdir = Path(ctx.workdir)
        self.rank, self.size = _mpi.rank_size()
        self.series: dict[str, list[float]] = {}
        self.last_position = np.array(setup.body.position, copy=True)
        self.fallback_max = 0
        self._prior: dict[str, float] = {}
        self._wall0 = time.perf_counter()

    # -- fix access ------------------------------------------------------------------
    def vec(self, k: int) -> float:
        lammps = _mpi.lammps_module()
        return float(self.s.lmp.numpy.extract_fix(FIX, lammps.LMP_STYLE_GLOBAL, lammps.LMP_TYPE_VECTOR,
                                                  nrow=k))

    def state(self) -> np.ndarray:
        lammps = _mpi.lammps_module()
        a = self.s.lmp.numpy.extract_fix(FIX, lammps.LMP_STYLE_ATOM, lammps.LMP_TYPE_ARRAY)
        return a[: self.s.nlocal()]

    def elapsed(self) -> float:
        return self.vec(VEC_TIME)

    def eval_time(self) -> float:
        """Time of the state being evaluated: t + dt inside a step (the predicted state)."""
        step = self.s.step()
        if step == getattr(self, "_setup_step", None):
            return self.vec(VEC_TIME)
        t, dt = self.vec(VEC_TIME), self.s.dt()
        tstop = self._tstop
        return tstop if t + dt >= tstop * (1 - 1e-12) else t + dt

    # -- run ---------------------------------------------------------------------------
    def run(self) -> SolverResult:
        wall0 = time.perf_counter()
        state, data, self._rank0_workdir = prepare_files(self.setup, self.layout, self.workdir, self.ctx.resume,
                                                         self.o.box_padding)
        self.s = Session(self.workdir)
        try:
            return self._run(state, data, wall0)
        finally:
            self.s.close()

    def _run(self, state, data: Path, wall0: float) -> SolverResult:
        o, s, setup = self.o, self.s, self.setup
        restart = None if state is None else str(self._rank0_workdir / state["file"])
        self.coupler = None
        self._tstop = math.inf
        if self.gravity is not None:
            self.coupler = RefreshingGravity(s, self.gravity, self.n, time_fn=self.eval_time,
                                             h_min=float(setup.body.h.min()), refresh=o.gravity_refresh,
                                             refresh_max=o.gravity_refresh_max, steps=o.gravity_refresh_steps)
        self._open(str(data), restart)
        k = 1
        self.resumed = state is not None
        if state is None:
            self._initial_state()
        else:
            k = int(state["k"]) + 1
            self.series = {kk: list(v) for kk, v in state.get("series", {}).items()}
            self._prior = dict(state.get("counters", {}))
            self.log.info("lammps-rubble: resuming from %s (t = %.6g s, step %d)", state["file"], state["time"],
                          state["step"])
        self._setup_step = s.step()
        s.cmd("run 0 post no")
        self._raise_gravity_error()
        t_snap = o.t_end / o.n_snapshots
        final, last_step = None, -1
        if state is None:
            final = self.snapshot()
            self._emit(final)
            last_step = s.step()
        wall_run0 = self._wall_run0 = time.perf_counter()
        steps0 = s.step()
        bar = None
        if self.ctx.progress and self.rank == 0:
            from tqdm import tqdm  # noqa: PLC0415

            bar = tqdm(total=o.t_end, unit="s", desc="impact (lammps-rubble)", leave=False)
            bar.update(self.elapsed())
        reason = "t_end"
        try:
            while k <= o.n_snapshots:
                t_next = k * t_snap
                t = self.elapsed()
                if t >= t_next * (1 - 1e-12):
                    if last_step != s.step():
                        final = self.snapshot()
                        last_step = s.step()
                        self._emit(final)
                        self._write_restart(k)
                        why = _mpi.stop_reason(self.ctx, final)
                        if why:
                            reason = why
                            self.log.info("lammps-rubble: stopped at t = %.6g s: %s", t, why)
                            break
                    k += 1
                    continue
                if s.step() >= o.max_steps:
                    reason = "max_steps"
                    self.log.warning("lammps-rubble: max_steps = %d reached at t = %.6g s", o.max_steps, t)
                    break
                self._tstop = t_next
                s.cmd(f"fix_modify {FIX} tstop {script._f(t_next)}")
                nrun = int(min(o.chunk_steps, o.max_steps - s.step()))
                step_before = s.step()
                s.cmd(f"run {nrun} pre no post no")
                self._raise_gravity_error()
                if s.step() == step_before:
                    raise SolverError(f"lammps-rubble: LAMMPS made no step at t = {t:.6g} s (step {step_before})",
                                      step=step_before)
                if bar is not None:
                    bar.update(max(0.0, min(o.t_end, self.elapsed()) - bar.n))
        finally:
            if bar is not None:
                bar.close()
        if last_step != s.step():
            final = self.snapshot()
            self._emit(final)
        if c := _mpi.comm():
            if self.size > 1:
                final = c.bcast(final, root=0)
        wall_part = time.perf_counter() - wall_run0
        nsteps = s.step() - steps0
        cnt = self._counters()   # the whole run: this part plus the interrupted ones before a resume
        wall_run = cnt["wall_run_s"]
        summary = {"n_particles": self.n, "n_steps": s.step(), "t_end_s": self.elapsed(), "wall_s": cnt["wall_s"],
                   "wall_run_s": wall_run, "n_ranks": self.size, "stop_reason": reason,
                   "particle_steps_per_s": self.n * nsteps / wall_part if wall_part > 0 else 0.0,
                   "n_eroded": int(final.eroded.sum()) if final is not None and final.eroded is not None else 0,
                   "gradient_correction": bool(o.gradient_correction),
                   # fix rubble/sph writes the whole state into the restart: a resume is bit-identical
                   "resumed": self.resumed, "resumed_exact": True,
                   "n_gradient_fallback": int(self.vec(VEC_FALLBACK)),
                   "n_gradient_fallback_max": int(max(self.fallback_max, self.vec(VEC_FALLBACK))),
                   "e_ext_J": self.vec(VEC_EEXT)}
        if self.coupler is not None:
            g = self.coupler   # per-rank gravity seconds of this run part (since the start or the resume)
            per_rank = [g.backend_seconds] if self.size == 1 else _mpi.comm().allgather(g.backend_seconds)
            summary.update(gravity_backend_s_rank_max=float(max(per_rank)),
                           gravity_backend_s_rank_min=float(min(per_rank)), gravity_threads_per_rank=g.threads_used())
            summary.update(gravity_callback_s=cnt["gravity_callback_s"], gravity_calls=cnt["gravity_calls"],
                           gravity_refreshes=cnt["gravity_refreshes"], gravity_backend_s=cnt["gravity_backend_s"],
                           gravity_share_of_run=cnt["gravity_in_run_s"] / wall_run if wall_run > 0 else 0.0)
        ts = {kk: np.asarray(v) for kk, v in self.series.items()}
        self._cleanup_restarts()
        return SolverResult(final=final, n_steps=s.step(), timeseries=ts, summary=summary, log=s.text())

    def _open(self, data: str | None, restart: str | None) -> None:
        """Every command up to the first run: the system (from the data file or a restart), the
        gravity fix with its callback, fix rubble/sph, thermo."""
        s, o = self.s, self.o
        s.cmds(setup_commands(self.setup, self.layout, o, data, str(self.plugin), restart_path=restart))
        if self.coupler is not None:
            s.cmd(f"fix {script.GRAVITY_FIX} all external pf/callback 1 1")
            s.cmd(f"fix_modify {script.GRAVITY_FIX} energy yes")
            s.lmp.set_fix_external_callback(script.GRAVITY_FIX, self.coupler, None)
        s.cmd(fix_command(self.setup, o))
        s.cmds(["thermo_style custom step dt", "thermo_modify lost ignore norm no flush yes"])

    def _counters(self) -> dict[str, float]:
        """Wall times (s) and gravity counters of the run so far, including the parts before a
        resume (stored with each restart). A resumed part's set-up evaluates gravity as the
        uninterrupted run does after writing that restart, so the counts agree."""
        p, now = self._prior, time.perf_counter()
        c = {"wall_s": p.get("wall_s", 0.0) + now - self._wall0,
             "wall_run_s": p.get("wall_run_s", 0.0) + now - getattr(self, "_wall_run0", now)}
        if self.coupler is not None:
            g = self.coupler
            c.update(gravity_callback_s=p.get("gravity_callback_s", 0.0) + g.seconds,
                     gravity_calls=int(p.get("gravity_calls", 0)) + g.calls,
                     gravity_refreshes=int(p.get("gravity_refreshes", 0)) + g.refreshes,
                     gravity_backend_s=p.get("gravity_backend_s", 0.0) + g.backend_seconds,
                     gravity_in_run_s=p.get("gravity_in_run_s", 0.0) + g.seconds_in_run)
        return c

    def _initial_state(self) -> None:
        """Energy, damage, density and eroded flags of the body into the fix (by atom id)."""
        b = self.setup.body
        tag = self.s.atom("id").astype(np.int64) - 1
        a = self.state()
        a[:, COL["rho"]] = b.density[tag]
        a[:, COL["e"]] = b.energy[tag]
        a[:, COL["damage"]] = b.damage[tag]
        a[:, COL["eroded"]] = ((b.flags[tag] & 2) != 0).astype(float)

    def _raise_gravity_error(self) -> None:
        raise_gravity_error(self.coupler)

    def _emit(self, snap):
        emit_snapshot(self.ctx, self.size, self.rank, snap)

    def _write_restart(self, k: int) -> None:
        every = self.o.restart_every
        if every and k % every:
            return
        name = f"restart.{self.s.step()}.lammps"
        self.s.cmd(f"write_restart {self._rank0_workdir / name}")
        if self.rank == 0:   # counters and observables up to the restart (a resume adds its own set-up)
            st = {"file": name, "k": k, "time": self.elapsed(), "step": self.s.step(), "series": self.series,
                  "counters": self._counters()}
            tmp = self.workdir / (RESTART_STATE + ".tmp")
            tmp.write_text(json.dumps(st))
            tmp.replace(self.workdir / RESTART_STATE)
            for old in self._rank0_workdir.glob("restart.*.lammps"):
                if old.name != name:
                    old.unlink(missing_ok=True)
        # continue exactly as a run resumed from this file will, by reading it back: the system is
        # rebuilt from the file (box, atom order, neighbour lists: the order of every sum), the rates
        # re-evaluated in a set-up and self-gravity evaluated afresh, so a resume is bit-identical
        if self.coupler is not None:
            self.coupler.x_ref = None
            self.gravity.reset()   # a resumed run starts with a fresh tree too
        self.s.cmd("clear")
        self._open(None, str(self._rank0_workdir / name))
        self._setup_step = self.s.step()
        self.s.cmd("run 0 post no")
        self._raise_gravity_error()

    def _cleanup_restarts(self) -> None:
        if self.rank != 0:
            return
        for old in self._rank0_workdir.glob("restart.*.lammps"):
            old.unlink(missing_ok=True)
        (self.workdir / RESTART_STATE).unlink(missing_ok=True)

    def snapshot(self) -> Snapshot | None:
        s = self.s
        st = self.state()
        cols = [COL[k] for k in ("rho", "e", "damage", "eps_p", "eroded", "sxx", "syy", "szz", "sxy", "sxz", "syz")]
        arrs = {"x": s.atom("x", 3), "v": s.atom("v", 3), "st": np.array(st[:, cols], copy=True)}
        g = gather_by_tag(s, arrs, self.n)
        t, step = self.elapsed(), s.step()
        nfb = int(self.vec(VEC_FALLBACK))
        self.fallback_max = max(self.fallback_max, nfb)
        e_grav = self.coupler.energy_total() if self.coupler is not None else 0.0
        e_ext = self.vec(VEC_EEXT)
        if g is None:
            return None
        present = g["present"]
        if not present.all():
            raise SolverError(f"lammps-rubble: {int((~present).sum())} atoms lost at step {step} "
                              "(left the box: raise box_padding)", step=step)
        pos, vel = g["x"], g["v"]
        if not (np.isfinite(pos).all() and np.isfinite(vel).all() and np.isfinite(g["st"]).all()):
            bad = int(np.flatnonzero(~(np.isfinite(pos).all(1) & np.isfinite(vel).all(1)
                                       & np.isfinite(g["st"]).all(1)))[0])
            raise SolverError(f"lammps-rubble: non-finite state of particle {bad} at step {step}", step=step,
                              particle=bad)
        rho, e, dmg, eps_p, ero = (g["st"][:, k] for k in range(5))
        S6 = g["st"][:, 5:11]
        S = np.empty((self.n, 3, 3))
        S[:, 0, 0], S[:, 1, 1], S[:, 2, 2] = S6[:, 0], S6[:, 1], S6[:, 2]
        S[:, 0, 1] = S[:, 1, 0] = S6[:, 3]
        S[:, 0, 2] = S[:, 2, 0] = S6[:, 4]
        S[:, 1, 2] = S[:, 2, 1] = S6[:, 5]
        p = pressure(self.setup, rho, e, dmg)
        acc = None
        if self.coupler is not None and self.coupler.acc_all is not None:
            acc = self.coupler.acc_all * self.coupler._ramp_ratio()
        m = self.setup.body.mass
        e_kin = float(0.5 * np.sum(m * np.einsum("ij,ij->i", vel, vel)))
        e_int = float(np.sum(m * e))
        mom = (m[:, None] * vel).sum(0)
        ang = (m[:, None] * np.cross(pos, vel)).sum(0)
        row = {"time_s": t, "step": float(step), "dt_s": s.dt(), "mass_kg": float(m.sum()),
               "momentum_x_kg_m_s": mom[0], "momentum_y_kg_m_s": mom[1], "momentum_z_kg_m_s": mom[2],
               "angular_momentum_x_kg_m2_s": ang[0], "angular_momentum_y_kg_m2_s": ang[1],
               "angular_momentum_z_kg_m2_s": ang[2], "e_kin_J": e_kin, "e_int_J": e_int, "e_grav_J": e_grav,
               "e_tot_J": e_kin + e_int + e_grav, "e_ext_J": e_ext, "n_eroded": float(ero.sum()),
               "n_gradient_fallback": float(nfb)}
        # a resumed run may take again the snapshot its restart was written at: one row per step
        again = bool(self.series.get("step")) and self.series["step"][-1] == float(step)
        for kk, v in row.items():
            col = self.series.setdefault(kk, [])
            if again and col:
                col[-1] = float(v)
            else:
                col.append(float(v))
        return Snapshot(step=step, time=t, position=pos, velocity=vel, density=rho, energy=e, damage=dmg,
                        pressure=p, plastic_strain=eps_p, eroded=ero > 0, gravity_acceleration=acc,
                        deviatoric_stress=S)


def pressure(setup: ImpactSetup, rho, e, damage) -> np.ndarray:
    """The solver's pressure (EOS; fully damaged Collins material carries no tension), Pa."""
    from rubblebridge.physics import eos  # noqa: PLC0415

    mid = np.asarray(setup.body.material_id)
    p = np.empty(len(rho))
    for k, mat in enumerate(setup.materials):
        ix = np.flatnonzero(mid == k)
        p[ix] = eos.pressure(rho[ix], e[ix], mat)
        if mat.strength == "collins":
            full = damage[ix] >= 1.0
            p[ix[full]] = np.maximum(p[ix[full]], 0.0)
    return p


def check_setup(setup: ImpactSetup) -> None:
    if setup.dimension != 3:
        raise InputError(f"ImpactSetup.dimension = {setup.dimension}: lammps-rubble runs 3-D problems only")
