"""The lattice filling itself (imported lazily by :class:`LatticeFiller`).

Calibration is exact: every candidate site carries one fixed uniform number
u in [0, 1) and is void iff u < k f(r), i.e. iff t = u / f(r) < k. The number
of void sites is therefore a step function of k, and the k giving exactly the
wanted number of particles is found by a partial sort of t (O(N)); no
iteration, and the realised porosity is within half a site of the request.
"""

from __future__ import annotations

import contextlib
import logging
import math
import time
from typing import Any, Callable

import numpy as np

from rubblebridge.errors import InputError
from rubblebridge.lattice import LatticeGrid, row_spacings
from rubblebridge.model import FLAG_CONTACT, Body

from .profiles import F_MAX, PROFILES, checked_profile

_log = logging.getLogger("rubblebridge.fill")

CHUNK = 2_000_000  # sites per shape.contains call


def _bounds(shape) -> tuple[np.ndarray, np.ndarray]:
    b = np.asarray(shape.bounds, float).reshape(2, 3)
    return b[0], b[1]


def _one_blas_thread():
    """Context limiting BLAS to one thread: (M,3) @ (3,3) products in shape queries are
    many times slower with OpenBLAS threads on a busy machine."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # optional
        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


def inside_flat(grid: LatticeGrid, shape, flat: np.ndarray | None = None) -> np.ndarray:
    """Flat indices (of ``flat``, or of the whole box) whose sites lie inside ``shape``."""
    if flat is None:
        flat = np.arange(grid.size, dtype=np.int64)
    keep = np.zeros(flat.shape[0], bool)
    with _one_blas_thread():
        for a in range(0, flat.shape[0], CHUNK):
            keep[a:a + CHUNK] = np.asarray(shape.contains(grid.positions(flat[a:a + CHUNK])), bool)
    return flat[keep]


def calibrate_scale(t: np.ndarray, n_void: int, k_max: float) -> float:
    """A scale k with #{t < k} == n_void and k <= k_max (t = u / f, inf where f = 0)."""
    n = t.shape[0]
    if n_void <= 0:
        return 0.0
    if n_void >= n:
        return k_max
    part = np.partition(t, (n_void - 1, n_void))
    ta, tb = float(part[n_void - 1]), float(part[n_void])
    k = 0.5 * (ta + tb) if math.isfinite(tb) else ta * (1 + 1e-12) + 1e-300
    return min(k, k_max)


def _candidate_sites(excised, o, grid: LatticeGrid, profile_fn, tm: dict, t0: float):
    """The lattice sites that may hold a particle, as flat indices: (flat, f, f_max, pebble_id,
    contact). rubble: the sites inside the shape and a pebble, each with the profile f of its
    depth in the pebble that owns it, its pebble id and whether it lies in a contact zone;
    monoliths: every site inside the shape (f = 1 random removal, 0 solid; no pebble ids)."""
    shape = excised.shape
    pebble_id = contact = None
    if o.body == "rubble":
        if excised.n == 0:
            raise InputError("fill: the excised body holds no pebbles; use body = 'monolith-random' "
                             "or 'monolith-solid'")
        from ._kernel import assign_sites

        sx, sy, sz = row_spacings(o.dx, o.lattice)
        centres = np.ascontiguousarray(excised.position, dtype=np.float64)
        radii = np.ascontiguousarray(excised.radius, dtype=np.float64)
        rho, owner, near = assign_sites(centres, radii, float(o.h), grid.i0, grid.j0, grid.k0,
                                        grid.ni, grid.nj, grid.nk, sx, sy, sz, o.lattice == "hcp")
        tm["assign_s"] = time.perf_counter() - t0
        t1 = time.perf_counter()
        flat = np.flatnonzero(owner.reshape(-1) >= 0)
        flat = inside_flat(grid, shape, flat)
        tm["inside_s"] = time.perf_counter() - t1
        r = rho.reshape(-1)[flat]
        local = owner.reshape(-1)[flat]
        contact = near.reshape(-1)[flat] >= 2
        pebble_id = np.asarray(excised.pebble_id, np.int32)[local]
        del rho, owner, near
        if o.profile == "custom":
            f_fn, f_max = checked_profile(profile_fn)
        else:
            f_fn, f_max = PROFILES[o.profile], F_MAX[o.profile]
        f = f_fn(r)
        if f.size:
            f_max = max(f_max, float(f.max()))
    else:
        t1 = time.perf_counter()
        flat = inside_flat(grid, shape)
        tm["inside_s"] = time.perf_counter() - t1
        f = np.ones(flat.shape[0]) if o.body == "monolith-random" else np.zeros(flat.shape[0])
        f_max = 1.0
    return flat, f, f_max, pebble_id, contact


def _calibrate(o, rng: np.random.Generator, f: np.ndarray, f_max: float, n_sites: int, Vs: float, V: float):
    """The sites kept (module docstring: void iff u / f < k, one uniform u per site) for the
    requested bulk porosity (monolith-solid: every site): (keep, k, k_max, phi_req, phi_min,
    phi_max), phi_min / phi_max the achievable range."""
    u = rng.random(n_sites)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(f > 0, u / np.where(f > 0, f, 1.0), np.inf)
    k_max = 1.0 / f_max if f_max > 0 else 0.0
    phi_min = 1.0 - n_sites * Vs / V                           # k = 0: lattice void fraction
    n_void_max = int(np.count_nonzero(t < k_max)) if k_max > 0 else 0
    phi_max = 1.0 - (n_sites - n_void_max) * Vs / V
    if o.body == "monolith-solid":
        phi_req = phi_min
        n_keep = n_sites
    else:
        phi_req = float(o.bulk_porosity)
        n_keep = int(round((1.0 - phi_req) * V / Vs))
    n_void = n_sites - n_keep
    what = {"rubble": f"profile {o.profile!r}", "monolith-random": "random removal"}.get(o.body, "")
    if n_void < 0 or n_void > n_void_max:
        lim = ("the lattice void fraction of the pebbles alone (k = 0)" if n_void < 0 else
               f"phi(r) = k f(r) <= 1 everywhere, i.e. k <= {k_max:.4g}")
        raise InputError(
            f"fill.bulk_porosity = {phi_req}: not reachable with {what} at dx = {o.dx} m "
            f"(limited by {lim}); achievable range [{phi_min:.4f}, {phi_max:.4f}]")
    k = calibrate_scale(t, n_void, k_max) if o.body != "monolith-solid" else 0.0
    return t >= k, k, k_max, phi_req, phi_min, phi_max


def _particles(grid: LatticeGrid, flat, keep, n: int, material, Vs: float, o, pebble_id, contact):
    """The kept sites as particles: (x, mass, density, damage, flags, pebble ids, contact
    particles, particle mass); contact zones per ``o.contact_zones``."""
    x = grid.positions(flat[keep])
    m0 = material.rho0 * Vs
    mass = np.full(n, m0)
    dens = np.full(n, material.rho0)
    damage = np.zeros(n)
    flags = np.zeros(n, np.uint8)
    pid = np.full(n, -1, np.int32)
    n_contact = 0
    if pebble_id is not None:
        pid = pebble_id[keep]
        cflag = contact[keep]
        n_contact = int(np.count_nonzero(cflag))
        flags[cflag] = FLAG_CONTACT
        if o.contact_zones == "damage":
            damage[cflag] = 1.0
        elif o.contact_zones == "density":
            mass[cflag] *= o.contact_density_factor
            dens[cflag] *= o.contact_density_factor
    return x, mass, dens, damage, flags, pid, n_contact, m0


def fill_lattice(excised, material, o, rng: np.random.Generator, *,
                 profile_fn: Callable | None = None, log: logging.Logger | None = None,
                 timings: dict | None = None) -> Body:
    """Fill ``excised.shape`` with SPH particles; see the package docstring. SI units."""
    log = log or _log
    tm: dict[str, float] = {} if timings is None else timings
    t0 = time.perf_counter()
    shape = excised.shape
    V = float(shape.volume)
    if not (math.isfinite(V) and V > 0):
        raise InputError(f"fill: shape volume {V!r} m^3: must be > 0")
    lo, hi = _bounds(shape)
    grid = LatticeGrid.covering(lo, hi, o.dx, o.lattice)
    Vs = grid.site_volume
    h = o.h
    n_shape_est = V / Vs
    if n_shape_est < 100:
        raise InputError(f"fill.dx = {o.dx}: only ~{n_shape_est:.0f} lattice sites fit the shape "
                         f"(V = {V:.4g} m^3); must be >= 100 (decrease dx)")
    if n_shape_est > 5e8:
        raise InputError(f"fill.dx = {o.dx}: ~{n_shape_est:.3g} lattice sites; at most 5e8 (increase dx)")

    flat, f, f_max, pebble_id, contact = _candidate_sites(excised, o, grid, profile_fn, tm, t0)
    n_sites = int(flat.shape[0])
    if n_sites == 0:
        raise InputError(f"fill: no lattice site of spacing dx = {o.dx} m lies inside the shape and a pebble")

    t2 = time.perf_counter()
    keep, k, k_max, phi_req, phi_min, phi_max = _calibrate(o, rng, f, f_max, n_sites, Vs, V)
    n = int(np.count_nonzero(keep))
    phi = 1.0 - n * Vs / V
    tm["calibrate_s"] = time.perf_counter() - t2
    if o.body != "monolith-solid" and abs(phi - phi_req) > o.calibration_tol:
        raise InputError(f"fill: realised bulk porosity {phi:.5f} misses the request {phi_req} by more "
                         f"than calibration_tol = {o.calibration_tol} (one site is {Vs / V:.3g} of the "
                         f"volume; decrease dx)")

    t3 = time.perf_counter()
    x, mass, dens, damage, flags, pid, n_contact, m0 = _particles(grid, flat, keep, n, material, Vs, o,
                                                                  pebble_id, contact)
    n_peb_sites = n_sites if o.body == "rubble" else 0
    summary: dict[str, Any] = {
        "n_particles": n,
        "bulk_porosity": phi,
        "bulk_porosity_requested": phi_req,
        "calibration_error": phi - phi_req,
        "k": float(k),
        "k_max": float(k_max),
        "achievable_porosity_min": phi_min,
        "achievable_porosity_max": phi_max,
        "void_fraction_lattice": phi_min,
        "pebble_porosity": (1.0 - n / n_peb_sites) if n_peb_sites else 0.0,
        "n_sites": n_sites,
        "n_pebbles_filled": int(np.unique(pid[pid >= 0]).size) if n else 0,
        "particle_mass_kg": m0,
        "mass_kg": float(mass.sum()),
        "bulk_porosity_mass": 1.0 - float(mass.sum()) / (material.rho0 * V),
        "h_m": float(h),
        "dx_m": float(o.dx),
        "site_volume_m3": Vs,
        "volume_m3": V,
        "n_contact_particles": n_contact,
        "hcp": int(o.lattice == "hcp"),
    }
    body = Body(position=x, velocity=np.zeros((n, 3)), mass=mass, h=np.full(n, float(h)), density=dens,
                energy=np.zeros(n), material_id=np.zeros(n, np.int32), pebble_id=pid,
                body_id=np.zeros(n, np.int8), damage=damage, flags=flags, spacing=o.dx, summary=summary)
    tm["build_s"] = time.perf_counter() - t3
    tm["total_s"] = time.perf_counter() - t0
    log.info("fill: %d particles (%s, %s, dx = %.4g m), bulk porosity %.5f (requested %.5f), k = %.5g, "
             "lattice void fraction %.4f, %d contact particles",
             n, o.body, o.lattice, o.dx, phi, phi_req, k, summary["void_fraction_lattice"], n_contact)
    return body
