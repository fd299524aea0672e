"""``analyse(initial, final)``: what scientists read off an impact run (MODEL.md §10).

Engine-agnostic: it needs only the initial :class:`~rubblebridge.model.Body`
(target + projectile, t = 0) and a final :class:`~rubblebridge.model.Snapshot`
in the same particle order. Target mass = mass with body_id 0 at t0.

Fragments link particles closer than ``link_length_factor`` x the lattice
spacing (the median nearest-neighbour distance of the initial body: dx for
cubic and hcp alike; default factor 1.2, between the first neighbour shell at
dx and the second at sqrt(2) dx, see :mod:`.fragments`), independent of h,
plus the initial body's bridging bonds (sites a porous fill left with only edge
or corner contacts), each held until stretched by the same factor.
Bound/unbound is decided per fragment (:func:`.escape.bind_fragments`):
fragments and fully damaged free particles (each a one-particle fragment) are
bound to the largest remnant when slower than the mutual escape speed; the
per-particle test against the local potential is kept as a diagnostic
(``*_per_particle`` keys). Speed-vs-distance curves bin by the *initial*
distance from the impact point (where the material was launched from, as in
ejecta scaling). Eroded particles (engine flag or FLAG_ERODED) are left out of
fragments and of bound/unbound, and reported as ``eroded_mass_fraction``; mass
fractions of bound/unbound material are of the total (target + projectile)
mass. SI units; Q also in erg/g (1 J/kg = 1e4 erg/g).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..constants import G_SI
from ..errors import InputError
from ..model import FLAG_CONTACT, FLAG_ERODED, PROJECTILE, TARGET, Body, Snapshot
from ..options import Options, opt
from .displacement import Bands, displacement, find_bands
from .distribution import SlopeFit, cumulative, fit_slope
from .escape import BindingResult, bind_fragments, classify, gravity_backend, specific_binding_energy_J_per_kg
from .fragments import (DAMAGE_PROXIES, DEFAULT_LINK_FACTOR, SECOND_SHELL, BodyLinker, FragmentTable,
                        eligible_mask, fragment_table)

log = logging.getLogger("rubblebridge.analysis")


@dataclass(frozen=True)
class AnalysisOptions(Options):
    """Options of the ``[analysis]`` table."""

    link_length_factor: float = opt(DEFAULT_LINK_FACTOR, gt=0.0, le=3.0, unit="dx",
                                    doc="particles closer than this many lattice spacings (nearest-neighbour "
                                        "distance of the initial body, cubic and hcp) are linked; keep it "
                                        "between the first (1) and second (sqrt 2) neighbour shell")
    damage_threshold: float = opt(1.0, gt=0.0, le=1.0, unit="1",
                                  doc="particles with damage >= this belong to no fragment")
    damage_proxy: str = opt("damage", choices=DAMAGE_PROXIES,
                            doc="'damage': the engine's damage field as given; 'geometry': ignore damage")
    gravity_backend: str = opt("default", doc="gravity backend of the per-particle escape diagnostic: "
                                               "'default' = the gravity role's default (the exact direct sum "
                                               "when none is available), a backend name, or 'none' to skip it; "
                                               "per-fragment binding needs none")
    band_displacement: tuple[float, float] = opt((0.1, 1.0), ge=0.0, length=2, unit="h",
                                                 doc="displacement range [lo, hi) of crack-like bands")
    band_min_particles: int = opt(10, ge=2, doc="smallest band reported")
    fit_min_particles: int = opt(10, ge=1, doc="smallest fragment (particles) in the slope fit; smaller "
                                               "ones are counted in n_fragments_below_fit (resolution limit)")
    fit_mass_range_kg: tuple[float, float] | None = opt(None, gt=0.0, unit="kg",
                                                        doc="explicit slope-fit mass range (overrides "
                                                            "fit_min_particles)")
    fit_min_fragments: int = opt(5, ge=3, doc="fewer fragments in the fit range give a NaN slope")
    slice_axis: str = opt("y", choices=("x", "y", "z"), doc="normal of the slice through the impact point")
    slice_half_width: float = opt(1.0, gt=0.0, unit="h", doc="half thickness of the slice")
    speed_bins: int = opt(40, ge=2, doc="bins of the speed histograms and speed-vs-distance curve")
    figures: bool = opt(True, doc="write the standard figures (PNG + CSV)")

    def validate(self) -> None:
        lo, hi = self.band_displacement
        if not lo < hi:
            raise InputError(f"band_displacement = {list(self.band_displacement)}: must be [lo, hi] with lo < hi")
        if self.fit_mass_range_kg is not None and not self.fit_mass_range_kg[0] < self.fit_mass_range_kg[1]:
            raise InputError(f"fit_mass_range_kg = {list(self.fit_mass_range_kg)}: must be [lo, hi] with lo < hi")


@dataclass(frozen=True)
class AnalysisResult:
    """summary: flat numbers (units in the key names) plus a few notes (strings);
    fragments: the fragment table (row 0 = largest remnant); slope: the N(>=m) fit;
    curves: named tables {name: {column: 1-D array}} (fragment_cdf, fragment_speeds: one row per
    fragment and free particle, speed_hist, speed_vs_distance); particles: per-particle arrays
    (fragment_id, unbound (per fragment), unbound_per_particle, speed_rel_m_s, escape_speed_m_s
    (per-particle diagnostic), displacement_m, band_id);
    bands: crack-like bands; impact_point_m (3,); options: those used."""

    summary: dict
    fragments: FragmentTable
    slope: SlopeFit
    curves: dict
    particles: dict
    bands: Bands
    impact_point_m: np.ndarray
    notes: tuple[str, ...] = field(default=())
    options: AnalysisOptions | None = None


def _check_pair(initial: Body, final: Snapshot) -> None:
    if not isinstance(initial, Body):
        raise InputError(f"analyse: initial must be a Body, got {type(initial).__name__}")
    if not isinstance(final, Snapshot):
        raise InputError(f"analyse: final must be a Snapshot, got {type(final).__name__}")
    if final.position.shape[0] != initial.n:
        raise InputError(f"analyse: final snapshot has {final.position.shape[0]} particles, "
                         f"the initial body {initial.n}: they must be the same particles in the same order")


def estimate_impact_point(initial: Body) -> np.ndarray:
    """The target particle nearest the projectile's centre of mass (m); the target's centre of
    mass when there is no projectile."""
    tgt = initial.body_id == TARGET
    prj = initial.body_id == PROJECTILE
    m, x = initial.mass, initial.position
    ctr_t = (m[tgt, None] * x[tgt]).sum(0) / m[tgt].sum()
    if not prj.any():
        return ctr_t
    ctr_p = (m[prj, None] * x[prj]).sum(0) / m[prj].sum()
    i = np.argmin(np.linalg.norm(x[tgt] - ctr_p, axis=1))
    return x[tgt][i].copy()


def specific_impact_energy(initial: Body) -> float:
    """Q = (1/2) M_imp |v_imp - v_tar|^2 / M_target (J/kg) from the initial body; NaN with no projectile."""
    tgt = initial.body_id == TARGET
    prj = initial.body_id == PROJECTILE
    if not prj.any() or not tgt.any():
        return float("nan")
    m, v = initial.mass, initial.velocity
    vt = (m[tgt, None] * v[tgt]).sum(0) / m[tgt].sum()
    vp = (m[prj, None] * v[prj]).sum(0) / m[prj].sum()
    return float(0.5 * m[prj].sum() * np.sum((vp - vt) ** 2) / m[tgt].sum())


def _hist(values: np.ndarray, weights: np.ndarray, edges: np.ndarray) -> np.ndarray:
    return np.histogram(values, bins=edges, weights=weights)[0]


@dataclass(frozen=True)
class _Fragments:
    """``analyse``'s fragments of the final snapshot, the largest remnant and the N(>=m) fit."""

    link_factor: float
    linker: BodyLinker
    fid: np.ndarray
    table: FragmentTable
    slope: SlopeFit
    n_below: int
    notes: tuple[str, ...]


def _find_fragments(initial: Body, final: Snapshot, opts: AnalysisOptions, eroded: np.ndarray) -> _Fragments:
    """Lattice, link length, fragments and largest remnant; the slope fit of the rest."""
    notes: list[str] = []
    m = initial.mass
    f_link = float(opts.link_length_factor)
    # spacing and bridging bonds of the undamaged t = 0 body (edge / corner contacts of a porous
    # fill), per body
    linker = BodyLinker.for_body(initial.position, initial.spacing, (initial.flags & FLAG_ERODED) != 0,
                                 initial.body_id, link_length_factor=f_link)
    dx = linker.geometry.spacing_m
    if not 1.0 < f_link < SECOND_SHELL:
        notes.append(f"link length {f_link:g} dx lies outside the gap between the first (1 dx) and the "
                     f"second (sqrt 2 dx) neighbour shell: fragments depend on noise or merge across edges")
    if abs(dx - initial.spacing) > 0.02 * initial.spacing:
        notes.append(f"median nearest-neighbour distance {dx:.4g} m differs from the body's spacing "
                     f"{initial.spacing:.4g} m; links use the measured one")
    mask = eligible_mask(final.damage, eroded, initial.n, damage_proxy=opts.damage_proxy,
                         damage_threshold=opts.damage_threshold)
    fid = linker.label(final.position, m, mask)
    table = fragment_table(fid, final.position, final.velocity, m, initial.pebble_id, initial.body_id,
                           final.damage)
    dm = float(np.median(m))
    if opts.fit_mass_range_kg is not None:
        lo, hi = opts.fit_mass_range_kg
    else:
        lo, hi = opts.fit_min_particles * dm, None
    rest = table.mass_kg[1:]
    quantum = dm if float(np.ptp(m)) <= 1e-9 * dm else None  # equal-mass particles: masses are counts
    slope = fit_slope(rest, m_lo=lo, m_hi=hi, min_fragments=opts.fit_min_fragments, quantum=quantum)
    if slope.reason:
        notes.append("fragment slope: " + slope.reason)
    n_below = int((rest < lo * (1 - 1e-9)).sum())
    return _Fragments(f_link, linker, fid, table, slope, n_below, tuple(notes))


@dataclass(frozen=True)
class _Binding:
    """``analyse``'s bound / unbound units: the fragments, then the free particles (one unit each)."""

    free: np.ndarray
    in_unit: np.ndarray
    unbound: np.ndarray
    u_mass: np.ndarray
    u_npart: np.ndarray
    u_x0: np.ndarray
    u_bound: np.ndarray
    bind: BindingResult | None
    notes: tuple[str, ...]


def _bind_units(initial: Body, final: Snapshot, frag: _Fragments, alive: np.ndarray, G: float) -> _Binding:
    """Bound / unbound per fragment (fully damaged free particles are one-particle fragments)."""
    notes: list[str] = []
    n, m, fid, table = initial.n, initial.mass, frag.fid, frag.table
    free = alive & (fid < 0)
    ifree = np.flatnonzero(free)
    K = table.n
    u_mass = np.r_[table.mass_kg, m[ifree]]
    u_com = np.concatenate([table.centre_of_mass_m, final.position[ifree]])
    u_vel = np.concatenate([table.velocity_m_s, final.velocity[ifree]])
    u_npart = np.r_[table.n_particles, np.ones(ifree.size, np.int64)]
    unit = np.full(n, -1, np.int64)
    unit[fid >= 0] = fid[fid >= 0]
    unit[ifree] = K + np.arange(ifree.size)
    in_unit = unit >= 0
    u_x0 = np.stack([np.bincount(unit[in_unit], weights=m[in_unit] * initial.position[in_unit, d],
                                 minlength=u_mass.size) for d in range(3)], 1) / np.where(
        u_mass > 0, u_mass, 1.0)[:, None] if u_mass.size else np.zeros((0, 3))
    if K:
        vol = float((m[fid == 0] / final.density[fid == 0]).sum())
        r_floor = (3.0 * vol / (4.0 * math.pi)) ** (1.0 / 3.0)
        bind = bind_fragments(u_mass, u_com, u_vel, remnant=0, radius_floor_m=r_floor, G=G)
        if not bind.converged:
            notes.append(f"per-fragment binding did not converge in {bind.iterations} iterations (the bound set "
                         f"cycled); the last set is reported")
    else:
        bind = None
        notes.append("no intact fragment: every particle is fully damaged or eroded; nothing is bound")
    u_bound = bind.bound if bind is not None else np.zeros(u_mass.size, bool)
    unbound = np.zeros(n, bool)
    unbound[in_unit] = ~u_bound[unit[in_unit]]
    return _Binding(free, in_unit, unbound, u_mass, u_npart, u_x0, u_bound, bind, tuple(notes))


def _escape_diagnostic(final: Snapshot, m: np.ndarray, table: FragmentTable, alive: np.ndarray,
                       opts: AnalysisOptions, gravity, G: float):
    """Per-particle escape diagnostic (speeds relative to the remnant's velocity): (vref, esc | None, notes)."""
    notes: list[str] = []
    if table.n:
        vref = table.velocity_m_s[0]
    elif alive.any():
        vref = (m[alive, None] * final.velocity[alive]).sum(0) / m[alive].sum()
    else:
        vref = np.zeros(3)
    if opts.gravity_backend == "none" and gravity is None:
        esc = None
        notes.append("per-particle escape diagnostic skipped (analysis.gravity_backend = 'none')")
    else:
        grav = gravity if gravity is not None else gravity_backend(opts.gravity_backend, G)
        esc = classify(final.position, final.velocity, m, vref, include=alive, gravity=grav)
    return vref, esc, tuple(notes)


def _fragment_summary(frag: _Fragments, opts: AnalysisOptions, m_target: float) -> dict[str, Any]:
    """The summary's fragment, slope-fit and lattice keys."""
    table, slope, bonds, dx = frag.table, frag.slope, frag.linker.bonds, frag.linker.geometry.spacing_m
    m_lr = float(table.mass_kg[0]) if table.n else 0.0
    return {
        "m_lr_fraction": m_lr / m_target,
        "m_lr_kg": m_lr,
        "m_lr_n_particles": int(table.n_particles[0]) if table.n else 0,
        "m_lr_n_pebbles": int(table.n_pebbles[0]) if table.n else 0,
        "m_lr_target_fraction": float(table.target_fraction[0]) if table.n else float("nan"),
        "second_largest_fraction": float(table.mass_kg[1]) / m_target if table.n > 1 else 0.0,
        "n_fragments": table.n,
        "n_fragments_initial": bonds.n_components,  # the same definition on the undamaged t = 0 body
        "n_fragments_initial_contacts": bonds.n_contact_components,
        "n_bridging_bonds": bonds.n,
        "n_fragments_resolved": int((table.n_particles[1:] >= opts.fit_min_particles).sum()) + int(table.n > 0),
        "n_fragments_below_fit": frag.n_below,
        "fragment_fit_min_particles": int(opts.fit_min_particles),
        "fragment_slope": slope.slope,
        "fragment_slope_err": slope.slope_err,
        "fragment_slope_spread": slope.slope_spread,
        "fragment_slope_lsq": slope.slope_lsq,
        "fragment_slope_lsq_model": slope.slope_lsq_model,
        "fragment_fit_m_lo_kg": slope.m_lo_kg,
        "fragment_fit_m_hi_kg": slope.m_hi_kg,
        "fragment_fit_n": slope.n,
        "link_length_factor": frag.link_factor,
        "link_length_m": frag.link_factor * dx,
        "lattice_spacing_m": dx,
        "lattice": frag.linker.geometry.lattice,
    }


def _mass_summary(initial: Body, final: Snapshot, opts: AnalysisOptions, bnd: _Binding, eroded: np.ndarray,
                  disp: np.ndarray, bands: Bands, m_target: float, m_total: float, G: float) -> dict[str, Any]:
    """The summary's mass, binding, target, displacement and band keys."""
    m, alive, unbound, u_bound, bind = initial.mass, ~eroded, bnd.unbound, bnd.u_bound, bnd.bind
    tgt = initial.body_id == TARGET
    xt = initial.position[tgt]
    ctr = (m[tgt, None] * xt).sum(0) / m_target
    rg = math.sqrt(float((m[tgt] * np.sum((xt - ctr) ** 2, axis=1)).sum()) / m_target)
    r_eq = math.sqrt(5.0 / 3.0) * rg
    qb = specific_binding_energy_J_per_kg(m_target, r_eq, G) if r_eq > 0 else float("nan")
    mu = float(m[unbound].sum())
    return {
        "target_mass_kg": m_target,
        "total_mass_kg": m_total,
        "eroded_mass_fraction": float(m[eroded].sum()) / m_total,
        "damaged_target_mass_fraction": float(m[tgt & (final.damage >= opts.damage_threshold)].sum()) / m_target,
        "free_particle_mass_fraction": float(m[bnd.free].sum()) / m_total,
        "n_free_particles": int(bnd.free.sum()),
        "bound_mass_fraction": float(m[bnd.in_unit & ~unbound].sum()) / m_total,
        "unbound_mass_fraction": mu / m_total,
        "unbound_mass_kg": mu,
        "unbound_target_mass_fraction": float(m[unbound & tgt].sum()) / m_target,
        "bound_aggregate_mass_fraction": (bind.aggregate_mass_kg / m_target) if bind is not None else 0.0,
        "n_bound_fragments": int(u_bound[1:].sum()) if u_bound.size else 0,
        "n_unbound_fragments": int((~u_bound).sum()),
        "binding_iterations": bind.iterations if bind is not None else 0,
        "binding_converged": int(bind.converged) if bind is not None else 1,
        "target_radius_equiv_m": r_eq,
        "target_binding_energy_J_per_kg": qb,
        "displacement_max_m": float(disp[alive].max()) if alive.any() else 0.0,
        "displacement_median_m": float(np.median(disp[alive])) if alive.any() else 0.0,
        "n_bands": bands.n,
        "band_longest_m": float(bands.length_m.max()) if bands.n else 0.0,
        "band_particles": int(bands.n_particles.sum()),
        "time_s": float(final.time),
    }


def analyse(initial: Body, final: Snapshot, opts: AnalysisOptions | None = None, *,
            impact_point: np.ndarray | None = None, q_J_per_kg: float | None = None, G: float = G_SI,
            gravity=None) -> AnalysisResult:
    """Analyse one run: fragments, largest remnant, N(>=m) slope, bound/unbound, displacement.

    initial: the t = 0 body (target + projectile); final: the last snapshot.
    impact_point (3,) m: default :func:`estimate_impact_point`. q_J_per_kg: the
    run's specific impact energy, default :func:`specific_impact_energy`. G: m^3
    kg^-1 s^-2. gravity: a GravityBackend instance overriding ``opts.gravity_backend``.
    """
    opts = opts or AnalysisOptions()
    _check_pair(initial, final)
    n = initial.n
    m = initial.mass
    tgt = initial.body_id == TARGET
    m_target = float(m[tgt].sum())
    if m_target <= 0:
        raise InputError("analyse: the initial body has no target particles (body_id 0)")
    m_total = float(m.sum())
    eroded = (final.eroded if final.eroded is not None else np.zeros(n, bool)) | (
        (initial.flags & FLAG_ERODED) != 0)
    alive = ~eroded

    frag = _find_fragments(initial, final, opts, eroded)
    table, n_frag0 = frag.table, frag.linker.bonds.n_components
    bnd = _bind_units(initial, final, frag, alive, G)
    vref, esc, esc_notes = _escape_diagnostic(final, m, table, alive, opts, gravity, G)
    notes = [*frag.notes, *bnd.notes, *esc_notes]

    # ---- displacement and bands
    disp = displacement(initial.position, final.position)
    hm = float(np.median(initial.h))
    blo, bhi = (b * hm for b in opts.band_displacement)
    bands = find_bands(initial.position, frag.linker.geometry.spacing_m, m, disp, blo, bhi, include=alive,
                       contact=(initial.flags & FLAG_CONTACT) != 0, link_length_factor=frag.link_factor,
                       min_particles=opts.band_min_particles)

    ip = estimate_impact_point(initial) if impact_point is None else np.asarray(impact_point, float).reshape(3)
    q = specific_impact_energy(initial) if q_J_per_kg is None else float(q_J_per_kg)

    # ---- summary
    s: dict[str, Any] = {**_fragment_summary(frag, opts, m_target),
                         **_mass_summary(initial, final, opts, bnd, eroded, disp, bands, m_target, m_total, G)}
    if math.isfinite(q):
        qb = s["target_binding_energy_J_per_kg"]
        s.update(q_J_per_kg=q, q_erg_per_g=q * 1e4, q_over_binding=q / qb if qb > 0 else float("nan"))
    mc, Nc = cumulative(table.mass_kg[1:])
    curves: dict[str, dict[str, np.ndarray]] = {"fragment_cdf": {"mass_kg": mc, "n_greater_equal": Nc}}
    particles: dict[str, np.ndarray] = {"fragment_id": frag.fid.astype(np.int32), "displacement_m": disp,
                                        "band_id": bands.band_id.astype(np.int32), "unbound": bnd.unbound}
    if bnd.bind is not None:
        r0 = np.linalg.norm(bnd.u_x0 - ip, axis=1)
        curves["fragment_speeds"] = {"mass_kg": bnd.u_mass, "n_particles": bnd.u_npart.astype(float),
                                     "speed_rel_m_s": bnd.bind.speed_rel_m_s,
                                     "escape_speed_m_s": bnd.bind.escape_speed_m_s,
                                     "distance_m": bnd.bind.distance_m, "initial_distance_from_impact_m": r0,
                                     "bound": bnd.u_bound.astype(float)}
    speed_p = np.linalg.norm(final.velocity - vref, axis=1)
    if esc is not None:
        mup = float(m[esc.unbound].sum())
        s.update(unbound_mass_fraction_per_particle=mup / m_total,
                 bound_mass_fraction_per_particle=float(m[alive & ~esc.unbound].sum()) / m_total,
                 escape_speed_median_m_s=float(np.median(esc.escape_speed_m_s[alive])) if alive.any() else 0.0)
        particles.update(unbound_per_particle=esc.unbound, speed_rel_m_s=esc.speed_rel_m_s,
                         escape_speed_m_s=esc.escape_speed_m_s)
    else:
        s.update(unbound_mass_fraction_per_particle=float("nan"), bound_mass_fraction_per_particle=float("nan"))
        particles.update(speed_rel_m_s=speed_p)
    curves.update(_speed_curves(speed_p, None if esc is None else esc.escape_speed_m_s, bnd.unbound,
                                initial.position, m, ip, alive, opts.speed_bins))
    if notes:
        s["notes"] = "; ".join(notes)
    for k, v in s.items():
        if isinstance(v, (np.floating, np.integer)):
            s[k] = v.item()
    log.info("analysis: M_lr/M_target = %.4f, %d fragments (%d at t = 0), slope %.3g +- %.2g (spread %.2g), "
             "unbound %.4g (per particle %.4g)", s["m_lr_fraction"], s["n_fragments"], n_frag0,
             s["fragment_slope"], s["fragment_slope_err"], s["fragment_slope_spread"], s["unbound_mass_fraction"],
             s["unbound_mass_fraction_per_particle"])
    return AnalysisResult(summary=s, fragments=table, slope=frag.slope, curves=curves, particles=particles,
                          bands=bands, impact_point_m=ip, notes=tuple(notes), options=opts)


def _speed_curves(speed: np.ndarray, vesc: np.ndarray | None, unbound: np.ndarray, x: np.ndarray,
                  m: np.ndarray, ip: np.ndarray, alive: np.ndarray, nbins: int) -> dict[str, dict[str, np.ndarray]]:
    """Mass per speed bin (bound / unbound per fragment) and per-particle speed vs initial distance
    from the impact point (mean, max, local escape speed when known, unbound mass per fragment)."""
    sp = speed[alive]
    mm = m[alive]
    ub = unbound[alive]
    smax = float(sp.max()) if sp.size else 1.0
    edges = np.linspace(0.0, smax * (1 + 1e-9) if smax > 0 else 1.0, nbins + 1)
    hist = {"speed_lo_m_s": edges[:-1], "speed_hi_m_s": edges[1:],
            "bound_mass_kg": _hist(sp[~ub], mm[~ub], edges), "unbound_mass_kg": _hist(sp[ub], mm[ub], edges)}
    r = np.linalg.norm(x[alive] - ip, axis=1)
    rmax = float(r.max()) if r.size else 1.0
    redges = np.linspace(0.0, rmax * (1 + 1e-9) if rmax > 0 else 1.0, nbins + 1)
    idx = np.clip(np.searchsorted(redges, r, side="right") - 1, 0, nbins - 1)
    cnt = np.bincount(idx, minlength=nbins)
    msum = np.bincount(idx, weights=mm, minlength=nbins)
    safe = np.where(msum > 0, msum, 1.0)
    mean_v = np.bincount(idx, weights=mm * sp, minlength=nbins) / safe
    vmax = np.zeros(nbins)
    np.maximum.at(vmax, idx, sp)
    unb = np.bincount(idx, weights=mm * ub, minlength=nbins)
    svd = {"distance_lo_m": redges[:-1], "distance_hi_m": redges[1:], "n_particles": cnt.astype(float),
           "mean_speed_m_s": mean_v, "max_speed_m_s": vmax, "unbound_mass_kg": unb, "mass_kg": msum}
    if vesc is not None:
        svd["mean_escape_speed_m_s"] = np.bincount(idx, weights=mm * vesc[alive], minlength=nbins) / safe
    return {"speed_hist": hist, "speed_vs_distance": svd}
