"""``lammps-rubble``'s self-gravity: the field held between evaluations and when it is
re-evaluated (:class:`RefreshingGravity`; the held state itself is :class:`~.held_field.HeldField`).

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
"""

from __future__ import annotations

import time

import numpy as np

from rubblebridge.constants import G_SI

from . import _mpi, script
from .gravity import _threads
from .held_field import HeldField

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


class RefreshingGravity(HeldField):
    """GravityCoupler that splits the field: the short-range part (pair terms within ``rc``,
    smoothly cut) comes from the pair style at every step, the long-range rest is held between
    tree evaluations (by atom id), corrected outside the body (point-mass field), re-evaluated on
    the particles that carry the estimated error (partial refresh) and everywhere when that is
    not enough (module docstring)."""

    def __init__(self, session, gravity, n: int, *, time_fn, h_min: float, refresh: float, refresh_max: float,
                 steps: int, tolerance: float = 1e-3, near: float = 2.0, smooth: bool = True, partial: bool = True):
        super().__init__(session, gravity, n, time_fn=time_fn, rc=near * h_min, smooth=smooth)
        self.limit = refresh * h_min
        self.limit_max = refresh_max * h_min
        self.steps = steps
        self.tolerance = tolerance
        self.partial = partial
        self.refreshes = 0
        self.last_estimate = 0.0     # the estimated rms error (relative to G M / R^2) of the last call
        self.why: dict[str, int] = {}
        self.interval = START_INTERVAL   # steps the field may be held now (set by the measured error)
        self.measured: list[tuple[int, float]] = []   # (age in steps, error) at each full evaluation
        self.hot: np.ndarray | None = None       # the hot set (ids - 1), re-evaluated every hot_interval calls
        self.hot_interval = 1
        self.hot_since = 0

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

    def _hold(self, ntimestep, nlocal: int, tag, x, f) -> str | None:
        """Apply the held field when it may be held (None); else the reason for a full evaluation.
        A held call is one pass over the local atoms in their order (:func:`_near.held_pass`) and
        two small reductions under MPI; all positions are gathered only for a re-evaluation.
        An error is kept (re-raised by the runner after the run) and the call ends (None)."""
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


def surface_gravity(x: np.ndarray, m: np.ndarray, G: float = G_SI) -> float:
    """G M / R^2 (m/s^2) of the uniform sphere with the mass and the moment of inertia of the
    particles x (N, 3) m, m (N,) kg about their centre of mass: R^2 = 5/3 <|x - x_cm|^2>_m."""
    from . import _near  # noqa: PLC0415

    _, mt, R = _near.body_frame(np.ascontiguousarray(x, dtype=np.float64), np.asarray(m, dtype=np.float64))
    return G * mt / R**2 if R > 0 else 0.0


def field_error(a: np.ndarray, a_ref: np.ndarray, x: np.ndarray, m: np.ndarray, G: float = G_SI) -> float:
    """Relative error of a field a (N, 3) against a_ref (N, 3) m/s^2 on particles x (N, 3) m of
    masses m (N,) kg: the mass-weighted rms of |a - a_ref| over the body's surface gravity
    (:func:`surface_gravity`). The measure of ``gravity_tolerance`` and of the summary's
    ``gravity_error_*``."""
    m = np.asarray(m, dtype=np.float64)
    d = a - a_ref
    return float(np.sqrt(np.dot(m, np.einsum("ij,ij->i", d, d)) / m.sum())) / surface_gravity(x, m, G)
