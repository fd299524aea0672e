"""``rebound`` reaccumulator: the impact's fragments and free particles as hard spheres in
REBOUND, under self-gravity, until ``t_ff_multiple`` free-fall times (MODEL.md §10).

Algorithm (SI units; t_ff, R: the target's free-fall time and radius, from the hand-off)
-------------------------------------------------------------------------------------------
* Start: the hand-off spheres (:func:`rubblebridge.reaccumulate.handoff`) in their centre-of-mass
  frame. Equal-volume spheres of neighbouring SPH particles overlap (r = 0.62 dx on a cubic
  lattice), and a fragment's sphere may contain particles next to it: overlaps are removed
  first by push-apart (:func:`rubblebridge.reaccumulate.push_apart`, velocities kept) to
  ``overlap_tolerance`` r_min.
* REBOUND as the aggregator uses it: leapfrog; self-gravity from the ``kdtree`` gravity
  backend through ``additional_forces`` (``gravity = "kdtree"``) or REBOUND's own tree;
  ``collision = "tree"``; collisions resolved by the aggregator's compiled resolver
  (:class:`rubblebridge_rebound.collide.FrictionResolver`: normal restitution
  ``restitution``, Coulomb friction ``friction``, REBOUND's minimum separation push
  ``separation_rate`` / dt); Plummer softening ``softening`` r_min; open boundary, root box
  ``box_factor`` R.
* Segments of at most ``segment_steps`` steps with dt = dt_factor r_min / v_ref, v_ref =
  max(v_esc, fastest body relative to the centre of mass of the integrated bodies), v_esc =
  sqrt(2 G M_int / R), at most ``dt_max`` t_ff: dt grows as fast ejecta leave. Between
  segments: the integrated bodies are moved back to their centre-of-mass frame (escapers
  carry momentum away; the frame offset is kept, results are in the hand-off frame);
  with ``merge``, touching pairs (surface gap below ``contact_gap`` r_min) slower than their
  mutual escape speed sqrt(2 G (m1 + m2) / (r1 + r2)) merge into one sphere (mass, momentum
  and volume conserved, at their centre of mass; each body at most once per segment, heaviest
  pairs first, so a touching chain grows pair by pair); bodies leave the
  integration when unbound from the integrated mass (point-mass estimate) and moving
  outward, both about the centre of mass of the integrated bodies and about that of the
  largest cluster of touching bodies (a fast projectile drags the overall centre of mass),
  and either beyond ``escape_radius`` R or faster than ``fast_escape`` v_esc; bound bodies
  beyond ``escape_radius`` R whose apocentre would leave 0.45 box sides leave too (they
  keep their state at removal and are tested for binding at the end). The integration
  stops early when one body is left.
* Checkpoints every ``checkpoint_interval`` t_ff: REBOUND's binary snapshot plus an .npz of
  the loop state in ``ctx.workdir``; the running simulation is reloaded from the file, so a
  resumed run follows the same path as an uninterrupted one.
* End: contact clusters of the final bodies (gap below ``contact_gap`` r_min), the largest
  is the remnant; bodies bound to it (iterative, :func:`rubblebridge.reaccumulate.bound_to_largest`).
"""

from __future__ import annotations

import logging
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from rubblebridge.backends import ReaccumulatorBackend, ReaccumulatorOptions
from rubblebridge.errors import InputError, SolverError
from rubblebridge.options import opt

from .reaccumulate_state import ARCHIVE, STATE, LoopState, atomic_savez, fingerprint
from .simulation import Settings, build, load, read

log = logging.getLogger("rubblebridge.reaccumulate.rebound")


@dataclass(frozen=True)
class ReboundReaccumulatorOptions(ReaccumulatorOptions):
    """Options of the ``rebound`` reaccumulator (times in target free-fall times t_ff, lengths in
    the smallest hand-off radius r_min or the target radius R)."""

    restitution: float = opt(0.4, ge=0.0, le=1.0, doc="normal coefficient of restitution", unit="1")
    friction: float = opt(0.5, ge=0.0, le=2.0, doc="Coulomb friction coefficient of contacts (the aggregator's "
                                                   "resolver; 0: frictionless)", unit="1")
    merge: bool = opt(False, doc="merge touching pairs slower than their mutual escape speed into one sphere "
                                 "(mass, momentum, volume conserved)")
    gravity: Literal["kdtree", "rebound"] = opt("kdtree", choices=("kdtree", "rebound"),
                                                doc="self-gravity: the kdtree backend (through REBOUND's "
                                                    "additional_forces) or REBOUND's own tree")
    theta: float = opt(0.6, gt=0.0, le=2.0, doc="opening parameter of the kdtree gravity", unit="1")
    opening_angle: float = opt(0.5, gt=0.0, le=1.5, doc="opening angle of REBOUND's gravity tree "
                                                        "(gravity = \"rebound\")", unit="rad")
    softening: float = opt(0.1, ge=0.0, doc="Plummer softening length", unit="r_min")
    separation_rate: float = opt(0.02, ge=0.0, le=10.0, doc="REBOUND minimum_collision_velocity in units of 1/dt",
                                 unit="1")
    dt_factor: float = opt(0.25, gt=0.0, le=0.5, doc="dt = dt_factor r_min / v_ref (two bodies close in by at most "
                                                      "2 dt_factor r_min per step)", unit="1")
    dt_max: float = opt(0.01, gt=0.0, le=0.1, doc="largest time step", unit="t_ff")
    segment_steps: int = opt(100, ge=1, le=100000, doc="steps between merge / escape checks (at most)")
    segment_max: float = opt(0.1, gt=0.0, le=1.0, doc="longest interval between merge / escape checks",
                             unit="t_ff")
    overlap_tolerance: float = opt(0.01, gt=0.0, lt=0.5, doc="initial push-apart target: largest overlap",
                                   unit="r_min")
    cleanup_max_iter: int = opt(2000, ge=1, doc="maximum push-apart sweeps at the hand-off")
    contact_gap: float = opt(0.05, ge=0.0, le=1.0, doc="surface gap below which two bodies touch (clusters, "
                                                       "merging)", unit="r_min")
    escape_radius: float = opt(4.0, gt=1.0, doc="bodies unbound and outbound (about the centre of mass of the "
                                                "integrated bodies and about the largest cluster) beyond this "
                                                "distance leave the integration", unit="R")
    fast_escape: float = opt(5.0, gt=1.0, doc="unbound outbound bodies faster than this leave at once",
                             unit="v_esc")
    box_factor: float = opt(20.0, gt=2.0, doc="REBOUND root box side", unit="R")
    checkpoint_interval: float = opt(1.0, gt=0.0, doc="checkpoint every", unit="t_ff")

    def validate(self) -> None:
        if self.box_factor * 0.45 <= self.escape_radius:
            raise InputError(f"reaccumulate.box_factor = {self.box_factor}: must exceed escape_radius / 0.45 = "
                             f"{self.escape_radius / 0.45:.4g}")


class ReboundReaccumulator(ReaccumulatorBackend):
    """Gravitational re-accumulation of the impact's fragments in REBOUND (hard spheres)."""

    name = "rebound"
    requires = ("rebound", "numba", "llvmlite")
    default_priority = 10
    Options = ReboundReaccumulatorOptions

    def reaccumulate(self, handoff, ctx):
        return run_reaccumulation(handoff, self.options, ctx)


# --------------------------------------------------------------------------- engine


class _Run:
    """One re-accumulation: the REBOUND simulation, its gravity callback, the resolver and the
    :class:`~.reaccumulate_state.LoopState` (SI; see the module docstring)."""

    def __init__(self, ho, opts, ctx):
        from .collide import FrictionResolver

        self.ho, self.opts, self.ctx = ho, opts, ctx
        self.wall0 = time.perf_counter()
        if ho.n == 0:
            raise InputError("reaccumulate: the hand-off holds no bodies (everything eroded?)")
        self.G = opts.G
        self.t_ff = ho.t_ff_s
        self.t_end = opts.t_ff_multiple * self.t_ff
        self.R = ho.target_radius_m
        self.M_tar = ho.target_mass_kg
        self.box = opts.box_factor * self.R
        self.st = LoopState(ho, opts)
        self.r_min = float(self.st.r.min())
        soft = opts.softening * self.r_min
        self.cfg = Settings(G=opts.G, gravity=opts.gravity, softening=soft, theta=opts.theta,
                            opening_angle=None if opts.gravity == "kdtree" else opts.opening_angle)
        self.gap = opts.contact_gap * self.r_min
        workdir = Path(ctx.workdir)
        workdir.mkdir(parents=True, exist_ok=True)
        self.workdir, self.arc_path, self.state_path = workdir, workdir / ARCHIVE, workdir / STATE
        self.fp = fingerprint(ho, opts, ctx.seed)
        self.resolver = FrictionResolver(opts.restitution, 0.0, opts.friction)
        self.sim = self.force = None
        self.push: dict[str, float] = {}

    def start(self) -> None:
        """The checkpoint's simulation when resuming, else the hand-off pushed apart (velocities
        kept) in a fresh one."""
        from rubblebridge.reaccumulate import push_apart

        opts, st, r_min = self.opts, self.st, self.r_min
        resumed = False
        if self.ctx.resume and self.arc_path.exists() and self.state_path.exists():
            with np.load(self.state_path, allow_pickle=False) as z:
                if str(z["fingerprint"]) == self.fp:
                    st.restore(z)
                    self.push = {k: float(z[k]) for k in ("push_sweeps", "ov_before", "ov_after", "push_max")}
                    resumed = True
                else:
                    log.warning("reaccumulate checkpoint in %s is for another hand-off/options; starting afresh",
                                self.workdir)
        if resumed:
            self.sim, self.force = load(self.arc_path, self.cfg, 1.0, self.resolver)
            if self.sim.N != st.ids.size:
                raise SolverError(f"reaccumulate checkpoint {self.arc_path}: {self.sim.N} bodies, state says "
                                  f"{st.ids.size}")
            log.info("resuming re-accumulation at t = %.3g t_ff from %s", self.sim.t / self.t_ff, self.arc_path)
            return
        x_new, sweeps, ov_after, ov_before = push_apart(st.x, st.r, st.m, opts.overlap_tolerance * r_min,
                                                        max_iter=opts.cleanup_max_iter)
        self.push = {"push_sweeps": float(sweeps), "ov_before": ov_before, "ov_after": ov_after,
                     "push_max": float(np.linalg.norm(x_new - st.x, axis=1).max())}
        if ov_after > opts.overlap_tolerance * r_min:
            log.warning("hand-off push-apart stopped after %d sweeps at overlap %.3g r_min", sweeps, ov_after / r_min)
        st.x = x_new
        self.sim, self.force = build(self.cfg, 1.0, self.box, st.x, st.v, st.m, st.r, 0.0,
                                     self.ctx.rng(9).integers(1, 2**31 - 1), self.resolver)

    def checkpoint(self) -> None:
        """The state as it comes out of a segment, then go on from the file (a resumed run
        starts exactly here)."""
        st = self.st
        st.wall += time.perf_counter() - self.wall0
        self.wall0 = time.perf_counter()
        tmp = self.arc_path.with_name(self.arc_path.name + ".tmp")
        if tmp.exists():
            tmp.unlink()
        self.sim.save_to_file(str(tmp), delete_file=True)
        os.replace(tmp, self.arc_path)
        atomic_savez(self.state_path, fingerprint=np.array(self.fp), **st.arrays(),
                     **{k_: np.array(v_) for k_, v_ in self.push.items()})
        self.sim, self.force = load(self.arc_path, self.cfg, 1.0, self.resolver)

    def between(self, t: float):
        """Between two segments at time t: back to the centre-of-mass frame of the integrated
        bodies, merging, escapers, the changes applied to REBOUND. Returns (ids, v, r, v_esc,
        mass of the largest cluster) of the bodies still integrated."""
        from .reaccumulate_segment import escapers, merge_slow_contacts

        opts, st = self.opts, self.st
        ids = st.ids
        x, v = read(self.sim, ids.size)
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(v))):
            raise SolverError("REBOUND state became non-finite", step=st.n_steps)
        m, r = st.m[ids], st.r[ids]
        # back to the centre-of-mass frame of the integrated bodies
        Mi = float(m.sum())
        c = (m[:, None] * x).sum(0) / Mi
        cv = (m[:, None] * v).sum(0) / Mi
        o = st.shift(t)
        st.fo, st.fv, st.ft = o + c, st.fv + cv, t
        x, v = x - c, v - cv
        changed = bool(np.any(c != 0.0) or np.any(cv != 0.0))
        remove = np.zeros(ids.size, bool)
        if opts.merge and ids.size > 1:   # merging of slow contacts
            m, r, gone = merge_slow_contacts(st, ids, x, v, m, r, self.gap, self.G)
            if gone is not None:
                remove |= gone
                changed = True
        out, m_lr_now, vesc = escapers(x, v, m, r, remove, self.gap, self.G, self.R, opts, self.box)
        if out.any():
            sh = st.shift(t)
            b = ids[out]
            st.x[b], st.v[b] = x[out] + sh, v[out] + st.fv
            st.status[b] = 1
            remove |= out
            log.debug("%d bodies left at t = %.3g t_ff", int(out.sum()), t / self.t_ff)
        ids, x, v, m, r = self.apply(t, ids, x, v, m, r, changed, remove)
        return ids, v, r, vesc, m_lr_now

    def apply(self, t: float, ids, x, v, m, r, changed: bool, remove):
        """The bodies' new state into REBOUND, the removed ones out of it (a rebuild when many
        leave: the first segments); returns (ids, x, v, m, r) of those still integrated."""
        st, sim = self.st, self.sim
        if changed:
            sim.set_serialized_particle_data(m=np.ascontiguousarray(m), r=np.ascontiguousarray(r),
                                             xyz=np.ascontiguousarray(x), vxvyvz=np.ascontiguousarray(v))
        if remove.any():
            keep = ~remove
            if remove.sum() > 0.1 * ids.size:  # many leave (the first segments): rebuild
                self.sim, self.force = build(self.cfg, 1.0, self.box, x[keep], v[keep], m[keep], r[keep], t,
                                             sim.rand_seed, self.resolver)
            else:
                for i in np.flatnonzero(remove)[::-1]:
                    sim.remove(int(i))
            ids, x, v, m, r = ids[keep], x[keep], v[keep], m[keep], r[keep]
            st.ids = ids
        sh = st.shift(t)
        st.x[ids], st.v[ids] = x + sh, v + st.fv
        return ids, x, v, m, r

    def record(self, t: float, ids, m_lr: float) -> None:
        """History: largest contact cluster and largest body among all live (non-merged) bodies."""
        st = self.st
        alive = st.status != 2
        st.hist["t_s"].append(t)
        st.hist["m_lr_fraction"].append(m_lr / self.M_tar)
        st.hist["largest_body_fraction"].append(float(st.m[alive].max()) / self.M_tar)
        st.hist["n_bodies"].append(float(ids.size))

    def advance(self, t: float, ids, v, r, vesc: float) -> float:
        """The next segment: dt from the fastest body and the smallest radius, at most
        ``segment_steps`` steps and ``segment_max`` t_ff, landing on t_end. Returns its length
        in t_ff."""
        from .collide import P_MCV

        opts, st, t_ff, t_end = self.opts, self.st, self.t_ff, self.t_end
        vref = max(vesc, float(np.sqrt(np.einsum("ij,ij->i", v, v).max())))
        dt = min(opts.dt_factor * float(r.min()) / vref, opts.dt_max * t_ff)
        nst = int(max(1, min(opts.segment_steps, math.ceil(opts.segment_max * t_ff / dt),
                             math.ceil((t_end - t) / dt))))
        if nst * dt > t_end - t:  # land on t_end
            dt = (t_end - t) / nst
        st.hist["dt_s"].append(dt)
        sim = self.sim
        sim.dt = dt
        self.resolver.params[P_MCV] = opts.separation_rate / dt
        sim.steps(nst)
        if self.force is not None:
            self.force.check()
        if sim.N != ids.size:
            raise SolverError(f"REBOUND dropped {ids.size - sim.N} bodies at its box boundary; raise "
                              f"reaccumulate.box_factor (now {opts.box_factor})", step=st.n_steps)
        st.n_steps += nst
        st.k += 1
        return nst * dt / t_ff


def run_reaccumulation(ho, opts, ctx):
    """Integrate a :class:`~rubblebridge.reaccumulate.HandOff`; returns a
    :class:`~rubblebridge.reaccumulate.Reaccumulation` (see the module docstring)."""
    run = _Run(ho, opts, ctx)
    run.start()
    t_ff, t_end = run.t_ff, run.t_end
    ckpt_dt = opts.checkpoint_interval * t_ff
    next_ckpt = (math.floor(run.sim.t / ckpt_dt + 1e-9) + 1) * ckpt_dt

    from tqdm.auto import tqdm

    with tqdm(total=opts.t_ff_multiple, initial=run.sim.t / t_ff, desc="reaccumulate (rebound)",
              bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.2f}/{total:.1f} t_ff [{elapsed}<{remaining}]",
              smoothing=0.0, disable=not ctx.progress, leave=False) as bar:   # ETA from the mean rate
        while True:
            t = float(run.sim.t)
            if t >= next_ckpt * (1.0 - 1e-12) and t < t_end * (1.0 - 1e-12):
                run.checkpoint()
                next_ckpt = (math.floor(t / ckpt_dt + 1e-9) + 1) * ckpt_dt
            ids, v, r, vesc, m_lr = run.between(t)
            run.record(t, ids, m_lr)
            if t >= t_end * (1.0 - 1e-12) or ids.size < 2:
                run.st.hist["dt_s"].append(float("nan"))
                break
            bar.update(run.advance(t, ids, v, r, vesc))

    t_final = float(run.sim.t)
    run.sim = run.force = None
    wall = run.st.wall + time.perf_counter() - run.wall0
    return _outcome(run, t_final, wall)


def _outcome(run: _Run, t_final: float, wall: float):
    """The final bodies, their contact clusters (the largest is the remnant), the bodies bound to
    it, and the summary, in the hand-off frame."""
    from rubblebridge.reaccumulate import (SPIN_NOTE, Reaccumulation, bound_to_largest, clusters_by_mass,
                                           components, contacts)

    ho, opts, st, push, r_min = run.ho, run.opts, run.st, run.push, run.r_min
    G, t_ff, R, M_tar, gap = run.G, run.t_ff, run.R, run.M_tar, run.gap
    alive = np.flatnonzero(st.status != 2)  # final bodies
    index = np.full(ho.n, -1, np.int64)
    index[alive] = np.arange(alive.size)
    root = st.parent.copy()
    for _ in range(64):  # follow merge chains to their survivor
        nxt = root[root]
        if np.array_equal(nxt, root):
            break
        root = nxt
    body_of = index[root]
    fm, fr, fx, fv = st.m[alive], st.r[alive], st.x[alive], st.v[alive]
    esc = st.status[alive] == 1
    live = ~esc
    cl = np.full(alive.size, -1, np.int64)
    if live.any():
        lab = components(int(live.sum()), contacts(fx[live], fr[live], gap))
        cl[live] = clusters_by_mass(fm[live], lab)[0]
    lr = cl == 0
    bound = bound_to_largest(fx, fv, fm, lr, G)
    m_lr = float(fm[lr].sum())
    M_all = ho.total_mass_kg
    # the hand-off centre-of-mass frame back to the hand-off frame
    fx = fx + st.com0
    fv = fv + st.vcom0
    s = {
        "m_lr_fraction": m_lr / M_tar,
        "m_lr_kg": m_lr,
        "m_lr_n_bodies": int(lr.sum()),
        "largest_body_fraction": float(fm.max()) / M_tar,
        "second_cluster_fraction": (float(fm[cl == 1].sum()) / M_tar) if (cl == 1).any() else 0.0,
        "bound_mass_fraction": float(fm[bound].sum()) / M_all,
        "escaped_mass_fraction": (float(fm[esc].sum()) + ho.eroded_mass_kg) / M_all,
        "eroded_mass_fraction": ho.eroded_mass_kg / M_all,
        "n_bodies": int(alive.size),
        "n_bodies_initial": ho.n,
        "n_fragments_initial": int((ho.fragment_id >= 0).sum()),
        "n_free_particles_initial": int((ho.fragment_id < 0).sum()),
        "n_escaped": int(esc.sum()),
        "n_clusters": int(cl.max()) + 1 if live.any() else 0,
        "n_merges": int(st.n_merges),
        "merge": int(opts.merge),
        "t_end_s": t_final,
        "t_end_t_ff": t_final / t_ff,
        "t_ff_s": t_ff,
        "t_ff_multiple": opts.t_ff_multiple,
        "target_radius_m": R,
        "target_mass_kg": M_tar,
        "handoff_time_s": ho.time_s,
        "n_steps": int(st.n_steps),
        "n_segments": int(st.k),
        "dt_min_s": float(np.nanmin(st.hist["dt_s"])) if np.isfinite(st.hist["dt_s"]).any() else float("nan"),
        "dt_max_s": float(np.nanmax(st.hist["dt_s"])) if np.isfinite(st.hist["dt_s"]).any() else float("nan"),
        "handoff_overlap_max_rel": push["ov_before"] / r_min,
        "handoff_push_sweeps": int(push["push_sweeps"]),
        "handoff_push_max_m": push["push_max"],
        "r_min_m": r_min,
        "restitution": opts.restitution,
        "friction": opts.friction,
        "integration_wall_time_s": wall,
        "note": SPIN_NOTE,
    }
    log.info("reaccumulate: M_lr/M_target = %.4f (%d bodies), bound %.4f, %d escaped, %d merges, %d steps, "
             "t = %.3g t_ff, %.1f s", s["m_lr_fraction"], s["m_lr_n_bodies"], s["bound_mass_fraction"],
             s["n_escaped"], s["n_merges"], s["n_steps"], s["t_end_t_ff"], wall)
    hist = {k: np.asarray(v, float) for k, v in st.hist.items()}
    return Reaccumulation(fm, fr, fx, fv, esc, cl, bound, body_of, hist, s)
