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
time (~10^3 s), the SPH step is ~1e-4 s, so most of the field is held between evaluations.
What changes fast is the granular near field of the (unsoftened) point masses (1e5-particle
body, 5 km/s, 15 held steps, whole field held: 6.8e-3 of max |a|, the body's smooth tidal term
changes it by < 1 %). So the field is split (TreePM-like):

* **short range**, every step, by the pair style (``pair_style rubble/sph ... gravity G zeta rc``,
  rc = ``gravity_near`` h_min <= 2 h: inside its neighbour list): the pair terms times
  S(r) = 1 to rc/2, C2 down to 0 at rc, eroded atoms included (``src/pair_rubble_sph.h``);
  stored per atom in the fix, applied by the callback;
* **long range**, held by atom id: the backend's field minus the short-range part at the
  particle's last evaluation, plus (outside the body, radius R of the uniform sphere of its
  inertia, R^2 = 5/3 <r^2>_m, then and now) the change of the body's point-mass field. Without
  the ramp: force = mass x ramp x (long + short).

When the held part is re-evaluated:

* **measured intervals**: at every full evaluation the field held until then (what this call
  would have applied) is compared with the fresh one: the mass-weighted rms of
  |a_held - a_fresh| over the body's surface gravity G M / R^2 (:func:`field_error`; not
  max |a|, which the closest pair of point masses sets and which jumps 1-28x between
  evaluations) is the run's own measured error (summary ``gravity_error_max``,
  ``gravity_error_mean``), and each particle's error over the age of its field is its rate. The
  next intervals (``_plan``): the hot set, the particles of highest rate carrying all but 1/64
  of the mass-weighted squared rate (<= 5 % of them), is re-evaluated alone every
  ``hot_interval`` calls (``gravity.evaluate(..., targets=)``), everything every ``interval``
  calls, each so that its error extrapolated linearly in age is ERROR_TARGET (0.75) x
  ``gravity_tolerance`` / sqrt 2; an interval is at most 2x the age it was measured at; the
  first interval is 8;
* **estimated error**: e_i = |d_i| |grad a|(r_i) / (G M / R^2), d_i the displacement relative to the
  centre of mass since the particle's last evaluation, |grad a| = G M / R^3 inside R,
  2 G M / r^3 outside; above ``TRIGGER`` (0.7) x tolerance the particles of largest m e^2 are
  re-evaluated until the rest is below ``RESET`` (0.3) x tolerance (a partial refresh), the
  whole field when that is more than ``PARTIAL_MAX`` (25 %) of them, or when the estimate of
  every particle's motion since the full evaluation (the sources) exceeds ``FULL_FACTOR`` (3) x
  tolerance;
* and when the rms displacement exceeds ``gravity_refresh`` h (1), any particle moved more than
  ``gravity_refresh_max`` h (10), or after ``gravity_refresh_steps`` steps (500; 1 = every step).

A held call is one pass over the local atoms in their own order (``_near.held_pass``: force,
energy and the sums for the decision) and two small reductions under MPI; all positions are
gathered only for a re-evaluation. Measured (benchmarks/lammps_rubble.py, README): the applied
field against a fresh evaluation at sampled calls, and the measured error at every full
evaluation, on impacts at 2e3 (tested) and 1e5 particles.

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
from rubblebridge.analysis.converge import target_radius
from rubblebridge.constants import G_SI
from rubblebridge.errors import InputError, SolverError
from rubblebridge.model import ImpactSetup, Material, Snapshot, SolverResult
from rubblebridge.progress import SimTimeBar

from . import _mpi, script
from .engine import RESTART_STATE, Session, emit_snapshot, gather_by_tag, prepare_files, raise_gravity_error
from .far_field import FarField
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
           "fpx", "fpy", "fpz", "vfx", "vfy", "vfz", "geo_old", "fallback", "gnx", "gny", "gnz", "gnphi")
COL = {k: i for i, k in enumerate(COLUMNS)}
#: first column of the pair style's short-range gravity (gnx gny gnz gnphi)
GN = COL["gnx"]
#: the fix's global vector
VEC_TIME, VEC_DT, VEC_EEXT, VEC_FALLBACK, VEC_ERODED, VEC_DTRAW = range(6)
#: the field is re-evaluated when the estimated rms error of the held field exceeds this fraction
#: of gravity_tolerance (measured: actual / estimated error 0.6-1.15 after the near-field update)
TRIGGER = 0.7
#: after a partial re-evaluation the estimate of the particles not re-evaluated is below this
#: fraction of gravity_tolerance; more than PARTIAL_MAX of the particles: a full evaluation instead
RESET = 0.3
PARTIAL_MAX = 0.25
#: a full evaluation when the estimate of every particle's motion since the last full evaluation
#: (the sources of the field held for the others) exceeds this many gravity_tolerance
FULL_FACTOR = 3.0
#: held intervals: the first is START_INTERVAL steps; after each full evaluation the next one is
#: scaled so that the measured error (applied vs fresh field, :func:`field_error`) of the field
#: just replaced, extrapolated linearly in its age, is ERROR_TARGET x gravity_tolerance (measured
#: on the 1e5-particle impact, 600 steps: the worst of 33 measurements 0.88 x tolerance)
START_INTERVAL = 8   # held calls (at least 1: each interval ends with a measurement)
ERROR_TARGET = 0.75
#: an interval is at most this factor x the age it was measured at
GROWTH_MAX = 2.0
#: the hot set carries all but 1/HOT_SPLIT^2 of the error rate (the rest's rate <= 1/HOT_SPLIT of
#: the whole), at most HOT_MAX of the particles
HOT_SPLIT = 8.0
HOT_MAX = 0.05
#: Frobenius condition number ||M|| ||M^-1|| above which the gradient correction falls back
KAPPA_MAX = 100.0
_EOS = {"mie-gruneisen": "mie-gruneisen", "linear": "linear"}


def _material_coeff(m: Material) -> str:
    vals = (m.rho0, m.gamma, m.C1, m.S1, m.shear_modulus, m.Y_i0, m.mu_i, m.Y_M, m.Y_d0, m.mu_d, m.Y_d_lim,
            m.eps_fc, m.B, m.p_c, m.eps_ero, m.yield_stress)
    tens = (m.tensile_strength, m.weibull_k, m.weibull_m, m.crack_speed, m.flaw_seed)
    return (f"{_EOS[m.eos]} {m.strength} " + " ".join(repr(float(v)) for v in vals)
            + f" {m.tensile_failure} " + " ".join(repr(float(v)) for v in tens))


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
                   plugin: str, *, restart_path: str | None = None,
                   gravity_split: tuple[float, float, float] | None = None) -> list[str]:
    """Commands up to the pair style (the gravity fix and fix rubble/sph come after).
    ``gravity_split`` = (G, zeta, rc): the pair style also evaluates the short-range self-gravity."""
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
             f"{script._f(options.av_eta)} {corr} {script._f(KAPPA_MAX)}"
             + ("" if gravity_split is None else " gravity " + " ".join(script._f(v) for v in gravity_split)))
    c += [f"pair_coeff {s}" for s in layout.coeffs]
    return c


def fix_command(setup: ImpactSetup, options) -> str:
    held = " held rbheld" if script.fixed_velocity_groups(setup) else ""
    return (f"fix {FIX} all rubble/sph cfl {script._f(options.cfl)} dt_force {script._f(options.dt_force)} "
            f"erosion {1 if options.erosion else 0}{held}")


class RefreshingGravity(GravityCoupler):
    """GravityCoupler that splits the field: the short-range part (pair terms within ``rc``,
    smoothly cut) comes from the pair style at every step, the long-range rest is held between
    tree evaluations (by atom id), corrected outside the body (point-mass field), re-evaluated on
    the particles that carry the estimated error (partial refresh) and everywhere when that is
    not enough (module docstring)."""

    def __init__(self, session, gravity, n: int, *, time_fn, h_min: float, refresh: float, refresh_max: float,
                 steps: int, tolerance: float = 1e-3, near: float = 2.0, smooth: bool = True, partial: bool = True):
        super().__init__(session, gravity, "smd", n, time_fn=time_fn)
        self.limit = refresh * h_min
        self.limit_max = refresh_max * h_min
        self.steps = steps
        self.tolerance = tolerance
        self.rc = near * h_min
        self.smooth = smooth
        self.partial = partial
        self.G = float(getattr(gravity.options, "G", 6.674e-11))
        self.zeta = float(getattr(gravity.options, "softening", 0.0))
        self.x_rel: np.ndarray | None = None    # positions (by id) relative to the centre of mass at each
        #                                          particle's last evaluation, every rank (None: none yet)
        self.acc_all: np.ndarray | None = None  # held long-range field without the ramp (by id), every rank
        self.pot_all: np.ndarray | None = None
        self.corr_acc: np.ndarray | None = None  # correction of the held field (by id), without the ramp
        self.part: np.ndarray | None = None      # particles re-evaluated since the full evaluation
        self._gn: tuple | None = None            # (ids, short-range (nlocal, 4)) of this rank, last call
        self.since = 0
        self.refreshes = 0
        self.partial_refreshes = 0
        self.partial_particles = 0
        self.near_seconds = 0.0
        self.last_estimate = 0.0     # the estimated rms error (relative to G M / R^2) of the last call
        self.why: dict[str, int] = {}
        self.interval = START_INTERVAL   # steps the field may be held now (set by the measured error)
        self.measured: list[tuple[int, float]] = []   # (age in steps, error) at each full evaluation
        self._error: float | None = None
        self._frame: tuple | None = None      # (x_rel, M, R) of the last full evaluation
        self._lc: dict | None = None             # the held state in local order (see _local)
        self.ncall = 0                           # calls so far
        self.t_eval = np.zeros(n, dtype=np.int64)  # call of each particle's last evaluation (by id)
        self.hot: np.ndarray | None = None       # the hot set (ids - 1), re-evaluated every hot_interval calls
        self.hot_interval = 1
        self.hot_since = 0
        self._rates = np.zeros(n)

    def restart(self) -> None:
        """Start afresh, as a run resumed from the restart being written does: the next call is a
        full evaluation; the intervals and the hot set are kept (the restart's state file carries
        them: :meth:`schedule`), the rates are forgotten (same schedule, so a resume is
        bit-identical). Dropping the hot set until the next measurement let its error grow for a
        whole interval: 1.75e-3 after the quickstart's restarts, against a 7.5e-4 target."""
        self.x_rel = None
        self.hot_since = 0
        self._rates = np.zeros(self.n)
        self._lc = None

    def schedule(self) -> dict:
        """The intervals and the hot set (ids - 1), for a restart's state file (JSON)."""
        return {"interval": int(self.interval), "hot_interval": int(self.hot_interval),
                "hot": None if self.hot is None else [int(i) for i in self.hot]}

    def set_schedule(self, st: dict) -> None:
        """Restore :meth:`schedule` (a resumed run)."""
        self.interval = int(st["interval"])
        self.hot_interval = int(st["hot_interval"])
        self.hot = None if st["hot"] is None else np.asarray(st["hot"], dtype=np.int64)

    def split(self) -> tuple[float, float, float] | None:
        """(G, zeta, rc) for the pair style's short-range gravity; None: no split."""
        return (self.G, self.zeta, self.rc) if self.rc > 0 else None

    # -- the state of the held field ------------------------------------------------------
    def _positions(self, tags, xl) -> np.ndarray:
        """Current positions of all atoms (by id), every rank."""
        if self.size > 1:
            from .gravity import allgather_by_id  # noqa: PLC0415

            return allgather_by_id(self.comm, tags, xl, np.zeros((self.n, 3)))
        from . import _near  # noqa: PLC0415

        return _near.scatter_rows(np.ascontiguousarray(xl), tags - 1, self.n)

    def _short(self, nlocal: int) -> np.ndarray:
        """The pair style's short-range field of the local atoms (nlocal, 4): a (m/s^2), phi (J/kg),
        without the ramp; zeros without the split."""
        if self.rc <= 0:
            return np.zeros((nlocal, 4))
        lammps = _mpi.lammps_module()
        a = self.s.lmp.numpy.extract_fix(FIX, lammps.LMP_STYLE_ATOM, lammps.LMP_TYPE_ARRAY)
        return a[:nlocal, GN:GN + 4]   # a view: valid until LAMMPS reallocates its atom arrays

    def _stats(self, xn):
        from . import _near  # noqa: PLC0415

        self._cm, d, rms, dmax, est = _near.held_stats(xn, self.x_rel, self.M, self.R, self.GM, self.aref)
        return d, rms, dmax, est

    def _choose(self, xn, d) -> np.ndarray | None:
        """The particles to re-evaluate: those with the largest estimated m e^2 until the rest's
        estimate is below RESET x tolerance, and every particle already re-evaluated since the full
        evaluation (their held fields all date from the last partial one). None: more than
        PARTIAL_MAX of them."""
        p = xn - self._cm
        r = np.sqrt(np.einsum("ij,ij->i", p, p))
        g = self.GM / np.maximum(r, self.R) ** 3 * np.where(r < self.R, 1.0, 2.0)
        w = self.M * (d * g / self.aref) ** 2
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

    def _refresh_part(self, xn, tags, gn, sel: np.ndarray) -> None:
        """Fresh long-range field (no ramp) on the particles sel (ids - 1) at the positions xn:
        the tree minus the pair style's short-range part; each rank evaluates its own atoms."""
        own = np.full(self.n, -1, dtype=np.int64)
        own[tags - 1] = np.arange(len(tags))
        mine = sel[own[sel] >= 0] if self.size > 1 else sel
        err = None
        try:
            tb = time.perf_counter()
            with _threads(self.threads):
                acc, pot = self.gravity.evaluate(xn, self.M, None, targets=mine)
            self.backend_seconds += time.perf_counter() - tb
            near = gn[own[mine]]
            acc, pot = np.asarray(acc).reshape(-1, 3) - near[:, :3], np.asarray(pot).reshape(-1) - near[:, 3]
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
        self.x_rel[sel] = xn[sel] - (self.M @ xn) / self.M_tot
        self.t_eval[sel] = self.ncall
        c = self._lc
        if c is not None and np.array_equal(c["tags"], tags):
            loc = own[sel]
            ok = loc >= 0   # this rank's atoms among sel: their rows of the local cache
            if c["x_rel_full"] is c["x_rel"]:
                c["x_rel_full"] = c["x_rel"].copy()
            c["acc"][loc[ok]] = self.acc_all[sel[ok]]
            c["pot"][loc[ok]] = self.pot_all[sel[ok]]
            c["x_rel"][loc[ok]] = self.x_rel[sel[ok]]
        else:
            self._lc = None
        self.partial_refreshes += 1
        self.partial_particles += len(sel)

    def _correct(self, xn) -> None:
        """Correction of the held long-range field (into corr_acc, no ramp): the change of the
        body's point-mass field for the particles outside it then and now."""
        from . import _near  # noqa: PLC0415

        t0 = time.perf_counter()
        self._cm = (self.M @ xn) / self.M_tot
        if self.corr_acc is None:
            self.corr_acc = np.zeros((self.n, 3))
        else:
            self.corr_acc[:] = 0.0
        if self.smooth:
            _near.outside_delta(xn, self.x_rel, self._cm, self.R, self.GM, 1.0, self.corr_acc)
        self.near_seconds += time.perf_counter() - t0

    def _now(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(tags, positions (nlocal, 3), short-range field (nlocal, 4)) of this rank's atoms now."""
        nlocal = self.s.nlocal()
        tags = np.asarray(self.s.lmp.numpy.extract_atom("id")[:nlocal], dtype=np.int64)
        xl = np.array(self.s.lmp.numpy.extract_atom("x")[:nlocal], dtype=np.float64)
        return tags, xl, np.array(self._short(nlocal))

    @property
    def x_last(self) -> np.ndarray:
        """Positions of all atoms (by id) now: where the last call applied the field (between
        calls LAMMPS moves no atom). Collective under MPI."""
        tags, xl, _ = self._now()
        return self._positions(tags, xl)

    def applied(self) -> np.ndarray | None:
        """The acceleration applied at the last call to every atom (by id): held long-range field,
        its correction, the short-range part, the ramp. Collective under MPI (every rank gets it)."""
        if self.acc_all is None:
            return None
        tags, xl, gn = self._now()
        self._correct(self._positions(tags, xl))
        if self.size > 1:
            from .gravity import allgather_by_id  # noqa: PLC0415

            near = allgather_by_id(self.comm, tags, gn[:, :3], np.zeros((self.n, 3)))
        else:
            near = np.zeros((self.n, 3))
            near[tags - 1] = gn[:, :3]
        return (self.acc_all + self.corr_acc + near) * self.gravity.ramp(self.time_fn())

    def _eval_t(self):
        return None   # the held field is kept without the ramp; the ramp is applied at each call

    def _local(self, tags: np.ndarray) -> dict:
        """The held state of this rank's atoms in their local order (rebuilt when LAMMPS has
        sorted or exchanged atoms, or the held field changed)."""
        c = self._lc
        if c is not None and len(c["tags"]) == len(tags) and np.array_equal(c["tags"], tags):
            return c
        ids = tags - 1
        x_rel = self.x_rel[ids]
        full = self.x_rel_full[ids] if self.part is not None else x_rel   # one array while they agree
        c = self._lc = {"tags": tags.copy(), "acc": self.acc_all[ids], "pot": self.pot_all[ids],
                        "x_rel": x_rel, "x_rel_full": full, "m": self.M[ids]}
        return c

    def _hold(self, ntimestep, nlocal: int, tag, x, f) -> str | None:
        """Apply the held field when it may be held (None); else the reason for a full evaluation.
        A held call is one pass over the local atoms in their order (:func:`_near.held_pass`) and
        two small reductions under MPI; all positions are gathered only for a re-evaluation.
        An error is kept (re-raised by the runner after the run) and the call ends (None)."""
        from . import _near  # noqa: PLC0415

        try:
            if self.error is not None:
                raise self.error
            tags = np.asarray(tag[:nlocal], dtype=np.int64)
            xl = np.asarray(x[:nlocal], dtype=np.float64)
            gn = self._short(nlocal)
            self._gn = (tags, gn)
            self.ncall += 1
            xn = None   # all positions (by id), gathered once in this call when needed

            def positions():
                nonlocal xn
                if xn is None:
                    xn = self._positions(tags, xl)
                return xn

            why = self._due()
            if why == "hot":   # the hot set alone, then held
                self._refresh_part(positions(), tags, gn, self.hot)
                self.why["hot"] = self.why.get("hot", 0) + 1
                self.hot_since = 0
                why = None
            if why is None:
                why = self._apply_held(tags, xl, gn, f)
            if why == "tolerance":
                d = self._stats(positions())[0]
                sel = self._choose(xn, d)
                if sel is not None:
                    self._refresh_part(xn, tags, gn, sel)
                    self.why["partial"] = self.why.get("partial", 0) + 1
                    why = self._apply_held(tags, xl, gn, f, decide=False)
            if why is not None:
                if self.x_rel is not None and self.since > 0:   # the field this call would apply,
                    self._correct(positions())                 # measured against the fresh one
                return why
            self.since += 1
            self.hot_since += 1
        except BaseException as e:  # noqa: BLE001 - LAMMPS would swallow it; keep and re-raise later
            if self.error is None:
                self.error, self.error_step = e, int(ntimestep)
            f[:nlocal] = 0.0
        return None

    def _due(self) -> str | None:
        """A re-evaluation due whatever the positions: the first call, the step cap, the interval."""
        if self.x_rel is None:
            return "first"
        if self.since + 1 >= self.steps:
            return "steps"
        if self.since >= self.interval:
            return "age"
        if self.hot is not None and self.hot_since >= self.hot_interval:
            return "hot"
        return None

    def _apply_held(self, tags, xl, gn, f, decide: bool = True) -> str | None:
        """Write the held field into f and set the energy; return why it may not be held (the
        forces written are then replaced by the re-evaluation), None if it may."""
        from . import _near  # noqa: PLC0415

        c = self._local(tags)
        with _threads(self.threads):
            mt, *cs = _near.mass_moments(xl, c["m"])
        if self.size > 1:
            mt, *cs = self.comm.allreduce(np.array([mt, *cs]))
        cm = np.array(cs) / (mt or 1.0)
        self._cm = cm
        ramp = float(self.gravity.ramp(self.time_fn()))
        t0 = time.perf_counter()
        with _threads(self.threads):
            sums = _near.held_pass(f[: len(tags)], xl, gn, c["x_rel"], c["x_rel_full"], c["m"], c["m"], c["acc"],
                                   c["pot"], cm, self.R, self.GM, self.aref, ramp, self.smooth)
        self.near_seconds += time.perf_counter() - t0
        s_d2, dmax, s_e2, s_f2, s_fe2, energy = sums
        if self.size > 1:
            s_d2, s_e2, s_f2, s_fe2 = self.comm.allreduce(np.array([s_d2, s_e2, s_f2, s_fe2]))
            dmax = self.comm.allreduce(dmax, op=_mpi.mpi().MAX)
        self._local_energy = float(energy)
        self.s.lmp.fix_external_set_energy_global(script.GRAVITY_FIX, self._local_energy)
        if not decide:
            return None
        est = float(np.sqrt(s_e2 / self.M_tot))
        self.last_estimate = est
        if dmax > self.limit_max:
            return "max"
        if self.part is not None and np.sqrt(s_fe2 / self.M_tot) > FULL_FACTOR * self.tolerance:
            return "sources"   # every particle's motion since the full evaluation (the field's sources)
        if np.sqrt(s_f2 / self.M_tot) > self.limit:
            return "rms"
        if est > TRIGGER * self.tolerance:
            return "tolerance"
        return None

    def __call__(self, caller, ntimestep, nlocal, tag, x, f):
        t0 = time.perf_counter()
        why = self._hold(ntimestep, int(nlocal), tag, x, f)
        dt = time.perf_counter() - t0
        self.seconds += dt
        self.seconds_in_run += dt if ntimestep > 0 else 0.0
        if why is None:
            self.calls += 1
            return
        self.why[why] = self.why.get(why, 0) + 1
        super().__call__(caller, ntimestep, nlocal, tag, x, f)   # counts this call and its own time
        if self.error is not None:
            return
        nlocal = int(nlocal)
        ramp = self.gravity.ramp(self.time_fn())   # the base call wrote the field without the ramp
        f[:nlocal] *= ramp
        self._local_energy *= ramp
        self.s.lmp.fix_external_set_energy_global(script.GRAVITY_FIX, self._local_energy)
        self.x_rel, mt, R = self._frame   # set by _collect in the base call
        self.x_rel_full = self.x_rel.copy()
        self.M_tot = mt or 1.0
        self.R = R or 1.0   # the uniform sphere of the body's inertia (m)
        self.GM = self.G * self.M_tot
        self.aref = self.GM / self.R**2   # its surface gravity: the scale of the relative errors (m/s^2)
        if self._error is not None:   # the error of the field held until now: set the next intervals
            k, err = self.since, self._error
            self.measured.append((k, err))
            self._plan(k)
        self.t_eval[:] = self.ncall
        self.hot_since = 0
        self.corr_acc = None
        self.part = None
        self._lc = None
        self.since = 0
        self.refreshes += 1

    def _plan(self, k: int) -> None:
        """The next intervals from the error rates r_i (error per held call, relative to the
        surface gravity) measured at this full evaluation, k calls after the last one: the hot set
        H, the particles of highest m r^2 that carry all but 1/HOT_SPLIT^2 of sum m r^2 and every
        other of at least half the rate of the last of those (at most HOT_MAX of the particles),
        is re-evaluated alone every ``hot_interval`` calls, everything every ``interval`` calls,
        so that each part's error, extrapolated linearly in its age, is ERROR_TARGET x tolerance /
        sqrt 2 (no hot set where its mean m r^2 is under twice the mean of all); the full interval
        is never shorter than the one without a hot set (ERROR_TARGET x tolerance for all), which
        the hot set's refreshes only improve on. Each interval is at most
        GROWTH_MAX x the age it was measured at (k; the hot set's last interval). The hot set's own
        error at its re-evaluations is not used: at age 1 it is dominated by the tree's rebuilds
        (kdtree ``n_steps``; ~1.4e-4), which drove the error to 4.3e-3 when tried."""
        w = self.M * self._rates**2
        total = float(w.sum())
        target = ERROR_TARGET * self.tolerance
        cap = min(self.steps, max(int(GROWTH_MAX * k), k + 1))
        hot_age = self.hot_interval if self.hot is not None else k
        hot_cap = max(int(GROWTH_MAX * hot_age), hot_age + 1)
        if total <= 0:
            self.interval, self.hot = cap, None
            return
        kmax = max(1, int(HOT_MAX * self.n))
        top = np.argpartition(-w, kmax - 1)[:kmax] if kmax < self.n else np.arange(self.n)
        order = top[np.argsort(-w[top], kind="stable")]   # the kmax largest, largest first
        cum = np.cumsum(w[order])
        nh = min(int(np.searchsorted(cum, total * (1.0 - 1.0 / HOT_SPLIT**2))) + 1, len(order))
        nh = int(np.searchsorted(-w[order], -0.25 * w[order[nh - 1]], side="right"))   # and those of rate >= half
        hot = float(cum[nh - 1]) if nh > 0 else 0.0
        cold = max(total - hot, 0.0)
        whole = target * np.sqrt(self.M_tot / total)   # one interval for all
        t2 = target / np.sqrt(2.0)
        full = t2 * np.sqrt(self.M_tot / cold) if cold > 0 else np.inf
        part = t2 * np.sqrt(self.M_tot / hot) if hot > 0 else np.inf
        if nh == 0 or part < 1.0 or hot <= 2.0 * total * nh / self.n:   # none, or not concentrated: one interval
            self.interval, self.hot = int(min(cap, max(1, np.floor(whole)))), None
            return
        self.interval = int(min(cap, max(1, np.floor(max(full, whole)))))
        self.hot = np.sort(order[:nh])
        self.hot_interval = int(min(self.interval, hot_cap, max(1, np.floor(part))))

    def _collect(self, tags, acc, pot) -> None:
        """The long-range field (tree minus the short-range part) of every atom (by id) on every
        rank: atoms change ranks while it is held; the body's frame (positions relative to the
        centre of mass, the radius R of the uniform sphere of its inertia) and its surface gravity
        G M / R^2, the scale of the relative errors (max |a| is set by the closest pair of point
        masses: measured to jump 1-28x between evaluations of one impact, while max |a| of the
        smooth field is G M / R^2 to 1-3 %); and the error of the held field (as
        :func:`field_error`) with each particle's rate (:func:`_near.collect`)."""
        from . import _near  # noqa: PLC0415

        _, gn = self._gn
        ids = tags - 1
        self._frame = _near.body_frame(self.X, self.M)   # X, M: every atom, every rank (the base call)
        _, mt, R = self._frame
        aref = self.G * mt / R**2 if R > 0 else 0.0   # surface_gravity(X, M, G), from the frame
        held = self.acc_all is not None and self.x_rel is not None and self.since > 0 and aref > 0
        none = np.zeros((0, 3))
        cols, rate, se2 = _near.collect(ids, np.ascontiguousarray(acc), np.ascontiguousarray(pot), gn,
                                        self.acc_all if held else none,
                                        self.corr_acc if held and self.corr_acc is not None else none,
                                        held, self.M, self.t_eval, self.ncall, self._rates, aref or 1.0)
        if self.size > 1:
            from .gravity import allgather_by_id  # noqa: PLC0415

            buf = allgather_by_id(self.comm, tags, cols, np.zeros((self.n, 4)))
            se2 = float(self.comm.allreduce(se2))
            if held:
                rates = allgather_by_id(self.comm, tags, rate[:, None], np.zeros((self.n, 1)))[:, 0]
        else:
            buf = _near.scatter_rows(cols, ids, self.n)
            if held:
                rates = _near.scatter_rows(rate[:, None], ids, self.n)[:, 0]
        self._error = None
        if held:
            # error rate of each particle: its error over the age of its field (calls); a field
            # re-evaluated in this very call (a hot set or partial refresh before a full
            # evaluation was found due) says nothing: its particles keep their last rate (measured
            # 2026-12-15: else the hot set, just refreshed, drops out of the next one, and its
            # error returns at the next full evaluation, 1.0e-3 against a 6e-4 target)
            self._error = float(np.sqrt(se2 / mt) / aref)
            self._rates = rates
        self.acc_all, self.pot_all = np.ascontiguousarray(buf[:, :3]), np.ascontiguousarray(buf[:, 3])


def surface_gravity(x: np.ndarray, m: np.ndarray, G: float = 6.674e-11) -> float:
    """G M / R^2 (m/s^2) of the uniform sphere with the mass and the moment of inertia of the
    particles x (N, 3) m, m (N,) kg about their centre of mass: R^2 = 5/3 <|x - x_cm|^2>_m."""
    from . import _near  # noqa: PLC0415

    _, mt, R = _near.body_frame(np.ascontiguousarray(x, dtype=np.float64), np.asarray(m, dtype=np.float64))
    return G * mt / R**2 if R > 0 else 0.0


def field_error(a: np.ndarray, a_ref: np.ndarray, x: np.ndarray, m: np.ndarray, G: float = 6.674e-11) -> float:
    """Relative error of a field a (N, 3) against a_ref (N, 3) m/s^2 on particles x (N, 3) m of
    masses m (N,) kg: the mass-weighted rms of |a - a_ref| over the body's surface gravity
    (:func:`surface_gravity`). The measure of ``gravity_tolerance`` and of the summary's
    ``gravity_error_*``."""
    m = np.asarray(m, dtype=np.float64)
    d = a - a_ref
    return float(np.sqrt(np.dot(m, np.einsum("ij,ij->i", d, d)) / m.sum())) / surface_gravity(x, m, G)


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
        name = f"restart.{self.s.step()}.lammps"
        self.s.cmd(f"write_restart {self._rank0_workdir / name}")
        if self.rank == 0:   # counters and observables up to the restart (a resume adds its own set-up)
            st = {"file": name, "k": k, "time": self.elapsed(), "step": self.s.step(), "series": self.series,
                  "counters": self._counters(), "far_field": self.far.to_json(),
                  "gravity_schedule": None if self.coupler is None else self.coupler.schedule()}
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
