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

import hashlib
import json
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

log = logging.getLogger("rubblebridge.reaccumulate.rebound")

ARCHIVE = "rebound_reaccumulate.bin"
STATE = "rebound_reaccumulate_state.npz"
HISTORY = ("t_s", "m_lr_fraction", "largest_body_fraction", "n_bodies", "dt_s")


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


def _configure(sim, opts, dt: float, soft: float, resolver):
    """Modules and function pointers (again after loading a binary); returns the gravity
    callback (None with REBOUND's gravity), which must live as long as the simulation."""
    from .engine import TreeGravityForce

    sim.G = opts.G
    sim.integrator = "leapfrog"
    sim.dt = dt
    if opts.gravity == "kdtree":
        sim.gravity = "none"
        force = TreeGravityForce(opts.G, soft, opts.theta)
        sim.additional_forces = force
    else:
        force = None
        sim.gravity = "tree"
        sim.opening_angle2 = opts.opening_angle**2
    sim.softening = soft
    sim.collision = "tree"
    sim.boundary = "open"
    sim.exact_finish_time = 0
    resolver.install(sim)
    return force


def _build(opts, dt, soft, box, x, v, m, r, t, resolver, rand_seed):
    """A fresh simulation; ``rand_seed``: REBOUND's seed (it shuffles the collisions it finds
    each step; left unset it comes from the clock, and two runs differ)."""
    import rebound

    sim = rebound.Simulation()
    sim.rand_seed = int(rand_seed)
    sim.root_size = box
    sim.N_root_x = sim.N_root_y = sim.N_root_z = 1
    force = _configure(sim, opts, dt, soft, resolver)
    for i in range(len(m)):
        sim.add(m=float(m[i]), r=float(r[i]), x=float(x[i, 0]), y=float(x[i, 1]), z=float(x[i, 2]),
                vx=float(v[i, 0]), vy=float(v[i, 1]), vz=float(v[i, 2]))
    sim.t = t
    return sim, force


def _load(path: Path, opts, dt, soft, resolver):
    import warnings

    import rebound

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        sim = rebound.Simulation(str(path))
    return sim, _configure(sim, opts, dt, soft, resolver)


def _read(sim, n):
    x = np.zeros((n, 3))
    v = np.zeros((n, 3))
    sim.serialize_particle_data(xyz=x, vxvyvz=v)
    return x, v


def _fingerprint(ho, opts, seed) -> str:
    h = hashlib.sha256()
    for a in (ho.mass_kg, ho.radius_m, ho.position_m, ho.velocity_m_s):
        h.update(np.ascontiguousarray(a).tobytes())
    h.update(repr((ho.target_mass_kg, ho.target_radius_m, ho.t_ff_s)).encode())
    h.update(json.dumps(opts.to_dict(), sort_keys=True, default=str).encode())
    h.update(str(int(seed)).encode())
    return h.hexdigest()


def _atomic_savez(path: Path, **arrays) -> None:
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, path)


def _matching(pairs: np.ndarray, m: np.ndarray) -> np.ndarray:
    """A greedy matching of candidate merge pairs, heaviest pairs first: each body merges at
    most once per segment, so a chain of touching bodies grows pair by pair instead of
    collapsing into one sphere at its centre of mass at once."""
    if pairs.size == 0:
        return pairs.reshape(0, 2)
    order = np.argsort(-(m[pairs[:, 0]] + m[pairs[:, 1]]), kind="stable")
    used = np.zeros(m.size, bool)
    keep = []
    for a, b in pairs[order]:
        if not (used[a] or used[b]):
            used[a] = used[b] = True
            keep.append((a, b))
    return np.array(keep, np.int64).reshape(-1, 2)


class _Loop:
    """The state carried between segments (body table, sim order, frame, history)."""

    def __init__(self, ho, opts):
        n = ho.n
        self.m = ho.mass_kg.astype(float).copy()
        self.r = ho.radius_m.astype(float).copy()
        M = float(self.m.sum())
        com = (self.m[:, None] * ho.position_m).sum(0) / M
        vcom = (self.m[:, None] * ho.velocity_m_s).sum(0) / M
        self.com0, self.vcom0 = com, vcom  # hand-off frame -> its centre-of-mass frame
        self.x = ho.position_m - com
        self.v = ho.velocity_m_s - vcom
        self.status = np.zeros(n, np.int8)  # 0 integrated, 1 escaped, 2 merged into parent
        self.parent = np.arange(n)
        self.ids = np.arange(n)
        self.fo = np.zeros(3)  # simulation frame = centre-of-mass frame shifted by fo + fv (t - ft)
        self.fv = np.zeros(3)
        self.ft = 0.0
        self.hist = {k: [] for k in HISTORY}
        self.k = 0
        self.n_merges = 0
        self.n_steps = 0
        self.wall = 0.0

    def arrays(self) -> dict:
        return {"m": self.m, "r": self.r, "x": self.x, "v": self.v, "status": self.status, "parent": self.parent,
                "ids": self.ids, "fo": self.fo, "fv": self.fv, "ft": np.array(self.ft), "k": np.array(self.k),
                "n_merges": np.array(self.n_merges), "n_steps": np.array(self.n_steps), "wall": np.array(self.wall),
                **{"hist_" + k: np.asarray(v, float) for k, v in self.hist.items()}}

    def restore(self, z) -> None:
        for a in ("m", "r", "x", "v", "fo", "fv"):
            setattr(self, a, z[a].astype(float).copy())
        self.status = z["status"].astype(np.int8).copy()
        self.parent = z["parent"].astype(np.int64).copy()
        self.ids = z["ids"].astype(np.int64).copy()
        self.ft = float(z["ft"])
        self.k, self.n_merges, self.n_steps = int(z["k"]), int(z["n_merges"]), int(z["n_steps"])
        self.wall = float(z["wall"])
        self.hist = {k: list(z["hist_" + k]) for k in HISTORY}

    def shift(self, t: float) -> np.ndarray:
        return self.fo + self.fv * (t - self.ft)


def run_reaccumulation(ho, opts, ctx):
    """Integrate a :class:`~rubblebridge.reaccumulate.HandOff`; returns a
    :class:`~rubblebridge.reaccumulate.Reaccumulation` (see the module docstring)."""
    from rubblebridge.reaccumulate import (SPIN_NOTE, Reaccumulation, bound_to_largest, clusters_by_mass, components,
                                           contacts, push_apart)

    from .collide import P_MCV, FrictionResolver

    wall0 = time.perf_counter()
    if ho.n == 0:
        raise InputError("reaccumulate: the hand-off holds no bodies (everything eroded?)")
    G = opts.G
    t_ff = ho.t_ff_s
    t_end = opts.t_ff_multiple * t_ff
    R = ho.target_radius_m
    M_tar = ho.target_mass_kg
    box = opts.box_factor * R
    st = _Loop(ho, opts)
    r_min = float(st.r.min())
    soft = opts.softening * r_min
    gap = opts.contact_gap * r_min
    workdir = Path(ctx.workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    arc_path, state_path = workdir / ARCHIVE, workdir / STATE
    fp = _fingerprint(ho, opts, ctx.seed)
    resolver = FrictionResolver(opts.restitution, 0.0, opts.friction)

    resumed = False
    sim = force = None
    if ctx.resume and arc_path.exists() and state_path.exists():
        with np.load(state_path, allow_pickle=False) as z:
            if str(z["fingerprint"]) == fp:
                st.restore(z)
                push = {k: float(z[k]) for k in ("push_sweeps", "ov_before", "ov_after", "push_max")}
                resumed = True
            else:
                log.warning("reaccumulate checkpoint in %s is for another hand-off/options; starting afresh", workdir)
    if resumed:
        sim, force = _load(arc_path, opts, 1.0, soft, resolver)
        if sim.N != st.ids.size:
            raise SolverError(f"reaccumulate checkpoint {arc_path}: {sim.N} bodies, state says {st.ids.size}")
        log.info("resuming re-accumulation at t = %.3g t_ff from %s", sim.t / t_ff, arc_path)
    else:
        x_new, sweeps, ov_after, ov_before = push_apart(st.x, st.r, st.m, opts.overlap_tolerance * r_min,
                                                        max_iter=opts.cleanup_max_iter)
        push = {"push_sweeps": float(sweeps), "ov_before": ov_before, "ov_after": ov_after,
                "push_max": float(np.linalg.norm(x_new - st.x, axis=1).max())}
        if ov_after > opts.overlap_tolerance * r_min:
            log.warning("hand-off push-apart stopped after %d sweeps at overlap %.3g r_min", sweeps, ov_after / r_min)
        st.x = x_new
        sim, force = _build(opts, 1.0, soft, box, st.x, st.v, st.m, st.r, 0.0, resolver,
                            ctx.rng(9).integers(1, 2**31 - 1))
    ckpt_dt = opts.checkpoint_interval * t_ff
    next_ckpt = (math.floor(sim.t / ckpt_dt + 1e-9) + 1) * ckpt_dt

    from tqdm.auto import tqdm

    with tqdm(total=opts.t_ff_multiple, initial=sim.t / t_ff, desc="reaccumulate (rebound)",
              bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.2f}/{total:.1f} t_ff [{elapsed}<{remaining}]",
              smoothing=0.0, disable=not ctx.progress, leave=False) as bar:   # ETA from the mean rate
        while True:
            t = float(sim.t)
            if t >= next_ckpt * (1.0 - 1e-12) and t < t_end * (1.0 - 1e-12):
                # checkpoint the state as it comes out of a segment, then go on from the file
                # (a resumed run starts exactly here)
                st.wall += time.perf_counter() - wall0
                wall0 = time.perf_counter()
                tmp = arc_path.with_name(arc_path.name + ".tmp")
                if tmp.exists():
                    tmp.unlink()
                sim.save_to_file(str(tmp), delete_file=True)
                os.replace(tmp, arc_path)
                _atomic_savez(state_path, fingerprint=np.array(fp), **st.arrays(),
                              **{k_: np.array(v_) for k_, v_ in push.items()})
                sim, force = _load(arc_path, opts, 1.0, soft, resolver)
                next_ckpt = (math.floor(t / ckpt_dt + 1e-9) + 1) * ckpt_dt
            ids = st.ids
            x, v = _read(sim, ids.size)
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
            # merging of slow contacts
            if opts.merge and ids.size > 1:
                p = contacts(x, r, gap)
                if p.size:
                    i, j = p[:, 0], p[:, 1]
                    dv = np.linalg.norm(v[i] - v[j], axis=1)
                    slow = dv * dv < 2.0 * G * (m[i] + m[j]) / (r[i] + r[j])
                    p = _matching(p[slow], m)
                if p.size:
                    lab = components(ids.size, p)
                    k = int(lab.max()) + 1
                    cnt = np.bincount(lab, minlength=k)
                    grp = cnt[lab] > 1
                    M_g = np.bincount(lab, weights=m, minlength=k)
                    X_g = np.stack([np.bincount(lab, weights=m * x[:, d], minlength=k) for d in range(3)], 1) / M_g[:, None]
                    V_g = np.stack([np.bincount(lab, weights=m * v[:, d], minlength=k) for d in range(3)], 1) / M_g[:, None]
                    R_g = np.bincount(lab, weights=r**3, minlength=k) ** (1.0 / 3.0)
                    # survivor: the heaviest member (lowest index on ties)
                    order = np.lexsort((np.arange(ids.size), -m, lab))
                    first = np.ones(ids.size, bool)
                    first[1:] = lab[order][1:] != lab[order][:-1]
                    surv = np.full(k, -1, np.int64)
                    surv[lab[order][first]] = order[first]
                    gone = grp & (np.arange(ids.size) != surv[lab])
                    s_idx = np.flatnonzero(grp & ~gone)
                    g = lab[s_idx]
                    m = m.copy(); r = r.copy()
                    m[s_idx], r[s_idx], x[s_idx], v[s_idx] = M_g[g], R_g[g], X_g[g], V_g[g]
                    st.m[ids[s_idx]], st.r[ids[s_idx]] = M_g[g], R_g[g]
                    st.status[ids[gone]] = 2
                    st.parent[ids[gone]] = ids[surv[lab[gone]]]
                    st.n_merges += int(gone.sum())
                    remove |= gone
                    changed = True
            # escapers: unbound and leaving both about the centre of mass of the integrated bodies
            # and about the largest cluster of touching bodies (the remnant; a fast projectile
            # drags the overall centre of mass), point mass = all integrated mass
            keep_mask = ~remove
            kidx = np.flatnonzero(keep_mask)
            klab = components(kidx.size, contacts(x[kidx], r[kidx], gap))
            cm_k = np.bincount(klab, weights=m[kidx])
            in_lr = np.zeros(ids.size, bool)
            in_lr[kidx[klab == int(np.argmax(cm_k))]] = True
            m_lr_now = float(cm_k.max())
            Mi = float(m[keep_mask].sum())
            vesc = math.sqrt(2.0 * G * Mi / R)
            mu = G * Mi
            X_lr = (m[in_lr, None] * x[in_lr]).sum(0) / m[in_lr].sum()
            V_lr = (m[in_lr, None] * v[in_lr]).sum(0) / m[in_lr].sum()
            out = keep_mask.copy()
            for xc, vc in ((np.zeros(3), np.zeros(3)), (X_lr, V_lr)):
                dx, dv = x - xc, v - vc
                d = np.linalg.norm(dx, axis=1)
                radial = np.einsum("ij,ij->i", dx, dv)
                sp2 = np.einsum("ij,ij->i", dv, dv)
                with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                    e = 0.5 * sp2 - mu / np.maximum(d, 1e-300)
                    hv = np.cross(dx, dv)
                    h2 = np.einsum("ij,ij->i", hv, hv)
                    ecc = np.sqrt(np.maximum(1.0 + 2.0 * e * h2 / mu**2, 0.0))
                    apo = np.where(e < 0, -mu / (2.0 * e) * (1.0 + ecc), np.inf)
                far = d > opts.escape_radius * R
                out &= (radial > 0) & (((e >= 0) & (far | (sp2 > (opts.fast_escape * vesc) ** 2)))
                                       | ((apo > 0.45 * box) & far))
            out &= ~in_lr
            if out.all() or (keep_mask & ~out).sum() == 0:  # never empty the simulation
                heavy = int(np.argmax(np.where(keep_mask, m, -1.0)))
                out[heavy] = False
            if out.any():
                sh = st.shift(t)
                b = ids[out]
                st.x[b], st.v[b] = x[out] + sh, v[out] + st.fv
                st.status[b] = 1
                remove |= out
                log.debug("%d bodies left at t = %.3g t_ff", int(out.sum()), t / t_ff)
            # apply to REBOUND
            if changed:
                sim.set_serialized_particle_data(m=np.ascontiguousarray(m), r=np.ascontiguousarray(r),
                                                 xyz=np.ascontiguousarray(x), vxvyvz=np.ascontiguousarray(v))
            if remove.any():
                keep = ~remove
                if remove.sum() > 0.1 * ids.size:  # many leave (the first segments): rebuild
                    sim, force = _build(opts, 1.0, soft, box, x[keep], v[keep], m[keep], r[keep], t, resolver,
                                        sim.rand_seed)
                else:
                    for i in np.flatnonzero(remove)[::-1]:
                        sim.remove(int(i))
                ids, x, v, m, r = ids[keep], x[keep], v[keep], m[keep], r[keep]
                st.ids = ids
            sh = st.shift(t)
            st.x[ids], st.v[ids] = x + sh, v + st.fv
            # history: largest contact cluster and largest body among all live (non-merged) bodies
            m_lr = m_lr_now
            alive = st.status != 2
            st.hist["t_s"].append(t)
            st.hist["m_lr_fraction"].append(m_lr / M_tar)
            st.hist["largest_body_fraction"].append(float(st.m[alive].max()) / M_tar)
            st.hist["n_bodies"].append(float(ids.size))
            if t >= t_end * (1.0 - 1e-12) or ids.size < 2:
                st.hist["dt_s"].append(float("nan"))
                break
            # next segment
            vref = max(vesc, float(np.sqrt(np.einsum("ij,ij->i", v, v).max())))
            dt = min(opts.dt_factor * float(r.min()) / vref, opts.dt_max * t_ff)
            nst = int(max(1, min(opts.segment_steps, math.ceil(opts.segment_max * t_ff / dt),
                                 math.ceil((t_end - t) / dt))))
            if nst * dt > t_end - t:  # land on t_end
                dt = (t_end - t) / nst
            st.hist["dt_s"].append(dt)
            sim.dt = dt
            resolver.params[P_MCV] = opts.separation_rate / dt
            sim.steps(nst)
            if force is not None:
                force.check()
            if sim.N != ids.size:
                raise SolverError(f"REBOUND dropped {ids.size - sim.N} bodies at its box boundary; raise "
                                  f"reaccumulate.box_factor (now {opts.box_factor})", step=st.n_steps)
            st.n_steps += nst
            st.k += 1
            bar.update(nst * dt / t_ff)

    t_final = float(sim.t)
    sim = force = None
    wall = st.wall + time.perf_counter() - wall0

    # ------------------------------------------------------------ outcome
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
