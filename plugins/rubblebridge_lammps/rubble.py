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
first steps (tests/plugins/lammps/test_lammps_rubble.py).

Self-gravity: any gravity backend through ``fix external pf/callback``, split into the pair
style's short-range part and a long-range part held between evaluations
(:mod:`.held_gravity`). The commands and the layout of the fix's state are in
:mod:`.rubble_script`; the LAMMPS instance, the gathering by atom id and the restart state are
shared with the other LAMMPS runners (:mod:`.session`, :mod:`.restart_state`).

Time: the fix accumulates its own time (global vector element 0) and lands exactly on every
snapshot time (``fix_modify ... tstop``); LAMMPS's own ``time`` is not used.
"""

from __future__ import annotations

import logging
import math
import time
from pathlib import Path

import numpy as np

from rubblebridge.backends import StageContext
from rubblebridge.analysis.converge import target_radius
from rubblebridge.constants import G_SI
from rubblebridge.errors import InputError, SolverError
from rubblebridge.model import ImpactSetup, Snapshot, SolverResult
from rubblebridge.progress import SimTimeBar

from . import _mpi, script
from .far_field import FarField
from .gravity import raise_gravity_error
from .held_gravity import RefreshingGravity
from .options import LammpsRubbleOptions
from .restart_state import prepare_files, remove_restarts, restart_name, save_state
from .rubble_script import COL, FIX, VEC_EEXT, VEC_FALLBACK, VEC_TIME, fix_command, make_layout, setup_commands
from .session import Session, attach_gravity, emit_snapshot, gather_by_tag

log = logging.getLogger("rubblebridge.lammps.rubble")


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
        G = float(getattr(getattr(gravity, "options", None), "G", G_SI))
        self.far = FarField(self.n, options.far_field * target_radius(setup), 2.0 * float(setup.body.h.max()), G)
        self._st_last: np.ndarray | None = None   # the last snapshot's frozen-state columns (rank 0)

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
                                             refresh_max=o.gravity_refresh_max, steps=o.gravity_refresh_steps,
                                             tolerance=o.gravity_tolerance, near=o.gravity_near)
        self._open(str(data), restart)
        k = 1
        self.resumed = state is not None
        if state is None:
            self._initial_state()
        else:
            k = int(state["k"]) + 1
            self.series = {kk: list(v) for kk, v in state.get("series", {}).items()}
            self._prior = dict(state.get("counters", {}))
            self.far.load(state.get("far_field", {}))
            if self.coupler is not None and state.get("gravity_schedule"):
                self.coupler.set_schedule(state["gravity_schedule"])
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
        bar = SimTimeBar("impact (lammps-rubble)", o.t_end, self.elapsed(), steps0,
                         enabled=self.ctx.progress and self.rank == 0)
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
                        self._leave(final)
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
                bar.update(self.elapsed(), s.step())
        finally:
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
                   "n_far_field": self.far.count,
                   "gradient_correction": bool(o.gradient_correction),
                   # fix rubble/sph writes the whole state into the restart: a resume is bit-identical
                   "resumed": self.resumed, "resumed_exact": True,
                   "n_gradient_fallback": int(self.vec(VEC_FALLBACK)),
                   "n_gradient_fallback_max": int(max(self.fallback_max, self.vec(VEC_FALLBACK))),
                   "e_ext_J": self.vec(VEC_EEXT)}
        if self.coupler is not None:
            g = self.coupler   # per-rank gravity seconds of this run part (since the start or the resume)
            per_rank = [g.backend_seconds] if self.size == 1 else _mpi.comm().allgather(g.backend_seconds)
            summary.update(gravity_partial_refreshes=cnt["gravity_partial_refreshes"],
                           gravity_partial_particles=cnt["gravity_partial_particles"],
                           gravity_near_s=cnt["gravity_near_s"], gravity_error_checks=cnt["gravity_error_checks"],
                           gravity_error_max=cnt["gravity_error_max"],
                           gravity_error_mean=cnt["gravity_error_sum"] / max(1, cnt["gravity_error_checks"]),
                           gravity_refresh_reasons=",".join(f"{k}:{v}" for k, v in
                                                            sorted(cnt["gravity_refresh_reasons"].items())))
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
        split = None if self.coupler is None else self.coupler.split()
        s.cmds(setup_commands(self.setup, self.layout, o, data, str(self.plugin), restart_path=restart,
                              gravity_split=split))
        if self.coupler is not None:
            attach_gravity(s, self.coupler, 1)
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
                     gravity_in_run_s=p.get("gravity_in_run_s", 0.0) + g.seconds_in_run,
                     gravity_error_checks=int(p.get("gravity_error_checks", 0)) + len(g.measured),
                     gravity_error_sum=p.get("gravity_error_sum", 0.0) + sum(e for _, e in g.measured),
                     gravity_error_max=max([p.get("gravity_error_max", 0.0)] + [e for _, e in g.measured]),
                     gravity_partial_refreshes=int(p.get("gravity_partial_refreshes", 0)) + g.partial_refreshes,
                     gravity_partial_particles=int(p.get("gravity_partial_particles", 0)) + g.partial_particles,
                     gravity_near_s=p.get("gravity_near_s", 0.0) + g.near_seconds)
            why = dict(p.get("gravity_refresh_reasons", {}))
            for k, v in g.why.items():
                why[k] = int(why.get(k, 0)) + int(v)
            c["gravity_refresh_reasons"] = why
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

    def _leave(self, snap: Snapshot | None) -> None:
        """Far-field ejecta leave LAMMPS (far_field.py): chosen on rank 0 from the snapshot, deleted
        everywhere (ids kept); the held gravity starts afresh without their mass."""
        ids = np.zeros(0, np.int64)
        if self.rank == 0 and snap is not None:
            present = ~self.far.gone
            ids = self.far.choose(snap.time, snap.position, snap.velocity, self.setup.body.mass, present)
            if ids.size:
                self.far.take(ids, snap.time, snap.position, snap.velocity, self._st_last)
        if c := _mpi.comm():
            if self.size > 1:
                ids = c.bcast(ids, root=0)
                if self.rank != 0 and ids.size:
                    self.far.gone[ids] = True
        if ids.size == 0:
            return
        for i in range(0, ids.size, 500):
            self.s.cmd("group rb_far id " + " ".join(str(int(t) + 1) for t in ids[i:i + 500]))
        self.s.cmd("delete_atoms group rb_far compress no")
        self.s.cmd("group rb_far delete")
        if self.coupler is not None:
            self.coupler.restart()
            self.gravity.reset()
        self.log.info("lammps-rubble: %d far-field particles left LAMMPS at t = %.6g s (%d in all)", ids.size,
                      snap.time if snap is not None else float("nan"), self.far.count)

    def _write_restart(self, k: int) -> None:
        every = self.o.restart_every
        if every and k % every:
            return
        name = restart_name(self.s.step())
        self.s.cmd(f"write_restart {self._rank0_workdir / name}")
        if self.rank == 0:   # counters and observables up to the restart (a resume adds its own set-up)
            st = {"file": name, "k": k, "time": self.elapsed(), "step": self.s.step(), "series": self.series,
                  "counters": self._counters(), "far_field": self.far.to_json(),
                  "gravity_schedule": None if self.coupler is None else self.coupler.schedule()}
            save_state(self.workdir, self._rank0_workdir, name, st)
        # continue exactly as a run resumed from this file will, by reading it back: the system is
        # rebuilt from the file (box, atom order, neighbour lists: the order of every sum), the rates
        # re-evaluated in a set-up and self-gravity evaluated afresh, so a resume is bit-identical
        if self.coupler is not None:
            self.coupler.restart()
            self.gravity.reset()   # a resumed run starts with a fresh tree too
        self.s.cmd("clear")
        self._open(None, str(self._rank0_workdir / name))
        self._setup_step = self.s.step()
        self.s.cmd("run 0 post no")
        self._raise_gravity_error()

    def _cleanup_restarts(self) -> None:
        if self.rank != 0:
            return
        remove_restarts(self.workdir, self._rank0_workdir)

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
        acc = None   # collective under MPI
        if self.coupler is not None and self.coupler.acc_all is not None:
            acc = self.coupler.applied()
        if g is None:
            return None
        present = g["present"]
        lost = ~present & ~self.far.gone
        if lost.any():
            raise SolverError(f"lammps-rubble: {int(lost.sum())} atoms lost at step {step} "
                              "(left the box: raise box_padding)", step=step)
        pos, vel = g["x"], g["v"]
        self.far.fill(t, pos, vel, g["st"], present)   # the far-field ejecta, on their straight lines
        self._st_last = g["st"]
        if acc is not None and self.far.count:
            acc = np.where(self.far.gone[:, None], 0.0, acc)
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
    """The solver's pressure (EOS; fully damaged Collins material carries no tension, Grady-Kipp
    material carries (1 - D) of it: ``rubblebridge.physics.fracture.tension_factor``), Pa."""
    from rubblebridge.physics import eos, fracture  # noqa: PLC0415

    mid = np.asarray(setup.body.material_id)
    p = np.empty(len(rho))
    for k, mat in enumerate(setup.materials):
        ix = np.flatnonzero(mid == k)
        p[ix] = eos.pressure(rho[ix], e[ix], mat)
        if mat.strength == "collins":
            p[ix] = fracture.tension_factor(p[ix], damage[ix], mat)
    return p


def check_setup(setup: ImpactSetup) -> None:
    if setup.dimension != 3:
        raise InputError(f"ImpactSetup.dimension = {setup.dimension}: lammps-rubble runs 3-D problems only")
