"""Fragments: connected components of intact particles (MODEL.md §10).

Two eligible particles i, j are *linked* by either of two rules (a relative tolerance of 1e-9
keeps pairs at exactly the threshold linked):

- **contact**: ``|x_i - x_j| <= f dx`` now, with dx the lattice spacing of the initial body
  (its median nearest-neighbour distance, cubic and hcp alike; :func:`lattice_geometry`), not
  the smoothing length, and f = :data:`DEFAULT_LINK_FACTOR` = 1.2. Both lattices have their
  first neighbour shell at dx and their second at sqrt(2) dx, so 1.2 dx links every first-shell
  pair with a margin of 20 % for the strain of intact material (elastic strains are ~1e-3) and
  stays 15 % below the second shell, so pieces touching only along an edge are not merged. The
  published "within one smoothing length" (f = 1 at h = dx) sits on the first shell itself: a
  1e-7 stretch splits an intact body into single particles.
- **bridging bond** (:func:`initial_bonds`): a bond of the initial body that joins its contact
  components; it holds while ``|x_i - x_j| <= f |x_i - x_j|(t = 0)``, i.e. until stretched by
  the same factor f at which a first-shell contact (initial length dx) breaks.

Why bridging bonds. A porous fill represents pores by vacant lattice sites, so a few sites
(0.6 % of a cubic rubble body at 30 % porosity, <= 0.02 % of an hcp one) lose every first-shell
neighbour and touch the body only along an edge (sqrt 2 dx) or at a corner (sqrt 3 dx). They
are material the filler placed inside a pebble, coupled to it through the kernel (support 2h,
2 dx at h = dx), so at t = 0 they belong to the body; contact linking at 1.2 dx calls each a fragment.
Raising f to 1.5 dx attaches them but reaches past the second shell everywhere and merges
pieces across a one-particle crack. The rule is therefore Lagrangian where it has to be: in
the initial body, take the contact components, and join those of one body (``group``, e.g.
target / projectile) whose particles lie within :data:`BOND_REACH` = sqrt 3 dx (the cubic corner
neighbour, the farthest site whose lattice cell still touches another's; hcp cells touch up to
sqrt 2 dx) by the shortest possible bonds: the edges of the minimum spanning forest of the
component graph (Kruskal, ties by particle index, so the same body gives the same bonds).
Such bonds form a forest over the initial components: a path that leaves an initial component
through one of them can only come back through the same bond, to the same particle, so they
never re-join two parts of one initial component that the contacts have separated. A crack one
particle wide through any lattice plane therefore splits the body; an orphan whose one bond
crosses it just goes with the far side. A per-particle Lagrangian link length f max(d_i, d_j),
with d the initial nearest-neighbour distance, lacks this property: an orphan with d = sqrt 2 dx
links to every particle within 1.7 dx, on both sides of a removed cubic {110} plane (sqrt 2 dx
across) or hcp basal plane (1.63 dx across), and re-joins the two sides (measured on the test
bodies: 17 of 35 {110} planes, 2 of 29 basal planes); it also leaves orphan pairs (two sites at
dx with no other contact) apart. There is one bond per orphan component (50 for the 51 contact
components of a cubic rubble body of 8549 sites), and an undamaged filled body is one fragment.

Only *eligible* particles take part: not eroded and, with the damage proxy ``"damage"``,
``D < damage_threshold`` (default 1: fully damaged particles belong to no fragment); a bond
needs both ends eligible.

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
#: longest bridging bond of the initial body, in lattice spacings (the cubic corner neighbour)
BOND_REACH = 3.0 ** 0.5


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


@dataclass(frozen=True)
class InitialBonds:
    """Bridging bonds of the initial body (module docstring).

    pairs (B, 2) int: particle indices i < j (into the initial body's arrays); length_m (B,):
    their initial lengths (m); spacing_m: the lattice spacing dx (m) the contacts used;
    link_length_factor: the factor f of the contacts; reach_m: the longest bond allowed (m);
    n_contact_components: components of the eligible initial particles by contacts alone;
    n_components: with the bonds too (the fragments of the undamaged initial body).
    """

    pairs: np.ndarray
    length_m: np.ndarray
    spacing_m: float
    link_length_factor: float
    reach_m: float
    n_contact_components: int
    n_components: int

    def __post_init__(self) -> None:
        for f, dt in (("pairs", np.intp), ("length_m", np.float64)):
            a = np.array(getattr(self, f), dtype=dt, copy=True)
            a.setflags(write=False)
            object.__setattr__(self, f, a)

    @property
    def n(self) -> int:
        return int(self.pairs.shape[0])


def initial_bonds(position: np.ndarray, spacing: float, mask: np.ndarray | None = None,
                  group: np.ndarray | None = None, *, link_length_factor: float = DEFAULT_LINK_FACTOR,
                  reach: float = BOND_REACH) -> InitialBonds:
    """Bridging bonds of an initial body: the minimum spanning forest, over its contact
    components (pairs within ``link_length_factor * spacing``), of the particle pairs within
    ``reach * spacing`` whose ends lie in different components of the same ``group``.

    position (N,3) m at t = 0; spacing: dx (m); mask (N,) bool: eligible particles (default
    all); group (N,) int: bonds join only particles of one group (e.g. body_id: the projectile is
    not bonded to the target); reach: in units of dx, >= the factor. Deterministic: ties in
    length are broken by particle index."""
    x = np.ascontiguousarray(position, dtype=np.float64)
    n = x.shape[0]
    if not (np.isfinite(spacing) and spacing > 0):
        raise InputError(f"initial_bonds: spacing = {spacing}: must be > 0 (m)")
    if not reach >= link_length_factor:
        raise InputError(f"initial_bonds: reach = {reach}: must be >= link_length_factor = {link_length_factor}")
    mask = np.ones(n, bool) if mask is None else np.asarray(mask, bool)
    grp = np.zeros(n, np.int64) if group is None else np.asarray(group).astype(np.int64)
    idx = np.flatnonzero(mask)
    empty = np.zeros((0, 2), np.intp)
    if idx.size == 0:
        return InitialBonds(empty, np.zeros(0), float(spacing), float(link_length_factor),
                            reach * spacing, 0, 0)
    if not link_length_factor > 0:
        raise InputError(f"analysis.link_length_factor = {link_length_factor}: must be > 0")
    xe, ge = x[idx], grp[idx]
    tree = cKDTree(xe, balanced_tree=False, compact_nodes=False)
    contacts = tree.query_pairs(link_length_factor * spacing * (1 + _REL_TOL), output_type="ndarray")
    lab = label_components(idx.size, contacts)
    k = int(lab.max()) + 1
    if k == 1:
        return InitialBonds(empty, np.zeros(0), float(spacing), float(link_length_factor),
                            reach * spacing, 1, 1)
    # every pair between two components has an end outside the largest one: query only those
    main = int(np.argmax(np.bincount(lab)))
    cand = np.flatnonzero(lab != main)
    r = reach * spacing * (1 + _REL_TOL)
    near = tree.query_ball_point(xe[cand], r)
    a = np.repeat(cand, [len(v) for v in near])
    b = np.concatenate([np.asarray(v, np.intp) for v in near]) if cand.size else np.zeros(0, np.intp)
    keep = (lab[a] != lab[b]) & (ge[a] == ge[b])
    a, b = a[keep], b[keep]
    d = np.sqrt(np.einsum("ij,ij->i", xe[a] - xe[b], xe[a] - xe[b]))
    i, j = np.minimum(a, b), np.maximum(a, b)
    order = np.lexsort((j, i, d))  # shortest first, then by index: deterministic
    i, j, d = i[order], j[order], d[order]
    if i.size:  # one candidate per (i, j) (pairs with both ends outside the main one come twice)
        first = np.r_[True, (np.diff(i) != 0) | (np.diff(j) != 0) | (np.diff(d) != 0)]
        i, j, d = i[first], j[first], d[first]
    parent = np.arange(k)

    def root(c: int) -> int:
        while parent[c] != c:
            parent[c] = parent[parent[c]]
            c = parent[c]
        return c

    chosen = []
    for e, (ci, cj) in enumerate(zip(lab[i].tolist(), lab[j].tolist())):  # Kruskal
        ri, rj = root(ci), root(cj)
        if ri != rj:
            parent[max(ri, rj)] = min(ri, rj)
            chosen.append(e)
    sel = np.asarray(chosen, np.intp)
    pairs = np.stack([idx[i[sel]], idx[j[sel]]], 1) if sel.size else empty
    return InitialBonds(pairs, d[sel], float(spacing), float(link_length_factor), reach * spacing,
                        k, k - sel.size)


def label_components(n: int, pairs: np.ndarray) -> np.ndarray:
    """Connected-component label (N,) int of a graph given by its edge list."""
    if n == 0:
        return np.zeros(0, np.int64)
    ones = np.ones(len(pairs), np.int8)
    graph = csr_matrix((ones, (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, lab = connected_components(graph, directed=False)
    return lab.astype(np.int64)


def find_fragments(position: np.ndarray, h: np.ndarray, mass: np.ndarray, mask: np.ndarray | None = None,
                   *, link_length_factor: float = DEFAULT_LINK_FACTOR,
                   bonds: InitialBonds | None = None) -> np.ndarray:
    """Fragment id per particle (N,) int64: 0 = most massive fragment, 1 the next, ...; -1 = not
    eligible (``mask`` False). Ties in mass are broken by the lowest particle index.
    ``h``: the length scale (m, scalar or per particle) the factor multiplies (the contact
    rule); ``bonds``: bridging bonds of the initial body (:func:`initial_bonds`, same particle
    order), each kept while both ends are eligible and it is stretched by at most the factor."""
    return fragments_and_links(position, h, mass, mask, link_length_factor=link_length_factor, bonds=bonds)[0]


def fragments_and_links(position: np.ndarray, h: np.ndarray, mass: np.ndarray, mask: np.ndarray | None = None,
                        *, link_length_factor: float = DEFAULT_LINK_FACTOR,
                        bonds: InitialBonds | None = None) -> tuple[np.ndarray, np.ndarray]:
    """:func:`find_fragments` and the links it used: (fragment id (N,), pairs (P, 2) of particle
    indices, contacts and held bonds)."""
    x = np.asarray(position, dtype=np.float64)
    n = x.shape[0]
    m = np.broadcast_to(np.asarray(mass, dtype=np.float64), (n,))
    h = np.broadcast_to(np.asarray(h, dtype=np.float64), (n,))
    mask = np.ones(n, bool) if mask is None else np.asarray(mask, bool)
    idx = np.flatnonzero(mask)
    out = np.full(n, -1, np.int64)
    if idx.size == 0:
        return out, np.zeros((0, 2), np.int64)
    pairs = link_pairs(x[idx], h[idx], link_length_factor)
    if bonds is not None and bonds.n:
        if int(bonds.pairs.max()) >= n:
            raise InputError(f"find_fragments: bonds index particle {int(bonds.pairs.max())}, but there are {n} "
                             f"particles: the bonds must come from the same body, in the same order")
        loc = np.full(n, -1, np.intp)
        loc[idx] = np.arange(idx.size)
        bi, bj = loc[bonds.pairs[:, 0]], loc[bonds.pairs[:, 1]]
        ok = (bi >= 0) & (bj >= 0)
        dv = x[bonds.pairs[ok, 0]] - x[bonds.pairs[ok, 1]]
        lim = link_length_factor * bonds.length_m[ok] * (1 + _REL_TOL)
        held = np.einsum("ij,ij->i", dv, dv) <= lim * lim
        pairs = np.concatenate([pairs, np.stack([bi[ok][held], bj[ok][held]], 1)])
    lab = label_components(idx.size, pairs)
    k = int(lab.max()) + 1
    fmass = np.bincount(lab, weights=m[idx], minlength=k)
    first = np.full(k, idx.size, np.int64)
    np.minimum.at(first, lab, np.arange(idx.size))
    order = np.lexsort((first, -fmass))  # by mass desc, then first index
    rank = np.empty(k, np.int64)
    rank[order] = np.arange(k)
    out[idx] = rank[lab]
    return out, idx[np.asarray(pairs, np.int64).reshape(-1, 2)]


@dataclass(frozen=True)
class BodyLinker:
    """The fragment definition of one initial body: its lattice spacing (m), the link factor
    and its bridging bonds, computed once; :meth:`label` applies them to any later state.
    The analysis stage, the convergence monitor and the re-accumulation hand-off all use it,
    so they agree on what a fragment is."""

    spacing_m: float
    link_length_factor: float
    bonds: InitialBonds
    geometry: LatticeGeometry

    @classmethod
    def for_body(cls, position: np.ndarray, spacing: float, eroded: np.ndarray | None = None,
                 body_id: np.ndarray | None = None, *,
                 link_length_factor: float = DEFAULT_LINK_FACTOR) -> "BodyLinker":
        """position (N,3) m at t = 0; spacing: the body's nominal dx (m, the fallback of
        :func:`lattice_geometry`); eroded (N,) bool at t = 0; body_id (N,): bonds stay inside one body."""
        n = np.asarray(position).shape[0]
        geo = lattice_geometry(position, spacing)
        mask0 = eligible_mask(None, eroded, n)
        bonds = initial_bonds(position, geo.spacing_m, mask0, body_id, link_length_factor=link_length_factor)
        return cls(geo.spacing_m, float(link_length_factor), bonds, geo)

    def label(self, position: np.ndarray, mass: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """Fragment id per particle of a later state (see :func:`find_fragments`)."""
        return find_fragments(position, self.spacing_m, mass, mask, link_length_factor=self.link_length_factor,
                              bonds=self.bonds)

    def label_and_links(self, position: np.ndarray, mass: np.ndarray,
                        mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(fragment id per particle, the links (P, 2) that joined them): :func:`fragments_and_links`."""
        return fragments_and_links(position, self.spacing_m, mass, mask, link_length_factor=self.link_length_factor,
                                   bonds=self.bonds)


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
