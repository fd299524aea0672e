"""Fragments: connected components of intact particles (MODEL.md §10).

Two particles i, j are *linked* when ``|x_i - x_j| <= f * (s_i + s_j) / 2``
with ``s`` a length scale per particle and ``f`` the link-length factor (a
relative tolerance of 1e-9 keeps neighbours at exactly ``f s`` linked).
:func:`analyse` uses ``s`` = the lattice spacing dx of the initial body (the
nearest-neighbour distance, cubic and hcp alike; :func:`lattice_geometry`), not
the smoothing length, and ``f`` = :data:`DEFAULT_LINK_FACTOR` = 1.2: both
lattices have their first neighbour shell at dx and their second at sqrt(2) dx,
so 1.2 dx links every first-shell pair with a margin of 20 % for the strain of
intact material (elastic strains are ~1e-3) and stays 15 % below the second
shell, so fragments touching only along an edge (cubic) are not merged. The
published "within one smoothing length" (f = 1 at h = dx) sits on the first
shell itself: a 1e-7 stretch splits an intact body into single particles. Only
*eligible* particles take part: not eroded and, with the damage proxy
``"damage"``, ``D < damage_threshold`` (default 1: fully damaged particles
belong to no fragment).

Damage proxies (engine-agnostic): ``"damage"`` uses ``Snapshot.damage`` as the
engine gives it (SPH Ivanov damage; PERI engines map their bond damage, TLSPH
engines their failure flags into it, 0 or 1); ``"geometry"`` ignores damage
and links by distance alone (for engines with no damage measure at all).

Everything is SI: positions m, velocities m/s, masses kg.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ..errors import InputError

log = logging.getLogger("rubblebridge.analysis.fragments")

DAMAGE_PROXIES = ("damage", "geometry")
_REL_TOL = 1e-9
#: default link length in units of the lattice spacing (nearest-neighbour distance)
DEFAULT_LINK_FACTOR = 1.2
#: second neighbour shell of the cubic and the hcp lattice, in nearest-neighbour distances
SECOND_SHELL = 2.0 ** 0.5


@dataclass(frozen=True)
class LatticeGeometry:
    """What the initial body's particle arrangement says about its lattice.

    spacing_m: median nearest-neighbour distance (m; the lattice spacing dx for cubic
    and hcp); lattice: 'cubic' (most first-shell neighbours 6), 'hcp' (12) or 'irregular';
    max_first_shell: the largest number of neighbours within (1 + sqrt 2)/2 spacings.
    """

    spacing_m: float
    lattice: str
    max_first_shell: int


def lattice_geometry(position: np.ndarray, fallback_spacing: float, *, sample: int = 20000,
                     seed: int = 0) -> LatticeGeometry:
    """Measure the lattice spacing (median nearest-neighbour distance, m) and type of a set of
    initial positions; ``fallback_spacing`` (m) for fewer than two particles. Deterministic
    (a fixed-seed sample of ``sample`` particles is queried)."""
    x = np.ascontiguousarray(position, dtype=np.float64)
    n = x.shape[0]
    if n < 2:
        return LatticeGeometry(float(fallback_spacing), "irregular", 0)
    tree = cKDTree(x)
    q = x if n <= sample else x[np.random.default_rng(seed).choice(n, sample, replace=False)]
    d, _ = tree.query(q, k=2)
    dx = float(np.median(d[:, 1]))
    if not dx > 0:  # coincident particles: fall back to the declared spacing
        dx = float(fallback_spacing)
    cnt = tree.query_ball_point(q, 0.5 * (1.0 + SECOND_SHELL) * dx, return_length=True) - 1
    top = int(cnt.max()) if cnt.size else 0
    lattice = {6: "cubic", 12: "hcp"}.get(top, "irregular")
    return LatticeGeometry(dx, lattice, top)


def eligible_mask(damage: np.ndarray | None, eroded: np.ndarray | None, n: int, *,
                  damage_proxy: str = "damage", damage_threshold: float = 1.0) -> np.ndarray:
    """Particles that may belong to a fragment: not eroded and (proxy ``damage``) D < threshold."""
    if damage_proxy not in DAMAGE_PROXIES:
        raise InputError(f"analysis.damage_proxy = {damage_proxy!r}: must be one of {list(DAMAGE_PROXIES)}")
    ok = np.ones(n, bool)
    if eroded is not None:
        ok &= ~np.asarray(eroded, bool)
    if damage_proxy == "damage" and damage is not None:
        ok &= np.asarray(damage) < damage_threshold
    return ok


def link_pairs(position: np.ndarray, h: np.ndarray, factor: float = DEFAULT_LINK_FACTOR) -> np.ndarray:
    """All linked pairs (P, 2) int, i < j: ``|x_i - x_j| <= factor * (h_i + h_j) / 2``
    (``h``: length scale per particle or one scalar, m)."""
    x = np.ascontiguousarray(position, dtype=np.float64)
    h = np.broadcast_to(np.asarray(h, dtype=np.float64), (x.shape[0],))
    if not factor > 0:
        raise InputError(f"analysis.link_length_factor = {factor}: must be > 0")
    if x.shape[0] < 2:
        return np.zeros((0, 2), np.intp)
    hmax, hmin = float(h.max()), float(h.min())
    tree = cKDTree(x, balanced_tree=False, compact_nodes=False)
    pairs = tree.query_pairs(factor * hmax * (1 + _REL_TOL), output_type="ndarray")
    if hmax > hmin and len(pairs):  # variable h: keep pairs within the pair's own link length
        i, j = pairs[:, 0], pairs[:, 1]
        d2 = np.einsum("ij,ij->i", x[i] - x[j], x[i] - x[j])
        lim = factor * 0.5 * (h[i] + h[j]) * (1 + _REL_TOL)
        pairs = pairs[d2 <= lim * lim]
    return pairs


def label_components(n: int, pairs: np.ndarray) -> np.ndarray:
    """Connected-component label (N,) int of a graph given by its edge list."""
    if n == 0:
        return np.zeros(0, np.int64)
    ones = np.ones(len(pairs), np.int8)
    graph = csr_matrix((ones, (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, lab = connected_components(graph, directed=False)
    return lab.astype(np.int64)


def find_fragments(position: np.ndarray, h: np.ndarray, mass: np.ndarray, mask: np.ndarray | None = None,
                   *, link_length_factor: float = DEFAULT_LINK_FACTOR) -> np.ndarray:
    """Fragment id per particle (N,) int64: 0 = most massive fragment, 1 the next, ...; -1 = not
    eligible (``mask`` False). Ties in mass are broken by the lowest particle index.
    ``h``: the length scale (m, scalar or per particle) the factor multiplies."""
    x = np.asarray(position, dtype=np.float64)
    n = x.shape[0]
    m = np.broadcast_to(np.asarray(mass, dtype=np.float64), (n,))
    h = np.broadcast_to(np.asarray(h, dtype=np.float64), (n,))
    mask = np.ones(n, bool) if mask is None else np.asarray(mask, bool)
    idx = np.flatnonzero(mask)
    out = np.full(n, -1, np.int64)
    if idx.size == 0:
        return out
    lab = label_components(idx.size, link_pairs(x[idx], h[idx], link_length_factor))
    k = int(lab.max()) + 1
    fmass = np.bincount(lab, weights=m[idx], minlength=k)
    first = np.full(k, idx.size, np.int64)
    np.minimum.at(first, lab, np.arange(idx.size))
    order = np.lexsort((first, -fmass))  # by mass desc, then first index
    rank = np.empty(k, np.int64)
    rank[order] = np.arange(k)
    out[idx] = rank[lab]
    return out


@dataclass(frozen=True)
class FragmentTable:
    """One row per fragment, sorted by mass (row 0 = largest remnant).

    mass_kg (K,); centre_of_mass_m (K,3); velocity_m_s (K,3) mass-weighted;
    n_particles (K,); n_pebbles (K,) distinct pebble ids (-1 excluded);
    target_fraction (K,) mass fraction of target material (body_id 0), the
    rest is projectile; mean_damage (K,) mass-weighted.
    """

    mass_kg: np.ndarray
    centre_of_mass_m: np.ndarray
    velocity_m_s: np.ndarray
    n_particles: np.ndarray
    n_pebbles: np.ndarray
    target_fraction: np.ndarray
    mean_damage: np.ndarray

    def __post_init__(self) -> None:
        for f in ("mass_kg", "centre_of_mass_m", "velocity_m_s", "n_particles", "n_pebbles",
                  "target_fraction", "mean_damage"):
            a = np.array(getattr(self, f), copy=True)
            a.setflags(write=False)
            object.__setattr__(self, f, a)

    @property
    def n(self) -> int:
        return int(self.mass_kg.shape[0])

    def columns(self) -> dict[str, np.ndarray]:
        """Flat named columns (for CSV / archive)."""
        c = {"mass_kg": self.mass_kg}
        for a, nm in ((self.centre_of_mass_m, "com"), (self.velocity_m_s, "v")):
            for k, ax in enumerate("xyz"):
                c[f"{nm}_{ax}_{'m' if nm == 'com' else 'm_s'}"] = a[:, k]
        c.update(n_particles=self.n_particles, n_pebbles=self.n_pebbles,
                 target_fraction=self.target_fraction, mean_damage=self.mean_damage)
        return c


def fragment_table(fragment_id: np.ndarray, position: np.ndarray, velocity: np.ndarray, mass: np.ndarray,
                   pebble_id: np.ndarray, body_id: np.ndarray, damage: np.ndarray | None = None
                   ) -> FragmentTable:
    """Per-fragment sums for the labels of :func:`find_fragments`."""
    sel = fragment_id >= 0
    lab = fragment_id[sel]
    k = int(lab.max()) + 1 if lab.size else 0
    m = np.asarray(mass, float)[sel]
    M = np.bincount(lab, weights=m, minlength=k)
    safe = np.where(M > 0, M, 1.0)

    def wmean(a):
        return np.bincount(lab, weights=m * a, minlength=k) / safe

    com = np.stack([wmean(np.asarray(position)[sel, d]) for d in range(3)], axis=1) if k else np.zeros((0, 3))
    vel = np.stack([wmean(np.asarray(velocity)[sel, d]) for d in range(3)], axis=1) if k else np.zeros((0, 3))
    npart = np.bincount(lab, minlength=k)
    peb = np.asarray(pebble_id)[sel]
    has = peb >= 0
    if has.any():
        pairs = np.unique(np.stack([lab[has], peb[has].astype(np.int64)], axis=1), axis=0)
        npeb = np.bincount(pairs[:, 0], minlength=k)
    else:
        npeb = np.zeros(k, np.int64)
    tfrac = wmean((np.asarray(body_id)[sel] == 0).astype(float))
    dmg = wmean(np.asarray(damage)[sel]) if damage is not None else np.zeros(k)
    return FragmentTable(M, com, vel, npart, npeb, tfrac, dmg)
