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

Self-gravity: any gravity backend through ``fix external pf/callback``; under MPI each rank
evaluates the field on its own atoms (:mod:`.gravity`). Self-gravity changes on the free-fall
time (~10^3 s), the SPH step is ~1e-4 s, so the field is held between evaluations (by atom id,
without the ramp; force = mass x ramp x held acceleration). Where the error comes from
(1e5-particle porous body, 5 km/s, 15 held steps, old policy): 6.8e-3 of max |a| (mass-weighted
rms), 68 % of it on the 1.4 % of the mass moving > 200 m/s, 28 % on the projectile (0.1 % of
the mass), the bulk 1.4e-4; it is the granular near field of the (unsoftened) point masses:
the body's smooth tidal term changes it by < 1 %. So each held step corrects the held field

* by the change of every pair term with a particle moved more than ``gravity_near_min`` h
  since its last evaluation (a mover) and within ``gravity_near`` h of it, now or then: added to
  the mover and, opposite, to its partner when that one moved less; pairs of two such slow
  particles are left out (``_near.near_movers``: cost ~ movers x neighbours);
* of the particles outside the body (radius R of the uniform sphere of its inertia,
  R^2 = 5/3 <r^2>_m) then and now, by the change of the body's point-mass field.

Estimate of the error that is left: e_i = |d_i| |grad a|(r_i) / max|a|, d_i the displacement
relative to the centre of mass since the particle's last evaluation, |grad a| = G M / R^3
inside R, 2 G M / r^3 outside. When the mass-weighted rms of e exceeds ``TRIGGER`` (0.7) x
``gravity_tolerance`` (default 1e-3), the particles with the largest m e^2 are re-evaluated
(a partial refresh: ``gravity.evaluate(..., targets=)``, each rank its own atoms) until the
rest's estimate is below ``RESET`` (0.3) x tolerance; the whole field is re-evaluated instead
when that would be more than ``PARTIAL_MAX`` (25 %) of the particles, when the estimate of
every particle's motion since the last full evaluation (the sources of the field held for the
others) exceeds ``FULL_FACTOR`` (3) x tolerance, when more than ``NEAR_MAX`` (5 %) of the
particles need the near-field update, when the mass-weighted rms displacement
exceeds ``gravity_refresh`` h (default 1), any particle moved more than ``gravity_refresh_max``
h (default 10), or after ``gravity_refresh_steps`` steps (default 500; 1 = every step).
Bound: the held field is used only while the estimate is <= 0.7 tolerance; measured actual /
estimated error after the corrections: median 0.7-1.3; max 1.46 on a 2e3-particle impact (so
<= ~1.0 tolerance there, tested), but up to 37 on the 1e5 impact once the body is disrupted
(the uniform-sphere gradient no longer describes the debris), where the sampled applied-field
error was mean 5.5e-4, max 4.1e-3 of max |a| over 2.5 sound crossings (without the
corrections: max 7.0e-2). Cost: a held call is O(N) plus ~10 us per corrected particle.
Every rank knows all positions each step (allgathered), so the decision needs no reduction and
is the same on every rank. Tested in tests/test_lammps_rubble.py; measured on impacts with
benchmarks/lammps_rubble.py.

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
from .gravity import GravityCoupler, _threads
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
#: the field is re-evaluated when the estimated rms error of the held field exceeds this fraction
#: of gravity_tolerance (measured: actual / estimated error 0.6-1.15 after the near-field update)
TRIGGER = 0.7
#: after a partial re-evaluation the estimate of the particles not re-evaluated is below this
#: fraction of gravity_tolerance; more than PARTIAL_MAX of the particles: a full evaluation instead
RESET = 0.3
PARTIAL_MAX = 0.25
#: a full evaluation when more than this fraction of the particles moved > gravity_near_min (their
#: near-field updates, ~5-10 us each, would cost more than a fresh evaluation every ~20 steps)
NEAR_MAX = 0.05
#: a full evaluation when the estimate of every particle's motion since the last full evaluation
#: (the sources of the field held for the others) exceeds this many gravity_tolerance
FULL_FACTOR = 3.0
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
    """GravityCoupler that holds the field between evaluations (by atom id), corrects the held
    field of moved particles (near pair terms; the body's point-mass field outside it),
    re-evaluates the particles that carry the estimated error (partial refresh) and the whole
    field when that is not enough (module docstring)."""

    def __init__(self, session, gravity, n: int, *, time_fn, h_min: float, refresh: float, refresh_max: float,
                 steps: int, tolerance: float = 1e-3, near: float = 1.5, near_min: float = 0.02, smooth: bool = True,
                 partial: bool = True):
        super().__init__(session, gravity, "smd", n, time_fn=time_fn)
        self.limit = refresh * h_min
        self.limit_max = refresh_max * h_min
        self.steps = steps
        self.tolerance = tolerance
        self.rc = near * h_min
        self.near_min = near_min * h_min
        self.smooth = smooth
        self.partial = partial
        self.x_ref: np.ndarray | None = None    # positions (by id) at the last full evaluation, every rank
        self.acc_all: np.ndarray | None = None  # held accelerations without the ramp (by id), every rank
        self.pot_all: np.ndarray | None = None
        self.corr_acc: np.ndarray | None = None  # corrections of the held field (by id), without the ramp
        self.corr_pot: np.ndarray | None = None
        self.part: np.ndarray | None = None      # particles re-evaluated since the full evaluation
        self._hash_full = self._hash_part = None
        self.since = 0
        self.refreshes = 0
        self.partial_refreshes = 0
        self.partial_particles = 0
        self.near_seconds = 0.0
        self.near_updates = 0        # particle updates (sum over held calls)
        self.last_estimate = 0.0     # the estimated rms error (relative to max |a|) of the last call
        self.why: dict[str, int] = {}

    # -- the state of the held field ------------------------------------------------------
    def _positions(self, tags, xl) -> np.ndarray:
        """Current positions of all atoms (by id), every rank."""
        if self.size > 1:
            from .gravity import allgather_by_id  # noqa: PLC0415

            return allgather_by_id(self.comm, tags, xl, np.zeros((self.n, 3)))
        from . import _near  # noqa: PLC0415

        return _near.scatter_rows(np.ascontiguousarray(xl), tags - 1, self.n)

    def _stats(self, xn):
        from . import _near  # noqa: PLC0415

        self._cm, d, rms, dmax, est = _near.held_stats(xn, self.x_rel, self.M, self.R, self.GM, self.amax)
        return d, rms, dmax, est

    def _reason(self, xn) -> tuple[str | None, np.ndarray | None]:
        """Why the field must be re-evaluated now (None: hold it), and the displacements |d_i|
        relative to the centre of mass since each particle's last evaluation. The same on every
        rank (all positions are known everywhere): no reduction."""
        from . import _near  # noqa: PLC0415

        if self.x_ref is None:
            return "first", None
        if self.since + 1 >= self.steps:
            return "steps", None
        d, rms, dmax, est = self._stats(xn)
        self.last_estimate = float(est)
        if dmax > self.limit_max:
            return "max", d
        if self.part is not None:   # the sources: every particle's motion since the full evaluation
            _, _, rms, _, est_full = _near.held_stats(xn, self.x_rel_full, self.M, self.R, self.GM, self.amax)
            if est_full > FULL_FACTOR * self.tolerance:
                return "sources", d
        if rms > self.limit:
            return "rms", d
        if est > TRIGGER * self.tolerance:
            return "tolerance", d
        return None, d

    def _choose(self, xn, d) -> np.ndarray | None:
        """The particles to re-evaluate: those with the largest estimated m e^2 until the rest's
        estimate is below RESET x tolerance, and every particle already re-evaluated since the full
        evaluation (one reference configuration for them). None: more than PARTIAL_MAX of them."""
        p = xn - self._cm
        r = np.sqrt(np.einsum("ij,ij->i", p, p))
        g = self.GM / np.maximum(r, self.R) ** 3 * np.where(r < self.R, 1.0, 2.0)
        w = self.M * (d * g / self.amax) ** 2
        order = np.argsort(-w, kind="stable")
        rest = np.sum(w) - np.cumsum(w[order])
        k = int(np.searchsorted(-rest, -(RESET * self.tolerance) ** 2 * self.M_tot)) + 1
        pick = np.zeros(self.n, dtype=bool)
        pick[order[:k]] = True
        if self.part is not None:
            pick |= self.part
        if not self.partial or pick.sum() > PARTIAL_MAX * self.n:
            return None
        return np.flatnonzero(pick)

    def _refresh_part(self, xn, tags, sel: np.ndarray) -> None:
        """Fresh field (no ramp) on the particles sel (ids - 1) at the positions xn; each rank
        evaluates its own atoms among them."""
        own = np.zeros(self.n, dtype=bool)
        own[tags - 1] = True
        mine = sel[own[sel]] if self.size > 1 else sel
        err = None
        try:
            tb = time.perf_counter()
            with _threads(self.threads):
                acc, pot = self.gravity.evaluate(xn, self.M, None, targets=mine)
            self.backend_seconds += time.perf_counter() - tb
        except BaseException as e:  # noqa: BLE001
            acc, pot, err = np.zeros((len(mine), 3)), np.zeros(len(mine)), e
        if self.size > 1:
            from .gravity import allgather_by_id  # noqa: PLC0415

            fails = [f for f in self.comm.allgather(None if err is None else repr(err)) if f is not None]
            if err is None and fails:
                err = RuntimeError(f"gravity backend failed on another rank: {fails[0]}")
            buf = np.full((self.n, 4), np.nan)
            allgather_by_id(self.comm, mine + 1, np.column_stack([acc, pot]), buf)
            acc, pot = buf[sel, :3], buf[sel, 3]
        if err is not None:
            raise err
        self.acc_all[sel] = acc
        self.pot_all[sel] = pot
        if self.part is None:
            self.part = np.zeros(self.n, dtype=bool)
        self.part[sel] = True
        self.x_part = xn.copy()
        self._hash_part = None
        cm = (self.M @ xn) / self.M_tot
        self.x_rel[sel] = xn[sel] - cm
        self.partial_refreshes += 1
        self.partial_particles += len(sel)

    def _near(self, xn, d) -> None:
        """Corrections of the held field (into corr_acc, corr_pot, no ramp): the point-mass field's
        change for the particles outside the body, the near pair terms' change of every pair with a
        particle moved > near_min (against each one's reference configuration; pairs of two
        particles that moved less are left out)."""
        from . import _near  # noqa: PLC0415

        t0 = time.perf_counter()
        if self.corr_acc is None:
            self.corr_acc, self.corr_pot = np.zeros((self.n, 3)), np.zeros(self.n)
        else:
            self.corr_acc[:] = 0.0
            self.corr_pot[:] = 0.0
        if self.smooth:
            _near.outside_delta(xn, self.x_rel, self._cm, self.R, self.GM, 1.0, self.corr_acc)
        movers = np.flatnonzero(d > self.near_min)
        if self.rc > 0 and len(movers):
            # the pairs of each mover (now or in its reference configuration), added to the mover
            # and, opposite, to its non-moving partner: cost ~ movers x neighbours, not hit x neighbours
            hn = _near.spatial_hash(xn, self.rc)
            zeta = float(getattr(self.gravity.options, "softening", 0.0))
            if self._hash_full is None:
                self._hash_full = _near.spatial_hash(self.x_ref, self.rc)
            if self.part is None:
                group, xr1, hr1 = np.zeros(self.n, dtype=np.int8), self.x_ref, self._hash_full
            else:
                if self._hash_part is None:
                    self._hash_part = _near.spatial_hash(self.x_part, self.rc)
                group, xr1, hr1 = self.part.astype(np.int8), self.x_part, self._hash_part
            self.near_updates += int(_near.near_movers(movers, group, xn, self.x_ref, xr1, self.M, zeta, self.rc, hn,
                                                       self._hash_full, hr1, self.G, self.corr_acc, self.corr_pot))
        self.near_seconds += time.perf_counter() - t0

    def applied(self) -> np.ndarray | None:
        """The acceleration applied now to every atom (by id): held field, corrections, ramp."""
        if self.acc_all is None:
            return None
        a = self.acc_all if self.corr_acc is None else self.acc_all + self.corr_acc
        return a * self.gravity.ramp(self.time_fn())

    def _eval_t(self):
        return None   # the held field is kept without the ramp; the ramp is applied at each call

    def __call__(self, caller, ntimestep, nlocal, tag, x, f):
        t0 = time.perf_counter()
        nlocal = int(nlocal)
        tags = np.asarray(tag[:nlocal], dtype=np.int64)
        xl = np.asarray(x[:nlocal], dtype=np.float64)
        m, scale = self._masses(nlocal)
        try:
            if self.error is not None:
                raise self.error
            xn = self.x_last = self._positions(tags, xl)   # x_last: where the applied field was evaluated
            why, d = self._reason(xn)
            if why == "tolerance":
                sel = self._choose(xn, d)
                if sel is not None:
                    self._refresh_part(xn, tags, sel)
                    self.why["partial"] = self.why.get("partial", 0) + 1
                    d = self._stats(xn)[0]
                    why = None
            if why is None and self.rc > 0 and np.count_nonzero(d > self.near_min) > NEAR_MAX * self.n:
                why = "near"   # so many moved that a fresh evaluation costs less than their corrections
            if why is None:
                self._near(xn, d)
        except BaseException as e:  # noqa: BLE001 - LAMMPS would swallow it; keep and re-raise later
            if self.error is None:
                self.error, self.error_step = e, int(ntimestep)
            f[:nlocal] = 0.0
            return
        if why is None:
            from . import _near  # noqa: PLC0415

            ramp = self.gravity.ramp(self.time_fn())
            fl = np.empty((nlocal, 3))
            self._local_energy = float(_near.apply_held(fl, tags - 1, np.ascontiguousarray(scale), float(ramp),
                                                        self.acc_all, self.corr_acc, self.pot_all, self.corr_pot,
                                                        np.ascontiguousarray(m)))
            f[:nlocal] = fl
            self.s.lmp.fix_external_set_energy_global(script.GRAVITY_FIX, self._local_energy)
            self.since += 1
            dt = time.perf_counter() - t0
            self.seconds += dt
            self.seconds_in_run += dt if ntimestep > 0 else 0.0
            self.calls += 1
            return
        self.why[why] = self.why.get(why, 0) + 1
        self.seconds += time.perf_counter() - t0
        self.seconds_in_run += (time.perf_counter() - t0) if ntimestep > 0 else 0.0
        super().__call__(caller, ntimestep, nlocal, tag, x, f)
        if self.error is not None:
            return
        ramp = self.gravity.ramp(self.time_fn())   # the base call wrote the field without the ramp
        f[:nlocal] *= ramp
        self._local_energy *= ramp
        self.s.lmp.fix_external_set_energy_global(script.GRAVITY_FIX, self._local_energy)
        self.t_ref = self.time_fn()
        self.x_ref = self.X.copy()   # positions of all atoms (by id) at this evaluation, every rank
        self.M_tot = float(self.M.sum()) or 1.0
        cm = (self.M @ self.x_ref) / self.M_tot
        self.x_rel = self.x_ref - cm
        self.x_rel_full = self.x_rel.copy()
        r2 = np.einsum("ij,ij->i", self.x_rel, self.x_rel)
        self.R = float(np.sqrt(5.0 / 3.0 * np.dot(self.M, r2) / self.M_tot)) or 1.0   # uniform-sphere radius
        self.G = float(getattr(self.gravity.options, "G", 6.674e-11))
        self.GM = self.G * self.M_tot
        amax = float(np.sqrt(np.einsum("ij,ij->i", self.acc_all, self.acc_all).max())) if self.n else 0.0
        self.amax = amax or self.GM / self.R**2
        self.corr_acc = self.corr_pot = None
        self.part = None
        self._hash_full = self._hash_part = None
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
        self.acc_all, self.pot_all = np.ascontiguousarray(buf[:, :3]), np.ascontiguousarray(buf[:, 3])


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
                                             refresh_max=o.gravity_refresh_max, steps=o.gravity_refresh_steps,
                                             tolerance=o.gravity_tolerance, near=o.gravity_near,
                                             near_min=o.gravity_near_min)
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
            summary.update(gravity_partial_refreshes=g.partial_refreshes, gravity_partial_particles=g.partial_particles,
                           gravity_near_s=g.near_seconds, gravity_near_updates=g.near_updates,
                           gravity_refresh_reasons=",".join(f"{k}:{v}" for k, v in sorted(g.why.items())))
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
            acc = self.coupler.applied()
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
