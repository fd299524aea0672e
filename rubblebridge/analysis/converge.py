"""Run an impact to convergence (MODEL.md §10 "When to analyse").

With ``solver.stop_when_converged = true`` the host watches every snapshot and stops the
solver once the outcome no longer changes. At a snapshot at time t the monitor looks back over
the window W = max(``converge_window`` sound crossings R_equiv / C1, ``converge_window_fraction``
x t) to the latest snapshot at or before t - W (time t0), and calls the outcome converged when
over [t0, t]

1. **outcome**: the damaged mass fraction of the target changed by less than ``converge_tol``
   (absolute), the largest remnant's mass fraction M_lr by at most ``converge_tol`` (relative),
   and the number of resolved fragments (>= 10 particles) not at all (the rule as it was);
2. **damage field frozen**: the target mass in which D grew by more than
   ``converge_damage_step`` between t0 and t (a particle that failed or was eroded counts as
   D = 1), counted over the particles of the largest remnant at t0 or at t, is below
   ``converge_damage_tol`` of the target mass. A total that changes by < 1 % hides damage
   creeping through the bridges that hold the remnant together; damage still growing in
   debris and detached fragments cannot move M_lr (with Grady-Kipp flaws it grows on there for
   as long as they ring: counted, the 20 m test pile of ``benchmarks/stop_rule.py`` never
   stopped by 1 s while its M_lr had not moved since 0.7 s);
3. **remnant rigid**: the largest remnant's internal speed v_int (the speed exceeded by a
   fraction ``converge_tol`` of its mass once its rigid-body translation and rotation are
   removed; the median over the window) could not open the link slack s = (link_length_factor
   - 1) dx between two of its parts before ``converge_horizon`` x t: v_int (horizon - 1) t < s.
   A remnant that is two pieces drifting apart on a thread of intact particles moves at the
   drift speed (cm/s to m/s) until it splits, an intact one only by its ringing and settling
   (mm/s, decaying). The quantile, not the rms: a piece of 9 % of the remnant drifting at u has
   an rms of only ~0.3 u;
4. **no damaged neck** (the thinnest bridge): no particle of the largest remnant with
   0 < D < 1 alone holds more than ``converge_neck_tol`` of the target mass, i.e. its failure
   would cost the remnant more than that (:func:`rubblebridge.analysis.bridges.neck_masses`, the
   articulation points of the remnant's link graph, checked at t). Measured on the quickstart
   (20 m, 1 km/s, 2 threads): criteria 1-3 stopped it at 0.27 s (M_lr 0.673) while a piece of
   2.6 % of the target hung on one particle with D = 0.28; that particle failed at 0.39 s and
   M_lr stayed at 0.647 to 2.7 s (-3.9 % from the stop).

``t_end`` and ``max_steps`` stay as caps; the impact summary says why the run stopped
(``stop_reason``: ``converged``, ``t_end``, ``max_steps``), since when the outcome had been
converged (``converged_since_s`` = t0), and what the monitor saw at its last check:
``converge_window_used_s``, ``converge_damage_growth_fraction``, ``converge_internal_speed_m_s``,
``converge_neck_fraction`` (the most a damaged neck holds) and ``converge_separation_m`` (the gap it would open by horizon x t, against
``converge_slack_m``), and ``converge_blocked_by`` (the criteria that failed, :data:`CRITERIA`;
empty when converged). A run that hits ``t_end`` with ``blocked_by`` non-empty had not converged.

Why (``benchmarks/stop_rule.py``: recorded with the rule off to >= 5 x its stop, replayed; lammps-
rubble, the material as written in MODEL.md §7 (now ``material.name = "olivine-thesis"``),
quickstart geometry scaled down (dx = 1.5 m, pebbles 4.5-7.5/10 m, projectile 1.5/2 m), snapshots
every 5 ms; M_lr at the stop -> at 5 x the stop or at the end of the record, relative change):

=====================================  ==========================  ==========================
case (target radius, impact, gravity)   rule as it was (2 cross.)   this rule
=====================================  ==========================  ==========================
15 m, 1.5 km/s, none                    0.035 s  0.398 -> -8.0 %    0.735 s  0.238 ->  0.0 %
20 m, 2.0 km/s, kdtree                  0.055 s  0.642 -> -10.7 %   0.32 s   0.574 -> -0.03 %
20 m, 2.5 km/s, kdtree                  0.08 s   0.460 -> -1.7 %    0.52 s   0.452 -> -0.10 %
15 m, 1.5 km/s, kdtree, seed 1          0.03 s   0.650 -> -5.4 %    0.18 s   0.614 -> -0.44 %
15 m, 1.5 km/s, kdtree, seed 2          0.035 s  0.443 -> -18.5 %   0.735 s  0.309 -> -0.55 %
15 m, 1.5 km/s, kdtree, seed 3          0.04 s   0.302 -> -47 %     0.85 s   0.158 -> -0.22 %
=====================================  ==========================  ==========================

The old rule stops at 0.03-0.08 s, before damage has stopped creeping and before late splits
(seed 2: 0.352 -> 0.309 at 0.53 s after a quiet 0.1-0.5 s; the quickstart: 0.644 at 0.09 s,
0.527 after a split at 0.35 s). With a window of 2 crossings the damage criterion misses creep
that comes one particle every few snapshots (seed 3: -3.3 %, seed 2: -12.9 % with the two other
criteria); a window of t/8 still misses it (seed 2 -12.9 %, seed 3 -3.3 %), t/6 passes with
-1.3 % (seed 3), t/4 with -0.55 % at worst. ``converge_damage_tol`` 3e-3 instead of 1e-3 fails seed 3
(-3.3 %). Criterion 3 is what stops the shorter windows from stopping on a remnant about to come
apart (the 15 m case: two pieces drifting apart at ~1.5 m/s joined by one particle until it
failed at 0.265 s, v_int ~1-5 m/s until then, 0.03-0.07 m/s after; without it a t/8 window stops
at 0.25 s, -32 %); with t/4 it was never the binding criterion in these runs, but it is the one
that sees a piece drift off with its damage frozen. A window set by the drift speed (the time to
open the slack at v_int, as first proposed) does not work: for a rigid remnant it is the cap,
whatever the cap. The price: the rule stops 6-21 x later than the old one did, so t_end must
leave room (the quickstart's split at 0.35 s lies after its t_end = 0.15 s). Bodies of a few
hundred particles are below what the damage criterion can resolve (one particle is > 1e-3 of the
target: any growth blocks, a window without growth says little; measured: 264 particles hit at
300 m/s, stopped at 14 crossings with M_lr 0.117, 0.093 at 5 x). With the Grady-Kipp damage of
the shipped ``olivine`` (15 m, seed 1 as above): the old rule stopped at 0.065 s (M_lr 0.270,
0.142 at 5 x); this one had not stopped by 1.4 s although M_lr (0.0928) had not moved since
0.6 s: 1.0-1.4e-3 of the target's mass, in the remnant and the fragments, keeps growing in D by
> 1e-3 per window (``converge_damage_tol`` 3e-3 stops it at 0.95 s). That was measured when the
damage criterion counted the whole target; it now counts the largest remnant only (criterion 2),
and still blocks on the quickstart to 0.75 s (remnant growth 2.0e-3 there). Such runs end at t_end.

Fragments are linked as in the analysis (``link_length_factor`` lattice spacings of the
initial body); damaged = D >= 1 or eroded. Every solver backend calls
:attr:`StageContext.should_stop` after each snapshot (rank 0 decides under MPI). The monitor
keeps the target's damage field and largest-remnant membership of the snapshots inside the
current window (5 bytes per target particle and snapshot).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..model import FLAG_ERODED, ImpactSetup, Snapshot
from .fragments import DEFAULT_LINK_FACTOR, BodyLinker

#: smallest fragment (particles) counted in the fragment set
RESOLVED_PARTICLES = 10
#: the criteria off: the rule as it was before the damage, window-fraction and rigidity
#: criteria (criterion 1 over converge_window crossings); for comparisons
LEGACY = {"damage_tol": None, "window_fraction": 0.0, "horizon": None, "neck_tol": None}
#: names of the criteria in ``blocked_by``
CRITERIA = ("window", "damaged_fraction", "m_lr", "fragments", "damage_growth", "remnant_motion", "thin_bridge")


def rigid_residual_speed(position: np.ndarray, velocity: np.ndarray, mass: np.ndarray,
                         quantile: float | None = None) -> float:
    """Speed (m/s) of a particle set's motion beyond a rigid body: each particle's velocity less
    the centre-of-mass velocity and the rotation omega = I^-1 L about the centre of mass (least
    squares; a singular inertia tensor, e.g. a line, rotates about the axes it can); returns
    the mass-weighted ``quantile`` of those speeds (the speed that a mass fraction
    1 - quantile exceeds), or with None their mass-weighted rms. 0 for fewer than two particles."""
    w = np.asarray(mass, float)
    if w.size < 2 or not w.sum() > 0:
        return 0.0
    x = np.asarray(position, float)
    v = np.asarray(velocity, float)
    wt = w.sum()
    r = x - (w[:, None] * x).sum(0) / wt
    u = v - (w[:, None] * v).sum(0) / wt
    r2 = np.einsum("ij,ij->i", r, r)
    inertia = np.eye(3) * float(w @ r2) - np.einsum("i,ij,ik->jk", w, r, r)
    ang = (w[:, None] * np.cross(r, u)).sum(0)
    omega = np.linalg.lstsq(inertia, ang, rcond=1e-12)[0]
    res = u - np.cross(omega, r)
    sp2 = np.einsum("ij,ij->i", res, res)
    if quantile is None:
        return float(math.sqrt(max(float(w @ sp2) / wt, 0.0)))
    order = np.argsort(sp2)
    k = int(np.searchsorted(np.cumsum(w[order]), quantile * wt))
    return float(math.sqrt(sp2[order[min(k, w.size - 1)]]))


@dataclass
class ConvergenceMonitor:
    """Callable ``(snapshot) -> stop reason or None``; keeps the history it decided on.

    window_s: the shortest window (s); tol: criterion 1; damage_step, damage_tol: criterion 2
    (damage_tol None: off); window_fraction: the window is at least this fraction of t (0: a
    fixed window); horizon: criterion 3 (None: off). ``history`` rows are
    (t s, damaged fraction, M_lr fraction, resolved fragments, remnant internal speed m/s).
    """

    setup: ImpactSetup
    window_s: float
    tol: float = 0.01
    link_length_factor: float = DEFAULT_LINK_FACTOR
    damage_step: float = 1e-3
    damage_tol: float | None = 1e-3
    window_fraction: float = 0.25
    horizon: float | None = 5.0
    #: criterion 4: largest target mass fraction one damaged particle of the remnant may hold
    neck_tol: float | None = 0.01
    #: the remnant's internal speed: "quantile" (the speed exceeded by a fraction tol of its
    #: mass) or "rms" (mass-weighted rms); for comparisons (benchmarks/stop_rule.py --variant)
    speed_measure: str = "quantile"
    #: which of the window's internal speeds criterion 3 takes: "median", "max" or "last" (with
    #: t/4 the same stops in the measured runs but one: "max" never stopped seed 2, whose
    #: remnant's speed spikes for a snapshot every ~0.1 s); for comparisons
    speed_stat: str = "median"
    history: list[tuple[float, float, float, int, float]] = field(default_factory=list)
    converged_at_s: float | None = None
    #: what the last check saw (summary keys without the ``converge_`` prefix)
    last_check: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        b = self.setup.body
        self.target = np.asarray(b.body_id) == 0
        self.m = np.asarray(b.mass, float)
        self.m_target = float(self.m[self.target].sum())
        eroded0 = (np.asarray(b.flags) & FLAG_ERODED) != 0
        self.linker = BodyLinker.for_body(b.position, b.spacing, eroded0, b.body_id,
                                          link_length_factor=self.link_length_factor)
        #: gap (m) between two parts of the remnant at which their last contact breaks
        self.slack_m = max(self.link_length_factor - 1.0, 0.0) * self.linker.spacing_m
        #: time -> (target damage (float32, failed = 1), target particles in the largest remnant)
        self._damage: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        #: time -> the target mass fraction the heaviest damaged neck of the remnant holds
        self._neck: dict[float, float] = {}

    @classmethod
    def for_setup(cls, setup: ImpactSetup, window_crossings: float, tol: float,
                  link_length_factor: float = DEFAULT_LINK_FACTOR, **criteria) -> "ConvergenceMonitor":
        """The monitor with its shortest window in sound-crossing times R_equiv / C1 of the
        target; ``criteria``: damage_step, damage_tol, window_fraction, horizon, neck_tol (or ``**LEGACY``)."""
        return cls(setup, window_crossings * crossing_time(setup), tol, link_length_factor, **criteria)

    def reset(self) -> None:
        """Forget the history (a resumed stage feeds the archived snapshots again)."""
        self.history.clear()
        self._damage.clear()
        self._neck.clear()
        self.converged_at_s = None
        self.last_check = {}

    def window_at(self, t: float) -> float:
        """The window (s) the check at time t looks back over."""
        return max(self.window_s, self.window_fraction * t)

    def measure(self, snap: Snapshot) -> tuple[float, float, int, float]:
        """(damaged target mass fraction, M_lr / M_target, resolved fragments, internal speed
        of the largest remnant m/s) of a snapshot."""
        return self._measure(snap)[0]

    def _measure(self, snap: Snapshot) -> tuple[tuple[float, float, int, float], tuple[np.ndarray, np.ndarray],
                                                float]:
        d_field = np.asarray(snap.damage, float)
        dead = d_field >= 1.0
        if snap.eroded is not None:
            dead |= np.asarray(snap.eroded, bool)
        d_tgt = np.where(dead, 1.0, d_field)[self.target].astype(np.float32)
        damaged = float(self.m[self.target & dead].sum()) / self.m_target
        fid, links = self.linker.label_and_links(snap.position, self.m, ~dead)
        ok = fid >= 0
        if not ok.any():
            return (damaged, 0.0, 0, 0.0), (d_tgt, np.zeros(d_tgt.size, bool)), 0.0
        fmass = np.bincount(fid[ok], weights=self.m[ok])
        count = np.bincount(fid[ok])
        lr = fid == 0
        v_int = rigid_residual_speed(np.asarray(snap.position)[lr], np.asarray(snap.velocity)[lr], self.m[lr],
                                     quantile=None if self.speed_measure == "rms" else 1.0 - self.tol)
        neck = 0.0
        if self.neck_tol is not None:
            from .bridges import neck_masses

            loc = np.full(lr.size, -1, np.int64)
            loc[lr] = np.arange(int(lr.sum()))
            inside = lr[links[:, 0]] & lr[links[:, 1]]
            held = neck_masses(int(lr.sum()), loc[links[inside]], self.m[lr])
            cracked = d_field[lr] > 0.0          # alive (D < 1) in the remnant, and cracking
            if cracked.any():
                neck = float(held[cracked].max()) / self.m_target
        return ((damaged, float(fmass[0]) / self.m_target, int(np.sum(count >= RESOLVED_PARTICLES)), v_int),
                (d_tgt, lr[self.target]), neck)

    def __call__(self, snap: Snapshot | None) -> str | None:
        if snap is None:
            return None
        t = float(snap.time)
        # a resumed solver may emit again the snapshot it resumes from: it replaces the old entry
        while self.history and self.history[-1][0] >= t * (1 - 1e-12):
            self._damage.pop(self.history.pop()[0], None)
        (d, mlr, nf, v_int), d_tgt, neck = self._measure(snap)
        self.history.append((t, d, mlr, nf, v_int))
        self._damage[t] = d_tgt
        self._neck[t] = neck
        why = self.check()
        return "converged" if why is None else None

    def check(self) -> list[str] | None:
        """Decide on the history so far: None when converged (and ``converged_at_s`` set),
        else the criteria that failed (:data:`CRITERIA`)."""
        t = self.history[-1][0]
        w = self.window_at(t)
        info: dict = {"window_used_s": w}
        self.last_check = info
        old = [h for h in self.history if h[0] <= t - w * (1 - 1e-9)]
        if t < w or not old:
            info["blocked_by"] = "window"
            return ["window"]
        t0, d0, m0, n0, _ = old[-1]
        for tk in [tk for tk in self._damage if tk < t0]:   # the window start only moves on
            del self._damage[tk]
        for tk in [tk for tk in self._neck if tk < t]:
            del self._neck[tk]
        window = [h for h in self.history if h[0] >= t0]
        failed = []
        if not all(abs(h[1] - d0) < self.tol for h in window):
            failed.append("damaged_fraction")
        if not all(abs(h[2] - m0) <= self.tol * max(m0, 1e-12) for h in window):
            failed.append("m_lr")
        if not all(h[3] == n0 for h in window):
            failed.append("fragments")
        if self.damage_tol is not None:
            ref = self._damage.get(t0)
            if ref is None:    # not kept (history edited from outside): cannot tell
                grown = math.inf
            else:
                # damage that can still change the outcome: in the largest remnant at the window's
                # start or end (a bridge creeping to D = 1, or one that failed inside the window);
                # debris and detached fragments grinding on do not move M_lr
                (d1, lr1), (d0_, lr0) = self._damage[t], ref
                grew = ((d1 - d0_) > self.damage_step) & (lr0 | lr1)
                grown = float(self.m[self.target][grew].sum()) / self.m_target
            info["damage_growth_fraction"] = grown
            if not grown < self.damage_tol:
                failed.append("damage_growth")
        if self.horizon is not None:
            vs = [h[4] for h in window]
            v = max(vs) if self.speed_stat == "max" else vs[-1] if self.speed_stat == "last" else float(np.median(vs))
            gap = v * max(self.horizon - 1.0, 0.0) * t
            info.update(internal_speed_m_s=v, separation_m=gap)
            if not gap < self.slack_m:
                failed.append("remnant_motion")
        if self.neck_tol is not None:
            neck = self._neck.get(t, math.inf)
            info["neck_fraction"] = neck
            if not neck <= self.neck_tol:
                failed.append("thin_bridge")
        info["blocked_by"] = ",".join(failed)
        if failed:
            return failed
        self.converged_at_s = t0
        return None

    def summary(self) -> dict:
        out = {"converge_window_s": self.window_s, "converge_tol": self.tol,
               "n_convergence_checks": len(self.history),
               "converge_window_fraction": self.window_fraction}
        if self.damage_tol is not None:
            out.update(converge_damage_step=self.damage_step, converge_damage_tol=self.damage_tol)
        if self.horizon is not None:
            out.update(converge_horizon=self.horizon, converge_slack_m=self.slack_m)
        if self.neck_tol is not None:
            out["converge_neck_tol"] = self.neck_tol
        if self.converged_at_s is not None:
            out["converged_since_s"] = self.converged_at_s
        if self.history:
            t, d, mlr, nf, _ = self.history[-1]
            out.update(converge_damaged_fraction=d, converge_m_lr_fraction=mlr, converge_n_fragments=nf)
        out.update({f"converge_{k}": v for k, v in self.last_check.items()})
        return out


def target_radius(setup: ImpactSetup) -> float:
    """Volume-equivalent radius (m) of the target (body_id 0): its particles' volumes m / rho."""
    b = setup.body
    tgt = np.asarray(b.body_id) == 0
    vol = float(np.sum(np.asarray(b.mass)[tgt] / np.asarray(b.density)[tgt]))
    return (3.0 * vol / (4.0 * math.pi)) ** (1.0 / 3.0)


def crossing_time(setup: ImpactSetup) -> float:
    """Sound-crossing time R_equiv / C1 (s) of the target (:func:`target_radius`, the largest
    bulk sound speed C1 of the materials)."""
    return target_radius(setup) / max(mat.C1 for mat in setup.materials)
