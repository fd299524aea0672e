"""Diagnostics of a self-gravitating pebble pile that any aggregator can use (MODEL.md §4).

Engine-independent numpy helpers: the pile's internal motion (centre-of-mass
motion and rigid rotation removed), the kinetic energy floor of hard spheres in
resting contact, the settle test (:class:`SettleMonitor`), the escaper test and
the summary/profiles of a settled pile (:func:`pile_diagnostics`). SI units:
positions m, velocities m/s, masses kg, energies J, times s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .packing import (aggregate_radius, contact_pairs, coordination_numbers, largest_cluster, packing_fraction,
                      rcp_packing_fraction, shell_profiles, volume_inside_sphere)


def internal_motion(x, v, m):
    """(centre of mass m, its velocity m/s, internal velocities (N,3) m/s with the rigid
    rotation removed, rotation rate omega rad/s) of particles x (N,3), v (N,3), m (N,)."""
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


def segment_speeds(x, x_prev, com, com_prev, omega, seg_time: float) -> np.ndarray:
    """Mean speed (N,) m/s of each pebble over a segment of ``seg_time`` s, from its
    displacement with the centre-of-mass motion and the rigid rotation (omega rad/s)
    removed. Blind to the step-to-step rattle of hard spheres in resting contact."""
    dxs = (x - com) - (x_prev - com_prev) - np.cross(omega, x - com) * seg_time
    return np.sqrt(np.einsum("ij,ij->i", dxs, dxs)) / seg_time


def rattle_energy(m, acc, dt: float, x=None, r=None) -> float:
    """Kinetic energy floor (J) of hard spheres resting in contact, integrated with a time
    step dt (s): every step a pebble gains the push of its forces and its contacts take it
    back, so it rattles at ~a dt. ``acc`` (N,3) m/s^2: gravitational accelerations. Without
    x, r: a = |g| (a pebble on the surface); with positions x (N,3) m and radii r (N,) m the
    load a pebble carries inside the pile is added: a = |g| + P pi r^2 / m, with the
    lithostatic pressure P(d) = sum over pebbles j farther out of m_j |g_j| / (4 pi d_j^2)
    (d: distance from the centre of mass, at least r_j). KE_rattle = sum 0.5 m (a dt)^2."""
    m = np.asarray(m, dtype=np.float64)
    a = np.sqrt(np.einsum("ij,ij->i", acc, acc))
    if x is not None:
        com = (m[:, None] * x).sum(0) / m.sum()
        d = np.linalg.norm(x - com, axis=1)
        order = np.argsort(-d, kind="stable")
        r = np.asarray(r, dtype=np.float64)
        w = m[order] * a[order] / (4.0 * math.pi * np.maximum(d[order], r[order]) ** 2)
        P = np.empty_like(d)
        P[order] = np.cumsum(w) - w  # pebbles strictly farther out
        a = a + P * math.pi * r**2 / m
    return 0.5 * float(np.sum(m * a * a)) * dt * dt


def leaving(dx, dv, mu: float, far: float, box_half: float) -> np.ndarray:
    """Mask of pebbles that leave: farther than ``far`` m from the centre of mass, moving
    outwards, and unbound or bound on an orbit (point mass mu = G M m^3/s^2) whose
    apocentre lies beyond ``box_half`` m. dx, dv: position/velocity relative to the pile."""
    dist = np.linalg.norm(dx, axis=1)
    out = dist > far
    if not np.any(out):
        return out
    e_spec = 0.5 * np.einsum("ij,ij->i", dv, dv) - mu / dist
    h = np.cross(dx, dv)
    h2 = np.einsum("ij,ij->i", h, h)
    with np.errstate(invalid="ignore", divide="ignore"):
        ecc = np.sqrt(np.maximum(1.0 + 2.0 * e_spec * h2 / mu**2, 0.0))
        apo = np.where(e_spec < 0, -mu / (2.0 * e_spec) * (1.0 + ecc), np.inf)
    return out & (apo > box_half) & (np.einsum("ij,ij->i", dx, dv) > 0)


# --------------------------------------------------------------------------- settle test


@dataclass(frozen=True)
class SettleRule:
    """When a pile counts as settled (all dimensionless; times in segments).

    Per segment: ``ke`` = internal KE / |PE|, ``floor`` = the resting-contact rattle
    floor (:func:`rattle_energy`) / |PE| of the same pile, ``vbulk`` = bulk segment speed
    / v_esc (:func:`bulk_speed`). A segment is *quiet* when vbulk < ``vmax`` and
    ke < ``floor_factor`` * floor (or ke < ``ke_max`` where that is set). Settled: the
    last ``window`` segments are quiet and their KE shows no decay (median of the
    second half >= (1 - ``plateau_drop``) x median of the first half). Stalled (a run
    that will not settle): ``stall`` segments in a row without a quiet one while neither
    the KE nor the bulk speed falls any more (the same median test over those segments)."""

    window: int
    vmax: float
    floor_factor: float
    ke_max: float | None = None
    plateau_drop: float = 0.2
    stall: int = 0

    def quiet(self, ke: float, floor: float, vbulk: float) -> bool:
        limit = self.ke_max if self.ke_max is not None else self.floor_factor * floor
        return bool(vbulk < self.vmax and ke < limit)


def _halves_flat(values, drop: float) -> bool:
    a = np.asarray(values, dtype=np.float64)
    a = a[np.isfinite(a)]
    h = a.size // 2
    if h == 0:
        return True
    return bool(np.median(a[h:]) >= (1.0 - drop) * np.median(a[:h]))


@dataclass
class SettleMonitor:
    """The settle test's running state (mutable; saved with a checkpoint by its owner).

    ``quiet`` counts the quiet segments in a row, ``loud`` the segments since the last
    quiet one; ``ke`` and ``vb`` keep KE/|PE| and the bulk speed of the last
    max(``rule.window``, ``rule.stall``) segments."""

    quiet: int = 0
    loud: int = 0
    ke: list = field(default_factory=list)
    vb: list = field(default_factory=list)

    def update(self, rule: SettleRule, ke: float, floor: float, vbulk: float) -> bool:
        """Add one segment; True when the pile is settled."""
        keep = max(rule.window, rule.stall, 2)
        self.ke = (list(self.ke) + [float(ke)])[-keep:]
        self.vb = (list(self.vb) + [float(vbulk)])[-keep:]
        if rule.quiet(ke, floor, vbulk):
            self.quiet += 1
            self.loud = 0
        else:
            self.quiet = 0
            self.loud += 1
        if self.quiet < rule.window:
            return False
        return _halves_flat(self.ke[-rule.window:], rule.plateau_drop)

    def stalled(self, rule: SettleRule) -> bool:
        """True when the run has been loud for ``rule.stall`` segments, its KE and bulk speed flat."""
        if rule.stall <= 0 or self.loud < rule.stall:
            return False
        return (_halves_flat(self.ke[-rule.stall:], rule.plateau_drop)
                and _halves_flat(self.vb[-rule.stall:], rule.plateau_drop))

    def reset(self) -> None:
        """Start the count again (the pile changed, e.g. pebbles left it)."""
        self.quiet = self.loud = 0
        self.ke = []
        self.vb = []


# --------------------------------------------------------------------------- settled pile


def pile_diagnostics(x, v, r, m, gap: float, n_shells: int) -> tuple[np.ndarray, np.ndarray, dict, dict]:
    """Positions and velocities about the centre of mass of the largest cluster of touching
    pebbles (surface gap below ``gap`` m), summary numbers and radial profiles.

    Returns (pos (N,3) m, vel (N,3) m/s, summary, profiles); summary keys: n_cluster,
    packing_fraction (inside half the outer radius), packing_fraction_rcp_estimate,
    coordination_number (mean over the cluster), radius_m; ``cluster`` mask in profiles
    under ``_cluster`` (popped by the caller)."""
    n = r.size
    pairs = contact_pairs(x, r, gap)
    cluster = largest_cluster(n, pairs)
    com, R_agg = aggregate_radius(x, r, m, cluster)
    mc = m[cluster]
    vcom = (mc[:, None] * v[cluster]).sum(0) / mc.sum()
    pos = x - com
    vel = v - vcom
    coord = coordination_numbers(n, pairs)
    prof = shell_profiles(pos, r, m, np.zeros(3), R_agg, n_shells=n_shells)
    edges = np.linspace(0.0, R_agg, n_shells + 1)[1:]
    d = np.linalg.norm(pos, axis=1)
    prof["cumulative_r_m"] = edges
    prof["cumulative_packing_fraction"] = np.array(
        [volume_inside_sphere(d, r, e).sum() / ((4.0 / 3.0) * math.pi * e**3) for e in edges])
    summary = {
        "n_cluster": int(cluster.sum()),
        "packing_fraction": packing_fraction(pos, r, np.zeros(3), 0.5 * R_agg),
        "packing_fraction_rcp_estimate": rcp_packing_fraction(r[cluster]),
        "coordination_number": float(coord[cluster].mean()),
        "radius_m": R_agg,
    }
    prof["_cluster"] = cluster
    return pos, vel, summary, prof
