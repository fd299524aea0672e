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
* Segments of ``segment`` t_ff; after each, the settle check: internal
  kinetic energy (centre-of-mass motion and rigid rotation removed) over
  |potential energy| (REBOUND's direct sum, softened as REBOUND softens) below
  ``ke_over_pe_max``, and "no pebble moving": the displacement of each
  pebble over the segment (rigid motion removed) divided by the segment time
  below ``vmax_over_vesc_max`` v_esc, except for the fastest pebbles that
  together hold at most ``moving_mass_max`` of the mass (default 1e-4: in a
  broad size distribution a few small pebbles rattle in the cages of large ones
  long after the pile has settled; in the Steins pile they are 65-70 m pebbles
  with no contact, deep inside); both for ``settle_window`` t_ff in a row.
  The instantaneous speeds are reported too (``vmax_instant_over_vesc``); they
  carry the step-to-step rattle of hard spheres in contact (~ g dt). The
  kinetic energy floor of that rattle scales as dt_factor^2 (KE/|PE| ~ 3e-5 at
  the default 0.1 for 2000 pebbles), so thresholds below it need a smaller
  dt_factor.
* Checkpoints every ``checkpoint_interval`` t_ff: a REBOUND Simulationarchive
  snapshot (``sim.save_to_file``) plus a small .npz of the loop state in
  ``ctx.workdir``; the running simulation itself is reloaded from that file,
  so an interrupted run resumed with ``ctx.resume`` follows exactly the same
  path as an uninterrupted one.
* After settling: overlap clean-up (push-apart to ``overlap_tolerance`` r_min),
  then diagnostics about the centre of mass of the largest cluster of touching
  pebbles (gap below ``contact_gap`` r_min).
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import math
import os
import time
from pathlib import Path

import numpy as np

from rubblebridge.errors import InputError, SolverError
from rubblebridge.model import Aggregate
from rubblebridge.packing import (aggregate_radius, contact_pairs, coordination_numbers, largest_cluster,
                                  max_overlap, packing_fraction, place_in_sphere, push_apart,
                                  rcp_packing_fraction, shell_profiles, volume_inside_sphere)

log = logging.getLogger("rubblebridge.aggregate.rebound")

ARCHIVE = "rebound_aggregate.bin"
STATE = "rebound_aggregate_state.npz"
#: packing fraction used only to estimate the pile radius for v_esc (and dt)
PILE_PACKING = 0.6


@functools.lru_cache(maxsize=16)
def _restitution_cfunc(e: float):
    """A C function pointer ``double f(reb_simulation*, double v)`` returning e."""
    import numba
    from numba import types

    e = float(e)

    @numba.cfunc(types.float64(types.voidptr, types.float64))
    def cor(sim, v):  # pragma: no cover - runs inside REBOUND
        return e

    return cor


class TreeGravityForce:
    """REBOUND ``additional_forces`` callback: the self-gravity of all particles
    from the ``kdtree`` gravity backend (quadrupole k-D tree, numba), used with
    ``sim.gravity = "none"``. REBOUND's softening length b maps to the backend's
    Plummer softening zeta = b^2 (the same force law). The accelerations are
    assigned (nothing else acts on the pebbles). Exceptions cannot cross
    REBOUND's C loop: the first one is kept in ``error`` (accelerations are
    then zero) and re-raised by :meth:`check` after ``sim.steps``."""

    def __init__(self, G: float, softening: float, theta: float):
        import rubblebridge

        from .collide import particle_columns

        self.backend = rubblebridge.backend("gravity", "kdtree", G=G, softening=softening**2, theta=theta,
                                            reuse=False)
        self.columns = particle_columns()
        self.error: BaseException | None = None

    def __call__(self, simp) -> None:
        import ctypes

        try:
            sim = simp.contents
            n = int(sim.N)
            c = self.columns
            buf = np.ctypeslib.as_array(ctypes.cast(sim._particles, ctypes.POINTER(ctypes.c_double)),
                                        shape=(n * c["stride"],)).reshape(n, c["stride"])
            acc = buf[:, c["ax"]:c["ax"] + 3]
            if self.error is None:
                acc[:] = self.backend.compute(buf[:, c["x"]:c["x"] + 3], buf[:, c["m"]])[0]
            else:
                acc[:] = 0.0
        except BaseException as exc:  # noqa: BLE001 - re-raised by check()
            if self.error is None:
                self.error = exc

    def check(self) -> None:
        """Re-raise what the callback caught: an interrupt as itself (Ctrl-C lands in the
        callback, the Python code that runs most), anything else as a SolverError."""
        err = self.error
        if err is None:
            return
        if isinstance(err, (KeyboardInterrupt, SystemExit)):
            raise err
        raise SolverError(f"aggregation gravity (kdtree) failed inside REBOUND: {err!r}") from err


def _configure(sim, opts, dt: float, resolver) -> TreeGravityForce | None:
    """Modules and function pointers (needed again after loading a binary).
    Returns the kdtree gravity callback (None with REBOUND's own gravity); the
    caller keeps it alive as long as the simulation. ``resolver``: the run's
    FrictionResolver (one per run, installed on every simulation it builds or
    loads), or None for REBOUND's frictionless hardsphere."""
    import rebound

    sim.G = opts.G
    sim.integrator = "leapfrog"
    sim.dt = dt
    if opts.gravity == "kdtree":
        sim.gravity = "none"
        force = TreeGravityForce(opts.G, opts.softening, opts.theta)
        sim.additional_forces = force
    else:
        force = None
        sim.gravity = "tree"
    sim.collision = "tree"
    sim.boundary = "open"
    sim.opening_angle2 = opts.opening_angle**2
    sim.softening = opts.softening
    sim.exact_finish_time = 0
    sim.minimum_collision_velocity = opts.separation_rate / dt
    if resolver is not None:
        resolver.install(sim)
    else:
        sim.collision_resolve = "hardsphere"
        cf = _restitution_cfunc(opts.restitution)
        fp = rebound.simulation.CORFF(cf.address)
        sim._corfp = fp  # keep the ctypes object alive with the simulation
        sim._coefficient_of_restitution = fp
    return force


def _build(opts, dt, box, x, v, m, r, t, rand_seed, resolver):
    import rebound

    sim = rebound.Simulation()
    sim.root_size = box
    sim.N_root_x = sim.N_root_y = sim.N_root_z = 1
    force = _configure(sim, opts, dt, resolver)
    for i in range(len(m)):
        sim.add(m=float(m[i]), r=float(r[i]), x=float(x[i, 0]), y=float(x[i, 1]), z=float(x[i, 2]),
                vx=float(v[i, 0]), vy=float(v[i, 1]), vz=float(v[i, 2]))
    sim.t = t
    sim.rand_seed = int(rand_seed)
    return sim, force


def _load(path: Path, opts, dt, resolver):
    import warnings

    import rebound

    with warnings.catch_warnings():  # "reset function pointers": done right below
        warnings.simplefilter("ignore", RuntimeWarning)
        sim = rebound.Simulation(str(path))
    return sim, _configure(sim, opts, dt, resolver)


def _read(sim, n):
    x = np.zeros((n, 3))
    v = np.zeros((n, 3))
    sim.serialize_particle_data(xyz=x, vxvyvz=v)
    return x, v


def internal_motion(x, v, m):
    """(centre of mass, its velocity, internal velocities with the rigid rotation removed, omega)."""
    M = m.sum()
    com = (m[:, None] * x).sum(0) / M
    vcom = (m[:, None] * v).sum(0) / M
    dx = x - com
    dv = v - vcom
    L = (m[:, None] * np.cross(dx, dv)).sum(0)
    r2 = np.einsum("ij,ij->i", dx, dx)
    inertia = (m * r2).sum() * np.eye(3) - np.einsum("i,ij,ik->jk", m, dx, dx)
    try:
        omega = np.linalg.solve(inertia, L) if len(m) > 2 else np.zeros(3)
    except np.linalg.LinAlgError:
        omega = np.zeros(3)
    return com, vcom, dv - np.cross(omega, dx), omega


def bulk_speed(speed: np.ndarray, m: np.ndarray, allowance: float, limit: float) -> tuple[float, float]:
    """The settle test's speed: the largest ``speed`` left after setting aside the
    fastest pebbles that together hold at most ``allowance`` of the mass (small
    rattlers caged in the voids of large pebbles), and the mass fraction moving
    faster than ``limit``. allowance = 0: the plain maximum."""
    M = float(m.sum())
    order = np.argsort(-speed, kind="stable")
    cum = np.cumsum(m[order]) / M
    k = int(np.searchsorted(cum, allowance, side="right"))  # pebbles order[:k] fit in the allowance
    vb = float(speed[order[min(k, speed.size - 1)]])
    return vb, float(m[speed > limit].sum()) / M


def _fingerprint(pebbles, opts, seed) -> str:
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(pebbles.radius).tobytes())
    h.update(np.ascontiguousarray(pebbles.velocity).tobytes())
    h.update(np.ascontiguousarray(pebbles.position).tobytes())
    h.update(repr(float(pebbles.density)).encode())
    h.update(json.dumps(opts.to_dict(), sort_keys=True, default=str).encode())
    h.update(str(int(seed)).encode())
    return h.hexdigest()


def _atomic_savez(path: Path, **arrays) -> None:
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, path)


def run_aggregation(pebbles, opts, ctx) -> Aggregate:
    """Collapse ``pebbles`` (PebbleSet) into a settled Aggregate. See the module docstring."""
    wall0 = time.perf_counter()
    r_all = np.asarray(pebbles.radius, dtype=np.float64)
    m_all = np.asarray(pebbles.mass, dtype=np.float64)
    n = r_all.size
    if n < 2:
        raise InputError(f"aggregator: {n} pebble(s): need at least 2 to aggregate")
    G = opts.G
    r_min = float(r_all.min())
    M = float(m_all.sum())
    vol = (4.0 / 3.0) * np.pi * float(np.sum(r_all**3))
    R_cloud = (3.0 * vol / (4.0 * np.pi * opts.filling_factor)) ** (1.0 / 3.0)
    t_ff = math.sqrt(R_cloud**3 / (G * M))
    R_pile = (float(np.sum(r_all**3)) / PILE_PACKING) ** (1.0 / 3.0)
    v_esc = math.sqrt(2.0 * G * M / R_pile)
    v0 = np.asarray(pebbles.velocity, dtype=np.float64)
    v0 = v0 - (m_all[:, None] * v0).sum(0) / M
    v_ref = max(v_esc, 2.0 * float(np.linalg.norm(v0, axis=1).max()))
    dt = min(opts.dt_factor * r_min / v_ref, 0.01 * t_ff)
    seg_steps = max(1, int(round(opts.segment * t_ff / dt)))
    seg_time = seg_steps * dt
    ckpt_every = max(1, int(round(opts.checkpoint_interval * t_ff / seg_time)))
    n_window = max(1, int(math.ceil(opts.settle_window * t_ff / seg_time)))
    n_max = int(math.ceil(opts.t_max * t_ff / seg_time))
    box = opts.box_factor * R_cloud
    tol_abs = opts.overlap_tolerance * r_min
    log.info("rebound aggregation: N=%d R_cloud=%.4g m t_ff=%.4g s v_esc=%.4g m/s dt=%.4g s "
             "(%d steps per %.3g t_ff segment)", n, R_cloud, t_ff, v_esc, dt, seg_steps, opts.segment)

    workdir = Path(ctx.workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    arc_path, state_path = workdir / ARCHIVE, workdir / STATE
    fp = _fingerprint(pebbles, opts, ctx.seed)

    resolver = None
    if opts.friction > 0.0:
        from .collide import FrictionResolver

        resolver = FrictionResolver(opts.restitution, opts.separation_rate / dt, opts.friction)

    x_prev = com_prev = None  # positions at the start of the segment (after any projection)
    frame = {"o": np.zeros(3), "v": np.zeros(3), "t": 0.0}  # simulation frame in the first frame
    state = None
    if ctx.resume and arc_path.exists() and state_path.exists():
        with np.load(state_path, allow_pickle=False) as z:
            if str(z["fingerprint"]) == fp:
                state = {k: z[k] for k in z.files}
            else:
                log.warning("rebound checkpoint in %s is for other pebbles/options; starting afresh", workdir)
    if state is not None:
        ids = state["ids"].astype(np.int64)
        x_all, v_all = state["x_all"].copy(), state["v_all"].copy()
        escaped = state["escaped"].astype(bool)
        k0 = int(state["k"])
        below = int(state["below"])
        hist = {h: list(state["hist_" + h]) for h in ("t", "ke", "vmax", "vbulk", "vinst", "ov")}
        ov_run = float(state["ov_run"])
        wall_before = float(state["wall"])
        frame = {"o": state["frame_o"].copy(), "v": state["frame_v"].copy(), "t": float(state["frame_t"])}
        if state["x_prev"].shape[0]:
            x_prev, com_prev = state["x_prev"].copy(), state["com_prev"].copy()
        omega = state["omega"].copy()
        n_coll, n_slide = int(state["n_coll"]), int(state["n_slide"])
        sim, force = _load(arc_path, opts, dt, resolver)
        if sim.N != ids.size:
            raise SolverError(f"rebound checkpoint {arc_path}: {sim.N} particles, state says {ids.size}")
        log.info("resuming rebound aggregation at t = %.3g t_ff from %s", sim.t / t_ff, arc_path)
    else:
        rng = ctx.rng(31)
        x0 = place_in_sphere(r_all, R_cloud, rng)
        x0 -= (m_all[:, None] * x0).sum(0) / M
        ids = np.arange(n)
        x_all, v_all = x0.copy(), v0.copy()
        escaped = np.zeros(n, dtype=bool)
        k0, below, ov_run, wall_before = 0, 0, 0.0, 0.0
        hist = {"t": [], "ke": [], "vmax": [], "vbulk": [], "vinst": [], "ov": []}
        omega = internal_motion(x0, v0, m_all)[3]
        n_coll = n_slide = 0
        sim, force = _build(opts, dt, box, x0, v0, m_all, r_all, 0.0, rng.integers(1, 2**31 - 1), resolver)

    if resolver is not None:
        resolver.omega = omega  # the pile's rotation rate at the start (or at the checkpoint)

    from tqdm.auto import tqdm

    settled = False
    last = {"ke": float("nan"), "ke_total": float("nan"), "vmax": float("nan"), "vbulk": float("nan"),
            "moving": float("nan"), "vinst": float("nan")}
    k = k0
    with tqdm(total=opts.t_max, initial=k0 * seg_time / t_ff, desc="aggregate (rebound)",
              bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.2f}/{total:.1f} t_ff [{elapsed}<{remaining}]",
              disable=not ctx.progress, leave=False) as bar:
        for k in range(k0, n_max):
            sim.steps(seg_steps)
            if force is not None:
                force.check()
            if sim.N != ids.size:
                log.debug("box half side %.4g m; farthest pebble before the segment at %.4g m", 0.5 * box,
                          float(np.abs(x_prev).max()) if x_prev is not None else float("nan"))
                raise SolverError(f"REBOUND dropped {ids.size - sim.N} pebble(s) at its box boundary; "
                                  f"raise aggregator.box_factor (now {opts.box_factor})", step=int(sim.steps_done))
            r, m = r_all[ids], m_all[ids]
            x, v = _read(sim, ids.size)
            if not (np.all(np.isfinite(x)) and np.all(np.isfinite(v))):
                raise SolverError("REBOUND state became non-finite", step=int(sim.steps_done))
            ov_seg = max_overlap(x, r)
            ov_run = max(ov_run, ov_seg)
            projected = None
            if opts.project_overlaps and ov_seg > opts.project_above * r_min:
                projected, _, _, _ = push_apart(x, r, m, opts.project_above * r_min, max_iter=500)
                sim.set_serialized_particle_data(xyz=np.ascontiguousarray(projected))
            com, vcom, vint, omega = internal_motion(x, v, m)
            if resolver is not None:  # friction acts on sliding relative to the pile's rigid rotation
                nc, ns = resolver.take_counts()
                n_coll, n_slide = n_coll + nc, n_slide + ns
                resolver.omega = omega
            # "no pebble moving": the largest displacement over the segment (centre-of-mass motion and
            # rigid rotation removed) over the segment time; unlike the instantaneous speed it is blind
            # to the step-to-step rattle of hard spheres in resting contact (~ g dt)
            if x_prev is not None and x_prev.shape == x.shape:
                dxs = (x - com) - (x_prev - com_prev) - np.cross(omega, x - com) * seg_time
                speed = np.sqrt(np.einsum("ij,ij->i", dxs, dxs)) / seg_time / v_esc
                vdisp = float(speed.max())
                vbulk, moving = bulk_speed(speed, m, opts.moving_mass_max, opts.vmax_over_vesc_max)
            else:
                vdisp = vbulk = moving = float("inf")
            ke_int = 0.5 * float(np.sum(m * np.einsum("ij,ij->i", vint, vint)))
            ke_raw = 0.5 * float(np.sum(m * np.einsum("ij,ij->i", v, v)))
            dvc = v - vcom
            ke_com = 0.5 * float(np.sum(m * np.einsum("ij,ij->i", dvc, dvc)))
            pe = sim.energy() - ke_raw
            ke_ratio = ke_int / abs(pe)
            vinst = float(np.sqrt(np.einsum("ij,ij->i", vint, vint).max())) / v_esc
            last = {"ke": ke_ratio, "ke_total": ke_com / abs(pe), "vmax": vdisp, "vbulk": vbulk,
                    "moving": moving, "vinst": vinst}
            x_prev, com_prev = (x.copy() if projected is None else projected), com
            hist["t"].append(sim.t)
            hist["ke"].append(ke_ratio)
            hist["vmax"].append(vdisp if np.isfinite(vdisp) else np.nan)
            hist["vbulk"].append(vbulk if np.isfinite(vbulk) else np.nan)
            hist["vinst"].append(vinst)
            hist["ov"].append(ov_seg / r_min)
            log.debug("t = %.3f t_ff: KE/|PE| = %.3g, v_max/v_esc = %.3g, max overlap = %.3g r_min, "
                      "|com| = %.3g m", sim.t / t_ff, ke_ratio, vdisp, ov_seg / r_min, float(np.linalg.norm(com)))

            # unbound pebbles far out leave the integration (kept in the result)
            dx = x - com
            dist = np.linalg.norm(dx, axis=1)
            far = dist > opts.escape_radius * R_cloud
            if np.any(far):
                mu = G * m.sum()
                e_spec = 0.5 * np.einsum("ij,ij->i", dvc, dvc) - mu / dist
                h2 = np.einsum("ij,ij->i", np.cross(dx, dvc), np.cross(dx, dvc))
                with np.errstate(invalid="ignore", divide="ignore"):
                    ecc = np.sqrt(np.maximum(1.0 + 2.0 * e_spec * h2 / mu**2, 0.0))
                    apo = np.where(e_spec < 0, -mu / (2.0 * e_spec) * (1.0 + ecc), np.inf)
                # unbound, or bound on an orbit (point-mass estimate) that would leave REBOUND's box
                out = far & (apo > 0.45 * box) & (np.einsum("ij,ij->i", dx, dvc) > 0)
                if np.any(out):
                    t_now, seed_now = sim.t, sim.rand_seed
                    # escapers are stored in the frame of the first segment; the rest is re-centred
                    # on its own centre of mass (the escapers carried momentum away), which keeps
                    # the pile in the middle of REBOUND's box
                    shift = frame["o"] + frame["v"] * (t_now - frame["t"])
                    x_all[ids[out]], v_all[ids[out]] = x[out] + shift, v[out] + frame["v"]
                    escaped[ids[out]] = True
                    keep = ~out
                    log.info("%d pebble(s) left the cloud at t = %.3g t_ff", int(out.sum()), t_now / t_ff)
                    ids = ids[keep]
                    if ids.size < 2:
                        raise SolverError("aggregation: fewer than 2 bound pebbles left", step=int(sim.steps_done))
                    xk = (x if projected is None else projected)[keep]
                    vk = v[keep]
                    mk = m_all[ids]
                    ck = (mk[:, None] * xk).sum(0) / mk.sum()
                    vck = (mk[:, None] * vk).sum(0) / mk.sum()
                    frame = {"o": shift + ck, "v": frame["v"] + vck, "t": t_now}
                    sim, force = _build(opts, dt, box, xk - ck, vk - vck, mk, r_all[ids], t_now, seed_now,
                                        resolver)
                    below = 0
                    bar.update(seg_time / t_ff)
                    continue

            ok = ke_ratio < opts.ke_over_pe_max and vbulk < opts.vmax_over_vesc_max
            below = below + 1 if ok else 0
            settled = below >= n_window
            bar.update(seg_time / t_ff)
            if settled:
                break
            if (k + 1) % ckpt_every == 0:
                tmp = arc_path.with_name(arc_path.name + ".tmp")
                if tmp.exists():
                    tmp.unlink()
                sim.save_to_file(str(tmp), delete_file=True)
                os.replace(tmp, arc_path)
                _atomic_savez(state_path, fingerprint=np.array(fp), ids=ids, x_all=x_all, v_all=v_all,
                              escaped=escaped, k=np.array(k + 1), below=np.array(below),
                              ov_run=np.array(ov_run),
                              x_prev=np.zeros((0, 3)) if x_prev is None else x_prev,
                              com_prev=np.zeros(3) if com_prev is None else com_prev,
                              frame_o=frame["o"], frame_v=frame["v"], frame_t=np.array(frame["t"]),
                              omega=omega, n_coll=np.array(n_coll), n_slide=np.array(n_slide),
                              wall=np.array(wall_before + time.perf_counter() - wall0),
                              **{"hist_" + h: np.array(vals, dtype=np.float64) for h, vals in hist.items()})
                sim, force = _load(arc_path, opts, dt, resolver)

    t_end = float(sim.t)
    n_steps = int(round(t_end / dt))
    if not settled:
        msg = (f"aggregation did not settle within t_max = {opts.t_max} t_ff: KE/|PE| = {last['ke']:.3g} "
               f"(limit {opts.ke_over_pe_max:g}), v_max/v_esc = {last['vbulk']:.3g} "
               f"(limit {opts.vmax_over_vesc_max:g})")
        if not opts.allow_unsettled:
            raise SolverError(msg + "; raise t_max or the thresholds, or set allow_unsettled", step=n_steps)
        log.warning(msg)
    x, v = _read(sim, ids.size)
    x_all[ids] = x + frame["o"] + frame["v"] * (t_end - frame["t"])
    v_all[ids] = v + frame["v"]
    sim = None

    # ---------------------------------------------------------------- clean-up
    alive = np.zeros(n, dtype=bool)
    alive[ids] = True
    ov_before = max_overlap(x_all[alive], r_all[alive])
    x_clean, sweeps, ov_after, _ = push_apart(x_all[alive], r_all[alive], m_all[alive], tol_abs,
                                              max_iter=opts.cleanup_max_iter)
    if ov_after > tol_abs:
        log.warning("overlap clean-up stopped after %d sweeps at max overlap %.3g r_min (target %.3g)",
                    sweeps, ov_after / r_min, opts.overlap_tolerance)
    x_all[alive] = x_clean
    ov_final = max_overlap(x_all, r_all)

    # ---------------------------------------------------------------- diagnostics
    pairs = contact_pairs(x_all, r_all, opts.contact_gap * r_min)
    cluster = largest_cluster(n, pairs)
    com, R_agg = aggregate_radius(x_all, r_all, m_all, cluster)
    mc = m_all[cluster]
    vcom = (mc[:, None] * v_all[cluster]).sum(0) / mc.sum()
    pos = x_all - com
    vel = v_all - vcom
    coord = coordination_numbers(n, pairs)
    phi_half = packing_fraction(pos, r_all, np.zeros(3), 0.5 * R_agg)
    prof = shell_profiles(pos, r_all, m_all, np.zeros(3), R_agg, n_shells=opts.n_shells)
    edges = np.linspace(0.0, R_agg, opts.n_shells + 1)[1:]
    d = np.linalg.norm(pos, axis=1)
    prof["cumulative_r_m"] = edges
    prof["cumulative_packing_fraction"] = np.array(
        [volume_inside_sphere(d, r_all, e).sum() / ((4.0 / 3.0) * np.pi * e**3) for e in edges])
    prof.update({"history_t_s": np.array(hist["t"]), "history_ke_over_pe": np.array(hist["ke"]),
                 "history_vmax_over_vesc": np.array(hist["vmax"]),
                 "history_vmax_bulk_over_vesc": np.array(hist["vbulk"]),
                 "history_vmax_instant_over_vesc": np.array(hist["vinst"]),
                 "history_max_overlap_rel": np.array(hist["ov"])})
    wall = wall_before + time.perf_counter() - wall0
    summary = {
        "n_pebbles": int(n),
        "n_cluster": int(cluster.sum()),
        "n_detached": int((alive & ~cluster).sum()),
        "n_escaped": int(escaped.sum()),
        "settled": int(settled),
        "packing_fraction": phi_half,
        "packing_fraction_rcp_estimate": rcp_packing_fraction(r_all[cluster]),
        "ke_over_pe": float(last["ke"]),
        "ke_total_over_pe": float(last["ke_total"]),
        "vmax_over_vesc": float(last["vmax"]),
        "vmax_bulk_over_vesc": float(last["vbulk"]),
        "moving_mass_fraction": float(last["moving"]),
        "vmax_instant_over_vesc": float(last["vinst"]),
        "max_overlap_rel": ov_final / r_min,
        "max_overlap_rel_before_cleanup": ov_before / r_min,
        "max_overlap_rel_during_run": ov_run / r_min,
        "cleanup_sweeps": int(sweeps),
        "coordination_number": float(coord[cluster].mean()),
        "radius_m": R_agg,
        "cloud_radius_m": R_cloud,
        "mass_kg": M,
        "v_esc_m_s": v_esc,
        "t_settle_s": t_end,
        "t_settle_t_ff": t_end / t_ff,
        "t_ff_s": t_ff,
        "dt_s": dt,
        "n_steps": n_steps,
        "wall_time_s": wall,
        "restitution": opts.restitution,
        "friction": opts.friction,
        "friction_collisions": int(n_coll),
        "friction_sliding_fraction": n_slide / n_coll if n_coll else float("nan"),
    }
    log.info("aggregate: %s", ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                                        for k, v in summary.items()))
    return Aggregate(position=pos, velocity=vel, radius=r_all, mass=m_all, density=float(pebbles.density),
                     time=t_end, summary=summary, profiles=prof)
