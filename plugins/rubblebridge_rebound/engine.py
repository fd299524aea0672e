"""The REBOUND aggregation loop (imported lazily: it imports rebound and numba).

Algorithm
---------
* Cloud: R_cloud = (3 V / (4 pi f))^(1/3), V = total pebble volume, f =
  ``filling_factor``; centres placed at random without overlap
  (:func:`rubblebridge.packing.place_in_sphere`, reproducible from
  ``ctx.rng(31)``), velocities = the PebbleSet's, shifted to the centre-of-mass
  frame. t_ff = sqrt(R_cloud^3 / (G M)).
* REBOUND: leapfrog; self-gravity from the ``kdtree`` backend (quadrupole
  k-D tree, ``theta``) through REBOUND's ``additional_forces`` with
  ``sim.gravity = "none"`` (default ``gravity = "kdtree"``: 3400 Steins
  pebbles, 2.9 ms instead of ~20 ms for REBOUND's monopole tree, and ~10x
  more accurate), or REBOUND's own ``gravity = "tree"`` (``opening_angle``);
  ``collision = "tree"`` (overlap + approaching test each step); collisions
  resolved by REBOUND's normal hard-sphere rule with a constant coefficient of
  restitution plus a Coulomb-limited tangential impulse (``friction``, a
  compiled resolver, :mod:`rubblebridge_rebound.collide`; the pile's rigid
  rotation rate, updated every segment, is the reference for sliding), or by
  REBOUND's frictionless ``hardsphere`` with ``friction = 0`` (restitution a
  numba ``cfunc`` pointer); no Python call per collision either way,
  ``boundary = "open"`` with a root box of side ``box_factor`` R_cloud centred
  on the centre of mass. REBOUND's tree needs a finite box; nothing reaches its
  edge because outbound pebbles beyond ``escape_radius`` R_cloud that are
  unbound, or bound on an orbit whose apocentre (point-mass estimate) lies
  beyond 0.45 box sides, are taken out of the integration first (they stay in
  the returned Aggregate with their state at removal, ``n_escaped``).
* Time step: dt = dt_factor * r_min / v_ref, v_ref = max(v_esc, 2 max|v0|),
  v_esc = sqrt(2 G M / R_pile), R_pile = (sum r^3 / 0.6)^(1/3); at most
  0.01 t_ff. Constant for the whole run.
* Resting contacts (REBOUND issue #865): ``hardsphere`` only reverses the
  normal velocity of an approaching overlapping pair, so pebbles in lasting
  contact under gravity slowly sink into each other. REBOUND's own remedy is
  used: ``minimum_collision_velocity`` = ``separation_rate`` / dt, i.e. a
  colliding pair separates at least at separation_rate * overlap / dt (a
  restoring push proportional to the overlap, active only in collisions). It
  bounds the sinking and adds no damping. ``project_overlaps``
  (off by default) instead pushes pairs deeper than ``project_above`` apart
  after every segment; measured here it pumps energy into the pile (KE/|PE|
  floor ~1e-3 instead of ~5e-5 for 300 pebbles) and is kept only as an option.
* Segments of ``segment`` t_ff; after each, the settle test
  (:class:`rubblebridge.pile.SettleRule`), with numbers taken from the pile
  itself. Kinetic energy: the internal KE (centre-of-mass motion and rigid
  rotation removed) is compared with the *rattle floor* of the same pile
  (:func:`rubblebridge.pile.rattle_energy`): hard spheres resting in contact
  gain a dt per step from the forces on them and give it back in a collision,
  a = |g| (gravity from REBOUND's last step) + P pi r^2 / m (the load of the
  pebbles above, lithostatic pressure P from the same accelerations), so a
  settled pile cannot be quieter than KE_rattle = sum 0.5 m (a dt)^2. Measured:
  settled piles sit at 1.5-2.5 KE_rattle (300 pebbles, MODEL §11's matrix) and
  ~2.8 (2000 pebbles), while KE/|PE| itself ranges 1e-5-2e-4 with the size
  distribution, so no fixed KE/|PE| limit fits all (without the load term the
  ratio grew from ~6 to ~24 between 300 and 2000 pebbles). A segment is quiet
  when KE < ``rattle_factor`` KE_rattle (or KE/|PE| < ``ke_over_pe_max`` where
  that is set) and "no pebble moving": the displacement of each pebble over the
  segment (rigid motion removed) over the segment time is below
  ``vmax_over_vesc_max`` v_esc, except for the fastest pebbles that together
  hold at most ``moving_mass_max`` of the mass (default 1e-4: in a broad size
  distribution a few small pebbles rattle in the cages of large ones long
  after the pile has settled). Settled: ``settle_window`` t_ff of quiet
  segments whose KE has stopped falling (median of the second half of the
  window >= (1 - ``plateau_drop``) x that of the first). Stalled (fails early,
  before ``t_max``): ``stall_window`` t_ff without a quiet segment while
  neither the KE nor the bulk speed falls any more (an elastic pile, a pebble
  in orbit). The instantaneous speeds are reported too
  (``vmax_instant_over_vesc``); they carry the step-to-step rattle (~ a dt).
* Checkpoints every ``checkpoint_interval`` t_ff: a REBOUND snapshot
  (``sim.save_to_file``, a new file name each time) and then the loop state
  (:class:`~rubblebridge_rebound.state.AggregationState`, an .npz that names
  the snapshot: written last, it is the commit point; older snapshots are then
  removed) in ``ctx.workdir``; the running simulation itself is reloaded from
  that file, so an interrupted run resumed with ``ctx.resume`` follows exactly
  the same path as an uninterrupted one.
* After settling: overlap clean-up (push-apart to ``overlap_tolerance`` r_min),
  then diagnostics about the centre of mass of the largest cluster of touching
  pebbles (gap below ``contact_gap`` r_min; :func:`rubblebridge.pile.pile_diagnostics`).
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rubblebridge.errors import InputError, SolverError
from rubblebridge.model import Aggregate
from rubblebridge.packing import max_overlap, place_in_sphere, push_apart
from rubblebridge.pile import (SettleRule, bulk_speed, internal_motion, leaving, pile_diagnostics,  # noqa: F401
                               rattle_energy, segment_speeds)

from .simulation import Settings, accelerations, build, load, read
from .state import AggregationState

log = logging.getLogger("rubblebridge.aggregate.rebound")

ARCHIVE_STEM = "rebound_aggregate"
STATE = "rebound_aggregate_state.npz"
#: packing fraction used only to estimate the pile radius for v_esc (and dt)
PILE_PACKING = 0.6


def _settings(opts) -> Settings:
    """The REBOUND set-up of an aggregation (:func:`.simulation.configure`)."""
    return Settings(G=opts.G, gravity=opts.gravity, softening=opts.softening, theta=opts.theta,
                    opening_angle=opts.opening_angle, restitution=opts.restitution,
                    separation_rate=opts.separation_rate)


def _fingerprint(pebbles, opts, seed) -> str:
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(pebbles.radius).tobytes())
    h.update(np.ascontiguousarray(pebbles.velocity).tobytes())
    h.update(np.ascontiguousarray(pebbles.position).tobytes())
    h.update(repr(float(pebbles.density)).encode())
    h.update(json.dumps(opts.to_dict(), sort_keys=True, default=str).encode())
    h.update(str(int(seed)).encode())
    return h.hexdigest()


@dataclass(frozen=True)
class Plan:
    """Numbers fixed for the whole run (SI; see the module docstring)."""

    n: int
    r_min: float
    M: float
    R_cloud: float
    t_ff: float
    v_esc: float
    dt: float
    seg_steps: int
    seg_time: float
    ckpt_every: int
    n_max: int
    box: float
    rule: SettleRule

    @classmethod
    def make(cls, r, m, v0, opts) -> "Plan":
        n = r.size
        M = float(m.sum())
        vol = (4.0 / 3.0) * math.pi * float(np.sum(r**3))
        R_cloud = (3.0 * vol / (4.0 * math.pi * opts.filling_factor)) ** (1.0 / 3.0)
        t_ff = math.sqrt(R_cloud**3 / (opts.G * M))
        R_pile = (float(np.sum(r**3)) / PILE_PACKING) ** (1.0 / 3.0)
        v_esc = math.sqrt(2.0 * opts.G * M / R_pile)
        v_ref = max(v_esc, 2.0 * float(np.linalg.norm(v0, axis=1).max()))
        dt = min(opts.dt_factor * float(r.min()) / v_ref, 0.01 * t_ff)
        seg_steps = max(1, int(round(opts.segment * t_ff / dt)))
        seg_time = seg_steps * dt
        segs = lambda t: max(1, int(math.ceil(t * t_ff / seg_time)))  # noqa: E731
        rule = SettleRule(window=segs(opts.settle_window), vmax=opts.vmax_over_vesc_max,
                          floor_factor=opts.rattle_factor, ke_max=opts.ke_over_pe_max,
                          plateau_drop=opts.plateau_drop,
                          stall=segs(opts.stall_window) if opts.stall_window > 0 else 0)
        return cls(n=n, r_min=float(r.min()), M=M, R_cloud=R_cloud, t_ff=t_ff, v_esc=v_esc, dt=dt,
                   seg_steps=seg_steps, seg_time=seg_time,
                   ckpt_every=max(1, int(round(opts.checkpoint_interval * t_ff / seg_time))),
                   n_max=int(math.ceil(opts.t_max * t_ff / seg_time)), box=opts.box_factor * R_cloud, rule=rule)


class _Run:
    """One aggregation: the REBOUND simulation, its plan and its :class:`AggregationState`."""

    def __init__(self, pebbles, opts, ctx):
        self.opts, self.ctx = opts, ctx
        self.cfg = _settings(opts)
        self.pebbles_density = float(pebbles.density)
        self.r = np.asarray(pebbles.radius, dtype=np.float64)
        self.m = np.asarray(pebbles.mass, dtype=np.float64)
        if self.r.size < 2:
            raise InputError(f"aggregator: {self.r.size} pebble(s): need at least 2 to aggregate")
        v0 = np.asarray(pebbles.velocity, dtype=np.float64)
        self.v0 = v0 - (self.m[:, None] * v0).sum(0) / self.m.sum()
        self.plan = Plan.make(self.r, self.m, self.v0, opts)
        self.workdir = Path(ctx.workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.fp = _fingerprint(pebbles, opts, ctx.seed)
        self.resolver = None
        if opts.friction > 0.0:
            from .collide import FrictionResolver

            self.resolver = FrictionResolver(opts.restitution, opts.separation_rate / self.plan.dt, opts.friction)
        from .collide import particle_columns

        self.columns = particle_columns()
        self.sim = self.force = None
        self.last = dict.fromkeys(("ke", "ke_total", "floor", "vmax", "vbulk", "moving", "vinst"), float("nan"))

    # ---------------------------------------------------------------- simulation
    def build(self, x, v, ids, t, seed) -> None:
        self.sim, self.force = build(self.cfg, self.plan.dt, self.plan.box, x, v, self.m[ids], self.r[ids], t,
                                     seed, self.resolver)

    def load(self, path: Path) -> None:
        self.sim, self.force = load(path, self.cfg, self.plan.dt, self.resolver)

    def start(self) -> AggregationState:
        """A fresh state (random cloud from ``ctx.rng(31)``) or the checkpoint's when resuming."""
        p, state_path = self.plan, self.workdir / STATE
        if self.ctx.resume and state_path.exists():
            st = AggregationState.load(state_path)
            arc = self.workdir / st.archive
            if st.fingerprint != self.fp:
                log.warning("rebound checkpoint in %s is for other pebbles/options; starting afresh", self.workdir)
            elif not arc.exists():
                log.warning("rebound checkpoint %s has no simulation file %s; starting afresh", state_path, arc)
            else:
                self.load(arc)
                if self.sim.N != st.ids.size:
                    raise SolverError(f"rebound checkpoint {arc}: {self.sim.N} particles, state says {st.ids.size}")
                log.info("resuming rebound aggregation at t = %.3g t_ff from %s", self.sim.t / p.t_ff, arc)
                return st
        rng = self.ctx.rng(31)
        x0 = place_in_sphere(self.r, p.R_cloud, rng)
        x0 -= (self.m[:, None] * x0).sum(0) / p.M
        st = AggregationState.start(self.fp, x0, self.v0, internal_motion(x0, self.v0, self.m)[3])
        self.build(x0, self.v0, st.ids, 0.0, rng.integers(1, 2**31 - 1))
        return st

    def checkpoint(self, st: AggregationState, wall: float) -> None:
        """REBOUND snapshot under a new name, then the state that names it (the commit point),
        then the older snapshots go; the simulation continues from the file it wrote."""
        name = f"{ARCHIVE_STEM}_{st.k:07d}.bin"
        arc = self.workdir / name
        tmp = arc.with_name(name + ".tmp")
        if tmp.exists():
            tmp.unlink()
        self.sim.save_to_file(str(tmp), delete_file=True)
        os.replace(tmp, arc)
        st.archive, st.wall = name, wall
        st.save(self.workdir / STATE)
        for old in self.workdir.glob(f"{ARCHIVE_STEM}_*.bin"):
            if old.name != name:
                old.unlink()
        self.load(arc)

    # ---------------------------------------------------------------- one segment
    def segment(self, st: AggregationState) -> bool:
        """Advance one segment; update ``st``; True when settled."""
        opts, p, sim = self.opts, self.plan, self.sim
        sim.steps(p.seg_steps)
        if self.force is not None:
            self.force.check()
        ids = st.ids
        if sim.N != ids.size:
            raise SolverError(f"REBOUND dropped {ids.size - sim.N} pebble(s) at its box boundary; "
                              f"raise aggregator.box_factor (now {opts.box_factor})", step=int(sim.steps_done))
        r, m = self.r[ids], self.m[ids]
        x, v = read(sim, ids.size)
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(v))):
            raise SolverError("REBOUND state became non-finite", step=int(sim.steps_done))
        acc = accelerations(sim, ids.size, self.columns)
        ov_seg = max_overlap(x, r)
        st.ov_run = max(st.ov_run, ov_seg)
        projected = None
        if opts.project_overlaps and ov_seg > opts.project_above * p.r_min:
            projected, _, _, _ = push_apart(x, r, m, opts.project_above * p.r_min, max_iter=500)
            sim.set_serialized_particle_data(xyz=np.ascontiguousarray(projected))
        com, vcom, vint, omega = internal_motion(x, v, m)
        st.omega = omega
        if self.resolver is not None:  # friction acts on sliding relative to the pile's rigid rotation
            nc, ns = self.resolver.take_counts()
            st.n_coll, st.n_slide = st.n_coll + nc, st.n_slide + ns
            self.resolver.omega = omega
        if st.x_prev.shape == x.shape:
            speed = segment_speeds(x, st.x_prev, com, st.com_prev, omega, p.seg_time) / p.v_esc
            vdisp = float(speed.max())
            vbulk, moving = bulk_speed(speed, m, opts.moving_mass_max, opts.vmax_over_vesc_max)
        else:
            vdisp = vbulk = moving = float("inf")
        ke_int = 0.5 * float(np.sum(m * np.einsum("ij,ij->i", vint, vint)))
        ke_raw = 0.5 * float(np.sum(m * np.einsum("ij,ij->i", v, v)))
        dvc = v - vcom
        ke_com = 0.5 * float(np.sum(m * np.einsum("ij,ij->i", dvc, dvc)))
        pe = abs(sim.energy() - ke_raw)
        ke, floor = ke_int / pe, rattle_energy(m, acc, p.dt, x, r) / pe
        vinst = float(np.sqrt(np.einsum("ij,ij->i", vint, vint).max())) / p.v_esc
        self.last = {"ke": ke, "ke_total": ke_com / pe, "floor": floor, "vmax": vdisp, "vbulk": vbulk,
                     "moving": moving, "vinst": vinst}
        st.x_prev, st.com_prev = (x.copy() if projected is None else projected), com
        st.record(t=sim.t, ke=ke, floor=floor, vmax=vdisp, vbulk=vbulk, vinst=vinst, ov=ov_seg / p.r_min)
        log.debug("t = %.3f t_ff: KE/|PE| = %.3g (rattle floor %.3g), v_max/v_esc = %.3g, max overlap = %.3g "
                  "r_min", sim.t / p.t_ff, ke, floor, vdisp, ov_seg / p.r_min)
        out = leaving(x - com, dvc, opts.G * m.sum(), opts.escape_radius * p.R_cloud, 0.45 * p.box)
        if np.any(out):
            self.remove(st, out, x if projected is None else projected, v)
            return False
        return st.monitor.update(p.rule, ke, floor, vbulk)

    def remove(self, st: AggregationState, out, x, v) -> None:
        """Take the pebbles ``out`` out of the integration (kept in ``st`` with their state now),
        re-centre the rest on its own centre of mass and rebuild the simulation."""
        t_now, seed_now = self.sim.t, self.sim.rand_seed
        shift = st.shift(t_now)
        ids = st.ids
        st.x_all[ids[out]], st.v_all[ids[out]] = x[out] + shift, v[out] + st.frame_v
        st.escaped[ids[out]] = True
        log.info("%d pebble(s) left the cloud at t = %.3g t_ff", int(out.sum()), t_now / self.plan.t_ff)
        keep = ~out
        st.ids = ids = ids[keep]
        if ids.size < 2:
            raise SolverError("aggregation: fewer than 2 bound pebbles left", step=int(self.sim.steps_done))
        xk, vk, mk = x[keep], v[keep], self.m[ids]
        ck = (mk[:, None] * xk).sum(0) / mk.sum()
        vck = (mk[:, None] * vk).sum(0) / mk.sum()
        st.frame_o, st.frame_v, st.frame_t = shift + ck, st.frame_v + vck, t_now
        st.x_prev = np.zeros((0, 3))
        self.build(xk - ck, vk - vck, ids, t_now, seed_now)
        st.monitor.reset()

    def message(self) -> str:
        """Where the settle test stands (for a failure)."""
        o, last = self.opts, self.last
        limit = (f"limit {o.ke_over_pe_max:g}" if o.ke_over_pe_max is not None else
                 f"limit {o.rattle_factor:g} x the rattle floor {last['floor']:.3g}")
        return (f"KE/|PE| = {last['ke']:.3g} ({limit}), v_max/v_esc = {last['vbulk']:.3g} "
                f"(limit {o.vmax_over_vesc_max:g})")


def run_aggregation(pebbles, opts, ctx) -> Aggregate:
    """Collapse ``pebbles`` (PebbleSet) into a settled Aggregate. See the module docstring."""
    wall0 = time.perf_counter()
    run = _Run(pebbles, opts, ctx)
    p = run.plan
    log.info("rebound aggregation: N=%d R_cloud=%.4g m t_ff=%.4g s v_esc=%.4g m/s dt=%.4g s "
             "(%d steps per %.3g t_ff segment)", p.n, p.R_cloud, p.t_ff, p.v_esc, p.dt, p.seg_steps, opts.segment)
    st = run.start()
    wall_before = st.wall
    if run.resolver is not None:
        run.resolver.omega = st.omega  # the pile's rotation rate at the start (or at the checkpoint)

    from tqdm.auto import tqdm

    settled = stalled = False
    with tqdm(total=opts.t_max, initial=st.k * p.seg_time / p.t_ff, desc="aggregate (rebound)",
              bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.2f}/{total:.1f} t_ff [{elapsed}<{remaining}]",
              disable=not ctx.progress, leave=False) as bar:
        while st.k < p.n_max:
            settled = run.segment(st)
            st.k += 1
            bar.update(p.seg_time / p.t_ff)
            if settled:
                break
            if st.monitor.stalled(p.rule):
                stalled = True
                break
            if st.k % p.ckpt_every == 0:
                run.checkpoint(st, wall_before + time.perf_counter() - wall0)

    sim = run.sim
    t_end = float(sim.t)
    n_steps = int(round(t_end / p.dt))
    if not settled:
        if stalled:
            msg = (f"aggregation stalled at t = {t_end / p.t_ff:.3g} t_ff: no quiet segment for "
                   f"{opts.stall_window} t_ff while the kinetic energy stopped falling; " + run.message())
        else:
            msg = f"aggregation did not settle within t_max = {opts.t_max} t_ff: " + run.message()
        if not opts.allow_unsettled:
            raise SolverError(msg + "; raise t_max or the thresholds, or set allow_unsettled", step=n_steps)
        log.warning(msg)
    x, v = read(sim, st.ids.size)
    st.x_all[st.ids] = x + st.shift(t_end)
    st.v_all[st.ids] = v + st.frame_v
    run.sim = run.force = None
    return _finish(run, st, t_end, n_steps, settled, wall_before + time.perf_counter() - wall0)


def _finish(run: _Run, st: AggregationState, t_end: float, n_steps: int, settled: bool, wall: float) -> Aggregate:
    """Overlap clean-up, then the settled pile's diagnostics and the Aggregate."""
    opts, p, r, m = run.opts, run.plan, run.r, run.m
    n = p.n
    x_all, v_all = st.x_all, st.v_all
    alive = np.zeros(n, dtype=bool)
    alive[st.ids] = True
    ov_before = max_overlap(x_all[alive], r[alive])
    tol_abs = opts.overlap_tolerance * p.r_min
    x_clean, sweeps, ov_after, _ = push_apart(x_all[alive], r[alive], m[alive], tol_abs,
                                              max_iter=opts.cleanup_max_iter)
    if ov_after > tol_abs:
        log.warning("overlap clean-up stopped after %d sweeps at max overlap %.3g r_min (target %.3g)",
                    sweeps, ov_after / p.r_min, opts.overlap_tolerance)
    x_all[alive] = x_clean
    ov_final = max_overlap(x_all, r)

    pos, vel, diag, prof = pile_diagnostics(x_all, v_all, r, m, opts.contact_gap * p.r_min, opts.n_shells)
    cluster = prof.pop("_cluster")
    prof.update({"history_t_s": np.array(st.hist["t"]), "history_ke_over_pe": np.array(st.hist["ke"]),
                 "history_rattle_floor_over_pe": np.array(st.hist["floor"]),
                 "history_vmax_over_vesc": np.array(st.hist["vmax"]),
                 "history_vmax_bulk_over_vesc": np.array(st.hist["vbulk"]),
                 "history_vmax_instant_over_vesc": np.array(st.hist["vinst"]),
                 "history_max_overlap_rel": np.array(st.hist["ov"])})
    last = run.last
    summary = {
        "n_pebbles": int(n),
        "n_cluster": diag["n_cluster"],
        "n_detached": int((alive & ~cluster).sum()),
        "n_escaped": int(st.escaped.sum()),
        "settled": int(settled),
        "packing_fraction": diag["packing_fraction"],
        "packing_fraction_rcp_estimate": diag["packing_fraction_rcp_estimate"],
        "ke_over_pe": float(last["ke"]),
        "ke_total_over_pe": float(last["ke_total"]),
        "rattle_floor_over_pe": float(last["floor"]),
        "ke_over_rattle_floor": float(last["ke"] / last["floor"]) if last["floor"] > 0 else float("nan"),
        "vmax_over_vesc": float(last["vmax"]),
        "vmax_bulk_over_vesc": float(last["vbulk"]),
        "moving_mass_fraction": float(last["moving"]),
        "vmax_instant_over_vesc": float(last["vinst"]),
        "max_overlap_rel": ov_final / p.r_min,
        "max_overlap_rel_before_cleanup": ov_before / p.r_min,
        "max_overlap_rel_during_run": st.ov_run / p.r_min,
        "cleanup_sweeps": int(sweeps),
        "coordination_number": diag["coordination_number"],
        "radius_m": diag["radius_m"],
        "cloud_radius_m": p.R_cloud,
        "mass_kg": p.M,
        "v_esc_m_s": p.v_esc,
        "t_settle_s": t_end,
        "t_settle_t_ff": t_end / p.t_ff,
        "t_ff_s": p.t_ff,
        "dt_s": p.dt,
        "n_steps": n_steps,
        "wall_time_s": wall,
        "restitution": opts.restitution,
        "friction": opts.friction,
        "friction_collisions": int(st.n_coll),
        "friction_sliding_fraction": st.n_slide / st.n_coll if st.n_coll else float("nan"),
    }
    log.info("aggregate: %s", ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                                        for k, v in summary.items()))
    return Aggregate(position=pos, velocity=vel, radius=r, mass=m, density=float(run.pebbles_density),
                     time=t_end, summary=summary, profiles=prof)
