"""Geometry of sphere packings: placement, overlaps, contacts, packing diagnostics.

Backend-independent helpers used by aggregators (MODEL.md §4). Pebbles are
spheres with centres ``x`` (N,3) m and radii ``r`` (N,) m. Overlap of a pair
is r_i + r_j - |x_i - x_j| (m, > 0 when they interpenetrate).
"""

from __future__ import annotations

import logging

import numpy as np
from scipy.spatial import cKDTree

from .errors import InputError

log = logging.getLogger("rubblebridge.packing")


# --------------------------------------------------------------------------- placement


def _uniform_in_balls(centre_radius: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    d = rng.standard_normal((centre_radius.size, 3))
    d /= np.maximum(np.linalg.norm(d, axis=1), 1e-300)[:, None]
    return d * (centre_radius * rng.random(centre_radius.size) ** (1.0 / 3.0))[:, None]


def place_in_sphere(r: np.ndarray, cloud_radius: float, rng: np.random.Generator,
                    max_rounds: int = 10_000) -> np.ndarray:
    """Random non-overlapping centres (N,3) m for spheres of radii ``r`` inside a
    sphere of radius ``cloud_radius`` about the origin (each sphere wholly inside).

    All centres are drawn uniformly; pebbles in overlapping pairs (the smaller of
    each pair) are redrawn until none overlap. Reproducible from ``rng``.
    """
    r = np.asarray(r, dtype=np.float64)
    if np.any(r >= cloud_radius):
        raise InputError(f"aggregator: cloud radius {cloud_radius:g} m is not larger than the largest pebble "
                         f"({r.max():g} m); raise the pebble count or lower filling_factor")
    room = cloud_radius - r
    x = _uniform_in_balls(room, rng)
    rmax = float(r.max())
    for _ in range(max_rounds):
        tree = cKDTree(x)
        pairs = tree.query_pairs(2.0 * rmax, output_type="ndarray")
        if pairs.size:
            d = np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1)
            bad = pairs[d < r[pairs[:, 0]] + r[pairs[:, 1]]]
        else:
            bad = pairs
        if bad.size == 0:
            return x
        # redraw the smaller pebble of each overlapping pair (ties: the higher index)
        pick = np.where(r[bad[:, 0]] < r[bad[:, 1]], bad[:, 0], bad[:, 1])
        redo = np.unique(pick)
        x[redo] = _uniform_in_balls(room[redo], rng)
    raise InputError(f"aggregator: could not place {r.size} pebbles without overlap in a sphere of "
                     f"{cloud_radius:g} m; lower filling_factor")


# --------------------------------------------------------------------------- overlaps


def _candidate_pairs(x: np.ndarray, r: np.ndarray, skin: float) -> np.ndarray:
    tree = cKDTree(x)
    pairs = tree.query_pairs(2.0 * float(r.max()) + skin, output_type="ndarray")
    if pairs.size == 0:
        return pairs.reshape(0, 2)
    d = np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1)
    keep = d < r[pairs[:, 0]] + r[pairs[:, 1]] + skin
    return pairs[keep]


def overlaps(x: np.ndarray, r: np.ndarray, gap: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (K,2) with surface gap below ``gap`` (m) and their overlaps (K,) m."""
    pairs = _candidate_pairs(x, r, max(gap, 0.0))
    if pairs.size == 0:
        return pairs, np.zeros(0)
    ov = r[pairs[:, 0]] + r[pairs[:, 1]] - np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1)
    keep = ov > -gap
    return pairs[keep], ov[keep]


def max_overlap(x: np.ndarray, r: np.ndarray) -> float:
    """Largest pairwise overlap (m); 0 when no pair interpenetrates."""
    _, ov = overlaps(x, r)
    return float(max(ov.max(), 0.0)) if ov.size else 0.0


def push_apart(x: np.ndarray, r: np.ndarray, m: np.ndarray, tol: float, max_iter: int = 2000,
               over: float = 1.0) -> tuple[np.ndarray, int, float, float]:
    """Remove overlaps by iterative pairwise separation (Jacobi sweeps).

    Each overlapping pair is moved apart along its line of centres by its
    overlap, split inversely to mass (the heavier pebble moves less), pushes on
    a pebble from several neighbours damped by 1/sqrt(count); repeated until the
    largest overlap is below ``tol`` (m). Velocities are not touched.
    Returns (new positions, sweeps used, final max overlap m, initial max overlap m).
    """
    x = np.array(x, dtype=np.float64, copy=True)
    r = np.asarray(r, dtype=np.float64)
    m = np.asarray(m, dtype=np.float64)
    skin = 0.1 * float(r.min())
    pairs = _candidate_pairs(x, r, skin)
    moved = np.zeros(x.shape[0])
    worst = 0.0
    first = None
    for it in range(max_iter + 1):
        if pairs.size == 0:
            return x, it, 0.0, (0.0 if first is None else first)
        i, j = pairs[:, 0], pairs[:, 1]
        dx = x[i] - x[j]
        d = np.linalg.norm(dx, axis=1)
        ov = r[i] + r[j] - d
        worst = float(max(ov.max(), 0.0))
        if first is None:
            first = worst
        if worst <= tol or it == max_iter:
            return x, it, worst, first
        sel = ov > 0.5 * tol
        i, j, dx, d, ov = i[sel], j[sel], dx[sel], d[sel], ov[sel]
        n = dx / np.maximum(d, 1e-12 * r.min())[:, None]
        wi = m[j] / (m[i] + m[j])
        # slight over-relaxation so that touching pairs end just apart, not just inside
        s = (ov * over + 0.25 * tol)
        disp = np.zeros_like(x)
        np.add.at(disp, i, n * (s * wi)[:, None])
        np.add.at(disp, j, -n * (s * (1.0 - wi))[:, None])
        # a pebble pushed by several neighbours at once: average rather than sum the pushes
        cnt = np.bincount(np.concatenate([i, j]), minlength=x.shape[0])
        disp /= np.maximum(cnt, 1)[:, None] ** 0.5
        x += disp
        moved += np.linalg.norm(disp, axis=1)
        if moved.max() > 0.5 * skin:  # refresh the candidate list
            pairs = _candidate_pairs(x, r, skin)
            moved[:] = 0.0
    return x, max_iter, worst, first


# --------------------------------------------------------------------------- contacts


def contact_pairs(x: np.ndarray, r: np.ndarray, gap: float) -> np.ndarray:
    """Pairs (K,2) whose surfaces are closer than ``gap`` (m) or overlap."""
    pairs, _ = overlaps(x, r, gap)
    return pairs


def holding_sphere(points: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """For each point (M,3) m, the index of the sphere (centres (K,3) m, radii (K,) m) with the
    smallest |x - X_i| / R_i <= 1 (ties: the lower index), or -1 where no sphere holds it:
    which pebble a filler's lattice site belongs to."""
    x = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    c = np.asarray(centres, dtype=np.float64).reshape(-1, 3)
    r = np.asarray(radii, dtype=np.float64).reshape(-1)
    out = np.full(x.shape[0], -1, dtype=np.int64)
    if x.shape[0] == 0 or c.shape[0] == 0:
        return out
    hits = cKDTree(x).query_ball_point(c, r)
    sph = np.repeat(np.arange(c.shape[0]), [len(h) for h in hits])
    if sph.size == 0:
        return out
    pts = np.concatenate([np.asarray(h, dtype=np.int64) for h in hits])
    q = np.linalg.norm(x[pts] - c[sph], axis=1) / r[sph]
    order = np.lexsort((sph, q))
    first = np.unique(pts[order], return_index=True)[1]
    best = order[first]
    best = best[q[best] <= 1.0]
    out[pts[best]] = sph[best]
    return out


def coordination_numbers(n: int, pairs: np.ndarray) -> np.ndarray:
    """Contacts per pebble (n,) from a contact-pair list."""
    if pairs.size == 0:
        return np.zeros(n, dtype=np.int64)
    return np.bincount(pairs.ravel(), minlength=n)


def largest_cluster(n: int, pairs: np.ndarray) -> np.ndarray:
    """Boolean mask (n,) of the largest connected group of touching pebbles."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    if n == 0:
        return np.zeros(0, dtype=bool)
    if pairs.size == 0:
        out = np.zeros(n, dtype=bool)
        out[0] = True
        return out
    a = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, lab = connected_components(a, directed=False)
    return lab == np.bincount(lab).argmax()


# --------------------------------------------------------------------------- volumes


def volume_inside_sphere(d: np.ndarray, a: np.ndarray, R: float) -> np.ndarray:
    """Volume (m^3) of balls of radius ``a`` whose centres lie at distance ``d``
    from the origin that is inside the sphere of radius ``R`` about the origin
    (exact sphere-sphere intersection)."""
    d = np.asarray(d, dtype=np.float64)
    a = np.broadcast_to(np.asarray(a, dtype=np.float64), d.shape)
    full = (4.0 / 3.0) * np.pi * a**3
    out = np.zeros_like(d)
    if R <= 0:
        return out
    inside = d + a <= R
    out[inside] = full[inside]
    engulf = (~inside) & (d + R <= a)
    out[engulf] = (4.0 / 3.0) * np.pi * R**3
    lens = (~inside) & (~engulf) & (d < R + a)
    dl, al = d[lens], a[lens]
    out[lens] = (np.pi * (R + al - dl) ** 2
                 * (dl**2 + 2 * dl * al - 3 * al**2 + 2 * dl * R + 6 * al * R - 3 * R**2) / (12.0 * dl))
    return out


def packing_fraction(x: np.ndarray, r: np.ndarray, centre: np.ndarray, R: float) -> float:
    """Pebble volume fraction inside the sphere of radius R (m) about ``centre``.
    Overlapping volume, if any, is counted twice (it is a sum over pebbles)."""
    d = np.linalg.norm(np.asarray(x) - np.asarray(centre)[None, :], axis=1)
    return float(volume_inside_sphere(d, r, R).sum() / ((4.0 / 3.0) * np.pi * R**3))


def rcp_packing_fraction(r: np.ndarray) -> float:
    """Random close packing fraction of frictionless spheres with radii ``r``
    (any unit), from the size distribution alone: the empirical fit of Desmond
    & Weeks (2014, Phys. Rev. E 90, 022204),
    phi_RCP = 0.634 + 0.0658 delta + 0.0857 S delta^2, with polydispersity
    delta = std(r) / mean(r) and skewness S of the radii. A reference for the
    packing fraction of a settled frictionless pile (REBOUND's hardsphere,
    ``aggregator.friction = 0``; frictional piles settle below it);
    monodisperse: 0.634."""
    r = np.asarray(r, dtype=np.float64)
    if r.size < 2:
        return 0.634
    mean = float(r.mean())
    sd = float(r.std())
    if not (mean > 0.0 and sd > 0.0):
        return 0.634
    delta = sd / mean
    skew = float(np.mean((r - mean) ** 3)) / sd**3
    return 0.634 + 0.0658 * delta + 0.0857 * skew * delta**2


def shell_profiles(x: np.ndarray, r: np.ndarray, m: np.ndarray, centre: np.ndarray, R: float,
                   n_shells: int = 25) -> dict:
    """Radial profiles in ``n_shells`` equal-width shells from the centre to R (m).

    shell_r_m: shell mid radius; shell_packing_fraction: pebble volume
    fraction in the shell (exact intersection volumes); shell_median_mass_kg:
    median mass of the pebbles whose centres lie in the shell (NaN if none);
    shell_n_pebbles: that count.
    """
    d = np.linalg.norm(np.asarray(x) - np.asarray(centre)[None, :], axis=1)
    edges = np.linspace(0.0, R, n_shells + 1)
    vin = np.array([volume_inside_sphere(d, r, e).sum() for e in edges])
    shell_vol = (4.0 / 3.0) * np.pi * np.diff(edges**3)
    phi = np.diff(vin) / shell_vol
    idx = np.digitize(d, edges) - 1
    med = np.full(n_shells, np.nan)
    cnt = np.zeros(n_shells, dtype=np.int64)
    for k in range(n_shells):
        sel = idx == k
        cnt[k] = int(sel.sum())
        if cnt[k]:
            med[k] = float(np.median(m[sel]))
    return {"shell_r_m": 0.5 * (edges[1:] + edges[:-1]), "shell_packing_fraction": phi,
            "shell_median_mass_kg": med, "shell_n_pebbles": cnt}


def aggregate_radius(x: np.ndarray, r: np.ndarray, m: np.ndarray, members: np.ndarray) -> tuple[np.ndarray, float]:
    """(centre of mass of ``members``, outer radius = max |x - com| + r over them), m."""
    mm = m[members]
    com = (mm[:, None] * x[members]).sum(0) / mm.sum()
    R = float(np.max(np.linalg.norm(x[members] - com, axis=1) + r[members]))
    return com, R
